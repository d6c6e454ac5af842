//! Simulated runs as the product sees them: `pignav_sim::simulate` writes a run folder,
//! which is read back through `RunFolder` + `RunReplay` (the ingest stage), so the
//! detector gets exactly the increments and odometer readings of `pignav run`.
//! Shared by the `junction_report` example and the `sim_acceptance` test.
#![allow(dead_code)]

use anyhow::{bail, Context, Result};
use pignav_core::imu::ImuIncrement;
use pignav_core::runfolder::{names, read_all, JunctionTruth, RunFolder};
use pignav_detector::wheels::median_distance as median;
use pignav_detector::{DetectorConfig, JunctionEvent, JunctionKind, Method, WheelTravel};
use pignav_ingest::{RunReplay, SensorEvent};
use pignav_score::junctions::{DetectedKind, Detection};
use std::path::Path;
use std::time::Instant;

/// A run folder read back into memory.
pub struct SimRun {
    pub imu: Vec<ImuIncrement>,
    /// (t, distance): the median of the wheels, robust to one slipping wheel.
    pub odo: Vec<(f64, f64)>,
    pub truth: Vec<JunctionTruth>,
    pub imu_rate_hz: f64,
    /// run.toml `[pipe] joint_length_m`, when given.
    pub joint_length_m: Option<f64>,
    pub simulate_s: f64,
    pub read_s: f64,
}

/// A built-in scenario with its path, speed plan and junctions drawn from `geometry_seed`.
pub fn scenario(base: &str, geometry_seed: u64) -> Result<pignav_sim::Scenario> {
    let text = format!("base = \"{base}\"\ngeometry_seed = {geometry_seed}\n");
    Ok(pignav_sim::Scenario::from_toml_str(
        &text,
        &format!("{base}+geometry_seed"),
    )?)
}

/// Simulates `sc` with noise seed `seed` into `dir` and reads the folder back.
pub fn simulate_and_read(sc: &pignav_sim::Scenario, seed: u64, dir: &Path) -> Result<SimRun> {
    let t0 = Instant::now();
    pignav_sim::simulate(sc, seed, dir)?;
    let simulate_s = t0.elapsed().as_secs_f64();
    let t1 = Instant::now();
    let mut run = read_run(dir)?;
    run.simulate_s = simulate_s;
    run.read_s = t1.elapsed().as_secs_f64();
    Ok(run)
}

/// Reads a run folder through the ingest stage.
pub fn read_run(dir: &Path) -> Result<SimRun> {
    let folder = RunFolder::open(dir)?;
    let mut imu = Vec::new();
    let mut odo = Vec::new();
    // The detector stage's one distance from the wheels.
    let mut wheels = WheelTravel::default();
    for ev in RunReplay::open(&folder)? {
        match ev? {
            SensorEvent::Imu(inc) => imu.push(inc),
            SensorEvent::Odometer(o) => odo.push((o.t, wheels.distance_m(o.distances()))),
            SensorEvent::Agm(_) => {}
        }
    }
    if imu.len() < 100 {
        bail!("{}: only {} IMU increments", dir.display(), imu.len());
    }
    let dts: Vec<f64> = imu[..100].iter().map(|i| i.dt_s).collect();
    let truth = read_all::<JunctionTruth>(&folder.path(names::JUNCTIONS_TRUTH))
        .with_context(|| format!("{}: junctions truth", dir.display()))?;
    Ok(SimRun {
        imu,
        odo,
        truth,
        imu_rate_hz: 1.0 / median(&dts),
        joint_length_m: folder.config.pipe.as_ref().and_then(|p| p.joint_length_m),
        simulate_s: 0.0,
        read_s: 0.0,
    })
}

/// The detector config a run gets: the default of `method`, with the joint-length prior
/// from run.toml (0, i.e. off, when the run has none: the corridor).
pub fn detector_config(method: Method, run: &SimRun) -> DetectorConfig {
    DetectorConfig {
        method,
        joint_length_m: run.joint_length_m.unwrap_or(0.0),
        ..DetectorConfig::default()
    }
}

/// Detector events as scorer detections, times shifted by `offset_s` (to pool runs).
pub fn detections(events: &[JunctionEvent], offset_s: f64) -> Vec<Detection> {
    events
        .iter()
        .map(|e| Detection {
            t_start_s: e.t_start_s + offset_s,
            t_end_s: e.t_end_s + offset_s,
            kind: match e.kind {
                JunctionKind::Bend => DetectedKind::Bend,
                JunctionKind::Weld => DetectedKind::Weld,
                JunctionKind::Fitting => DetectedKind::Unlabelled,
            },
        })
        .collect()
}

/// Truth with times shifted by `offset_s`.
pub fn shifted_truth(truth: &[JunctionTruth], offset_s: f64) -> Vec<JunctionTruth> {
    truth
        .iter()
        .map(|t| JunctionTruth {
            t_start: t.t_start + offset_s,
            t_end: t.t_end + offset_s,
            ..t.clone()
        })
        .collect()
}
