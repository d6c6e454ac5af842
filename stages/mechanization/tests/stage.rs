//! Stage behaviour: bad input, gaps, closed-loop feedback, freeze/thaw, timing.

mod common;

use common::{nav_bits, Bends, Generator};
use nalgebra::Vector3;
use pignav_core::attitude::dcm_from_rotation_vector;
use pignav_core::imu::ImuIncrement;
use pignav_mechanization::{NavCorrection, NavState, Strapdown, StrapdownConfig, StrapdownSnapshot};

const DT_S: f64 = 0.0025;

fn generator() -> Generator<Bends> {
    let b = Bends {
        speed_mps: 2.0,
        roll_rate_rad_s: 20f64.to_radians(),
        peak_rad_s: 4.0,
        ease_s: 0.1,
        hold_s: 0.2,
        period_s: 2.0,
    };
    Generator::new(b, 45f64.to_radians(), 0.5, 80.0)
}

#[test]
fn bad_increments_are_skipped_and_counted() {
    let mut g = generator();
    let mut sd = Strapdown::new(g.truth(), StrapdownConfig::default());
    for _ in 0..10 {
        sd.step(&g.next(DT_S));
    }
    let before = *sd.state();
    let last = *sd.last_compensated().unwrap();
    let t = before.t_s + DT_S;
    let good = ImuIncrement {
        t_s: t,
        dt_s: DT_S,
        dtheta_rad: Vector3::new(1e-3, 0.0, 0.0),
        dv_mps: Vector3::new(0.0, 0.0, -0.0245),
    };
    let bad = [
        ImuIncrement {
            dt_s: f64::NAN,
            ..good
        },
        ImuIncrement {
            dtheta_rad: Vector3::new(f64::INFINITY, 0.0, 0.0),
            ..good
        },
        ImuIncrement {
            dv_mps: Vector3::new(0.0, f64::NAN, 0.0),
            ..good
        },
        ImuIncrement {
            t_s: f64::NAN,
            ..good
        },
        ImuIncrement { dt_s: 0.0, ..good },
        ImuIncrement { dt_s: -DT_S, ..good },
        ImuIncrement {
            t_s: before.t_s,
            ..good
        },
        ImuIncrement {
            t_s: before.t_s - 1.0,
            ..good
        },
        ImuIncrement {
            dtheta_rad: Vector3::new(1.0, 0.0, 0.0),
            ..good
        }, // 400 rad/s
        ImuIncrement {
            dv_mps: Vector3::new(10.0, 0.0, 0.0),
            ..good
        }, // 4000 m/s²
    ];
    for b in &bad {
        assert_eq!(nav_bits(sd.step(b)), nav_bits(&before), "{b:?}");
    }
    let s = sd.stats();
    assert_eq!(
        (
            s.rejected_non_finite,
            s.rejected_dt,
            s.rejected_out_of_order,
            s.rejected_implausible
        ),
        (4, 2, 2, 2)
    );
    assert_eq!(s.rejected(), 10);
    assert_eq!(s.accepted, 10);
    assert_eq!(sd.last_compensated(), Some(&last));
    // The stream continues normally afterwards.
    sd.step(&good);
    assert!(sd.state().is_finite());
    assert_eq!(sd.state().t_s, t);
    assert_eq!(sd.stats().discontinuities, 0);
}

#[test]
fn a_time_jump_is_integrated_and_counted() {
    let mut g = generator();
    let mut sd = Strapdown::new(g.truth(), StrapdownConfig::default());
    sd.step(&g.next(DT_S));
    // Data missing: the next increment starts 0.1 s after the state.
    let mut inc = g.next(DT_S);
    inc.t_s += 0.1;
    sd.step(&inc);
    assert_eq!(sd.stats().discontinuities, 1);
    assert_eq!(sd.stats().accepted, 2);
    assert_eq!(sd.state().t_s, inc.t_s);
}

#[test]
fn non_finite_correction_is_ignored() {
    let g = generator();
    let mut sd = Strapdown::new(g.truth(), StrapdownConfig::default());
    let before = *sd.state();
    sd.apply_correction(&NavCorrection {
        velocity_error_ned_mps: Vector3::new(f64::NAN, 0.0, 0.0),
        ..Default::default()
    });
    assert_eq!(nav_bits(sd.state()), nav_bits(&before));
    assert_eq!(sd.stats().rejected_corrections, 1);
    assert_eq!(sd.gyro_bias_rad_s(), Vector3::zeros());
}

#[test]
fn correction_from_a_known_error_restores_the_true_state() {
    let mut g = generator();
    let mut sd = Strapdown::new(g.truth(), StrapdownConfig::default());
    for _ in 0..400 {
        sd.step(&g.next(DT_S));
    }
    let truth = *sd.state();
    // Perturb by a known error: 5 m north, a velocity error and a 3.7 mrad attitude error.
    let psi = Vector3::new(3e-3, -2e-3, 1e-3);
    let dv_err = Vector3::new(0.05, -0.02, 0.01);
    let erroneous = NavState {
        lat_rad: truth.lat_rad + 5.0 / (pignav_core::earth::meridian_radius_m(truth.lat_rad) + truth.h_m),
        ..truth
    };
    // Build the estimate the filter would see, then correct it through the stage.
    let est = NavState {
        c_bn: dcm_from_rotation_vector(&psi) * truth.c_bn,
        v_ned_mps: truth.v_ned_mps + dv_err,
        ..erroneous
    };
    let mut sd2 = Strapdown::thaw(&StrapdownSnapshot {
        lat_rad: est.lat_rad,
        v_ned_mps: est.v_ned_mps.into(),
        c_bn_rows: [
            [est.c_bn[(0, 0)], est.c_bn[(0, 1)], est.c_bn[(0, 2)]],
            [est.c_bn[(1, 0)], est.c_bn[(1, 1)], est.c_bn[(1, 2)]],
            [est.c_bn[(2, 0)], est.c_bn[(2, 1)], est.c_bn[(2, 2)]],
        ],
        ..sd.freeze()
    });
    let known = NavCorrection::from_error(&est, &truth);
    assert!((known.position_error_ned_m - Vector3::new(5.0, 0.0, 0.0)).norm() < 1e-6);
    assert!((known.attitude_error_rad - psi).norm() < 1e-15);
    assert!((known.velocity_error_ned_mps - dv_err).norm() < 1e-15);
    sd2.apply_correction(&known);
    let s = sd2.state();
    assert!((s.lat_rad - truth.lat_rad).abs() < 1e-15);
    assert!((s.lon_rad - truth.lon_rad).abs() < 1e-15);
    assert!((s.h_m - truth.h_m).abs() < 1e-12);
    assert!((s.v_ned_mps - truth.v_ned_mps).norm() < 1e-12);
    assert!((s.c_bn - truth.c_bn).norm() < 1e-12);
}

#[test]
fn bias_feedback_compensates_later_increments() {
    // A biased IMU with the bias fed back must navigate like the clean IMU.
    let b_g = Vector3::new(1e-3, -2e-3, 5e-4);
    let b_a = Vector3::new(0.02, -0.01, 0.03);
    let mut g = generator();
    let mut clean = Strapdown::new(g.truth(), StrapdownConfig::default());
    let mut biased = Strapdown::new(g.truth(), StrapdownConfig::default());
    biased.apply_correction(&NavCorrection {
        gyro_bias_delta_rad_s: b_g * 0.5,
        accel_bias_delta_mps2: b_a * 0.5,
        ..Default::default()
    });
    biased.apply_correction(&NavCorrection {
        gyro_bias_delta_rad_s: b_g * 0.5,
        accel_bias_delta_mps2: b_a * 0.5,
        ..Default::default()
    });
    assert!((biased.gyro_bias_rad_s() - b_g).norm() < 1e-18);
    assert!((biased.accel_bias_mps2() - b_a).norm() < 1e-17);
    for _ in 0..4000 {
        let inc = g.next(DT_S);
        clean.step(&inc);
        biased.step(&ImuIncrement {
            dtheta_rad: inc.dtheta_rad + b_g * inc.dt_s,
            dv_mps: inc.dv_mps + b_a * inc.dt_s,
            ..inc
        });
    }
    let (a, b) = (clean.state(), biased.state());
    let (eh, _) = common::position_error_m(a, b);
    assert!(eh < 1e-9, "{eh}");
    assert!((a.c_bn - b.c_bn).norm() < 1e-12);
    let lc = clean.last_compensated().unwrap();
    let lb = biased.last_compensated().unwrap();
    assert!((lc.dtheta_rad - lb.dtheta_rad).norm() < 1e-16);
    assert!((lc.dv_mps - lb.dv_mps).norm() < 1e-15);
}

#[test]
fn scale_feedback_compensates_later_increments() {
    // An IMU whose gyros read (1 + k) times the rate, with the scale fed back in two
    // halves (multiplied: (1 + δ₁)(1 + δ₂) = 1 + k), navigates like the clean IMU.
    let k = Vector3::new(2e-3, -1e-3, 5e-4);
    let mut g = generator();
    let mut clean = Strapdown::new(g.truth(), StrapdownConfig::default());
    let mut scaled = Strapdown::new(g.truth(), StrapdownConfig::default());
    let half = k.map(|k: f64| (1.0 + k).sqrt() - 1.0);
    for _ in 0..2 {
        scaled.apply_correction(&NavCorrection {
            gyro_scale_delta: half,
            ..Default::default()
        });
    }
    assert!((scaled.gyro_scale() - k.add_scalar(1.0)).norm() < 1e-15);
    for _ in 0..4000 {
        let inc = g.next(DT_S);
        clean.step(&inc);
        scaled.step(&ImuIncrement {
            dtheta_rad: inc.dtheta_rad.component_mul(&k.add_scalar(1.0)),
            ..inc
        });
    }
    let (a, b) = (clean.state(), scaled.state());
    let (eh, _) = common::position_error_m(a, b);
    assert!(eh < 1e-9, "{eh}");
    assert!((a.c_bn - b.c_bn).norm() < 1e-12);
}

#[test]
fn freeze_thaw_continues_bit_identically() {
    let mut g = generator();
    let cfg = StrapdownConfig {
        orthonormalize_every_n: 7,
        ..Default::default()
    };
    let mut sd = Strapdown::new(g.truth(), cfg);
    for _ in 0..1003 {
        sd.step(&g.next(DT_S));
    }
    sd.apply_correction(&NavCorrection {
        gyro_bias_delta_rad_s: Vector3::new(1e-5, 0.0, -1e-5),
        accel_bias_delta_mps2: Vector3::new(0.0, 1e-3, 0.0),
        ..Default::default()
    });
    let snap = sd.freeze();
    let json = serde_json::to_string(&snap).unwrap();
    let back: StrapdownSnapshot = serde_json::from_str(&json).unwrap();
    assert_eq!(back, snap);
    let mut thawed = Strapdown::thaw(&back);
    assert_eq!(thawed.freeze(), snap);
    for _ in 0..2000 {
        let inc = g.next(DT_S);
        let a = nav_bits(sd.step(&inc));
        let b = nav_bits(thawed.step(&inc));
        assert_eq!(a, b);
    }
    assert_eq!(sd.stats(), thawed.stats());
}

#[test]
fn config_defaults_from_empty_toml_like_json() {
    let cfg: StrapdownConfig = serde_json::from_str("{}").unwrap();
    assert_eq!(cfg, StrapdownConfig::default());
    let cfg: StrapdownConfig = serde_json::from_str(r#"{"orthonormalize_every_n": 5}"#).unwrap();
    assert_eq!(cfg.orthonormalize_every_n, 5);
    assert!(serde_json::from_str::<StrapdownConfig>(r#"{"coning_typo": true}"#).is_err());
}

/// `cargo test --release -p pignav-mechanization --test stage -- --ignored --nocapture`
#[test]
#[ignore]
fn timing_ns_per_step() {
    let mut g = generator();
    let mut sd = Strapdown::new(g.truth(), StrapdownConfig::default());
    let incs: Vec<ImuIncrement> = (0..200_000).map(|_| g.next(DT_S)).collect();
    // Warm up caches and the branch predictor, then time.
    let mut sd_w = sd.clone();
    for inc in incs.iter().take(10_000) {
        sd_w.step(inc);
    }
    let t0 = std::time::Instant::now();
    for inc in &incs {
        sd.step(inc);
    }
    let ns = t0.elapsed().as_nanos() as f64 / incs.len() as f64;
    println!("strapdown step: {ns:.0} ns per increment ({} steps)", incs.len());
    assert_eq!(sd.stats().accepted, incs.len() as u64);
    assert!(sd.state().is_finite());
}
