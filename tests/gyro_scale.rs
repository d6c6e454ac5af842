//! Gyro scale errors, which run.toml cannot state: the corridor's 90° turns at 1000 ppm
//! (1σ per axis) turn the heading 0.09° per turn that nothing in the specs explains. With
//! `gyro_scale_std_ppm` set the filter estimates a scale per axis (README, filter).

mod common;

use common::*;
use std::path::Path;
use std::time::Duration;

/// score.json's `smoothed.landmarks.horizontal.mean` (m) of `pignav run` with `config`.
fn smoothed_landmark_mean_m(run: &Path, out: &Path, config: Option<&Path>) -> f64 {
    let mut extra = vec!["--quiet".to_string()];
    if let Some(c) = config {
        extra.extend(["--config".to_string(), c.display().to_string()]);
    }
    let extra: Vec<&str> = extra.iter().map(String::as_str).collect();
    run_ok(run, out, "threads", &extra, Duration::from_secs(60));
    let score = pignav_score::score(out, run).unwrap();
    score.write_json(&out.join("score.json")).unwrap();
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("score.json")).unwrap()).unwrap();
    json["smoothed"]["landmarks"]["horizontal"]["mean"]
        .as_f64()
        .unwrap()
}

#[test]
fn gyro_scale_states_take_out_the_turns_that_unstated_scale_errors_put_in() {
    let dir = tempfile::tempdir().unwrap();
    let run = simulate(dir.path(), "corridor_gyro_scale.toml", 1);
    let cfg = dir.path().join("pignav.toml");
    std::fs::write(&cfg, "[filter]\ngyro_scale_std_ppm = 1000.0\n").unwrap();
    let blind = smoothed_landmark_mean_m(&run, &dir.path().join("blind"), None);
    let estimated = smoothed_landmark_mean_m(&run, &dir.path().join("estimated"), Some(&cfg));
    // The scale goes back to the mechanization on the correction edge: as processes over
    // shared memory the bytes are those of threads mode.
    let _g = serial();
    let processes = dir.path().join("processes");
    let cfg_arg = cfg.display().to_string();
    run_ok(
        &run,
        &processes,
        "processes",
        &["--quiet", "--config", &cfg_arg],
        Duration::from_secs(60),
    );
    assert_same_results(&dir.path().join("estimated"), &processes, "processes vs threads");
    eprintln!("smoothed landmark mean: scale not estimated {blind:.3} m, estimated {estimated:.3} m");
    // The corridor's EKF/PJ/RTS without scale errors: 0.085 m mean over 20 seeds.
    assert!(estimated < 0.6 * blind, "{estimated} vs {blind}");
    assert!(estimated < 0.12, "{estimated}");
}
