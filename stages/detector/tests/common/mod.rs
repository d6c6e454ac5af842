//! Seeded synthetic PIG runs: level pipe, continuous roll, speed changes and stalls,
//! girth-weld jolts every joint length, bends with turn-rate ramps.
#![allow(dead_code)]

use nalgebra::Vector3;
use pignav_core::imu::ImuIncrement;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};
use std::f64::consts::PI;

pub const FS_HZ: f64 = 200.0;

#[derive(Debug, Clone, Copy, PartialEq)]
pub enum TruthKind {
    Weld,
    Bend,
}

#[derive(Debug, Clone, Copy)]
pub struct Truth {
    pub t_start: f64,
    pub t_end: f64,
    pub kind: TruthKind,
}

pub struct Run {
    pub imu: Vec<ImuIncrement>,
    pub odo: Vec<(f64, f64)>,
    pub truth: Vec<Truth>,
    pub stalls: Vec<(f64, f64)>,
}

pub struct Scenario {
    pub duration_s: f64,
    pub joint_length_m: f64,
    /// Weld jolt peaks (m/s²) on body x and z.
    pub jolt_x_mps2: f64,
    pub jolt_z_mps2: f64,
    pub jolt_width_s: f64,
    /// (start s, duration s, peak rate rad/s)
    pub bends: Vec<(f64, f64, f64)>,
    /// (start s, ramp s, hold s): speed → 0 and back.
    pub stalls: Vec<(f64, f64, f64)>,
    /// Vibration std at 2 m/s (m/s²), proportional to speed.
    pub vibration_mps2: f64,
    /// Gyro vibration std at 2 m/s (rad/s), proportional to speed.
    pub gyro_vibration_rad_s: f64,
    /// Length of a bend's raised-cosine ramps (s); None: a quarter of the bend, at most
    /// 0.15 s.
    pub bend_ramp_s: Option<f64>,
    /// Gyro angle random walk (°/√h).
    pub gyro_arw_deg_per_sqrt_h: f64,
}

impl Default for Scenario {
    fn default() -> Self {
        Self {
            duration_s: 150.0,
            joint_length_m: 12.2,
            jolt_x_mps2: 3.0,
            jolt_z_mps2: 4.0,
            jolt_width_s: 0.03,
            bends: vec![(20.0, 0.4, 4.0), (55.0, 1.5, 1.0), (95.0, 6.0, 0.5)],
            stalls: vec![(35.0, 1.5, 3.0), (75.0, 1.0, 5.0)],
            vibration_mps2: 0.15,
            gyro_vibration_rad_s: 0.005,
            bend_ramp_s: None,
            gyro_arw_deg_per_sqrt_h: 0.3,
        }
    }
}

/// Raised-cosine step from 0 to 1 over [0, w].
fn smoothstep(x: f64, w: f64) -> f64 {
    if x <= 0.0 {
        0.0
    } else if x >= w {
        1.0
    } else {
        0.5 * (1.0 - (PI * x / w).cos())
    }
}

fn speed_profile(sc: &Scenario, t: f64) -> f64 {
    // 3 s static in the launcher, then a cruise between 1 and 3 m/s.
    let cruise = 2.0 + (2.0 * PI * t / 47.0).sin();
    let mut v = cruise * smoothstep(t - 3.0, 2.0);
    for &(t0, ramp, hold) in &sc.stalls {
        let down = 1.0 - smoothstep(t - t0, ramp);
        let up = smoothstep(t - (t0 + ramp + hold), ramp);
        v *= down.max(up);
    }
    v
}

/// The bends' turn rate at `t` (rad/s).
pub fn turn_rate(sc: &Scenario, t: f64) -> f64 {
    sc.bends
        .iter()
        .map(|&(t0, dur, peak)| {
            let ramp = sc.bend_ramp_s.unwrap_or((0.25 * dur).min(0.15));
            peak * smoothstep(t - t0, ramp) * (1.0 - smoothstep(t - (t0 + dur - ramp), ramp))
        })
        .sum()
}

pub fn generate(sc: &Scenario, seed: u64) -> Run {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let dt = 1.0 / FS_HZ;
    let n = (sc.duration_s * FS_HZ) as usize;
    // Pass 1: kinematics and where the welds fall in time.
    let mut v = vec![0.0; n + 1];
    let mut d = vec![0.0; n + 1];
    for i in 0..=n {
        v[i] = speed_profile(sc, i as f64 * dt);
        if i > 0 {
            d[i] = d[i - 1] + 0.5 * (v[i] + v[i - 1]) * dt;
        }
    }
    let mut truth = Vec::new();
    let mut welds = Vec::new();
    let mut next = 0.5 * sc.joint_length_m;
    for i in 1..=n {
        if d[i] >= next {
            let tw = (i - 1) as f64 * dt + (next - d[i - 1]) / (d[i] - d[i - 1]) * dt;
            let in_bend = sc
                .bends
                .iter()
                .any(|&(t0, dur, _)| tw > t0 - 0.5 && tw < t0 + dur + 0.5);
            if !in_bend && tw < sc.duration_s - 1.0 {
                let sign = if rng.gen_bool(0.5) { 1.0 } else { -1.0 };
                welds.push((tw, sign));
                let h = 0.5 * sc.jolt_width_s;
                truth.push(Truth {
                    t_start: tw - h,
                    t_end: tw + h,
                    kind: TruthKind::Weld,
                });
            }
            next += sc.joint_length_m + rng.gen_range(-0.2..0.2);
        }
    }
    for &(t0, dur, _) in &sc.bends {
        truth.push(Truth {
            t_start: t0,
            t_end: t0 + dur,
            kind: TruthKind::Bend,
        });
    }
    truth.sort_by(|a, b| a.t_start.total_cmp(&b.t_start));
    // Pass 2: sensors.
    let accel_white = (0.05 / 60.0) / dt.sqrt(); // VRW 0.05 m/s/√h
    let gyro_white = (sc.gyro_arw_deg_per_sqrt_h.to_radians() / 60.0) / dt.sqrt();
    let wn = Normal::new(0.0, 1.0).unwrap();
    let phi_ar = 0.9f64;
    let ar_gain = (1.0 - phi_ar * phi_ar).sqrt();
    let mut vib = [0.0f64; 6];
    let roll_rate = 20f64.to_radians();
    let g = 9.80665;
    let mut imu = Vec::with_capacity(n);
    for i in 1..=n {
        let t = i as f64 * dt;
        for x in vib.iter_mut() {
            *x = phi_ar * *x + ar_gain * wn.sample(&mut rng);
        }
        let vib_scale = v[i] / 2.0;
        let roll = roll_rate * t;
        let r = turn_rate(sc, t);
        let mut jolt = 0.0;
        for &(tw, sign) in &welds {
            let x = t - (tw - 0.5 * sc.jolt_width_s);
            if x > 0.0 && x < sc.jolt_width_s {
                jolt += sign * (PI * x / sc.jolt_width_s).sin().powi(2);
            }
        }
        let a_long = (v[i] - v[i - 1]) / dt;
        let centripetal = v[i] * r;
        // Level pipe, z down: gravity and the bend's centripetal force, rolled into body.
        let f_y = g * roll.sin() + centripetal * roll.cos();
        let f_z = -g * roll.cos() + centripetal * roll.sin();
        let f = Vector3::new(a_long + sc.jolt_x_mps2 * jolt, f_y, f_z + sc.jolt_z_mps2 * jolt)
            + Vector3::new(vib[0], vib[1], vib[2]) * (sc.vibration_mps2 * vib_scale)
            + Vector3::from_fn(|_, _| accel_white * wn.sample(&mut rng));
        let w = Vector3::new(roll_rate, r * roll.sin(), r * roll.cos())
            + Vector3::new(vib[3], vib[4], vib[5]) * (sc.gyro_vibration_rad_s * vib_scale)
            + Vector3::from_fn(|_, _| gyro_white * wn.sample(&mut rng));
        imu.push(ImuIncrement {
            t_s: t,
            dt_s: dt,
            dtheta_rad: w * dt,
            dv_mps: f * dt,
        });
    }
    let odo_noise = Normal::new(0.0, 0.001).unwrap();
    let odo = (0..=n)
        .step_by(4)
        .map(|i| (i as f64 * dt, d[i] + odo_noise.sample(&mut rng)))
        .collect();
    let stalls = sc
        .stalls
        .iter()
        .map(|&(t0, ramp, hold)| (t0, t0 + 2.0 * ramp + hold))
        .collect();
    Run {
        imu,
        odo,
        truth,
        stalls,
    }
}

#[derive(Debug)]
pub struct Score {
    pub recall: f64,
    pub precision: f64,
    pub max_timing_err_s: f64,
    pub kind_errors: usize,
    pub n_truth: usize,
    pub n_detected: usize,
}

/// A detection matches a truth when their spans, widened by `tol_s`, overlap.
pub fn score(
    events: &[pignav_detector::JunctionEvent],
    truth: &[Truth],
    tol_s: f64,
    check_kind: bool,
) -> Score {
    use pignav_detector::JunctionKind;
    let overlaps = |e: &pignav_detector::JunctionEvent, t: &Truth| {
        e.t_start_s <= t.t_end + tol_s && e.t_end_s >= t.t_start - tol_s
    };
    let mut matched = 0;
    let mut max_err = 0.0f64;
    let mut kind_errors = 0;
    for t in truth {
        if let Some(e) = events.iter().find(|e| overlaps(e, t)) {
            matched += 1;
            max_err = max_err
                .max((e.t_start_s - t.t_start).abs())
                .max((e.t_end_s - t.t_end).abs());
            let want = match t.kind {
                TruthKind::Weld => JunctionKind::Weld,
                TruthKind::Bend => JunctionKind::Bend,
            };
            if check_kind && e.kind != want {
                kind_errors += 1;
            }
        }
    }
    let good = events
        .iter()
        .filter(|e| truth.iter().any(|t| overlaps(e, t)))
        .count();
    Score {
        recall: matched as f64 / truth.len().max(1) as f64,
        precision: good as f64 / events.len().max(1) as f64,
        max_timing_err_s: max_err,
        kind_errors,
        n_truth: truth.len(),
        n_detected: events.len(),
    }
}
