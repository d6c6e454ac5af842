//! Classical coning (Savage 1998 / Ignagni 1990): the body's rotation vector relative to
//! inertial space is φ(t) = a (0, cos Ωt, sin Ωt), whose body rate is
//! ω(t) = Ω (−(1 − cos a), −sin a sin Ωt, sin a cos Ωt) — a constant x rate plus a rate
//! vector sweeping round x. Exact increments are closed-form. Earth rate is included: the
//! PIG cones in place at 45° N, so C_b^n(t) = R(−ω_ie^n t) C0 R(φ(t)).

mod common;

use common::attitude_error_rad;
use nalgebra::{Matrix3, Vector3};
use pignav_core::attitude::{dcm_from_euler, dcm_from_rotation_vector};
use pignav_core::earth::{earth_rate_ned, gravity_ned};
use pignav_core::imu::ImuIncrement;
use pignav_mechanization::{NavState, Strapdown, StrapdownConfig};

const A_RAD: f64 = 0.1;
const OMEGA_RAD_S: f64 = 2.0 * std::f64::consts::PI * 2.0;
const DT_S: f64 = 0.0025;
const SECONDS: f64 = 10.0;

fn lat() -> f64 {
    45f64.to_radians()
}

fn truth_c_bn(t: f64) -> Matrix3<f64> {
    let c0 = dcm_from_euler(0.2, -0.1, 0.7);
    let phi = Vector3::new(0.0, (OMEGA_RAD_S * t).cos(), (OMEGA_RAD_S * t).sin()) * A_RAD;
    dcm_from_rotation_vector(&(-earth_rate_ned(lat()) * t)) * c0 * dcm_from_rotation_vector(&phi)
}

fn increment(t0: f64, t1: f64) -> ImuIncrement {
    let (a, w) = (A_RAD, OMEGA_RAD_S);
    let dtheta_rad = Vector3::new(
        -w * (1.0 - a.cos()) * (t1 - t0),
        a.sin() * ((w * t1).cos() - (w * t0).cos()),
        a.sin() * ((w * t1).sin() - (w * t0).sin()),
    );
    // Static in place: f^b = C_n^b (−g^n); 4 × 3-point Gauss–Legendre (error ≪ 1e-15 m/s).
    let g = gravity_ned(lat(), 0.0);
    let nodes = [-(0.6f64).sqrt(), 0.0, (0.6f64).sqrt()];
    let weights = [5.0 / 9.0, 8.0 / 9.0, 5.0 / 9.0];
    let mut dv_mps = Vector3::zeros();
    let m = 4;
    for j in 0..m {
        let (ta, tb) = (
            t0 + (t1 - t0) * j as f64 / m as f64,
            t0 + (t1 - t0) * (j + 1) as f64 / m as f64,
        );
        for (x, wt) in nodes.iter().zip(weights) {
            let t = 0.5 * (ta + tb) + 0.5 * (tb - ta) * x;
            dv_mps += truth_c_bn(t).transpose() * -g * (0.5 * (tb - ta) * wt);
        }
    }
    ImuIncrement {
        t_s: t1,
        dt_s: t1 - t0,
        dtheta_rad,
        dv_mps,
    }
}

/// (attitude error rad, velocity error m/s) after SECONDS.
fn run(cfg: StrapdownConfig) -> (f64, f64) {
    let start = NavState {
        t_s: 0.0,
        lat_rad: lat(),
        lon_rad: 0.0,
        h_m: 0.0,
        v_ned_mps: Vector3::zeros(),
        c_bn: truth_c_bn(0.0),
    };
    let mut sd = Strapdown::new(start, cfg);
    let n = (SECONDS / DT_S).round() as usize;
    for k in 0..n {
        sd.step(&increment(k as f64 * DT_S, (k + 1) as f64 * DT_S));
    }
    let t_end = n as f64 * DT_S;
    (
        attitude_error_rad(&sd.state().c_bn, &truth_c_bn(t_end)),
        sd.state().v_ned_mps.norm(),
    )
}

#[test]
fn coning_correction_removes_the_coning_drift() {
    let (with, v_with) = run(StrapdownConfig::default());
    let (without, v_without) = run(StrapdownConfig {
        coning: false,
        ..Default::default()
    });
    println!("coning 10 s: error with correction {with:.3e} rad, without {without:.3e} rad; |v| {v_with:.3e} / {v_without:.3e} m/s");
    let x = OMEGA_RAD_S * DT_S;
    let s2 = A_RAD.sin().powi(2);
    // Uncorrected: the true per-step coning term is ½ sin²a (x − sin x) about body x, which
    // φ = Δθ drops entirely (Ignagni 1990).
    let predicted_without = 0.5 * s2 * (x - x.sin()) * (SECONDS / DT_S);
    assert!(
        (without / predicted_without - 1.0).abs() < 0.05,
        "{without} vs {predicted_without}"
    );
    // Two-sample: (1/12)Δθ_{k−1}×Δθ_k = (1/3) sin²a sin²(x/2) sin x per step leaves
    // sin²a x⁵/60 per step (Taylor of the two expressions), plus the first step's whole
    // coning term (no previous increment).
    let predicted_with = s2 * x.powi(5) / 60.0 * (SECONDS / DT_S) + 0.5 * s2 * (x - x.sin());
    assert!(with < 2.0 * predicted_with, "{with} vs {predicted_with}");
    assert!(with < without * 1e-3, "{with} vs {without}");
}
