//! Unaided mechanization on error-free analytic trajectories (WGS84, 45° N, 400 Hz).
//!
//! The generator (tests/common) integrates the same Earth model as the mechanization, so
//! every error below is the mechanization's own discretisation or rounding error.

mod common;

use common::{attitude_error_rad, position_error_m, Bends, Generator, Motion, Turn};
use nalgebra::Vector3;
use pignav_core::attitude::dcm_from_euler;
use pignav_core::earth::{earth_rate_ned, gravity_ned};
use pignav_core::imu::ImuIncrement;
use pignav_mechanization::{NavState, Strapdown, StrapdownConfig};

const DT_S: f64 = 0.0025;
const LAT_DEG: f64 = 45.0;

struct Errors {
    horizontal_m: f64,
    vertical_m: f64,
    velocity_mps: f64,
    attitude_rad: f64,
}

/// Runs `seconds` of `motion` with increments of `dt(k)`; errors against the truth at the end.
fn run<M: Motion>(motion: M, seconds: f64, dt: impl Fn(usize) -> f64) -> Errors {
    let mut g = Generator::new(motion, LAT_DEG.to_radians(), (-75f64).to_radians(), 80.0);
    let mut sd = Strapdown::new(g.truth(), StrapdownConfig::default());
    let mut k = 0;
    while g.t_s < seconds - 1e-9 {
        let d = dt(k).min(seconds - g.t_s);
        sd.step(&g.next(d));
        k += 1;
    }
    assert_eq!(sd.stats().accepted, k as u64);
    let t = g.truth();
    let (horizontal_m, vertical_m) = position_error_m(sd.state(), &t);
    let e = Errors {
        horizontal_m,
        vertical_m,
        velocity_mps: (sd.state().v_ned_mps - t.v_ned_mps).norm(),
        attitude_rad: attitude_error_rad(&sd.state().c_bn, &t.c_bn),
    };
    println!(
        "after {seconds} s: horizontal {:.3e} m, vertical {:.3e} m, velocity {:.3e} m/s, attitude {:.3e} rad",
        e.horizontal_m, e.vertical_m, e.velocity_mps, e.attitude_rad
    );
    e
}

/// Rounding bound for an exactly representable trajectory: C_b^n picks up ≲ 1e-16 rad per
/// step; even if all 240 000 steps added up (2.4e-11 rad at 600 s, a tilt growing linearly)
/// the horizontal error is g·(2.4e-11/600)·t³/6 ≈ 1.4e-5 m. Bound with a 7× margin.
const ROUNDING_BOUND_M: f64 = 1e-4;

#[test]
fn stationary_at_45n_stays_put_for_600_s() {
    let lat = LAT_DEG.to_radians();
    let c_bn = dcm_from_euler(0.1, -0.05, 1.0);
    let start = NavState {
        t_s: 0.0,
        lat_rad: lat,
        lon_rad: 0.3,
        h_m: 80.0,
        v_ned_mps: Vector3::zeros(),
        c_bn,
    };
    // Exact increments: ω_ib^b = C_n^b ω_ie^n, f^b = −C_n^b g^n, both constant.
    let w_b = c_bn.transpose() * earth_rate_ned(lat);
    let f_b = c_bn.transpose() * -gravity_ned(lat, 80.0);
    let mut sd = Strapdown::new(start, StrapdownConfig::default());
    for k in 1..=240_000 {
        sd.step(&ImuIncrement {
            t_s: k as f64 * DT_S,
            dt_s: DT_S,
            dtheta_rad: w_b * DT_S,
            dv_mps: f_b * DT_S,
        });
    }
    let (eh, ev) = position_error_m(sd.state(), &start);
    let dv = sd.state().v_ned_mps.norm();
    let att = attitude_error_rad(&sd.state().c_bn, &c_bn);
    println!("stationary 600 s: horizontal {eh:.3e} m, vertical {ev:.3e} m, velocity {dv:.3e} m/s, attitude {att:.3e} rad");
    assert!(eh < ROUNDING_BOUND_M, "{eh}");
    assert!(ev < ROUNDING_BOUND_M, "{ev}");
    // v ≈ g·tilt·t ≤ 9.8 · 2.4e-11 · 600 ≈ 1.4e-7 m/s.
    assert!(dv < 1e-6, "{dv}");
    assert!(att < 1e-10, "{att}");
    assert!((sd.state().t_s - 600.0).abs() < 1e-9);
}

#[test]
fn straight_line_east_for_600_s() {
    let east = Turn {
        speed_mps: 2.0,
        heading0_rad: std::f64::consts::FRAC_PI_2,
        heading_rate_rad_s: 0.0,
        roll_rate_rad_s: 0.0,
        ramp_s: 1.0,
    };
    // Constant increments (ω_in^n and the Coriolis force are constant along a parallel):
    // nothing to discretise, so the rounding bound applies.
    let e = run(east, 600.0, |_| DT_S);
    assert!(e.horizontal_m < ROUNDING_BOUND_M, "{}", e.horizontal_m);
    assert!(e.vertical_m < ROUNDING_BOUND_M, "{}", e.vertical_m);
    assert!(e.velocity_mps < 1e-6);
}

#[test]
fn flat_circle_for_600_s() {
    // r = 10 m at 2 m/s (0.2 rad/s), 19 laps; the turn eases in over 1 s.
    let circle = Turn {
        speed_mps: 2.0,
        heading0_rad: 0.3,
        heading_rate_rad_s: 0.2,
        roll_rate_rad_s: 0.0,
        ramp_s: 1.0,
    };
    // Rate axis fixed in the body (up to Earth rate): coning and sculling residuals scale
    // with the rate of change of the rate axis (≈ 7e-5 rad/s) and vanish; rounding bound.
    let e = run(circle, 600.0, |_| DT_S);
    assert!(e.horizontal_m < ROUNDING_BOUND_M, "{}", e.horizontal_m);
    assert!(e.vertical_m < ROUNDING_BOUND_M, "{}", e.vertical_m);
}

fn rolling_fast_turn() -> Turn {
    Turn {
        speed_mps: 2.0,
        heading0_rad: 0.3,
        heading_rate_rad_s: 4.0,
        roll_rate_rad_s: 20f64.to_radians(),
        ramp_s: 1.0,
    }
}

#[test]
fn rolling_4_rad_s_turn_for_600_s_converges_at_third_order() {
    // The harshest case: 600 s of uninterrupted 4 rad/s turning while rolling at 20 °/s
    // (a rate vector of 4 rad/s sweeping round the body at 0.35 rad/s). The two-sample
    // algorithms are exact to second order; the residual per step is O(dt⁴) (third-order
    // products like Δθ×(Δθ×Δv) under a changing rate), i.e. an acceleration error ∝ dt³.
    let coarse = run(rolling_fast_turn(), 600.0, |_| DT_S);
    let fine = run(rolling_fast_turn(), 600.0, |_| DT_S / 2.0);
    // Measured 6.3 mm at 400 Hz: bound at 1.5 cm; far inside 5 cm even in this case.
    assert!(coarse.horizontal_m < 0.015, "{}", coarse.horizontal_m);
    assert!(coarse.attitude_rad < 1e-8, "{}", coarse.attitude_rad);
    // Third order: halving dt divides the error by 8 (allow 6).
    assert!(
        fine.horizontal_m < coarse.horizontal_m / 6.0,
        "{} vs {}",
        fine.horizontal_m,
        coarse.horizontal_m
    );
    assert!(fine.attitude_rad < coarse.attitude_rad / 6.0);
}

fn pipeline_bends() -> Bends {
    // A 4 rad/s bend every 10 s (0.1 s easements, 0.2 s at peak: 57° per bend), rolling
    // at 20 °/s throughout.
    Bends {
        speed_mps: 2.0,
        roll_rate_rad_s: 20f64.to_radians(),
        peak_rad_s: 4.0,
        ease_s: 0.1,
        hold_s: 0.2,
        period_s: 10.0,
    }
}

#[test]
fn rolling_bends_stay_within_1_mm_after_60_s() {
    // Acceptance-style figure: the bound is 1 mm after 60 s.
    let e = run(pipeline_bends(), 60.0, |_| DT_S);
    assert!(e.horizontal_m < 1e-3 / 4.0, "{}", e.horizontal_m);
}

#[test]
fn rolling_bends_stay_within_5_cm_after_600_s() {
    let e = run(pipeline_bends(), 600.0, |_| DT_S);
    assert!(e.horizontal_m < 0.05 / 4.0, "{}", e.horizontal_m);
}

#[test]
fn jittered_intervals_and_a_gap_keep_accuracy() {
    // dt ∈ [2, 3] ms from a fixed LCG, and one 20 ms interval (a short dropout) at step
    // 5000: the rescaled two-sample terms keep second-order accuracy; the long interval
    // only loses its coning/sculling history (ratio > max_dt_ratio).
    let dt = |k: usize| {
        if k == 5000 {
            0.02
        } else {
            let x = (k as u64)
                .wrapping_mul(6_364_136_223_846_793_005)
                .wrapping_add(1_442_695_040_888_963_407);
            0.002 + 0.001 * ((x >> 11) as f64 / (1u64 << 53) as f64)
        }
    };
    let e = run(pipeline_bends(), 60.0, dt);
    assert!(e.horizontal_m < 1e-3 / 4.0, "{}", e.horizontal_m);
    let circle = Turn {
        speed_mps: 2.0,
        heading0_rad: 0.3,
        heading_rate_rad_s: 0.2,
        roll_rate_rad_s: 0.0,
        ramp_s: 1.0,
    };
    let e = run(circle, 60.0, dt);
    assert!(e.horizontal_m < 1e-5, "{}", e.horizontal_m);
}
