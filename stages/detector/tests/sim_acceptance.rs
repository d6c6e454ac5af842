//! Acceptance of the fused detector on a simulated run (issue 4): the 10-minute
//! `pipeline-short` scenario with roll, stalls, surges and speed-dependent weld jolts,
//! written as a run folder by `pignav_sim::simulate` and read back through the ingest
//! stage, so the detector sees exactly what `pignav run` sees.

#[path = "../examples/support/sim_run.rs"]
mod sim_run;

use pignav_detector::{detect_batch, JunctionDetector, Method};
use pignav_score::junctions::{score_junctions, JunctionScoreOptions};

/// `pipeline-short` (1 km in 10 minutes) with ten factory bends per km instead of one,
/// so that the large-bend figures rest on several bends, and a stall in the run.
const SCENARIO: &str = "base = \"pipeline-short\"\ngeometry_seed = 3\n\
[pipe]\nfactory_bends_per_km = 10.0\n[motion]\nstalls_per_km = 3.0\n";

#[test]
fn fused_meets_the_acceptance_figures_on_a_simulated_pipeline() {
    let sc = pignav_sim::Scenario::from_toml_str(SCENARIO, "sim_acceptance").unwrap();
    let dir = tempfile::tempdir().unwrap();
    let run = sim_run::simulate_and_read(&sc, 11, dir.path()).unwrap();
    let surges = pignav_sim::Trajectory::new(&sc).plan().surges();
    assert!(!surges.is_empty(), "the run must contain a stall and surge");
    let cfg = sim_run::detector_config(Method::Fused, &run);
    assert_eq!(cfg.joint_length_m, 12.2);
    let events = detect_batch(&cfg, run.imu_rate_hz, &run.imu, &run.odo).unwrap();
    let s = score_junctions(
        &sim_run::detections(&events, 0.0),
        &run.truth,
        &JunctionScoreOptions::default(),
    );
    let (b, w) = (&s.large_bends, &s.welds);
    assert!(b.n_truth >= 6 && w.n_truth >= 70, "too little to score: {s:?}");
    // Acceptance: bends ≥ 5°: recall and precision ≥ 99 % (here: every one); welds ≥ 95 %;
    // timing p95 ≤ 0.1 s.
    assert!(b.recall() >= 0.99 && b.precision() >= 0.99, "bends: {b:?}");
    assert!(w.recall() >= 0.95 && w.precision() >= 0.95, "welds: {w:?}");
    assert!(b.timing_p95_s() <= 0.1, "bend timing: {b:?}");
    assert!(w.timing_p95_s() <= 0.1, "weld timing: {w:?}");
    assert!(s.n_false <= 1, "{s:?}");
    // Field bends of 0.5–5°: found too (no acceptance figure; a regression guard).
    let small = &s.small_bends;
    assert!(
        small.n_truth >= 3 && small.recall() >= 0.75,
        "small bends: {small:?}"
    );

    // Welds inside bends are reported as welds of their own.
    let inside: Vec<_> = run
        .truth
        .iter()
        .filter(|w| {
            w.kind == "weld"
                && run
                    .truth
                    .iter()
                    .any(|b| b.kind == "bend" && w.t_start >= b.t_start && w.t_end <= b.t_end)
        })
        .cloned()
        .collect();
    let welds_only: Vec<_> = sim_run::detections(&events, 0.0)
        .into_iter()
        .filter(|d| d.kind == pignav_score::DetectedKind::Weld)
        .collect();
    let nested = score_junctions(&welds_only, &inside, &JunctionScoreOptions::default());
    assert!(
        inside.len() >= 3 && nested.welds.recall() >= 0.9,
        "{} welds inside bends: {:?}",
        inside.len(),
        nested.welds
    );

    // The online detector, fed as the pipeline feeds it, gives the same events.
    let mut d = JunctionDetector::new(cfg, run.imu_rate_hz).unwrap();
    let mut online = Vec::new();
    let mut o = 0;
    for inc in &run.imu {
        while o < run.odo.len() && run.odo[o].0 <= inc.t_s {
            d.push_odometer(run.odo[o].0, run.odo[o].1).unwrap();
            o += 1;
        }
        d.push_imu(inc).unwrap();
        online.extend(d.drain_events());
    }
    for &(t, x) in &run.odo[o..] {
        d.push_odometer(t, x).unwrap();
    }
    d.finish();
    online.extend(d.drain_events());
    assert_eq!(online, events);
}

/// The chapter's accel-only detector cannot see a bend: the same run fails the bend
/// figures, which is what the fused detector's gyro channel is for.
#[test]
fn the_accel_only_chapter_method_misses_the_bends_of_the_same_run() {
    let sc = pignav_sim::Scenario::from_toml_str(SCENARIO, "sim_acceptance").unwrap();
    let dir = tempfile::tempdir().unwrap();
    let run = sim_run::simulate_and_read(&sc, 11, dir.path()).unwrap();
    let cfg = sim_run::detector_config(Method::FosAccel, &run);
    let events = detect_batch(&cfg, run.imu_rate_hz, &run.imu, &run.odo).unwrap();
    let s = score_junctions(
        &sim_run::detections(&events, 0.0),
        &run.truth,
        &JunctionScoreOptions::default(),
    );
    assert!(s.large_bends.recall() < 0.5, "{:?}", s.large_bends);
}
