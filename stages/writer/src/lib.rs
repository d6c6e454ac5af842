//! Writer stage.
//!
//! Consumes the forward (`trajectory.csv`) and smoothed (`smoothed.csv`) navigation epochs
//! and the detected junctions as they arrive; at the end positions the inspection
//! findings on the best track and writes `features.csv` and `centreline.geojson`, the pipe
//! tally `tally.csv` (module `tally`) and the recording `run.mcap` (module `recording`). Every
//! file but `run.mcap` is written under a temporary name and renamed when complete. The
//! tunables of all of it are one [`WriterConfig`] (pignav.toml `[writer]`).

mod features;
mod geojson;
mod raw_inputs;
mod recording;
mod sensor_pb;
mod tally;

pub use features::{interpolate_track, position_features, LogDistanceClock};
pub use geojson::write_centreline;
pub use raw_inputs::{RawInput, RawInputOrder};
pub use recording::{topics, McapConfig, McapError, McapRecorder, McapSummary, Track};
pub use sensor_pb::{ImuIncrementMsg, OdometerMsg};
pub use tally::{
    build_tally, tally_for_result, welds_from_junctions, write_tally, TallyConfig, TallySummary, Weld,
};

use pignav_core::runfolder::{names, CsvRecord, CsvWriter, JunctionRow, TrajectoryRow};
use serde::{Deserialize, Serialize};
use std::io;
use std::path::{Path, PathBuf};

/// Writer settings (pignav.toml `[writer]`, with sub-tables `[writer.tally]` and
/// `[writer.mcap]`). The defaults are what the engine writes without a pignav.toml.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct WriterConfig {
    /// `centreline.geojson` keeps one vertex per this much log distance (m). Default 1 m
    /// (a 12 m joint gets 12 vertices; 10 km of line ≈ 0.5 MB of GeoJSON).
    pub centreline_spacing_m: f64,
    pub tally: TallyConfig,
    pub mcap: McapConfig,
}

impl Default for WriterConfig {
    fn default() -> Self {
        Self {
            centreline_spacing_m: 1.0,
            tally: TallyConfig::default(),
            mcap: McapConfig::default(),
        }
    }
}

impl WriterConfig {
    /// The first out-of-range value as `(field, message)`, field relative to `[writer]`.
    pub fn check(&self) -> Result<(), (&'static str, String)> {
        let positive = |field: &'static str, v: f64| {
            if v > 0.0 && v.is_finite() {
                Ok(())
            } else {
                Err((field, format!("must be a positive number, got {v}")))
            }
        };
        positive("centreline_spacing_m", self.centreline_spacing_m)?;
        positive("tally.bend_threshold_per_km", self.tally.bend_threshold_per_km)?;
        positive(
            "tally.weld_max_angle_change_deg",
            self.tally.weld_max_angle_change_deg,
        )?;
        positive("tally.weld_max_span_m", self.tally.weld_max_span_m)?;
        positive("mcap.flush_every_s", self.mcap.flush_every_s)?;
        if !["zstd", "lz4", "none"].contains(&self.mcap.compression.as_str()) {
            return Err((
                "mcap.compression",
                format!("'{}': expected zstd, lz4 or none", self.mcap.compression),
            ));
        }
        if self.mcap.chunk_size_bytes < 1024 {
            return Err((
                "mcap.chunk_size_bytes",
                format!("must be at least 1024, got {}", self.mcap.chunk_size_bytes),
            ));
        }
        Ok(())
    }
}

/// Streams result rows into the files of a result folder.
#[derive(Debug)]
pub struct ResultWriter {
    dir: PathBuf,
    trajectory: CsvWriter,
    smoothed: Option<CsvWriter>,
    junctions: CsvWriter,
    recording: Option<McapRecorder>,
    counts: WriterCounts,
}

/// Rows written per file.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct WriterCounts {
    pub trajectory: u64,
    pub smoothed: u64,
    pub junctions: u64,
    /// Messages in `run.mcap` (0 without a recording).
    pub mcap_messages: u64,
}

impl ResultWriter {
    /// Creates the result folder; `with_smoothed` opens `smoothed.csv` too.
    pub fn create(dir: &Path, with_smoothed: bool) -> io::Result<Self> {
        std::fs::create_dir_all(dir)?;
        let smoothed = if with_smoothed {
            Some(CsvWriter::create(
                &dir.join(names::SMOOTHED),
                TrajectoryRow::HEADER,
            )?)
        } else {
            None
        };
        Ok(Self {
            dir: dir.to_path_buf(),
            trajectory: CsvWriter::create(&dir.join(names::TRAJECTORY), TrajectoryRow::HEADER)?,
            smoothed,
            junctions: CsvWriter::create(&dir.join(names::JUNCTIONS), JunctionRow::HEADER)?,
            recording: None,
            counts: WriterCounts::default(),
        })
    }

    /// Also records every forward/smoothed row and junction into `recorder` (`run.mcap`);
    /// the other streams (raw inputs, findings, tally, centreline) go through
    /// [`ResultWriter::recording`].
    pub fn with_recording(mut self, recorder: McapRecorder) -> Self {
        self.recording = Some(recorder);
        self
    }

    pub fn recording(&mut self) -> Option<&mut McapRecorder> {
        self.recording.as_mut()
    }

    pub fn dir(&self) -> &Path {
        &self.dir
    }

    pub fn on_forward(&mut self, row: &TrajectoryRow) -> io::Result<()> {
        if let Some(r) = &mut self.recording {
            r.record_track(Track::Forward, row).map_err(io::Error::other)?;
        }
        self.counts.trajectory += 1;
        self.trajectory.write(row)
    }

    pub fn on_smoothed(&mut self, row: &TrajectoryRow) -> io::Result<()> {
        match &mut self.smoothed {
            Some(w) => {
                if let Some(r) = &mut self.recording {
                    r.record_track(Track::Smoothed, row).map_err(io::Error::other)?;
                }
                self.counts.smoothed += 1;
                w.write(row)
            }
            None => Err(io::Error::other("smoothed row but the run has no smoother")),
        }
    }

    pub fn on_junction(&mut self, row: &JunctionRow) -> io::Result<()> {
        if let Some(r) = &mut self.recording {
            r.record_junction(row).map_err(io::Error::other)?;
        }
        self.counts.junctions += 1;
        self.junctions.write(row)
    }

    /// Closes the streamed files (renaming them into place; `run.mcap` gets its summary
    /// and footer) and returns the counts.
    pub fn finish(mut self) -> io::Result<WriterCounts> {
        if let Some(r) = self.recording.take() {
            self.counts.mcap_messages = r.finish().map_err(io::Error::other)?.messages;
        }
        self.trajectory.finish()?;
        if let Some(s) = self.smoothed {
            s.finish()?;
        }
        self.junctions.finish()?;
        Ok(self.counts)
    }
}

/// The best track of a result folder: `smoothed.csv` if present, else `trajectory.csv`.
pub fn best_track(dir: &Path) -> PathBuf {
    let s = dir.join(names::SMOOTHED);
    if s.is_file() {
        s
    } else {
        dir.join(names::TRAJECTORY)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn writer_config_check_names_the_first_bad_field() {
        assert_eq!(WriterConfig::default().check(), Ok(()));
        let mut c = WriterConfig::default();
        c.tally.bend_threshold_per_km = 0.0;
        assert_eq!(c.check().unwrap_err().0, "tally.bend_threshold_per_km");
        let mut c = WriterConfig {
            centreline_spacing_m: f64::NAN,
            ..Default::default()
        };
        assert_eq!(c.check().unwrap_err().0, "centreline_spacing_m");
        c.centreline_spacing_m = 2.0;
        c.mcap.compression = "gzip".into();
        let (field, msg) = c.check().unwrap_err();
        assert_eq!(field, "mcap.compression");
        assert!(msg.contains("'gzip'"), "{msg}");
        c.mcap.compression = "lz4".into();
        c.mcap.chunk_size_bytes = 10;
        assert_eq!(c.check().unwrap_err().0, "mcap.chunk_size_bytes");
    }
}
