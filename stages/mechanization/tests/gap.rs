//! IMU gaps: an increment much longer than the stream's interval is coasted, not integrated.

mod common;

use common::{attitude_error_rad, nav_bits, position_error_m, Generator, Turn};
use nalgebra::Vector3;
use pignav_core::imu::ImuIncrement;
use pignav_mechanization::{Strapdown, StrapdownConfig, StrapdownSnapshot};

const DT_S: f64 = 0.0025;

/// A PIG in a straight pipe at 2 m/s heading 30°, rolling at 15 °/s: the motion the
/// coast assumes, so coasting must reproduce it to the model's rounding.
fn straight_rolling() -> Generator<Turn> {
    let m = Turn {
        speed_mps: 2.0,
        heading0_rad: 30f64.to_radians(),
        heading_rate_rad_s: 0.0,
        roll_rate_rad_s: 15f64.to_radians(),
        ramp_s: 0.0,
    };
    Generator::new(m, 45f64.to_radians(), 0.5, 80.0)
}

/// Runs `n` good increments, then drops `gap_s` of samples the way an acquisition box
/// does in the increments form: the row after the hole carries one interval's Δθ, Δv
/// but ends `gap_s` later, so its dt spans the gap.
fn run_with_gap(cfg: StrapdownConfig, n: usize, gap_s: f64) -> (Strapdown, Generator<Turn>) {
    let mut g = straight_rolling();
    let mut sd = Strapdown::new(g.truth(), cfg);
    for _ in 0..n {
        sd.step(&g.next(DT_S));
    }
    let t_before = sd.state().t_s;
    let steps = (gap_s / DT_S).round() as usize;
    let mut last = g.next(DT_S);
    for _ in 1..steps {
        last = g.next(DT_S);
    }
    sd.step(&ImuIncrement {
        dt_s: last.t_s - t_before,
        ..last
    });
    (sd, g)
}

#[test]
fn a_ten_second_gap_is_coasted_on_the_straight_rolling_motion() {
    let (sd, g) = run_with_gap(StrapdownConfig::default(), 400, 10.0);
    let truth = g.truth();
    let s = sd.state();
    assert_eq!(sd.stats().coasted_gaps, 1);
    assert_eq!(sd.stats().accepted, 400);
    assert_eq!(s.t_s, truth.t_s);
    assert_eq!(sd.nominal_dt_s(), Some(DT_S));
    // Velocity held: the truth's is constant in NED, so only the pre-gap integration error
    // (µm/s) remains.
    let dv = (s.v_ned_mps - truth.v_ned_mps).norm();
    assert!(dv < 1e-5, "velocity error {dv} m/s");
    // 20 m at constant NED velocity: the coast's trapezoid is the truth's rhumb line.
    let (eh, ev) = position_error_m(s, &truth);
    assert!(eh < 1e-4 && ev < 1e-4, "position error {eh} / {ev} m");
    // 150° of roll advanced at the last roll rate; the axis kept its direction.
    let ea = attitude_error_rad(&s.c_bn, &truth.c_bn);
    assert!(ea < 1e-6, "attitude error {ea} rad");
    // The recorded increment is the coasted motion's: f^n = C f^b is −g plus Coriolis.
    let inc = sd.last_compensated().unwrap();
    assert_eq!(inc.t_s, s.t_s);
    assert!((inc.dt_s - 10.0).abs() < 1e-9, "{}", inc.dt_s);
    let f_n = s.c_bn * inc.specific_force_mps2();
    assert!((f_n.z + 9.806).abs() < 0.01 && f_n.xy().norm() < 1e-3, "{f_n}");
}

#[test]
fn integrating_the_gap_as_data_free_falls() {
    // What the mechanization did before coasting (and still does with an infinite threshold):
    // gravity acts for 10 s against one interval's specific force.
    let cfg = StrapdownConfig {
        imu_gap_periods: f64::INFINITY,
        ..Default::default()
    };
    let (sd, g) = run_with_gap(cfg, 400, 10.0);
    let dv = sd.state().v_ned_mps - g.truth().v_ned_mps;
    assert!(dv.z > 90.0, "{dv}");
    assert_eq!(sd.stats().coasted_gaps, 0);
}

#[test]
fn navigation_resumes_after_a_gap() {
    let (mut sd, mut g) = run_with_gap(StrapdownConfig::default(), 400, 1.0);
    for _ in 0..4000 {
        sd.step(&g.next(DT_S));
    }
    let truth = g.truth();
    let (eh, ev) = position_error_m(sd.state(), &truth);
    // 10 s of error-free data after the gap: the first increment has no coning history
    // (a one-time 1e-9 rad error), nothing grows.
    assert!(eh < 1e-4 && ev < 1e-4, "{eh} {ev}");
    assert!(attitude_error_rad(&sd.state().c_bn, &truth.c_bn) < 1e-6);
    assert_eq!(sd.stats().coasted_gaps, 1);
    assert_eq!(sd.stats().accepted, 4400);
}

#[test]
fn increments_up_to_the_threshold_are_data_bit_for_bit() {
    // Two dropped samples (a 3-interval increment) and an increment of exactly 10
    // intervals are integrated exactly as with coasting off.
    let mut g = straight_rolling();
    let incs: Vec<ImuIncrement> = (0..600).map(|_| g.next(DT_S)).collect();
    let stream: Vec<ImuIncrement> = incs
        .iter()
        .enumerate()
        .filter(|(i, _)| !matches!(i, 101 | 102 | 301..=309))
        .map(|(i, inc)| {
            let dt_s = match i {
                103 => 3.0 * DT_S,
                310 => 10.0 * DT_S,
                _ => inc.dt_s,
            };
            ImuIncrement { dt_s, ..*inc }
        })
        .collect();
    let mut a = Strapdown::new(straight_rolling().truth(), StrapdownConfig::default());
    let mut b = Strapdown::new(
        straight_rolling().truth(),
        StrapdownConfig {
            imu_gap_periods: f64::INFINITY,
            ..Default::default()
        },
    );
    for inc in &stream {
        assert_eq!(nav_bits(a.step(inc)), nav_bits(b.step(inc)));
    }
    assert_eq!(a.stats().coasted_gaps, 0);
    assert_eq!(a.stats().accepted, stream.len() as u64);
}

#[test]
fn a_thawed_mechanization_knows_the_nominal_interval() {
    let mut g = straight_rolling();
    let mut sd = Strapdown::new(g.truth(), StrapdownConfig::default());
    for _ in 0..20 {
        sd.step(&g.next(DT_S));
    }
    let json = serde_json::to_string(&sd.freeze()).unwrap();
    let back: StrapdownSnapshot = serde_json::from_str(&json).unwrap();
    let mut thawed = Strapdown::thaw(&back);
    let gap = ImuIncrement {
        dt_s: 0.5,
        t_s: sd.state().t_s + 0.5,
        dtheta_rad: Vector3::zeros(),
        dv_mps: Vector3::zeros(),
    };
    assert_eq!(nav_bits(sd.step(&gap)), nav_bits(thawed.step(&gap)));
    assert_eq!(thawed.stats().coasted_gaps, 1);
    assert_eq!(sd.stats(), thawed.stats());
}

/// The coasted state of `sd` with its roll and pitch off by `d_roll` and `d_pitch` (rad):
/// what a drifting roll rate and a pipe bend inside the gap leave.
fn tilted(sd: &Strapdown, d_roll: f64, d_pitch: f64) -> Strapdown {
    let (r, p, h) = sd.state().euler_rad();
    let c = pignav_core::attitude::dcm_from_euler(r + d_roll, p + d_pitch, h);
    let mut snap = sd.freeze();
    snap.c_bn_rows = [0, 1, 2].map(|i| [c[(i, 0)], c[(i, 1)], c[(i, 2)]]);
    Strapdown::thaw(&snap)
}

#[test]
fn the_first_quiet_increment_after_a_short_gap_levels_the_roll() {
    let (sd, mut g) = run_with_gap(StrapdownConfig::default(), 400, 1.0);
    // 8° of roll and 2° of pitch off, as a 10 s coast through a bend leaves them.
    let mut sd = tilted(&sd, 8f64.to_radians(), 2f64.to_radians());
    // A weld jolt (|f| 2 m/s² above gravity's) is no level reference: skipped.
    let next = g.next(DT_S);
    let jolt = ImuIncrement {
        dv_mps: next.dv_mps * 1.2,
        ..next
    };
    sd.step(&jolt);
    assert_eq!(sd.stats().relevelled_gaps, 0);
    sd.step(&g.next(DT_S));
    assert_eq!(sd.stats().relevelled_gaps, 1);
    let truth = g.truth();
    let (r, p, h) = sd.state().euler_rad();
    let (rt, pt, ht) = truth.euler_rad();
    // Roll from gravity, exact to the model's rounding (error-free increments; the 2°
    // pitch error moves gravity's (y, z) parts by cos 2° only, not their angle).
    assert!(
        pignav_core::attitude::wrap_pi(r - rt).abs() < 1e-6,
        "roll {r} vs {rt}"
    );
    // Pitch and heading stay the coast's: the filter sorts a bend from a speed change.
    assert!((p - pt - 2f64.to_radians()).abs() < 1e-4, "pitch {p} vs {pt}");
    assert!((h - ht).abs() < 1e-4, "heading {h} vs {ht}");
}

#[test]
fn no_levelling_outside_the_window_after_a_gap() {
    // 0.1 s of jolts after the gap: the window closes and the coasted roll stays.
    let (sd, mut g) = run_with_gap(StrapdownConfig::default(), 400, 1.0);
    let mut sd = tilted(&sd, 0.05, 0.0);
    for _ in 0..41 {
        let inc = g.next(DT_S);
        sd.step(&ImuIncrement {
            dv_mps: inc.dv_mps * 1.2,
            ..inc
        });
    }
    sd.step(&g.next(DT_S));
    assert_eq!(sd.stats().relevelled_gaps, 0);
    assert_eq!(sd.stats().coasted_gaps, 1);
}

#[test]
fn after_a_long_gap_the_pitch_is_levelled_too_and_the_velocity_turns_with_it() {
    let (sd, mut g) = run_with_gap(StrapdownConfig::default(), 400, 3.0);
    // The coast held the axis through a 2° bend: attitude and velocity both 2° off in pitch.
    let (r, p, h) = sd.state().euler_rad();
    let c = pignav_core::attitude::dcm_from_euler(r + 0.1, p + 2f64.to_radians(), h);
    let turn = c * sd.state().c_bn.transpose();
    let mut snap = sd.freeze();
    snap.c_bn_rows = [0, 1, 2].map(|i| [c[(i, 0)], c[(i, 1)], c[(i, 2)]]);
    snap.v_ned_mps = (turn * sd.state().v_ned_mps).into();
    let mut sd = Strapdown::thaw(&snap);
    sd.step(&g.next(DT_S));
    assert_eq!(sd.stats().relevelled_gaps, 1);
    let truth = g.truth();
    let (r, p, h) = sd.state().euler_rad();
    let (rt, pt, ht) = truth.euler_rad();
    // Gravity's direction in the body, hence roll and pitch, exact to rounding; the
    // smallest rotation doing it leaves a heading error of the order of the product of
    // the two tilts (0.1 · 0.035 rad).
    assert!(
        pignav_core::attitude::wrap_pi(r - rt).abs() < 1e-6,
        "roll {r} vs {rt}"
    );
    assert!((p - pt).abs() < 1e-6, "pitch {p} vs {pt}");
    assert!((h - ht).abs() < 0.1 * 0.035, "heading {h} vs {ht}");
    // The velocity turned back with the axis: 2° of 2 m/s was 0.07 m/s.
    let dv = (sd.state().v_ned_mps - truth.v_ned_mps).norm();
    assert!(dv < 0.01, "velocity error {dv} m/s");
}

#[test]
fn a_turn_goes_on_decaying_through_a_gap_and_the_velocity_turns_with_the_axis() {
    // A level turn at 0.5 rad/s and 2 m/s; 0.2 s of samples missing.
    let m = Turn {
        speed_mps: 2.0,
        heading0_rad: 0.0,
        heading_rate_rad_s: 0.5,
        roll_rate_rad_s: 0.0,
        ramp_s: 0.0,
    };
    let mut g = Generator::new(m, 45f64.to_radians(), 0.5, 80.0);
    let mut sd = Strapdown::new(g.truth(), StrapdownConfig::default());
    for _ in 0..400 {
        sd.step(&g.next(DT_S));
    }
    let (t_before, h_before) = (sd.state().t_s, sd.state().euler_rad().2);
    let mut last = g.next(DT_S);
    for _ in 1..80 {
        last = g.next(DT_S);
    }
    let gap_s = last.t_s - t_before;
    sd.step(&ImuIncrement { dt_s: gap_s, ..last });
    assert_eq!(sd.stats().coasted_gaps, 1);
    // Turned by ω τ (1 − e^{−T/τ}) (τ = TURN_DECAY_S = 1 s): 0.0906 of the true 0.1 rad.
    let tau = pignav_mechanization::TURN_DECAY_S;
    let want = 0.5 * tau * (1.0 - (-gap_s / tau).exp());
    let (_, _, h) = sd.state().euler_rad();
    assert!(
        ((h - h_before) - want).abs() < 1e-4,
        "turned {} want {want}",
        h - h_before
    );
    // The velocity along the new axis: no sideslip for the NHC to refuse.
    let v = sd.state().v_ned_mps;
    let v_heading = v.y.atan2(v.x);
    assert!(
        (v_heading - h).abs() < 1e-6,
        "velocity heading {v_heading} vs {h}"
    );
    assert!((v.norm() - 2.0).abs() < 1e-6);
}

#[test]
fn a_gap_right_at_the_start_is_known_by_the_launcher_s_interval() {
    // The strapdown starts where the levelling ends; a gap across that boundary is its
    // first step, before a fresh gap rule has seen an interval.
    let gap = |sd: &mut Strapdown, g: &mut Generator<Turn>| {
        let t0 = sd.state().t_s;
        let mut last = g.next(DT_S);
        for _ in 1..400 {
            last = g.next(DT_S);
        }
        sd.step(&ImuIncrement {
            dt_s: last.t_s - t0,
            ..last
        });
    };
    let mut launcher = pignav_mechanization::StaticAlignment::new();
    let (mut g, mut g_fresh) = (straight_rolling(), straight_rolling());
    for _ in 0..100 {
        launcher.push(&g.next(DT_S));
        g_fresh.next(DT_S);
    }
    let mut fresh = Strapdown::new(g.truth(), StrapdownConfig::default());
    let mut seeded = fresh.clone();
    seeded.continue_gap_detector(launcher.gap_detector().clone());
    gap(&mut fresh, &mut g_fresh);
    gap(&mut seeded, &mut g);
    assert_eq!((seeded.stats().coasted_gaps, fresh.stats().coasted_gaps), (1, 0));
    let truth = g.truth();
    let (eh, ev) = position_error_m(seeded.state(), &truth);
    assert!(eh < 1e-3 && ev < 1e-3, "coasted: {eh} / {ev} m");
    // Integrated as data, gravity acted alone for the second.
    let (_, ev_fresh) = position_error_m(fresh.state(), &truth);
    assert!(ev_fresh > 1.0, "{ev_fresh} m");
}
