//! The six stages as the engine runs them: each adapter turns wire messages
//! (`pignav_topology::messages`) into calls of its stage's algorithm and back. The same
//! adapter serves `--mode threads` and `--mode processes`, which is what makes their
//! outputs identical.

mod detector;
mod filter;
mod ingest;
pub mod live;
mod mechanization;
mod smoother;
mod writer;

use crate::config::PignavConfig;
use anyhow::Result;
use pignav_core::runfolder::RunFolder;
use pignav_topology::{StageLogic, StageSpec};
use std::path::PathBuf;

/// Everything a stage needs to start, the same in every process.
#[derive(Debug, Clone)]
pub struct StageContext {
    pub run: RunFolder,
    pub out: PathBuf,
    pub config: PignavConfig,
    /// Replay pace: None = as fast as possible, Some(f) = f × wall clock.
    pub speed: Option<f64>,
    pub smoother: crate::SmootherMode,
    pub junctions: bool,
    /// Feedback delay D (engine epochs) of the topology's correction edge.
    pub delay_epochs: u64,
    /// Live ingest: sensor frames from this UDP address instead of the run folder's files.
    pub udp: Option<std::net::SocketAddr>,
    /// The odometer showed the PIG leaving the launcher within run.toml's static period;
    /// `run.config.start.static_s` is already cut to it.
    pub early_launch: Option<pignav_core::runfolder::EarlyLaunch>,
}

impl StageContext {
    /// A run paced against the wall clock or fed live, where latency counts.
    pub fn paced_or_live(&self) -> bool {
        self.speed.is_some() || self.udp.is_some()
    }
}

/// Epoch of an acquisition time: whole epochs since the first IMU sample.
pub fn epoch_of(t_s: f64, t0_s: f64, epoch_s: f64) -> u64 {
    ((t_s - t0_s) / epoch_s).floor().max(0.0) as u64
}

/// The stage logic for a topology stage (dispatch on its kind).
pub fn make_logic(spec: &StageSpec, ctx: &StageContext) -> Result<Box<dyn StageLogic + Send>> {
    Ok(match spec.kind.as_str() {
        "ingest" => Box::new(ingest::IngestStage::new(ctx)?),
        "mechanization" => Box::new(mechanization::MechanizationStage::new(ctx)),
        "detector" => Box::new(detector::DetectorStage::new(ctx)?),
        "filter" => Box::new(filter::FilterStage::new(ctx)?),
        "smoother" => Box::new(smoother::SmootherStage::new(ctx)?),
        "writer" => Box::new(writer::WriterStage::new(ctx)?),
        other => anyhow::bail!("topology: stage kind '{other}' is not a pignav stage"),
    })
}
