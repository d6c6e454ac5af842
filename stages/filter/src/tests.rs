//! Behavioural tests of the filter against the real mechanization.

use crate::state::*;
use crate::*;
use nalgebra::{Matrix3, Vector3};
use pignav_core::attitude::{dcm_from_euler, euler_from_dcm};
use pignav_core::earth;
use pignav_core::imu::ImuIncrement;
use pignav_core::runfolder::RunConfig;
use pignav_mechanization::{NavCorrection, NavState, Strapdown, StrapdownConfig};

pub(crate) const RUN_TOML: &str = r#"format_version = 1
[start]
lat = 45.0
lon = -75.0
h = 80.0
heading = 90.0
heading_std = 0.5
static_s = 60.0
[imu]
gyro_arw = 0.3
gyro_bias_instability = 5
gyro_bias_tau = 300
accel_vrw = 0.05
accel_bias_instability = 50
accel_bias_tau = 300
[odometer]
scale_std = 0.01
noise_std = 0.002
[agm]
position_std = 0.1
"#;

pub(crate) fn run_config() -> RunConfig {
    RunConfig::parse(std::path::Path::new("run.toml"), RUN_TOML).unwrap()
}

fn moving_state() -> NavState {
    NavState {
        t_s: 100.0,
        lat_rad: 45f64.to_radians(),
        lon_rad: (-75f64).to_radians(),
        h_m: 80.0,
        v_ned_mps: Vector3::new(1.5, 1.0, 0.05),
        c_bn: dcm_from_euler(0.3, 0.05, 0.6),
    }
}

/// Increments of a body turning and accelerating (not a consistent trajectory; the
/// Jacobian test only needs the same inputs for nominal and perturbed runs).
fn increment(t_s: f64, dt_s: f64) -> ImuIncrement {
    let w = Vector3::new(0.05, -0.02, 0.2);
    let f = Vector3::new(0.5, 0.3, -9.7);
    ImuIncrement {
        t_s,
        dt_s,
        dtheta_rad: w * dt_s,
        dv_mps: f * dt_s,
    }
}

/// Error state (first 15) of `est` against `truth`, and of their bias estimates.
fn error_15(est: &Strapdown, truth: &Strapdown) -> [f64; 15] {
    let c = NavCorrection::from_error(est.state(), truth.state());
    let mut e = [0.0; 15];
    for i in 0..3 {
        e[POS + i] = c.position_error_ned_m[i];
        e[VEL + i] = c.velocity_error_ned_mps[i];
        e[ATT + i] = c.attitude_error_rad[i];
        // Residual = true bias (the truth run's estimate) − estimate.
        e[BG + i] = truth.gyro_bias_rad_s()[i] - est.gyro_bias_rad_s()[i];
        e[BA + i] = truth.accel_bias_mps2()[i] - est.accel_bias_mps2()[i];
    }
    e
}

/// A strapdown whose error (est − truth) is `delta` in the filter's convention.
fn perturbed(base: &NavState, delta: &[f64; 15]) -> Strapdown {
    let v3 = |at: usize| Vector3::new(delta[at], delta[at + 1], delta[at + 2]);
    // `corrected` removes an error, so removing −δ adds δ.
    let c = NavCorrection {
        position_error_ned_m: -v3(POS),
        velocity_error_ned_mps: -v3(VEL),
        attitude_error_rad: -v3(ATT),
        ..Default::default()
    };
    let mut sd = Strapdown::new(base.corrected(&c), StrapdownConfig::default());
    // Residual bias b − b̂ = δ with true bias 0 ⇒ b̂ = −δ.
    sd.set_biases(-v3(BG), -v3(BA));
    sd
}

/// 1 s at 400 Hz from [`moving_state`] through the strapdown and a filter of `cfg`
/// propagated every sample, one epoch: its record, the strapdown and the increments.
fn one_second_epoch(cfg: FilterConfig) -> (EpochRecord, Strapdown, Vec<ImuIncrement>) {
    let base = moving_state();
    let (dt, steps) = (0.0025, 400);
    let cfg = FilterConfig {
        propagate_interval_s: 0.0,
        epoch_s: dt * steps as f64,
        ..cfg
    };
    let mut ekf = Ekf::new(cfg, &run_config(), &base).unwrap();
    let mut truth = Strapdown::new(base, StrapdownConfig::default());
    let incs: Vec<ImuIncrement> = (1..=steps)
        .map(|k| increment(base.t_s + k as f64 * dt, dt))
        .collect();
    let mut due = false;
    for inc in &incs {
        truth.step(inc);
        due = ekf.predict_strapdown(&truth);
    }
    assert!(due, "an epoch is due after epoch_s");
    (ekf.close_epoch(truth.state()), truth, incs)
}

#[test]
fn transition_matches_numerical_jacobian_of_the_strapdown() {
    // Propagate 1 s at 400 Hz; Φ from the filter (propagated every sample) against central
    // differences of the mechanization, column by column, in units of each perturbation.
    let base = moving_state();
    let eps = [
        1.0, 1.0, 1.0, 0.01, 0.01, 0.01, 1e-4, 1e-4, 1e-4, 1e-5, 1e-5, 1e-5, 1e-3, 1e-3, 1e-3,
    ];
    let (rec, truth, incs) = one_second_epoch(FilterConfig::default());
    let dt = incs[0].dt_s;
    let steps = incs.len();
    let mut worst = 0.0f64;
    for j in 0..15 {
        let mut plus = [0.0; 15];
        plus[j] = eps[j];
        let mut minus = [0.0; 15];
        minus[j] = -eps[j];
        let (mut sp, mut sm) = (perturbed(&base, &plus), perturbed(&base, &minus));
        for inc in &incs {
            sp.step(inc);
            sm.step(inc);
        }
        let (ep, em) = (error_15(&sp, &truth), error_15(&sm, &truth));
        // Bias rows: the mechanization holds biases constant, the model lets them decay
        // as Gauss–Markov; that block is checked against exp(−T/τ) below.
        for i in 0..9 {
            let numeric = (ep[i] - em[i]) / (2.0 * eps[j]);
            // Dimensionless: response in units of eps[i] per unit eps[j].
            let d = (numeric - rec.phi[(i, j)]) * eps[j] / eps[i];
            worst = worst.max(d.abs());
            assert!(
                d.abs() < 1e-3,
                "Φ[{i},{j}] filter {} vs numeric {numeric} (scaled diff {d})",
                rec.phi[(i, j)]
            );
        }
    }
    eprintln!("worst scaled Φ difference {worst:e}");
    let run = run_config();
    let t = dt * steps as f64;
    for i in 0..3 {
        let g = (-t / run.imu.gyro_bias_tau).exp();
        let a = (-t / run.imu.accel_bias_tau).exp();
        // First-order Φ per 2.5 ms sample: (1 − dt/τ)^n = exp(−T/τ) to O(dt/τ).
        assert!((rec.phi[(BG + i, BG + i)] - g).abs() < 1e-6);
        assert!((rec.phi[(BA + i, BA + i)] - a).abs() < 1e-6);
    }
}

#[test]
fn the_gyro_scale_columns_of_the_transition_match_the_strapdown() {
    // The same 1 s as above with the scale states estimated: a strapdown whose compensated
    // rates are (1 + s_j) times the truth's on axis j, against Φ's column SG + j.
    let base = moving_state();
    let eps = 1e-3;
    let eps_row = [1.0, 1.0, 1.0, 0.01, 0.01, 0.01, 1e-4, 1e-4, 1e-4];
    let (rec, truth, incs) = one_second_epoch(FilterConfig {
        gyro_scale_std_ppm: 1000.0,
        ..FilterConfig::default()
    });
    let scaled = |s: f64, j: usize| {
        let mut sd = Strapdown::new(base, StrapdownConfig::default());
        // Compensated = raw / scale: a scale estimate 1/(1 + s) leaves (1 + s) ω.
        let mut c = NavCorrection::default();
        c.gyro_scale_delta[j] = 1.0 / (1.0 + s) - 1.0;
        sd.apply_correction(&c);
        for inc in &incs {
            sd.step(inc);
        }
        error_15(&sd, &truth)
    };
    for j in 0..3 {
        let (ep, em) = (scaled(eps, j), scaled(-eps, j));
        for i in 0..9 {
            let numeric = (ep[i] - em[i]) / (2.0 * eps);
            let d = (numeric - rec.phi[(i, SG + j)]) * eps / eps_row[i];
            assert!(
                d.abs() < 1e-3,
                "Φ[{i},SG+{j}] filter {} vs numeric {numeric} (scaled diff {d})",
                rec.phi[(i, SG + j)]
            );
        }
        // Attitude responds at first order: ~0.2 rad/s × 1 s × 1e-3 on the z axis.
        assert!(rec.phi.fixed_view::<3, 1>(ATT, SG + j).norm() > 1e-2, "{j}");
    }
    assert_eq!(rec.phi[(SG, SG)], 1.0, "a constant");
}

#[test]
fn euler_sensitivity_matches_finite_differences() {
    let c = dcm_from_euler(0.7, 0.4, -2.0);
    let he = crate::model::euler_sensitivity(&c);
    let (_, p0, h0) = euler_from_dcm(&c);
    for k in 0..3 {
        let mut psi = Vector3::zeros();
        psi[k] = 1e-6;
        let (_, p1, h1) = euler_from_dcm(&(pignav_core::attitude::dcm_from_rotation_vector(&psi) * c));
        assert!(((p1 - p0) / 1e-6 - he[(0, k)]).abs() < 1e-5);
        assert!(((h1 - h0) / 1e-6 - he[(1, k)]).abs() < 1e-5);
    }
}

#[test]
fn the_pipe_axis_sensitivities_match_finite_differences() {
    // Misaligned by 0.8° of pitch and −0.5° of yaw: the held axis is not the IMU's x.
    let c = dcm_from_euler(0.7, 0.4, -2.0);
    let mut ekf = Ekf::new(FilterConfig::default(), &run_config(), &moving_state()).unwrap();
    let m = [0.8f64.to_radians(), -0.5f64.to_radians()];
    ekf.misalignment_rad = m;
    let a0 = ekf.pipe_axis(&c);
    // With no misalignment the axis is the IMU's x: the Euler pitch and heading.
    ekf.misalignment_rad = [0.0; 2];
    let x = ekf.pipe_axis(&c);
    let (_, p, h) = euler_from_dcm(&c);
    assert!((x.pitch_rad - p).abs() < 1e-12 && (x.heading_rad - h).abs() < 1e-12);
    let he = crate::model::euler_sensitivity(&c);
    assert!((x.d_att - he).abs().max() < 1e-12);
    let e = 1e-7;
    for k in 0..3 {
        // C_est = R(ψ) C_true: the estimate rotated by ψ, est − true = +ψ.
        let mut psi = Vector3::zeros();
        psi[k] = e;
        ekf.misalignment_rad = m;
        let a1 = ekf.pipe_axis(&(pignav_core::attitude::dcm_from_rotation_vector(&psi) * c));
        assert!(((a1.pitch_rad - a0.pitch_rad) / e - a0.d_att[(0, k)]).abs() < 1e-5);
        assert!(((a1.heading_rad - a0.heading_rad) / e - a0.d_att[(1, k)]).abs() < 1e-5);
    }
    for k in 0..2 {
        // The misalignment error is true − est: a truth further by δ is an estimate δ short.
        let mut truth = m;
        truth[k] += e;
        ekf.misalignment_rad = truth;
        let at = ekf.pipe_axis(&c);
        assert!(((a0.pitch_rad - at.pitch_rad) / e - a0.d_mis[(0, k)]).abs() < 1e-5);
        assert!(((a0.heading_rad - at.heading_rad) / e - a0.d_mis[(1, k)]).abs() < 1e-5);
    }
}

/// The row e_h of the pipe axis's heading error (est − true) in the error state.
fn axis_heading_row(ekf: &Ekf, nav: &NavState) -> Row {
    let axis = ekf.pipe_axis(&nav.c_bn);
    let mut e_h = Row::zeros();
    for k in 0..3 {
        e_h[ATT + k] = axis.d_att[(1, k)];
    }
    e_h[MIS] = axis.d_mis[(1, 0)];
    e_h[MIS + 1] = axis.d_mis[(1, 1)];
    e_h
}

#[test]
fn the_surveyed_launch_heading_is_the_pipe_axis_s_whatever_the_misalignment_prior() {
    // run.toml's heading_std (0.5°) is the first segment's direction: the axis heading
    // error e_h = a·ψ + m·δm must carry exactly that σ, and not depend on the
    // misalignment or tilt (independent draws), for any misalignment prior.
    for yaw_std_deg in [0.1, 1.0, 5.0] {
        let cfg = FilterConfig {
            imu_yaw_misalignment_std_deg: yaw_std_deg,
            ..FilterConfig::default()
        };
        let nav = moving_state();
        let ekf = Ekf::new(cfg, &run_config(), &nav).unwrap();
        let e_h = axis_heading_row(&ekf, &nav);
        let p = ekf.covariance();
        let var = (e_h * p * e_h.transpose())[0];
        assert!(
            (var.sqrt().to_degrees() - 0.5).abs() < 1e-9,
            "σ(e_h) {}°",
            var.sqrt().to_degrees()
        );
        let cov = e_h * p;
        for i in [ATT, ATT + 1, MIS, MIS + 1] {
            assert!(
                cov[i].abs() < 1e-15 * p[(i, i)].sqrt().max(1.0),
                "cov(e_h, {i}) {}",
                cov[i]
            );
        }
        let mis_std = p[(MIS + 1, MIS + 1)].sqrt().to_degrees();
        assert!((mis_std - yaw_std_deg).abs() < 1e-9);
    }
}

/// Runs predict over `secs` with a frozen nominal state (for update-only tests).
fn idle(ekf: &mut Ekf, nav: &mut NavState, secs: f64) {
    let dt = 0.01;
    for _ in 0..(secs / dt).round() as usize {
        nav.t_s += dt;
        let inc = unaccelerated(nav, dt);
        ekf.predict(nav, &inc);
    }
}

#[test]
fn position_update_removes_a_known_offset_and_gates_outliers() {
    let truth = moving_state();
    let mut nav = truth;
    // The nominal is 2 m north and 1 m up (δr_D = −1) of the truth.
    let rm = earth::meridian_radius_m(nav.lat_rad) + nav.h_m;
    nav.lat_rad += 2.0 / rm;
    nav.h_m += 1.0;
    let cfg = FilterConfig {
        start_position_std_m: 10.0,
        ..Default::default()
    };
    let mut ekf = Ekf::new(cfg, &run_config(), &nav).unwrap();
    idle(&mut ekf, &mut nav, 0.1);
    let t = nav.t_s;
    let rep = ekf.update_position(&nav, truth.lat_rad, truth.lon_rad, truth.h_m, t, 0.01);
    assert_eq!(rep.rows_used, 3);
    let c = ekf.feedback();
    // Posterior mean: prior 10 m vs 0.01 m measurement ⇒ gain 1 − 1e-6.
    assert!(
        (c.position_error_ned_m - Vector3::new(2.0, 0.0, -1.0)).norm() < 1e-4,
        "{c:?}"
    );
    let corrected = nav.corrected(&c);
    ekf.close_epoch(&corrected);
    // A marker 100 m away with 0.1 m σ is refused and counted.
    let mut nav = corrected;
    idle(&mut ekf, &mut nav, 0.1);
    let rep = ekf.update_position(
        &nav,
        truth.lat_rad + 100.0 / rm,
        truth.lon_rad,
        truth.h_m,
        nav.t_s,
        0.1,
    );
    assert_eq!((rep.rows_used, rep.rows_rejected), (0, 3));
    assert_eq!(ekf.stats().position.rejected, 1);
    assert_eq!(ekf.error_state().norm(), 0.0);
}

/// A nominal 2 m north of the truth with a filter that claims 0.1 m: the fix at the truth
/// (σ 0.01 m) fails the gate (NIS ≈ 400 against 21.1 for 3 rows at 0.9999).
fn overconfident_fix(inflation_max: f64) -> (Ekf, NavCorrection) {
    let truth = moving_state();
    let mut nav = truth;
    let rm = earth::meridian_radius_m(nav.lat_rad) + nav.h_m;
    nav.lat_rad += 2.0 / rm;
    let cfg = FilterConfig {
        start_position_std_m: 0.1,
        reference_inflation_max: inflation_max,
        ..Default::default()
    };
    let mut ekf = Ekf::new(cfg, &run_config(), &nav).unwrap();
    idle(&mut ekf, &mut nav, 0.1);
    let t = nav.t_s;
    ekf.update_position(&nav, truth.lat_rad, truth.lon_rad, truth.h_m, t, 0.01);
    let c = ekf.feedback();
    (ekf, c)
}

#[test]
fn a_refused_reference_is_applied_after_inflating_an_overconfident_covariance() {
    let (ekf, c) = overconfident_fix(1e6);
    let s = ekf.stats();
    assert_eq!(
        (s.position.accepted, s.position.rejected, s.position_inflated),
        (1, 0, 1)
    );
    // k ≈ 4/3 / 0.01 ≈ 133 gives σ ≈ 1.15 m against 0.01 m: the fix is taken almost whole.
    assert!(
        (c.position_error_ned_m - Vector3::new(2.0, 0.0, 0.0)).norm() < 0.01,
        "{c:?}"
    );
    assert!(ekf.covariance()[(POS, POS)].sqrt() < 0.011);
    // P_{k|k−1} ≥ P_{k|k} still, and the record says by how much the run's covariance
    // was scaled, for the smoother to scale the epochs before it alike.
    let ev = (ekf.p_pred - ekf.covariance()).symmetric_eigenvalues();
    assert!(ev.min() > -1e-12, "{ev}");
    let k = ekf.history_scale;
    assert!((100.0..200.0).contains(&k), "k = {k}");
    let mut ekf = ekf;
    let nav = moving_state();
    let rec = ekf.close_epoch(&nav);
    assert_eq!(rec.history_scale, k);
    assert_eq!(ekf.history_scale, 1.0, "the next epoch starts unscaled");
    // Disabled (k ≤ 1): the same fix is refused and nothing moves.
    let (ekf, c) = overconfident_fix(1.0);
    let s = ekf.stats();
    assert_eq!(
        (s.position.accepted, s.position.rejected, s.position_inflated),
        (0, 1, 0)
    );
    assert_eq!(c.position_error_ned_m.norm(), 0.0);
}

#[test]
fn static_updates_observe_the_gyro_bias() {
    // Level, heading east, gyro bias 5 deg/h (the spec's 1σ) on every axis, noise-free.
    let run = run_config();
    let lat = run.start.lat.to_radians();
    let c_bn = dcm_from_euler(0.0, 0.0, 90f64.to_radians());
    let bias = Vector3::new(1.0, -1.0, 1.0) * 5f64.to_radians() / 3600.0;
    let w_b = c_bn.tr_mul(&earth::earth_rate_ned(lat)) + bias;
    let f_b = c_bn.tr_mul(&(-earth::gravity_ned(lat, run.start.h)));
    let nav0 = NavState {
        t_s: 0.0,
        lat_rad: lat,
        lon_rad: run.start.lon.to_radians(),
        h_m: run.start.h,
        v_ned_mps: Vector3::zeros(),
        c_bn,
    };
    let mut sd = Strapdown::new(nav0, StrapdownConfig::default());
    let mut ekf = Ekf::new(FilterConfig::default(), &run, &nav0).unwrap();
    let p0 = ekf.covariance()[(BG + 2, BG + 2)];
    let dt = 0.005;
    for k in 1..=(60.0 / dt) as usize {
        let inc = ImuIncrement {
            t_s: k as f64 * dt,
            dt_s: dt,
            dtheta_rad: w_b * dt,
            dv_mps: f_b * dt,
        };
        sd.step(&inc);
        if ekf.predict_strapdown(&sd) {
            ekf.update_static(sd.state(), Standstill::Launcher);
            let c = ekf.feedback();
            sd.apply_correction(&c);
            ekf.close_epoch(sd.state());
        }
    }
    // Noise-free data: the estimate must sit inside the filter's own 3σ, and the static
    // updates must have shrunk the (ZARU-only) vertical bias variance.
    let err = sd.gyro_bias_rad_s() - bias;
    for i in 0..3 {
        let sigma = ekf.covariance()[(BG + i, BG + i)].sqrt();
        assert!(
            err[i].abs() < 3.0 * sigma,
            "axis {i}: error {} vs σ {sigma}",
            err[i]
        );
    }
    let ratio = ekf.covariance()[(BG + 2, BG + 2)] / p0;
    eprintln!("static: bias error {err:?}, vertical variance ratio {ratio}");
    assert!(ratio < 0.3, "{ratio}");
    assert!(sd.state().v_ned_mps.norm() < 1e-3);
    assert_eq!(ekf.stats().zupt.rejected + ekf.stats().zaru.rejected, 0);
}

fn level_north(speed: f64) -> NavState {
    NavState {
        t_s: 0.0,
        lat_rad: 45f64.to_radians(),
        lon_rad: 0.0,
        h_m: 0.0,
        v_ned_mps: Vector3::new(speed, 0.0, 0.0),
        c_bn: Matrix3::identity(),
    }
}

#[test]
fn a_slipping_wheel_is_excluded_and_counted() {
    let mut nav = level_north(1.0);
    let mut ekf = Ekf::new(FilterConfig::default(), &run_config(), &nav).unwrap();
    let mut d = [0.0f64; 3];
    let mut slips = 0;
    for epoch in 0..20 {
        idle(&mut ekf, &mut nav, 0.1);
        // Wheels 1 and 2 roll at 1 m/s; wheel 3 spins at 1.6 m/s from epoch 10 on.
        d[0] += 0.1;
        d[1] += 0.1;
        d[2] += if epoch >= 10 { 0.16 } else { 0.1 };
        let rep = ekf.update_odometer(&nav, nav.t_s, &d);
        slips += rep.rows_rejected;
        let c = ekf.feedback();
        nav = nav.corrected(&c);
        ekf.close_epoch(&nav);
    }
    // The first call only anchors the distances; with a 0.5 s interval the updates come
    // at epochs 5, 10 and 15. Wheel 3 is 0.12 m/s fast over (5, 10] and 0.6 m/s over
    // (10, 15]: both exceed the 0.05 + 5 % threshold.
    assert_eq!(ekf.stats().slip_exclusions, [0, 0, 2, 0]);
    assert_eq!(slips, 2);
    assert_eq!(ekf.stats().odometer.accepted, 3 * 3 - 2);
    assert_eq!(ekf.stats().odometer.rejected, 0);
}

/// `epochs` of 0.1 s at the INS speed of `nav`, the two wheels rolling at `wheel_mps`
/// each; returns the slip exclusions per wheel and the INS speed at the end.
fn two_wheels(nav_speed_mps: f64, wheel_mps: [f64; 2], epochs: usize) -> ([u64; 2], f64) {
    let mut nav = level_north(nav_speed_mps);
    let mut ekf = Ekf::new(FilterConfig::default(), &run_config(), &nav).unwrap();
    let mut d = [0.0f64; 2];
    for _ in 0..epochs {
        idle(&mut ekf, &mut nav, 0.1);
        for (d, v) in d.iter_mut().zip(wheel_mps) {
            *d += 0.1 * v;
        }
        ekf.update_odometer(&nav, nav.t_s, &d);
        let c = ekf.feedback();
        nav = nav.corrected(&c);
        ekf.close_epoch(&nav);
    }
    let s = ekf.stats().slip_exclusions;
    ([s[0], s[1]], nav.v_ned_mps.norm())
}

/// 20 s round a 0.75 rad/s turn to the right at 1 m/s with two wheels 0.2 m left and
/// right of the axis (the corridor robot in a corner); returns the filter at the end.
fn circling_on_offset_wheels(cfg: FilterConfig) -> Ekf {
    let (omega, dt) = (0.75, 0.01);
    let mut nav = level_north(1.0);
    let mut ekf = Ekf::new(cfg, &run_config(), &nav).unwrap();
    let offsets = [-0.2, 0.2];
    let mut d = [0.0f64; 2];
    for _ in 0..2000 {
        nav.t_s += dt;
        nav.c_bn *= pignav_core::attitude::dcm_from_rotation_vector(&Vector3::new(0.0, 0.0, omega * dt));
        nav.v_ned_mps = nav.c_bn * Vector3::new(1.0, 0.0, 0.0);
        // Centripetal ω × v to the right, gravity up: what the accelerometers read.
        let f_b = Vector3::new(0.0, omega, 0.0) + nav.c_bn.tr_mul(&Vector3::new(0.0, 0.0, -9.8));
        let inc = ImuIncrement {
            t_s: nav.t_s,
            dt_s: dt,
            dtheta_rad: Vector3::new(0.0, 0.0, omega * dt),
            dv_mps: f_b * dt,
        };
        for (d, y) in d.iter_mut().zip(offsets) {
            // A wheel right of the axis in a right turn rolls the inside of it.
            *d += (1.0 - omega * y) * dt;
        }
        if ekf.predict(&nav, &inc) {
            ekf.update_odometer(&nav, nav.t_s, &d);
            let c = ekf.feedback();
            nav = nav.corrected(&c);
            ekf.close_epoch(&nav);
        }
    }
    ekf
}

#[test]
fn wheels_off_the_axis_are_learnt_in_a_turn_and_then_kept() {
    let ekf = circling_on_offset_wheels(FilterConfig::default());
    let cal = ekf.wheel_offsets();
    assert!(cal.used >= 35, "{} intervals learnt from", cal.used);
    for (w, want) in [(0, -0.2), (1, 0.2)] {
        let got = ekf.wheel_lever_arm(w);
        assert!(
            (got.y - want).abs() < 0.005 && got.z.abs() < 0.005,
            "wheel {w}: {got:?}"
        );
    }
    // Only the first interval, before anything was learnt, sees the wheels 0.3 m/s apart.
    assert!(
        ekf.stats().slip_exclusions.iter().sum::<u64>() <= 1,
        "{:?}",
        ekf.stats().slip_exclusions
    );
    // Without the calibration one wheel is excluded in every interval.
    let blind = circling_on_offset_wheels(FilterConfig {
        wheel_offset_calibration: false,
        ..FilterConfig::default()
    });
    assert!(blind.stats().slip_exclusions.iter().sum::<u64>() >= 35);
    assert_eq!(blind.wheel_offsets().used, 0);
}

#[test]
fn two_agreeing_wheels_are_kept_when_the_ins_runs_away() {
    // The INS 0.3 m/s fast (an unseen tilt after an IMU gap), both wheels at 1 m/s: the
    // INS, the upper of a two-voter "median", used to exclude both wheels for good.
    let (slips, speed) = two_wheels(1.3, [1.0, 1.0], 150);
    assert_eq!(slips, [0, 0]);
    // The gate refuses 0.3 m/s against the filter's σ until the lock-out recovery
    // (10 refusals, one update per 0.5 s) opens it; then the wheels win.
    assert!((speed - 1.0).abs() < 0.01, "INS speed {speed} m/s, wheels 1 m/s");
}

#[test]
fn between_two_disagreeing_wheels_the_ins_picks_the_one_that_rolls() {
    // 30 epochs: the first call anchors, then 5 updates (0.5 s interval).
    let slow = two_wheels(1.0, [0.7, 1.0], 30);
    assert_eq!(slow.0, [5, 0]);
    // A wheel reading fast (spinning on a weld bead) is caught alike; as the upper of
    // the "median" it used to exclude the good wheel too.
    let fast = two_wheels(1.0, [1.3, 1.0], 30);
    assert_eq!(fast.0, [5, 0]);
    assert!((fast.1 - 1.0).abs() < 0.01, "{}", fast.1);
}

/// Runs a straight segment with holds; returns (the pipe axis's heading σ at hold start,
/// at the end).
fn hold_run(model: JunctionModel) -> (f64, f64) {
    let mut nav = level_north(1.0);
    let cfg = FilterConfig {
        junction_model: model,
        ..Default::default()
    };
    let mut ekf = Ekf::new(cfg, &run_config(), &nav).unwrap();
    let mut sigma_start = None;
    for _ in 0..1000 {
        idle(&mut ekf, &mut nav, 0.1);
        ekf.update_junction_hold(&nav, Phase::Straight { segment: 0 });
        let c = ekf.feedback();
        nav = nav.corrected(&c);
        ekf.close_epoch(&nav);
        if sigma_start.is_none() {
            sigma_start = Some(axis_heading_std(&ekf, &nav));
            if model == JunctionModel::Clone {
                // The clone copies the held axis's heading error exactly: level and north,
                // the IMU's heading error ψ_z less the yaw misalignment's error (true − est),
                // x_c = ψ_z − δm_yaw.
                let p = ekf.covariance();
                let (h, m) = (ATT + 2, MIS + 1);
                let var = p[(h, h)] + p[(m, m)] - 2.0 * p[(h, m)];
                assert!((p[(CLONE + 1, CLONE + 1)] - var).abs() < 1e-15);
                assert!((p[(CLONE + 1, h)] - (p[(h, h)] - p[(m, h)])).abs() < 1e-15);
            }
        }
    }
    assert_eq!(ekf.stats().segments_started, 1);
    assert_eq!(ekf.stats().hold.accepted, 999);
    (sigma_start.unwrap(), axis_heading_std(&ekf, &nav))
}

fn axis_heading_std(ekf: &Ekf, nav: &NavState) -> f64 {
    let e_h = axis_heading_row(ekf, nav);
    (e_h * ekf.covariance() * e_h.transpose())[0].sqrt()
}

#[test]
fn the_clone_hold_keeps_the_start_uncertainty_the_chapter_hold_forgets_it() {
    // Holding the heading to its own start value cannot tell the true heading better than
    // it was known at the start: the clone model keeps σ near the start σ, the chapter's
    // model (hold treated as exact) shrinks it far below — overconfidence.
    let (s0, s_chapter) = hold_run(JunctionModel::Chapter);
    let (c0, s_clone) = hold_run(JunctionModel::Clone);
    assert!((s0 - c0).abs() < 1e-12);
    assert!(s_chapter < 0.2 * s0, "chapter {s_chapter} vs start {s0}");
    assert!(
        s_clone > 0.9 * c0 && s_clone < 1.1 * c0,
        "clone {s_clone} vs start {c0}"
    );
}

/// σ of the pipe axis's error (est − true) along the two across directions of `held`.
fn axis_across_std(ekf: &Ekf, nav: &NavState, held: &crate::held_axis::HeldAxis) -> [f64; 2] {
    let axis = ekf.pipe_axis(&nav.c_bn);
    let (d_att, d_mis) = axis.sensitivities_across(&held.across());
    let p = ekf.covariance();
    [0, 1].map(|i| {
        let mut e = Row::zeros();
        for k in 0..3 {
            e[ATT + k] = d_att[(i, k)];
        }
        e[MIS] = d_mis[(i, 0)];
        e[MIS + 1] = d_mis[(i, 1)];
        (e * p * e.transpose())[0].sqrt()
    })
}

#[test]
fn a_riser_s_vertical_run_is_held_across_its_axis_like_a_level_pipe() {
    // 0.1° off plumb the Euler heading of the axis moves 1/cos θ = 573 times faster than
    // the axis: a wobble of 0.03° across the pipe is 17° of heading against a 0.05° hold.
    // The clone model holds the axis vector and sees the wobble as it is.
    for pitch_deg in [-89.9, -90.0, 0.0] {
        let (accepted, rejected, held, s0, s1) = wobbling_hold(pitch_deg);
        assert_eq!((accepted, rejected), (299, 0), "pitch {pitch_deg}°");
        // The hold knows no more of the axis than its start did, and loses nothing.
        for i in 0..2 {
            assert!(
                s1[i] > 0.9 * s0[i] && s1[i] < 1.1 * s0[i],
                "{s1:?} vs start {s0:?}"
            );
        }
        let pitch = pitch_deg.to_radians();
        let u0 = Vector3::new(
            pitch.cos() * 0.3f64.cos(),
            pitch.cos() * 0.3f64.sin(),
            -pitch.sin(),
        );
        // The held axis takes a share of each unmodelled step of 0.06°; it wanders by a
        // few steps, and never off to another axis.
        assert!(
            (held.axis() - u0).norm() < 0.25f64.to_radians(),
            "{} vs {u0}",
            held.axis()
        );
    }
}

/// 30 s of holds in a straight at `pitch_deg`, heading 0.3 rad, the INS's attitude
/// wobbling ±0.03° about north and east in turn; returns the hold's accepted and
/// rejected rows, the held axis at the end and its across σ at the start and the end.
fn wobbling_hold(pitch_deg: f64) -> (u64, u64, crate::held_axis::HeldAxis, [f64; 2], [f64; 2]) {
    // Launched level (the launch heading is the first pipe's), then in the straight.
    let mut ekf = Ekf::new(FilterConfig::default(), &run_config(), &level_north(0.0)).unwrap();
    let c_bn = dcm_from_euler(0.2, pitch_deg.to_radians(), 0.3);
    let mut nav = NavState {
        c_bn,
        v_ned_mps: c_bn * Vector3::x(),
        ..level_north(0.0)
    };
    let (mut start, mut wobble) = (None, Vector3::zeros());
    for k in 0..300 {
        let about = if k % 4 < 2 { Vector3::x() } else { Vector3::y() };
        let w = about * 0.03f64.to_radians() * if k % 2 == 0 { 1.0 } else { -1.0 };
        // Turned from the last wobble to this one, on top of the filter's corrections.
        nav.c_bn = pignav_core::attitude::dcm_from_rotation_vector(&(w - wobble)) * nav.c_bn;
        wobble = w;
        idle(&mut ekf, &mut nav, 0.1);
        ekf.update_junction_hold(&nav, Phase::Straight { segment: 0 });
        let c = ekf.feedback();
        nav = nav.corrected(&c);
        ekf.close_epoch(&nav);
        let held = ekf.hold().unwrap().held_axis();
        let s = axis_across_std(&ekf, &nav, &held);
        assert!(s.iter().all(|v| v.is_finite() && *v > 0.0), "{s:?}");
        start.get_or_insert(s);
    }
    let held = ekf.hold().unwrap().held_axis();
    let h = ekf.stats().hold;
    (
        h.accepted,
        h.rejected,
        held,
        start.unwrap(),
        axis_across_std(&ekf, &nav, &held),
    )
}

#[test]
fn freeze_thaw_is_bit_identical() {
    let mut nav = level_north(1.0);
    let mut a = Ekf::new(FilterConfig::default(), &run_config(), &nav).unwrap();
    let mut d = [0.0f64; 2];
    let step = |ekf: &mut Ekf, nav: &mut NavState, d: &mut [f64; 2]| {
        idle(ekf, nav, 0.1);
        d[0] += 0.101;
        d[1] += 0.099;
        ekf.update_nhc(nav);
        ekf.update_odometer(nav, nav.t_s, d);
        ekf.update_junction_hold(nav, Phase::Straight { segment: 0 });
        let c = ekf.feedback();
        *nav = nav.corrected(&c);
        ekf.close_epoch(nav)
    };
    for _ in 0..13 {
        step(&mut a, &mut nav, &mut d);
    }
    let json = serde_json::to_string(&a.freeze()).unwrap();
    let mut b = Ekf::thaw(serde_json::from_str(&json).unwrap()).unwrap();
    let (mut nav_b, mut d_b) = (nav, d);
    for _ in 0..20 {
        let ra = step(&mut a, &mut nav, &mut d);
        let rb = step(&mut b, &mut nav_b, &mut d_b);
        assert_eq!(ra, rb);
    }
    assert_eq!(a.stats(), b.stats());
}

/// The record of one closed epoch after 0.1 s of motion and an NHC update.
fn one_epoch_record() -> EpochRecord {
    let mut nav = moving_state();
    let mut ekf = Ekf::new(FilterConfig::default(), &run_config(), &nav).unwrap();
    idle(&mut ekf, &mut nav, 0.1);
    ekf.update_nhc(&nav);
    let c = ekf.feedback();
    ekf.close_epoch(&nav.corrected(&c))
}

#[test]
fn records_round_trip_exactly_through_bytes() {
    let rec = one_epoch_record();
    let mut bytes = Vec::new();
    rec.encode(&mut bytes);
    assert_eq!(bytes.len(), crate::record::RECORD_F64S * 8);
    assert_eq!(EpochRecord::decode(&bytes), Some(rec.clone()));
    assert_eq!(EpochRecord::decode(&bytes[1..]), None);
    // A hidden turn rides at the end, and an encoded record's forward row ignores it.
    let turned = EpochRecord {
        hidden_turn: Some(crate::HiddenTurn {
            t_gap_s: 99.5,
            turn_rad: -0.7,
            lat_rad: 0.8,
            lon_rad: -1.3,
            h_m: 81.0,
        }),
        ..rec.clone()
    };
    let mut turned_bytes = Vec::new();
    turned.encode(&mut turned_bytes);
    assert_eq!(EpochRecord::decode(&turned_bytes), Some(turned.clone()));
    assert_eq!(
        EpochRecord::encoded_trajectory_row(&turned_bytes),
        EpochRecord::encoded_trajectory_row(&bytes)
    );
    let row = rec.trajectory_row();
    assert!((row.std_n - rec.p_post[(0, 0)].sqrt()).abs() == 0.0);
    assert!((0.0..360.0).contains(&row.heading));
}

/// Timing of the per-sample cost (run with `--ignored --nocapture` in release).
#[test]
#[ignore]
fn predict_cost_per_sample() {
    let mut nav = moving_state();
    let mut ekf = Ekf::new(FilterConfig::default(), &run_config(), &nav).unwrap();
    let n = 400_000;
    let t0 = std::time::Instant::now();
    let dt = 0.0025;
    for _ in 0..n {
        nav.t_s += dt;
        let inc = increment(nav.t_s, dt);
        if ekf.predict(&nav, &inc) {
            ekf.update_nhc(&nav);
            let c = ekf.feedback();
            ekf.close_epoch(&nav.corrected(&c));
        }
    }
    let per = t0.elapsed().as_secs_f64() / n as f64 * 1e6;
    eprintln!("{per:.3} µs per IMU sample (propagate_interval_s 0.025 = every 10 samples at 400 Hz, epoch 0.1 s, NHC each epoch)");
}

/// Horizontal error (m) of a row against the synthetic truth.
pub(crate) fn horizontal_error(
    spec: &crate::synthetic::StraightRun,
    row: &pignav_core::runfolder::TrajectoryRow,
) -> f64 {
    let (lat, lon, h) = spec.position(row.t);
    let grid = pignav_core::earth::LocalGrid::new(lat, lon, h);
    let ned = grid.to_ned(row.lat.to_radians(), row.lon.to_radians(), row.h);
    ned.x.hypot(ned.y)
}

#[test]
fn offline_driver_tracks_an_exact_straight_run() {
    let dir = tempfile::tempdir().unwrap();
    let spec = crate::synthetic::StraightRun {
        wheel_scales: vec![0.004, 0.004],
        ..Default::default()
    };
    spec.write(dir.path()).unwrap();
    let run = pignav_core::runfolder::RunFolder::open(dir.path()).unwrap();
    let res = run_offline(&run, &FilterConfig::default(), None).unwrap();
    let n = res.rows.len() as f64;
    assert!((n - spec.duration_s() / 0.1).abs() <= 1.0, "{n} rows");
    assert!(res.rows.windows(2).all(|w| w[1].t > w[0].t));
    let before_end = res.rows.iter().rev().nth(10).unwrap();
    let last = res.rows.last().unwrap();
    let e_before = horizontal_error(&spec, before_end);
    let e_last = horizontal_error(&spec, last);
    eprintln!(
        "offline: error 1 s before the end {e_before:.4} m, at the end {e_last:.4} m, {:?}",
        res.summary
    );
    // Both wheels read 0.4 % long over ~61 m: at most ≈ 0.25 m of along-track error.
    assert!(e_before < 0.3, "{e_before}");
    assert!(e_last < 0.06, "{e_last}");
    assert!(res.summary.end_used);
    assert_eq!(res.references.len(), 2);
    assert_eq!(res.summary.filter.odometer.rejected, 0);
    assert!(res.summary.filter.zupt.accepted >= 190);
}

#[test]
fn a_bad_imu_value_is_an_error_naming_file_line_and_field() {
    let dir = tempfile::tempdir().unwrap();
    let spec = crate::synthetic::StraightRun {
        cruise_s: 1.0,
        ..Default::default()
    };
    spec.write(dir.path()).unwrap();
    let imu = dir.path().join("imu.csv");
    let text = std::fs::read_to_string(&imu).unwrap();
    let mut lines: Vec<String> = text.lines().map(str::to_owned).collect();
    let mut fields: Vec<String> = lines[5].split(',').map(str::to_owned).collect();
    fields[1] = "abc".into();
    lines[5] = fields.join(",");
    std::fs::write(&imu, lines.join("\n") + "\n").unwrap();
    let run = pignav_core::runfolder::RunFolder::open(dir.path()).unwrap();
    let e = run_offline(&run, &FilterConfig::default(), None)
        .unwrap_err()
        .to_string();
    assert!(e.ends_with("imu.csv:6: field 'gx': not a number: 'abc'"), "{e}");
}

/// The pre-issue-7 propagation, kept as the reference the sparse rows must match bit for bit:
/// nonzeros as (row, column, value) in column-major order, products accumulated per entry.
fn reference_phi_p_phit(f: &Matrix, dt: f64, p: &Matrix) -> Matrix {
    let nz: Vec<(usize, usize, f64)> = (0..N)
        .flat_map(|j| (0..N).map(move |i| (i, j)))
        .filter(|&(i, j)| f[(i, j)] != 0.0)
        .map(|(i, j)| (i, j, f[(i, j)] * dt))
        .collect();
    let mut fp = Matrix::zeros();
    for &(i, j, v) in &nz {
        for c in 0..N {
            fp[(i, c)] += v * p[(j, c)];
        }
    }
    let mut fpft = Matrix::zeros();
    for &(i, j, v) in &nz {
        let col = fp.column(j) * v;
        let mut dst = fpft.column_mut(i);
        dst += col;
    }
    p + (fp + fp.transpose() + fpft)
}

/// A dense, exactly symmetric, positive definite P with entries of many magnitudes.
fn busy_covariance(seed: u64) -> Matrix {
    let mut s = seed;
    let mut next = || {
        s = s
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        ((s >> 11) as f64 / (1u64 << 53) as f64) - 0.5
    };
    let a = Matrix::from_fn(|i, _| next() * 10f64.powi(-(i as i32 % 7)));
    let mut p = a * a.transpose() + Matrix::identity() * 1e-9;
    symmetrize(&mut p);
    p
}

#[test]
fn sparse_propagation_is_bit_identical_to_the_reference_product() {
    let nav = moving_state();
    let lin = crate::model::Linearization {
        lat_rad: nav.lat_rad,
        h_m: nav.h_m,
        v_ned_mps: nav.v_ned_mps,
        f_ned_mps2: Vector3::new(0.4, -0.2, -9.8),
        c_bn: nav.c_bn,
        c_bn_diag_rate: nav.c_bn * Matrix3::from_diagonal(&Vector3::new(0.05, -0.02, 0.2)),
    };
    let bias = crate::model::BiasModel {
        gyro_tau_s: 300.0,
        accel_tau_s: 300.0,
    };
    let f = crate::model::system_matrix(&lin, &bias);
    for (seed, dt) in [(1u64, 0.01), (2, 0.0025), (3, 0.1)] {
        let p0 = busy_covariance(seed);
        let want = reference_phi_p_phit(&f, dt, &p0);
        let fs = crate::ekf::SparseRows::scaled(&f, dt);
        let mut got = p0;
        crate::ekf::phi_p_phit(&mut got, &fs);
        for k in 0..N * N {
            assert_eq!(
                got.as_slice()[k].to_bits(),
                want.as_slice()[k].to_bits(),
                "entry {k}"
            );
        }
        // Φ x and Φ Φ_epoch use the same rows: compare with the dense I + F Δt.
        let phi = crate::model::transition(&f, dt);
        let x = p0.column(3).into_owned();
        let fx = fs.mul_vec(&x);
        assert!((x + fx - phi * x).amax() <= 1e-14 * x.amax());
        let m = fs.mul(&p0);
        assert!((p0 + m - phi * p0).amax() <= 1e-14 * p0.amax());
    }
}

/// The record layout as first written (iterator form), the reference for `encode`.
fn reference_encode(r: &EpochRecord) -> Vec<u8> {
    let n = &r.nav;
    let packed = |m: &Matrix| -> Vec<f64> { (0..N).flat_map(|j| (0..=j).map(move |i| m[(i, j)])).collect() };
    let mut words = vec![r.t_s, r.distance_m, n.t_s, n.lat_rad, n.lon_rad, n.h_m];
    words.extend(n.v_ned_mps);
    words.extend(n.c_bn);
    words.extend(r.correction.iter());
    words.extend(packed(&r.p_post));
    words.extend(packed(&r.p_pred));
    words.extend(r.phi.iter());
    words.extend(r.hidden_turn.map_or([0.0; 6], |t| {
        [1.0, t.t_gap_s, t.turn_rad, t.lat_rad, t.lon_rad, t.h_m]
    }));
    words.push(r.history_scale);
    words.iter().flat_map(|w| w.to_le_bytes()).collect()
}

#[test]
fn record_bytes_keep_the_original_layout() {
    let mut rec = one_epoch_record();
    rec.p_post = busy_covariance(7);
    rec.p_pred = busy_covariance(8);
    rec.correction = busy_covariance(9).column(2).into_owned();
    rec.history_scale = 37.5;
    let mut bytes = vec![0xAB];
    rec.encode(&mut bytes);
    assert_eq!(bytes[0], 0xAB, "encode appends");
    assert_eq!(&bytes[1..], &reference_encode(&rec)[..]);
    assert_eq!(EpochRecord::encoded_t_s(&bytes[1..]), Some(rec.t_s));
    assert_eq!(EpochRecord::encoded_t_s(&bytes), None);
    assert_eq!(
        EpochRecord::encoded_trajectory_row(&bytes[1..]),
        Some(rec.trajectory_row())
    );
    assert_eq!(EpochRecord::encoded_trajectory_row(&bytes), None);
    assert_eq!(EpochRecord::decode(&bytes[1..]), Some(rec));
}

#[test]
fn in_place_joseph_update_is_bit_identical_to_the_matrix_expression() {
    let p0 = busy_covariance(11);
    let mut h = Row::zeros();
    h[VEL] = -0.7;
    h[ATT + 2] = 0.3;
    h[ODO] = 1.4;
    let ph = p0 * h.transpose();
    let s = (h * ph)[0] + 0.01;
    let k = ph / s;
    let mut want = p0;
    want -= k * ph.transpose() + ph * k.transpose();
    want += k * k.transpose() * s;
    let mut got = p0;
    crate::ekf::joseph_in_place(&mut got, &k, &ph, s);
    for i in 0..N * N {
        assert_eq!(
            got.as_slice()[i].to_bits(),
            want.as_slice()[i].to_bits(),
            "entry {i}"
        );
    }
    // The update shrinks the variance along h: hPhᵀ falls from s − r to (s − r) r / s.
    let before = (h * p0 * h.transpose())[0];
    let after = (h * got * h.transpose())[0];
    assert!(
        (after - before * 0.01 / s).abs() <= 1e-12 * before,
        "{after} vs {}",
        before * 0.01 / s
    );
}

#[test]
fn covariance_propagates_every_interval_of_data_whatever_the_imu_rate() {
    // 0.025 s of data per propagation: 40 per second at 400 Hz (every 10 samples) and at
    // 1 kHz (every 25); the epoch boundaries (every 0.1 s) fall on propagations.
    for (rate_hz, want) in [(400.0, 40), (1000.0, 40), (100.0, 40)] {
        let mut nav = moving_state();
        let mut ekf = Ekf::new(FilterConfig::default(), &run_config(), &nav).unwrap();
        let dt = 1.0 / rate_hz;
        for _ in 0..rate_hz as usize {
            nav.t_s += dt;
            let inc = increment(nav.t_s, dt);
            if ekf.predict(&nav, &inc) {
                let c = ekf.feedback();
                ekf.close_epoch(&nav.corrected(&c));
            }
        }
        assert_eq!(ekf.stats().propagations, want, "{rate_hz} Hz");
    }
}

#[test]
fn a_propagation_interval_outside_zero_to_the_epoch_is_refused() {
    for v in [-0.001, 0.2, f64::NAN] {
        let cfg = FilterConfig {
            propagate_interval_s: v,
            ..FilterConfig::default()
        };
        let e = cfg.validate().unwrap_err().to_string();
        assert!(
            e.contains("propagate_interval_s") && e.contains("must be in [0, epoch_s = 0.1]"),
            "{e}"
        );
    }
}

#[test]
fn a_gyro_scale_sigma_that_is_no_ppm_figure_is_refused() {
    for v in [-1.0, 2e5, f64::NAN, f64::INFINITY] {
        let cfg = FilterConfig {
            gyro_scale_std_ppm: v,
            ..FilterConfig::default()
        };
        let e = cfg.validate().unwrap_err().to_string();
        assert_eq!(
            e,
            format!("filter.gyro_scale_std_ppm: must be in [0, 100000] ppm, got {v}")
        );
    }
}

/// IMU steps of 10 ms at 1 m/s forward, turning at 0.1 rad/s, ending at 10.01, 10.02, …
fn steps_at_one_mps(odo: &mut crate::ekf::OdoState, n: usize) {
    for k in 1..=n {
        let m = crate::ekf::MotionAccum {
            dt_s: 0.01,
            vb_dt: [0.01, 0.0, 0.0],
            dtheta: [0.0, 0.0, 0.001],
        };
        odo.push_step(10.0 + 0.01 * k as f64, m);
    }
}

#[test]
fn odometer_intervals_split_imu_steps_at_sample_times_and_keep_the_rest() {
    let mut odo = crate::ekf::OdoState::default();
    steps_at_one_mps(&mut odo, 10);
    assert!(
        odo.steps.is_empty(),
        "nothing is kept before the first odometer sample"
    );
    odo.restart_at(10.0, &[0.0]);
    steps_at_one_mps(&mut odo, 100);
    // 10.0 → 10.255: 25 whole steps and half of the 26th.
    let m = odo.motion_until(10.255);
    assert!((m.dt_s - 0.255).abs() < 1e-12, "{}", m.dt_s);
    assert!((m.vb_dt[0] - 0.255).abs() < 1e-12 && (m.dtheta[2] - 0.0255).abs() < 1e-12);
    // The next interval starts at the sample: the other half of that step stays.
    odo.restart_at(10.255, &[0.255]);
    let rest = odo.motion_until(11.0);
    assert!((rest.dt_s - 0.745).abs() < 1e-12, "{}", rest.dt_s);
    assert!((odo.steps[0].t_start_s() - 10.255).abs() < 1e-12);
    assert_eq!(odo.last_sample, Some((10.255, vec![0.255])));
}

#[test]
fn a_long_wait_for_the_next_odometer_sample_keeps_memory_bounded_and_the_sums_exact() {
    let mut odo = crate::ekf::OdoState::default();
    odo.restart_at(10.0, &[0.0]);
    let n = crate::ekf::MAX_MOTION_STEPS + 5_000;
    steps_at_one_mps(&mut odo, n);
    assert!(odo.steps.len() <= crate::ekf::MAX_MOTION_STEPS);
    let m = odo.motion_until(f64::INFINITY);
    let want = 0.01 * n as f64;
    assert!(
        (m.dt_s - want).abs() < 1e-9 && (m.vb_dt[0] - want).abs() < 1e-9,
        "{}",
        m.dt_s
    );
}

/// The increment over `dt_s` ending at `nav.t_s` of a body that neither turns nor
/// accelerates: gravity's specific force only.
fn unaccelerated(nav: &NavState, dt_s: f64) -> ImuIncrement {
    ImuIncrement {
        t_s: nav.t_s,
        dt_s,
        dtheta_rad: Vector3::zeros(),
        dv_mps: nav.c_bn.tr_mul(&Vector3::new(0.0, 0.0, -9.8)) * dt_s,
    }
}

/// 2 s of 100 Hz steps at `nav` (frozen, unaccelerated), epochs closed: the filter then
/// knows the stream's nominal interval.
fn run_steps(ekf: &mut Ekf, nav: &mut NavState, secs: f64) {
    let dt = 0.01;
    for _ in 0..(secs / dt).round() as usize {
        nav.t_s += dt;
        let inc = unaccelerated(nav, dt);
        if ekf.predict(nav, &inc) {
            let c = ekf.feedback();
            ekf.close_epoch(&nav.corrected(&c));
        }
    }
}

/// The step across a 10 s IMU gap at `nav` (the coast's increment).
fn gap_step(ekf: &mut Ekf, nav: &mut NavState, gap_s: f64) -> bool {
    nav.t_s += gap_s;
    let inc = unaccelerated(nav, gap_s);
    ekf.predict(nav, &inc)
}

#[test]
fn a_gap_inside_a_level_corner_leaves_the_heading_uncertain_not_the_pitch() {
    // 0.2 s of a 43 °/s corner (the corridor's) missing: the coast extrapolated 7.8° of
    // turn about the vertical; half of it is the heading's 1σ, while the axis's pitch
    // only gets the turn rate's 1 °/s × 0.2 s.
    let mut nav = level_north(1.0);
    let mut ekf = Ekf::new(FilterConfig::default(), &run_config(), &nav).unwrap();
    run_steps(&mut ekf, &mut nav, 2.0);
    let before = *ekf.covariance();
    let (gap_s, turn_rad) = (0.2, 7.8f64.to_radians());
    nav.t_s += gap_s;
    let inc = ImuIncrement {
        t_s: nav.t_s,
        dt_s: gap_s,
        dtheta_rad: Vector3::new(0.0, 0.0, turn_rad),
        dv_mps: Vector3::new(0.0, 0.0, -9.8) * gap_s,
    };
    ekf.predict(&nav, &inc);
    assert_eq!(ekf.stats().imu_gaps, 1);
    let p = *ekf.covariance();
    let grown = |i: usize| (p[(i, i)] - before[(i, i)]).sqrt().to_degrees();
    let any_turn_deg = FilterConfig::default().imu_gap_turn_rate_std_deg_s * gap_s;
    let heading = grown(ATT + 2);
    let want = (any_turn_deg.powi(2) + (0.5 * turn_rad.to_degrees()).powi(2)).sqrt();
    assert!(
        (heading - want).abs() < 0.02 * want,
        "heading σ grew {heading}°, want {want}°"
    );
    // Body x = north: the axis's pitch is the attitude error about east.
    let pitch = grown(ATT + 1);
    assert!(
        (pitch - any_turn_deg).abs() < 0.02 * any_turn_deg,
        "pitch σ grew {pitch}°"
    );
}

/// `secs` of steady 100 Hz motion along `nav`'s velocity (the nominal moves with it),
/// with the NHC and a wheel rolling at the true speed; epochs closed with their feedback
/// applied.
fn cruise(ekf: &mut Ekf, nav: &mut NavState, secs: f64) {
    let dt = 0.01;
    let speed = nav.v_ned_mps.norm();
    let mut wheel_m = 0.0;
    for _ in 0..(secs / dt).round() as usize {
        wheel_m += speed * dt;
        nav.t_s += dt;
        let rm = earth::meridian_radius_m(nav.lat_rad) + nav.h_m;
        let rn = earth::transverse_radius_m(nav.lat_rad) + nav.h_m;
        nav.lat_rad += nav.v_ned_mps.x / rm * dt;
        nav.lon_rad += nav.v_ned_mps.y / (rn * nav.lat_rad.cos()) * dt;
        let inc = unaccelerated(nav, dt);
        if ekf.predict(nav, &inc) {
            ekf.update_nhc(nav);
            ekf.update_odometer(nav, nav.t_s, &[wheel_m]);
            let c = ekf.feedback();
            *nav = nav.corrected(&c);
            ekf.close_epoch(nav);
        }
    }
}

/// North at 2 m/s, a 0.25 s IMU gap, 200 s more on the coast's heading (north), then
/// a reference where the PIG really is if the gap hid a turn of `turn_deg` (positive:
/// to the east) and the path after it was `stretch` times as long as the odometer says.
fn reference_after_a_hidden_turn(
    cfg: FilterConfig,
    turn_deg: f64,
    stretch: f64,
) -> (Ekf, NavState, UpdateReport, (f64, f64)) {
    let mut nav = level_north(2.0);
    let mut ekf = Ekf::new(cfg, &run_config(), &nav).unwrap();
    cruise(&mut ekf, &mut nav, 2.0);
    assert!(gap_step(&mut ekf, &mut nav, 0.25));
    let c = ekf.feedback();
    nav = nav.corrected(&c);
    ekf.close_epoch(&nav);
    let gap_end = nav;
    cruise(&mut ekf, &mut nav, 199.8);
    step_to_epoch(&mut ekf, &mut nav);
    let (rm, rn) = (
        earth::meridian_radius_m(nav.lat_rad) + nav.h_m,
        earth::transverse_radius_m(nav.lat_rad) + nav.h_m,
    );
    let north_m = (nav.lat_rad - gap_end.lat_rad) * rm * stretch;
    let a = turn_deg.to_radians();
    let lat = gap_end.lat_rad + north_m * a.cos() / rm;
    let lon = gap_end.lon_rad + north_m * a.sin() / (rn * nav.lat_rad.cos());
    let rep = ekf.update_position(&nav, lat, lon, nav.h_m, nav.t_s, 0.1);
    (ekf, nav, rep, (lat, lon))
}

/// Steps of 0.01 s in place until an epoch is due (left open for an update).
fn step_to_epoch(ekf: &mut Ekf, nav: &mut NavState) {
    loop {
        nav.t_s += 0.01;
        let inc = unaccelerated(nav, 0.01);
        if ekf.predict(nav, &inc) {
            return;
        }
    }
}

#[test]
fn a_hidden_turn_turns_a_row_about_its_pivot() {
    let pivot = level_north(1.0);
    let turn = crate::HiddenTurn {
        t_gap_s: 0.0,
        turn_rad: 90f64.to_radians(),
        lat_rad: pivot.lat_rad,
        lon_rad: pivot.lon_rad,
        h_m: pivot.h_m,
    };
    // 100 m north of the pivot, heading north at 2 m/s: a right-angle turn to the east
    // puts it 100 m east, heading east.
    let rm = earth::meridian_radius_m(pivot.lat_rad);
    let rn = earth::transverse_radius_m(pivot.lat_rad) * pivot.lat_rad.cos();
    let mut row = pignav_core::runfolder::TrajectoryRow {
        t: 10.0,
        distance: 100.0,
        lat: (pivot.lat_rad + 100.0 / rm).to_degrees(),
        lon: pivot.lon_rad.to_degrees(),
        h: pivot.h_m,
        vn: 2.0,
        ve: 0.0,
        vd: 0.01,
        roll: 1.0,
        pitch: 2.0,
        heading: 0.0,
        std_n: 0.1,
        std_e: 0.2,
        std_d: 0.3,
    };
    turn.apply(&mut row);
    let (n, e) = (
        (row.lat.to_radians() - pivot.lat_rad) * rm,
        (row.lon.to_radians() - pivot.lon_rad) * rn,
    );
    assert!(n.abs() < 0.01 && (e - 100.0).abs() < 0.01, "{n} {e}");
    assert!(row.vn.abs() < 1e-12 && (row.ve - 2.0).abs() < 1e-12 && row.vd == 0.01);
    assert!((row.heading - 90.0).abs() < 1e-9 && row.pitch == 2.0 && row.roll == 1.0);
}

#[test]
fn a_turn_an_imu_gap_hid_is_found_at_the_next_reference() {
    // A 45° factory bend inside the gap: 400 m on, the AGM lies 306 m from the coast's
    // position, mostly across the track but 117 m along it, out of reach of any
    // inflation of the linear model.
    let (mut ekf, nav, rep, (lat, lon)) = reference_after_a_hidden_turn(FilterConfig::default(), 45.0, 1.0);
    assert_eq!(rep.rows_used, 3, "the reference is applied");
    assert_eq!(ekf.stats().position_reanchored, 1);
    assert_eq!(ekf.stats().position.rejected, 0);
    let fixed = nav.corrected(&ekf.feedback());
    let (_, _, heading) = euler_from_dcm(&fixed.c_bn);
    assert!(
        (heading.to_degrees() - 45.0).abs() < 0.5,
        "heading {}°",
        heading.to_degrees()
    );
    let v = fixed.v_ned_mps;
    assert!(
        (v.y.atan2(v.x).to_degrees() - 45.0).abs() < 0.5 && (v.norm() - 2.0).abs() < 0.02,
        "{v:?}"
    );
    let rm = earth::meridian_radius_m(lat);
    let off_m = ((fixed.lat_rad - lat) * rm).hypot((fixed.lon_rad - lon) * rm * lat.cos());
    assert!(off_m < 0.5, "{off_m} m from the reference");
    // The jump is process noise of this epoch for the smoother: P_{k|k−1} ≥ P_{k|k}.
    let rec = ekf.close_epoch(&fixed);
    // The record tells the smoother which epochs to turn back, about where.
    let t = rec.hidden_turn.expect("the record carries the turn");
    assert!(
        (t.turn_rad.to_degrees() - 45.0).abs() < 0.5 && (t.t_gap_s - 2.25).abs() < 0.02,
        "{t:?}"
    );
    assert!(rec.p_pred[(ATT + 2, ATT + 2)] >= rec.p_post[(ATT + 2, ATT + 2)]);
    assert!(rec.p_pred[(POS, POS)] > 100.0 * 100.0);
}

#[test]
fn a_reference_no_turn_explains_stays_refused_and_leaves_the_filter_as_it_was() {
    // The same place but a third farther from the gap than the odometer went: no turn
    // about the gap's point moves it there. (Without the P scaling of
    // `reference_inflation_max`, which this unaided run's loose P would let through.)
    let strict = || FilterConfig {
        reference_inflation_max: 1.0,
        ..FilterConfig::default()
    };
    let (ekf, _, rep, _) = reference_after_a_hidden_turn(strict(), 45.0, 1.33);
    assert_eq!(rep.rows_used, 0);
    assert_eq!(
        (ekf.stats().position_reanchored, ekf.stats().position.rejected),
        (0, 1)
    );
    assert!(ekf.error_state().iter().all(|v| *v == 0.0));
    // Without a gap nothing is tried either.
    let mut nav = level_north(2.0);
    let mut plain = Ekf::new(strict(), &run_config(), &nav).unwrap();
    cruise(&mut plain, &mut nav, 100.0);
    step_to_epoch(&mut plain, &mut nav);
    let rep = plain.update_position(
        &nav,
        nav.lat_rad + 1e-4,
        nav.lon_rad + 1e-4,
        nav.h_m,
        nav.t_s,
        0.1,
    );
    assert_eq!((rep.rows_used, plain.stats().position_reanchored), (0, 0));
}

#[test]
fn an_imu_gap_inflates_velocity_and_attitude_by_the_motion_it_could_hide() {
    // Heading north at 1.5 m/s, body x = north: u = N.
    let mut nav = level_north(1.5);
    let mut ekf = Ekf::new(FilterConfig::default(), &run_config(), &nav).unwrap();
    run_steps(&mut ekf, &mut nav, 2.0);
    let before = *ekf.covariance();
    let gap_s = 10.0;
    assert!(gap_step(&mut ekf, &mut nav, gap_s), "the gap's end is an epoch");
    let p = *ekf.covariance();
    assert_eq!(ekf.stats().imu_gaps, 1);
    let d = |i: usize, j: usize| p[(i, j)] - before[(i, j)];
    let cfg = FilterConfig::default();
    let (sa, st, sr) = (
        cfg.imu_gap_accel_std_mps2,
        cfg.imu_gap_turn_rate_std_deg_s.to_radians(),
        cfg.imu_gap_roll_rate_std_deg_s.to_radians(),
    );
    let close = |got: f64, want: f64| (got - want).abs() <= 0.02 * want;
    // Speed along the axis: (σ_a T)² = 4 (m/s)²; the coast holds the velocity error.
    assert!(close(d(VEL, VEL), (sa * gap_s).powi(2)), "{}", d(VEL, VEL));
    // Across it the velocity turns with the axis: (v σ_θ T)².
    assert!(
        close(d(VEL + 1, VEL + 1), (1.5 * st * gap_s).powi(2)),
        "{}",
        d(VEL + 1, VEL + 1)
    );
    // Roll about u = N, turn about E and D.
    assert!(close(d(ATT, ATT), (sr * gap_s).powi(2)), "{}", d(ATT, ATT));
    assert!(
        close(d(ATT + 1, ATT + 1), (st * gap_s).powi(2)),
        "{}",
        d(ATT + 1, ATT + 1)
    );
    assert!(
        close(d(ATT + 2, ATT + 2), (st * gap_s).powi(2)),
        "{}",
        d(ATT + 2, ATT + 2)
    );
    // Position along u: the speed noise integrated twice, σ_a² T⁴/3, plus the velocity
    // error the gap started with carried over T (the launcher's 1° tilt for 2 s).
    let carried = before[(VEL, VEL)] * gap_s * gap_s + 2.0 * before[(POS, VEL)] * gap_s;
    assert!(
        close(d(POS, POS), sa * sa * gap_s.powi(4) / 3.0 + carried),
        "{}",
        d(POS, POS)
    );
    // What the NHC sees, the body's lateral (δv_E − v ψ_D) and vertical (δv_D + v ψ_E)
    // velocity error, hardly grows: the turn moves velocity and axis together.
    let lateral = d(VEL + 1, VEL + 1) - 3.0 * d(VEL + 1, ATT + 2) + 2.25 * d(ATT + 2, ATT + 2);
    let vertical = d(VEL + 2, VEL + 2) + 3.0 * d(VEL + 2, ATT + 1) + 2.25 * d(ATT + 1, ATT + 1);
    assert!(lateral.abs() < 1e-3 * d(VEL + 1, VEL + 1), "{lateral}");
    assert!(vertical.abs() < 1e-3 * d(VEL + 2, VEL + 2), "{vertical}");
    // The epoch's P_{k|k−1} is the inflated P: the smoother sees the gap as process noise.
    let c = ekf.feedback();
    let rec = ekf.close_epoch(&nav.corrected(&c));
    assert_eq!(rec.p_pred, p);
}

#[test]
fn after_a_gap_the_tilt_is_levelled_from_the_accelerometer() {
    let truth = level_north(1.5);
    let mut nav = truth;
    let mut ekf = Ekf::new(FilterConfig::default(), &run_config(), &nav).unwrap();
    run_steps(&mut ekf, &mut nav, 2.0);
    assert!(gap_step(&mut ekf, &mut nav, 10.0));
    let c = ekf.feedback();
    ekf.close_epoch(&nav.corrected(&c));
    // The coast left 2° of tilt about north (the axis: a roll error) and −1.5° about east
    // (a pitch error); the PIG moves steadily.
    let psi = Vector3::new(2f64.to_radians(), -1.5f64.to_radians(), 0.0);
    nav.c_bn = pignav_core::attitude::dcm_from_rotation_vector(&psi) * truth.c_bn;
    let g = earth::gravity_ned(nav.lat_rad, nav.h_m);
    let w = earth::earth_rate_ned(nav.lat_rad) * 2.0
        + earth::transport_rate_ned(nav.lat_rad, nav.h_m, &nav.v_ned_mps);
    let f_true_b = truth.c_bn.tr_mul(&(-g + w.cross(&nav.v_ned_mps)));
    let mut due = false;
    while !due {
        nav.t_s += 0.01;
        let inc = ImuIncrement {
            t_s: nav.t_s,
            dt_s: 0.01,
            dtheta_rad: Vector3::zeros(),
            dv_mps: f_true_b * 0.01,
        };
        due = ekf.predict(&nav, &inc);
    }
    let rep = ekf.update_level(&nav);
    assert_eq!((rep.rows_used, ekf.stats().level.accepted), (1, 1));
    let x = ekf.error_state();
    // About the axis (north) the tilt is the roll's, 20° σ against a measurement good to
    // 0.2 m/s² / g = 1.2°: x̂ takes nearly all of it.
    assert!(
        (x[ATT] - psi[0]).abs() < 0.02 * psi[0].abs(),
        "{} vs {}",
        x[ATT],
        psi[0]
    );
    // Across it (east) the tilt looks like the PIG's acceleration along its axis: left to
    // the odometer, not guessed from the accelerometer.
    assert!(
        x[ATT + 1].abs() < 0.01 * psi[1].abs(),
        "{} vs {}",
        x[ATT + 1],
        psi[1]
    );
    // The NHC waits for the window to close (the odometer fixes the speed first).
    assert_eq!(ekf.update_nhc(&nav).rows_used, 0);
}

#[test]
fn a_stream_without_gaps_gives_the_same_bits_whatever_the_gap_threshold() {
    let run = |periods: f64| {
        let cfg = FilterConfig {
            imu_gap_periods: periods,
            ..FilterConfig::default()
        };
        let mut nav = moving_state();
        let mut ekf = Ekf::new(cfg, &run_config(), &nav).unwrap();
        let mut recs = Vec::new();
        for k in 0..800 {
            // 400 Hz with one 9-interval hole (below the default threshold of 10).
            let dt = if k == 300 { 9.0 * 0.0025 } else { 0.0025 };
            nav.t_s += dt;
            if ekf.predict(&nav, &increment(nav.t_s, dt)) {
                ekf.update_nhc(&nav);
                let c = ekf.feedback();
                recs.push(ekf.close_epoch(&nav.corrected(&c)));
            }
        }
        assert_eq!(ekf.stats().imu_gaps, 0);
        recs
    };
    let (a, b) = (run(10.0), run(f64::INFINITY));
    assert_eq!(a.len(), b.len());
    for (x, y) in a.iter().zip(&b) {
        assert_eq!(x.p_post, y.p_post);
        assert_eq!(x.correction, y.correction);
    }
}

#[test]
fn freeze_thaw_inside_a_gap_s_levelling_window_is_bit_identical() {
    let cfg = FilterConfig {
        imu_gap_periods: 20.0,
        ..FilterConfig::default()
    };
    let mut nav = level_north(1.5);
    let mut a = Ekf::new(cfg, &run_config(), &nav).unwrap();
    run_steps(&mut a, &mut nav, 1.0);
    assert!(gap_step(&mut a, &mut nav, 5.0));
    let c = a.feedback();
    a.close_epoch(&nav.corrected(&c));
    let json = serde_json::to_string(&a.freeze()).unwrap();
    let mut b = Ekf::thaw(serde_json::from_str(&json).unwrap()).unwrap();
    assert_eq!(b.config().imu_gap_periods, 20.0);
    let mut nav_b = nav;
    for k in 0..300 {
        // A 15-interval hole: data under a threshold of 20, for both.
        let dt = if k == 150 { 0.15 } else { 0.01 };
        for (ekf, nav) in [(&mut a, &mut nav), (&mut b, &mut nav_b)] {
            nav.t_s += dt;
            let inc = ImuIncrement {
                t_s: nav.t_s,
                dt_s: dt,
                dtheta_rad: Vector3::zeros(),
                dv_mps: nav.c_bn.tr_mul(&Vector3::new(0.02, 0.0, -9.8)) * dt,
            };
            if ekf.predict(nav, &inc) {
                ekf.update_level(nav);
                ekf.update_nhc(nav);
                let c = ekf.feedback();
                *nav = nav.corrected(&c);
                ekf.close_epoch(nav);
            }
        }
        assert_eq!(a.covariance(), b.covariance());
        assert_eq!(a.error_state(), b.error_state());
    }
    assert_eq!(a.stats(), b.stats());
    assert_eq!((a.stats().imu_gaps, a.stats().level.accepted), (1, 10));
}
