//! Detection quality on seeded synthetic runs, and the online/batch/snapshot contracts.

mod common;

use common::{generate, score, Run, Scenario, TruthKind, FS_HZ};
use pignav_detector::{
    detect_batch, DetectorConfig, DetectorError, DetectorSnapshot, JunctionDetector, JunctionEvent,
    JunctionKind, Method,
};

fn config(method: Method) -> DetectorConfig {
    DetectorConfig {
        method,
        ..DetectorConfig::default()
    }
}

/// Online feed in the documented order: odometer samples up to each IMU time, then the IMU.
fn run_online(
    d: &mut JunctionDetector,
    run: &Run,
    from: usize,
    to: usize,
    odo_pos: &mut usize,
) -> Vec<JunctionEvent> {
    let mut ev = Vec::new();
    for inc in &run.imu[from..to] {
        while *odo_pos < run.odo.len() && run.odo[*odo_pos].0 <= inc.t_s {
            d.push_odometer(run.odo[*odo_pos].0, run.odo[*odo_pos].1).unwrap();
            *odo_pos += 1;
        }
        d.push_imu(inc).unwrap();
        ev.extend(d.drain_events());
    }
    ev
}

fn finish(d: &mut JunctionDetector, run: &Run, odo_pos: usize) -> Vec<JunctionEvent> {
    for &(t, x) in &run.odo[odo_pos..] {
        d.push_odometer(t, x).unwrap();
    }
    d.finish();
    d.drain_events()
}

#[test]
fn fused_finds_every_weld_and_bend_on_time_and_names_them() {
    for seed in 1..=4 {
        let run = generate(&Scenario::default(), seed);
        let ev = detect_batch(&config(Method::Fused), FS_HZ, &run.imu, &run.odo).unwrap();
        let s = score(&ev, &run.truth, 0.1, true);
        assert!(s.n_truth >= 20, "seed {seed}: {s:?}");
        assert_eq!(s.recall, 1.0, "seed {seed}: {s:?}");
        assert_eq!(s.precision, 1.0, "seed {seed}: {s:?}");
        assert_eq!(s.kind_errors, 0, "seed {seed}: {s:?}");
        // Welds within 0.1 s; a bend's end within 0.15 s: it stays open while the turn
        // rate is above the noise's median + 4 MAD-σ, and the vibration (5 mrad/s at
        // 2 m/s) takes up to 0.14 s to dip under it after the turn has stopped.
        let of_kind =
            |k: TruthKind| -> Vec<_> { run.truth.iter().copied().filter(|t| t.kind == k).collect() };
        let welds = score(&ev, &of_kind(TruthKind::Weld), 0.1, true);
        assert!(welds.max_timing_err_s < 0.1, "seed {seed}: {welds:?}");
        let bends = score(&ev, &of_kind(TruthKind::Bend), 0.1, true);
        assert_eq!(bends.recall, 1.0, "seed {seed}: {bends:?}");
        assert!(bends.max_timing_err_s < 0.15, "seed {seed}: {bends:?}");
        // A bend's deflection is its ∫ turn rate: 4·(0.4−0.1)+…, within the ramps' shape.
        let bends: Vec<_> = ev.iter().filter(|e| e.kind == JunctionKind::Bend).collect();
        assert_eq!(bends.len(), 3);
        for (b, want) in bends.iter().zip([4.0 * 0.3, 1.0 * 1.35, 0.5 * 5.85]) {
            assert!(
                (b.deflection_rad / want - 1.0).abs() < 0.05,
                "seed {seed}: {} vs {want}",
                b.deflection_rad
            );
        }
    }
}

#[test]
fn accel_only_methods_find_every_weld_on_time() {
    for method in [Method::FosAccel, Method::Wavelet] {
        for seed in 1..=3 {
            let run = generate(&Scenario::default(), seed);
            let ev = detect_batch(&config(method), FS_HZ, &run.imu, &run.odo).unwrap();
            let welds: Vec<_> = run
                .truth
                .iter()
                .copied()
                .filter(|t| t.kind == TruthKind::Weld)
                .collect();
            let s = score(&ev, &welds, 0.1, true);
            assert_eq!(s.recall, 1.0, "{method:?} seed {seed}: {s:?}");
            // Detections elsewhere are false, including at bends: accel x does not see a
            // level bend, so nothing may be reported there either.
            assert_eq!(s.precision, 1.0, "{method:?} seed {seed}: {s:?}");
            assert!(s.max_timing_err_s < 0.1, "{method:?} seed {seed}: {s:?}");
        }
    }
}

/// Stops from up to 3 m/s within 0.5 s (peak deceleration ≈ 9 m/s²) and vibration twice the
/// default: no jolt, so no event. (A 0.3 s stop, ≈ 1.6 g, does read as a jolt.)
#[test]
fn stalls_and_speed_changes_alone_produce_no_event() {
    let sc = Scenario {
        duration_s: 120.0,
        joint_length_m: 1e6,
        bends: vec![],
        stalls: vec![
            (15.0, 0.5, 2.0),
            (30.0, 1.5, 6.0),
            (60.0, 0.5, 1.0),
            (90.0, 1.0, 10.0),
        ],
        vibration_mps2: 0.3,
        ..Scenario::default()
    };
    for seed in 10..13 {
        let run = generate(&sc, seed);
        assert!(run.truth.is_empty());
        let ev = detect_batch(&config(Method::Fused), FS_HZ, &run.imu, &run.odo).unwrap();
        assert!(ev.is_empty(), "fused seed {seed}: {ev:?}");
        // Accel-only methods cannot tell the launch's vibration onset from a jolt (their
        // floor is learned in the launcher); around the stalls they must stay silent too.
        for method in [Method::FosAccel, Method::Wavelet] {
            let ev = detect_batch(&config(method), FS_HZ, &run.imu, &run.odo).unwrap();
            for &(a, b) in &run.stalls {
                let near = ev.iter().find(|e| e.t_end_s >= a - 1.0 && e.t_start_s <= b + 2.0);
                assert!(near.is_none(), "{method:?} seed {seed}: {near:?}");
            }
        }
    }
}

#[test]
fn batch_path_gives_the_same_events_as_the_online_detector() {
    let run = generate(&Scenario::default(), 5);
    for method in [Method::Fused, Method::FosAccel, Method::Wavelet] {
        let cfg = config(method);
        let batch = detect_batch(&cfg, FS_HZ, &run.imu, &run.odo).unwrap();
        let mut d = JunctionDetector::new(cfg, FS_HZ).unwrap();
        let mut pos = 0;
        let mut online = run_online(&mut d, &run, 0, run.imu.len(), &mut pos);
        online.extend(finish(&mut d, &run, pos));
        assert!(batch.len() > 15);
        assert_eq!(batch, online, "{method:?}");
    }
}

#[test]
fn freeze_thaw_through_json_resumes_bit_identically() {
    let run = generate(&Scenario::default(), 6);
    let cfg = config(Method::Fused);
    let whole = detect_batch(&cfg, FS_HZ, &run.imu, &run.odo).unwrap();
    // Cut inside the 6 s bend (95–101 s), with a junction open.
    let cut = (97.0 * FS_HZ) as usize;
    let mut d = JunctionDetector::new(cfg, FS_HZ).unwrap();
    let mut pos = 0;
    let mut ev = run_online(&mut d, &run, 0, cut, &mut pos);
    assert!(d.open_junction_start_s().is_some());
    let json = serde_json::to_string(&d.freeze()).unwrap();
    drop(d);
    let snap: DetectorSnapshot = serde_json::from_str(&json).unwrap();
    let mut d = JunctionDetector::thaw(snap).unwrap();
    ev.extend(run_online(&mut d, &run, cut, run.imu.len(), &mut pos));
    ev.extend(finish(&mut d, &run, pos));
    assert_eq!(ev, whole);
}

#[test]
fn watermark_is_monotonic_bounded_and_never_behind_an_emitted_event() {
    let run = generate(&Scenario::default(), 7);
    for method in [Method::Fused, Method::Wavelet] {
        let mut d = JunctionDetector::new(config(method), FS_HZ).unwrap();
        assert!(d.latency_s() <= d.config().max_latency_s);
        let bound = d.latency_samples() as f64 / FS_HZ + 1e-9;
        let mut last_wm = f64::NEG_INFINITY;
        let mut pos = 0;
        let mut n_events = 0;
        for (i, inc) in run.imu.iter().enumerate() {
            while pos < run.odo.len() && run.odo[pos].0 <= inc.t_s {
                d.push_odometer(run.odo[pos].0, run.odo[pos].1).unwrap();
                pos += 1;
            }
            d.push_imu(inc).unwrap();
            let Some(wm) = d.classified_up_to_s() else {
                assert!(
                    i + 1 < d.window_samples(),
                    "{method:?}: no watermark at sample {i}"
                );
                continue;
            };
            assert!(wm >= last_wm);
            last_wm = wm;
            assert!(
                inc.t_s - wm <= bound,
                "{method:?} t {}: lag {}",
                inc.t_s,
                inc.t_s - wm
            );
            for e in d.drain_events() {
                assert!(e.t_end_s <= wm);
                n_events += 1;
            }
        }
        assert!(n_events > 15);
    }
}

#[test]
fn heading_and_pitch_change_come_from_the_pushed_attitude() {
    let sc = Scenario {
        bends: vec![(20.0, 1.5, 1.0)],
        ..Scenario::default()
    };
    let run = generate(&sc, 8);
    let mut d = JunctionDetector::new(config(Method::Fused), FS_HZ).unwrap();
    let mut pos = 0;
    let mut ev = Vec::new();
    // A heading that follows the bend (1 rad/s, ramps of 0.15 s), pitch a slow drift.
    let heading = |t: f64| {
        if t < 20.0 {
            3.0
        } else if t > 21.5 {
            3.0 + 1.35
        } else {
            3.0 + (t - 20.0) * 0.9
        }
    };
    for inc in &run.imu {
        let t = inc.t_s;
        d.push_attitude(t, pignav_core::attitude::wrap_pi(heading(t)), 0.001 * t)
            .unwrap();
        ev.extend(run_online(
            &mut d,
            &run,
            ((t * FS_HZ).round() as usize) - 1,
            (t * FS_HZ).round() as usize,
            &mut pos,
        ));
    }
    ev.extend(finish(&mut d, &run, pos));
    let bend = ev.iter().find(|e| e.kind == JunctionKind::Bend).unwrap();
    let want_dh = heading(bend.t_end_s) - heading(bend.t_start_s);
    assert!((bend.heading_change_rad - want_dh).abs() < 1e-9, "{bend:?}");
    assert!((bend.heading_change_rad - 1.35).abs() < 0.05);
    assert!((bend.pitch_change_rad - 0.001 * (bend.t_end_s - bend.t_start_s)).abs() < 1e-9);
    // Welds carry the attitude change too: none here beyond the drift.
    let weld = ev.iter().find(|e| e.kind == JunctionKind::Weld).unwrap();
    assert!(weld.heading_change_rad.abs() < 1e-12);
}

/// Two elbows (90° down, then 90° back up to level) with a vertical run between them in
/// which the heading is atan2 of a horizontal part that is all attitude noise.
#[test]
fn elbows_into_and_out_of_a_vertical_run_report_the_heading_the_pipe_really_turned() {
    let sc = Scenario {
        bends: vec![(20.0, 1.5, 1.0), (30.0, 1.5, 1.0)],
        ..Scenario::default()
    };
    let run = generate(&sc, 8);
    let half_pi = std::f64::consts::FRAC_PI_2;
    // Out of the riser the pipe heads 0.4 rad further round than into it.
    let (heading_in, heading_out) = (3.0, 3.4);
    let ramp = |t: f64, t0: f64| ((t - t0) / 1.5).clamp(0.0, 1.0);
    let attitude = |t: f64| -> (f64, f64) {
        let pitch = -half_pi * ramp(t, 20.0) + half_pi * ramp(t, 30.0);
        if pitch.abs() > 89.0f64.to_radians() {
            // Vertical: any heading at all, as atan2(noise, noise) gives.
            return (pignav_core::attitude::wrap_pi(7.0 * t), pitch);
        }
        (if t < 25.0 { heading_in } else { heading_out }, pitch)
    };
    let mut d = JunctionDetector::new(config(Method::Fused), FS_HZ).unwrap();
    let mut pos = 0;
    let mut ev = Vec::new();
    for inc in &run.imu {
        let (h, p) = attitude(inc.t_s);
        d.push_attitude(inc.t_s, h, p).unwrap();
        let k = (inc.t_s * FS_HZ).round() as usize;
        ev.extend(run_online(&mut d, &run, k - 1, k, &mut pos));
    }
    ev.extend(finish(&mut d, &run, pos));
    let bends: Vec<_> = ev.iter().filter(|e| e.kind == JunctionKind::Bend).collect();
    assert_eq!(bends.len(), 2, "{ev:?}");
    let (down, up) = (bends[0], bends[1]);
    assert!((down.pitch_change_rad + half_pi).abs() < 0.05, "{down:?}");
    assert!((up.pitch_change_rad - half_pi).abs() < 0.05, "{up:?}");
    // Into the riser: no heading change; out of it: the whole 0.4 rad, to the bit of the
    // two level headings.
    assert_eq!(down.heading_change_rad, 0.0, "{down:?}");
    assert_eq!(up.heading_change_rad, heading_out - heading_in, "{up:?}");
}

#[test]
fn config_whose_latency_exceeds_the_bound_is_refused() {
    let cfg = DetectorConfig {
        window_s: 1.0,
        hop_s: 0.2,
        ..DetectorConfig::default()
    };
    let err = JunctionDetector::new(cfg, FS_HZ).unwrap_err();
    assert!(
        matches!(
            err,
            DetectorError::Config {
                field: "max_latency_s",
                ..
            }
        ),
        "{err}"
    );
    let cfg = DetectorConfig {
        fos_min_freq_hz: 120.0,
        fos_max_freq_hz: 150.0,
        ..DetectorConfig::default()
    };
    let err = JunctionDetector::new(cfg, FS_HZ).unwrap_err();
    assert!(
        matches!(
            err,
            DetectorError::Config {
                field: "fos_min_freq_hz",
                ..
            }
        ),
        "{err}"
    );
    let parsed: DetectorConfig = toml::from_str("method = \"wavelet\"\nhop_s = 0.05").unwrap();
    assert_eq!(parsed.method, Method::Wavelet);
    assert_eq!(parsed.window_s, DetectorConfig::default().window_s);
}

#[test]
fn bad_samples_are_rejected_counted_and_skipped() {
    let run = generate(
        &Scenario {
            duration_s: 10.0,
            ..Scenario::default()
        },
        9,
    );
    let mut d = JunctionDetector::new(config(Method::Fused), FS_HZ).unwrap();
    d.push_imu(&run.imu[10]).unwrap();
    let err = d.push_imu(&run.imu[5]).unwrap_err();
    assert!(
        matches!(
            err,
            DetectorError::Input {
                stream: "imu",
                field: "t_s",
                ..
            }
        ),
        "{err}"
    );
    let mut bad = run.imu[11];
    bad.dv_mps.x = f64::NAN;
    assert!(matches!(
        d.push_imu(&bad),
        Err(DetectorError::Input {
            field: "dtheta_rad/dv_mps",
            ..
        })
    ));
    assert!(matches!(
        d.push_odometer(1.0, f64::INFINITY),
        Err(DetectorError::Input {
            stream: "odometer",
            ..
        })
    ));
    assert_eq!(d.rejected_samples(), 3);
    d.push_imu(&run.imu[11]).unwrap();
    d.finish();
    assert_eq!(d.push_imu(&run.imu[12]), Err(DetectorError::Finished));
}

#[test]
fn weld_prior_accepts_whole_joints_after_the_last_weld_only() {
    use pignav_detector::weld_prior;
    assert!(weld_prior(12.2, 12.2, 1.0));
    assert!(weld_prior(24.9, 12.2, 1.0)); // one weld missed: two joints
    assert!(weld_prior(11.3, 12.2, 1.0));
    assert!(!weld_prior(11.1, 12.2, 1.0));
    assert!(!weld_prior(6.1, 12.2, 1.0));
    assert!(!weld_prior(0.4, 12.2, 1.0)); // the same weld again
}

/// Jolts of 1.6 m/s² in vibration of ~0.3 m/s² (SNR ≈ 5, at the 5σ threshold): the
/// joint-length prior of `fused` lowers the threshold where the next weld is due, so it
/// finds more welds than the accel-only chapter method, and neither reports a false one.
#[test]
fn joint_length_prior_lifts_recall_at_low_snr_without_false_events() {
    let sc = Scenario {
        jolt_x_mps2: 1.6,
        jolt_z_mps2: 1.6,
        vibration_mps2: 0.3,
        ..Scenario::default()
    };
    let (mut fused, mut chapter) = (0.0, 0.0);
    for seed in 20..23 {
        let run = generate(&sc, seed);
        let welds: Vec<_> = run
            .truth
            .iter()
            .copied()
            .filter(|t| t.kind == TruthKind::Weld)
            .collect();
        for (m, sum) in [(Method::Fused, &mut fused), (Method::FosAccel, &mut chapter)] {
            let ev: Vec<_> = detect_batch(&config(m), FS_HZ, &run.imu, &run.odo)
                .unwrap()
                .into_iter()
                .filter(|e| e.kind != JunctionKind::Bend)
                .collect();
            let s = score(&ev, &welds, 0.1, false);
            assert_eq!(
                s.precision,
                if s.n_detected == 0 { 0.0 } else { 1.0 },
                "{m:?} seed {seed}: {s:?}"
            );
            *sum += s.recall / 3.0;
        }
    }
    assert!(
        fused > 1.5 * chapter && fused > 0.2,
        "fused {fused} vs fos_accel {chapter}"
    );
}
