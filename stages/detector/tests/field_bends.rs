//! Field bends of a degree or two (fused): found as one bend with its angle when the
//! gyro is quiet, and vibration that crosses a low turn-rate threshold is not a bend.

mod common;

use common::{generate, turn_rate, Scenario, FS_HZ};
use pignav_detector::{detect_batch, DetectorConfig, JunctionKind};

/// Quiet gyro (no vibration, as in the simulator): a 1.1° bend turning at 2 mrad/s for
/// 10 s (the rate of a 20 m field bend at 2 m/s) is one bend covering the ramps, whose
/// ∫ turn rate is 2e-3·(10 − 0.15) rad (raised-cosine ramps of 0.15 s), and no weld is lost.
#[test]
fn a_one_degree_field_bend_is_one_bend_with_its_angle() {
    let sc = Scenario {
        bends: vec![(40.0, 10.0, 0.002)],
        gyro_vibration_rad_s: 0.0,
        ..Scenario::default()
    };
    for seed in 30..33 {
        let run = generate(&sc, seed);
        let ev = detect_batch(&DetectorConfig::default(), FS_HZ, &run.imu, &run.odo).unwrap();
        let bends: Vec<_> = ev.iter().filter(|e| e.kind == JunctionKind::Bend).collect();
        assert_eq!(bends.len(), 1, "seed {seed}: {bends:?}");
        let b = bends[0];
        assert!(b.t_start_s < 41.0 && b.t_end_s > 49.0, "seed {seed}: {b:?}");
        let want = 0.002 * (10.0 - 0.15);
        assert!((b.deflection_rad / want - 1.0).abs() < 0.1, "seed {seed}: {b:?}");
        let welds = ev.iter().filter(|e| e.kind == JunctionKind::Weld).count();
        let true_welds = run.truth.len() - 1;
        assert_eq!(welds, true_welds, "seed {seed}");
    }
}

/// Speed-proportional gyro vibration (5 mrad/s at 2 m/s) with stalls, twelve seeds: spikes cross
/// the 1.5 mrad/s floor now and then; their turn, integrated in the roll-free frame, stays
/// under 0.2°, so none becomes a bend. With the coherence test off the same runs report
/// false bends: the test is what keeps them out.
#[test]
fn vibration_spikes_are_rejected_by_the_coherence_test() {
    let sc = Scenario {
        duration_s: 120.0,
        bends: vec![],
        stalls: vec![
            (15.0, 0.5, 2.0),
            (30.0, 1.5, 6.0),
            (60.0, 0.5, 1.0),
            (90.0, 1.0, 10.0),
        ],
        vibration_mps2: 0.3,
        joint_length_m: 1e6,
        ..Scenario::default()
    };
    let no_check = DetectorConfig {
        bend_min_coherent_angle_rad: 0.0,
        bend_min_coherence: 0.0,
        ..DetectorConfig::default()
    };
    let mut false_without = 0;
    for seed in 10..22 {
        let run = generate(&sc, seed);
        let ev = detect_batch(&DetectorConfig::default(), FS_HZ, &run.imu, &run.odo).unwrap();
        let bends = ev.iter().filter(|e| e.kind == JunctionKind::Bend).count();
        assert_eq!(bends, 0, "seed {seed}: {ev:?}");
        let ev = detect_batch(&no_check, FS_HZ, &run.imu, &run.odo).unwrap();
        false_without += ev.iter().filter(|e| e.kind == JunctionKind::Bend).count();
    }
    assert!(false_without >= 1, "{false_without}");
}

/// A field bend's easement (4 s raised-cosine ramps up to 2 mrad/s, as a 2 m/s PIG turns
/// in a 20 m field bend, an industrial gyro of 0.15 °/√h without vibration): the span
/// follows the ramp down to 0.3 of the 1.5 mrad/s threshold or the straight pipe's noise
/// (median + 4 MAD-σ), so the turn the bend makes after its span ends, which the filter's
/// holds would hold straight, is what the ramp turns under 0.45–0.6 mrad/s, 0.18–0.31 mrad
/// (∫ of 2 mrad/s · (1 − cos πx)/2 over 4 s up to x = 0.31–0.37), and under half what it
/// was when the span closed at 0.75 of the threshold (0.9 mrad; 0.2 now).
#[test]
fn a_bend_span_follows_its_easement_out() {
    let sc = Scenario {
        bends: vec![(40.0, 20.0, 0.002)],
        bend_ramp_s: Some(4.0),
        gyro_vibration_rad_s: 0.0,
        gyro_arw_deg_per_sqrt_h: 0.15,
        ..Scenario::default()
    };
    let turn_after = |t_end_s: f64| -> f64 {
        let dt = 1e-3;
        (0..((60.0 - t_end_s) / dt).ceil() as usize)
            .map(|k| turn_rate(&sc, t_end_s + k as f64 * dt) * dt)
            .sum()
    };
    let closes_at_0_75 = DetectorConfig {
        bend_hold_fraction: 0.75,
        ..DetectorConfig::default()
    };
    for seed in 40..43 {
        let run = generate(&sc, seed);
        let end_of = |cfg: &DetectorConfig| -> f64 {
            let ev = detect_batch(cfg, FS_HZ, &run.imu, &run.odo).unwrap();
            let bends: Vec<_> = ev.iter().filter(|e| e.kind == JunctionKind::Bend).collect();
            assert_eq!(bends.len(), 1, "seed {seed}: {bends:?}");
            bends[0].t_end_s
        };
        let now = turn_after(end_of(&DetectorConfig::default()));
        let before = turn_after(end_of(&closes_at_0_75));
        assert!(now < 0.35e-3, "seed {seed}: {now} rad after the span");
        assert!(
            now < 0.5 * before,
            "seed {seed}: {now} rad after the span, {before} at 0.75"
        );
    }
}
