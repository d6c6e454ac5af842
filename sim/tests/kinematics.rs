//! The simulator checked against itself, independently of any mechanization.

use nalgebra::{Matrix3, Vector3};
use pignav_core::earth;
use pignav_sim::{load_scenario, Scenario, Trajectory};

/// A 3-minute pipeline with bends, welds, roll and speed changes.
fn short_pipeline() -> Scenario {
    let mut s = load_scenario("pipeline-short").unwrap();
    s.start.static_s = 5.0;
    s.start.end_static_s = 2.0;
    let m = s.motion.as_mut().unwrap();
    m.duration_s = 180.0;
    m.cruise_min_s = 10.0;
    m.cruise_max_s = 30.0;
    let p = s.pipe.as_mut().unwrap();
    p.field_bends_per_km = 15.0;
    p.factory_bends_per_km = 10.0;
    s
}

fn vee(m: &Matrix3<f64>) -> Vector3<f64> {
    Vector3::new(
        m[(2, 1)] - m[(1, 2)],
        m[(0, 2)] - m[(2, 0)],
        m[(1, 0)] - m[(0, 1)],
    ) * 0.5
}

/// C_n^e (Groves 2013 eq. 2.150, transposed).
fn c_ne(lat: f64, lon: f64) -> Matrix3<f64> {
    let (sl, cl) = lat.sin_cos();
    let (so, co) = lon.sin_cos();
    Matrix3::new(-sl * co, -sl * so, cl, -so, co, 0.0, -cl * co, -cl * so, -sl).transpose()
}

/// Times spread over the run, including inside every bend and weld of the plan.
fn probe_times(tr: &Trajectory) -> Vec<f64> {
    let mut t: Vec<f64> = tr
        .plan()
        .junctions
        .iter()
        .flat_map(|j| [0.3, 0.5, 0.77].map(|f| j.t_start_s + f * (j.t_end_s - j.t_start_s)))
        .collect();
    t.extend((1..40).map(|k| k as f64 * tr.duration_s() / 40.0));
    t
}

#[test]
fn velocity_integral_reproduces_position() {
    let sc = short_pipeline();
    let tr = Trajectory::new(&sc);
    let mut cur = tr.cursor();
    // Simpson on a 0.1 ms grid of the geodetic rates of the analytic velocity (Groves eq. 5.56).
    let (t0, t1) = (0.0, tr.duration_s().floor());
    let n = ((t1 - t0) / 1e-4) as usize & !1;
    let h = (t1 - t0) / n as f64;
    let mut sum = Vector3::zeros();
    for i in 0..=n {
        let st = cur.state_at(t0 + i as f64 * h);
        let w = if i == 0 || i == n {
            1.0
        } else if i % 2 == 1 {
            4.0
        } else {
            2.0
        };
        sum += earth::geodetic_rates(st.lat_rad, st.h_m, &st.v_ned) * w;
    }
    let d = sum * (h / 3.0);
    let (a, b) = (tr.state_at(t0), tr.state_at(t1));
    let rm = earth::meridian_radius_m(a.lat_rad);
    let rn = earth::transverse_radius_m(a.lat_rad) * a.lat_rad.cos();
    let err_n = (b.lat_rad - a.lat_rad - d.x) * rm;
    let err_e = (b.lon_rad - a.lon_rad - d.y) * rn;
    let err_d = b.h_m - a.h_m - d.z;
    assert!(b.s_m > 200.0, "moved only {} m", b.s_m);
    eprintln!(
        "position vs ∫v over {:.1} m: N {err_n:e} E {err_e:e} D {err_d:e} m",
        b.s_m
    );
    for e in [err_n, err_e, err_d] {
        assert!(
            e.abs() < 2e-8,
            "position vs ∫v: {err_n:e} {err_e:e} {err_d:e} m over {} m",
            b.s_m
        );
    }
}

#[test]
fn increments_match_brute_force_integration() {
    let sc = short_pipeline();
    let tr = Trajectory::new(&sc);
    let dt = tr.imu_dt_s();
    let incs: Vec<_> = tr.increments().collect();
    assert_eq!(incs.len(), tr.imu_intervals());
    let mut cur = tr.cursor();
    let mut worst = (0.0f64, 0.0f64);
    for t in probe_times(&tr) {
        let k = ((t / dt).ceil() as usize).clamp(1, incs.len());
        let inc = &incs[k - 1];
        let a = inc.t_s - inc.dt_s;
        // 1000 Simpson sub-steps over the interval.
        let n = 1000;
        let h = inc.dt_s / n as f64;
        let (mut th, mut dv) = (Vector3::zeros(), Vector3::zeros());
        for i in 0..=n {
            let st = cur.state_at(a + i as f64 * h);
            let w = if i == 0 || i == n {
                1.0
            } else if i % 2 == 1 {
                4.0
            } else {
                2.0
            };
            th += st.omega_ib_b * (w * h / 3.0);
            dv += st.f_ib_b * (w * h / 3.0);
        }
        worst.0 = worst.0.max((th - inc.dtheta_rad).norm());
        worst.1 = worst.1.max((dv - inc.dv_mps).norm());
        // Random access agrees with the streamed increments bit for bit.
        assert_eq!(tr.integrate(a, inc.t_s), (inc.dtheta_rad, inc.dv_mps));
    }
    eprintln!(
        "increments vs 1000-step Simpson: worst |Δθ| {:e} rad, |Δv| {:e} m/s",
        worst.0, worst.1
    );
    assert!(worst.0 < 1e-12 && worst.1 < 1e-12, "worst |Δθ|, |Δv| = {worst:?}");
}

#[test]
fn body_rate_matches_attitude_derivative() {
    let sc = short_pipeline();
    let tr = Trajectory::new(&sc);
    let h = 1e-5;
    for t in probe_times(&tr) {
        let (m, st, p) = (tr.state_at(t - h), tr.state_at(t), tr.state_at(t + h));
        // Ċ_b^n = C_b^n [ω_nb^b ×]: the NED frame's own rotation is in ω_en, not here.
        let w_nb = vee(&(st.c_bn.transpose() * (p.c_bn - m.c_bn) / (2.0 * h)));
        assert!(
            (w_nb - st.omega_nb_b).norm() < 1e-6,
            "t={t}: {w_nb:?} vs {:?}",
            st.omega_nb_b
        );
        // Independent of the NED algebra: C_b^e = C_n^e C_b^n differentiated in ECEF,
        // ω_ib^b = ω_eb^b + C_e^b ω_ie^e.
        let cbe = |s: &pignav_sim::TrueState| c_ne(s.lat_rad, s.lon_rad) * s.c_bn;
        let c = cbe(&st);
        let w_eb = vee(&(c.transpose() * (cbe(&p) - cbe(&m)) / (2.0 * h)));
        let w_ib = w_eb + c.transpose() * Vector3::new(0.0, 0.0, earth::OMEGA_IE);
        assert!(
            (w_ib - st.omega_ib_b).norm() < 1e-6,
            "t={t}: {w_ib:?} vs {:?}",
            st.omega_ib_b
        );
    }
}

#[test]
fn specific_force_matches_velocity_derivative() {
    let sc = short_pipeline();
    let tr = Trajectory::new(&sc);
    for t in probe_times(&tr) {
        let h = 1e-5;
        let (m, st, p) = (tr.state_at(t - h), tr.state_at(t), tr.state_at(t + h));
        let a_num = (p.v_ned - m.v_ned) / (2.0 * h);
        assert!(
            (a_num - st.a_ned).norm() < 1e-5 * (1.0 + st.a_ned.norm()),
            "t={t}"
        );
        let w_ie = earth::earth_rate_ned(st.lat_rad);
        let w_en = earth::transport_rate_ned(st.lat_rad, st.h_m, &st.v_ned);
        let f_n = a_num + (w_ie * 2.0 + w_en).cross(&st.v_ned) - earth::gravity_ned(st.lat_rad, st.h_m);
        assert!(
            (st.c_bn * st.f_ib_b - f_n).norm() < 1e-5 * (1.0 + st.a_ned.norm()),
            "t={t}"
        );
    }
    // Independent of the NED equations: f = r̈^e + 2Ω×ṙ^e − g^e in ECEF, on a smooth
    // stretch (10 ms central differences; ECEF rounding ~1e-9 m limits this to ~1e-5 m/s²).
    let h = 0.01;
    for t in [20.0, 47.3, 90.0, 150.5] {
        let r = |t: f64| {
            let s = tr.state_at(t);
            earth::geodetic_to_ecef(s.lat_rad, s.lon_rad, s.h_m)
        };
        let st = tr.state_at(t);
        let cne = c_ne(st.lat_rad, st.lon_rad);
        let v_e = (r(t + h) - r(t - h)) / (2.0 * h);
        assert!((v_e - cne * st.v_ned).norm() < 1e-5, "t={t}");
        let acc = (r(t + h) - r(t) * 2.0 + r(t - h)) / (h * h);
        let omega = Vector3::new(0.0, 0.0, earth::OMEGA_IE);
        let f_e = acc + omega.cross(&v_e) * 2.0 - cne * earth::gravity_ned(st.lat_rad, st.h_m);
        let err = (cne * st.c_bn * st.f_ib_b - f_e).norm();
        assert!(err < 2e-4, "t={t}: ECEF specific force differs by {err} m/s²");
    }
}

#[test]
fn strapdown_attitude_from_increments_tracks_truth() {
    use pignav_core::attitude::{dcm_from_rotation_vector, orthonormalize, rotation_vector_from_dcm};
    let sc = short_pipeline();
    let tr = Trajectory::new(&sc);
    let mut c = tr.state_at(0.0).c_bn;
    let mut prev = Vector3::zeros();
    let mut cur = tr.cursor();
    let mut worst = 0.0f64;
    for inc in tr.increments() {
        // Body update with the two-sample coning term (Savage 1998), NED-frame update
        // with ω_in^n at the interval midpoint.
        let phi = inc.dtheta_rad + prev.cross(&inc.dtheta_rad) / 12.0;
        prev = inc.dtheta_rad;
        let mid = cur.state_at(inc.t_s - 0.5 * inc.dt_s);
        let w_in =
            earth::earth_rate_ned(mid.lat_rad) + earth::transport_rate_ned(mid.lat_rad, mid.h_m, &mid.v_ned);
        c = dcm_from_rotation_vector(&(-w_in * inc.dt_s)) * c * dcm_from_rotation_vector(&phi);
        c = orthonormalize(&c);
        let truth = cur.state_at(inc.t_s).c_bn;
        worst = worst.max(rotation_vector_from_dcm(&(truth.transpose() * c)).norm());
    }
    eprintln!(
        "strapdown attitude vs truth over {:.0} s: worst {worst:e} rad",
        tr.duration_s()
    );
    // An inconsistent rate (a sign, a missing frame-rate term) would drift by ≫ 1e-6 rad.
    assert!(worst < 5e-7, "attitude drift {worst} rad");
}
