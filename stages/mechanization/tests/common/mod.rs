//! Analytic trajectory generators for the mechanization tests: error-free increments
//! from the same WGS84 model the mechanization uses (pignav_core::earth).
#![allow(dead_code)]

use nalgebra::{Matrix3, SVector, Vector3};
use pignav_core::attitude::{dcm_from_euler, rotation_vector_from_dcm};
use pignav_core::earth::{
    earth_rate_ned, geodetic_rates, gravity_ned, meridian_radius_m, transport_rate_ned, transverse_radius_m,
};
use pignav_core::imu::ImuIncrement;
use pignav_mechanization::NavState;

/// A trajectory given by its attitude (z-y-x Euler angles) and NED velocity, both with
/// analytic time derivatives.
pub trait Motion {
    /// (roll, pitch, heading) and their time derivatives at `t_s`.
    fn euler(&self, t_s: f64) -> (Vector3<f64>, Vector3<f64>);
    /// v^n and dv^n/dt at `t_s`.
    fn velocity(&self, t_s: f64) -> (Vector3<f64>, Vector3<f64>);
}

/// Level turn at constant speed (0 heading rate: straight line), optionally rolling about
/// the body x axis. Heading and roll rates ramp up from zero over `ramp_s` with a smooth
/// (C¹) easement, as a pipeline bend does; `ramp_s = 0` starts them abruptly.
pub struct Turn {
    pub speed_mps: f64,
    pub heading0_rad: f64,
    pub heading_rate_rad_s: f64,
    pub roll_rate_rad_s: f64,
    pub ramp_s: f64,
}

impl Turn {
    /// (∫ ramp, ramp) at t: ramp(t) = 3u² − 2u³, u = t / ramp_s, 1 after the easement.
    fn ramp(&self, t: f64) -> (f64, f64) {
        if t >= self.ramp_s {
            (t - 0.5 * self.ramp_s, 1.0)
        } else {
            let u = t / self.ramp_s;
            (
                self.ramp_s * (u * u * u - 0.5 * u * u * u * u),
                u * u * (3.0 - 2.0 * u),
            )
        }
    }
}

impl Motion for Turn {
    fn euler(&self, t: f64) -> (Vector3<f64>, Vector3<f64>) {
        let (int, r) = self.ramp(t);
        (
            Vector3::new(
                self.roll_rate_rad_s * int,
                0.0,
                self.heading0_rad + self.heading_rate_rad_s * int,
            ),
            Vector3::new(self.roll_rate_rad_s * r, 0.0, self.heading_rate_rad_s * r),
        )
    }
    fn velocity(&self, t: f64) -> (Vector3<f64>, Vector3<f64>) {
        let (e, de) = self.euler(t);
        let (s, c) = e.z.sin_cos();
        let v = self.speed_mps;
        (
            Vector3::new(v * c, v * s, 0.0),
            Vector3::new(-v * s, v * c, 0.0) * de.z,
        )
    }
}

/// Body rate relative to NED from z-y-x Euler angles and their rates.
pub fn omega_nb_b(e: &Vector3<f64>, de: &Vector3<f64>) -> Vector3<f64> {
    let (sf, cf) = e.x.sin_cos();
    let (st, ct) = e.y.sin_cos();
    Vector3::new(
        de.x - de.z * st,
        de.y * cf + de.z * sf * ct,
        -de.y * sf + de.z * cf * ct,
    )
}

/// Integrates a [`Motion`] from a geodetic start, yielding exact increments (RK4 on
/// position and on ∫ω dt, ∫f dt with `substeps` per interval) and the truth.
pub struct Generator<M: Motion> {
    pub motion: M,
    pub t_s: f64,
    pub lat_rad: f64,
    pub lon_rad: f64,
    pub h_m: f64,
    pub substeps: usize,
}

type Y = SVector<f64, 9>;

impl<M: Motion> Generator<M> {
    pub fn new(motion: M, lat_rad: f64, lon_rad: f64, h_m: f64) -> Self {
        Self {
            motion,
            t_s: 0.0,
            lat_rad,
            lon_rad,
            h_m,
            substeps: 2,
        }
    }

    /// ω_ib^b and f_ib^b at t for the geodetic position (lat, h) (Groves eq. 5.46 rearranged).
    pub fn rates(&self, t: f64, lat: f64, h: f64) -> (Vector3<f64>, Vector3<f64>, Vector3<f64>) {
        let (e, de) = self.motion.euler(t);
        let (v, dv) = self.motion.velocity(t);
        let c_nb = dcm_from_euler(e.x, e.y, e.z).transpose();
        let w_ie = earth_rate_ned(lat);
        let w_en = transport_rate_ned(lat, h, &v);
        let w_ib = c_nb * (w_ie + w_en) + omega_nb_b(&e, &de);
        let f_n = dv - gravity_ned(lat, h) + (w_ie * 2.0 + w_en).cross(&v);
        (geodetic_rates(lat, h, &v), w_ib, c_nb * f_n)
    }

    fn deriv(&self, t: f64, y: &Y) -> Y {
        let (p, w, f) = self.rates(t, y[0], y[2]);
        Y::from_column_slice(&[p.x, p.y, p.z, w.x, w.y, w.z, f.x, f.y, f.z])
    }

    /// The exact increment over (t, t + dt]; advances the truth.
    pub fn next(&mut self, dt_s: f64) -> ImuIncrement {
        let mut y = Y::zeros();
        y[0] = self.lat_rad;
        y[1] = self.lon_rad;
        y[2] = self.h_m;
        // Substep times from the two exact interval ends, so consecutive increments
        // tile the time axis without float gaps.
        let (t0, t1) = (self.t_s, self.t_s + dt_s);
        let m = self.substeps as f64;
        let at = |j: usize| t0 + (t1 - t0) * (j as f64 / m);
        for j in 0..self.substeps {
            let (ta, tb) = (at(j), at(j + 1));
            let h = tb - ta;
            let k1 = self.deriv(ta, &y);
            let k2 = self.deriv(ta + 0.5 * h, &(y + k1 * (0.5 * h)));
            let k3 = self.deriv(ta + 0.5 * h, &(y + k2 * (0.5 * h)));
            let k4 = self.deriv(tb, &(y + k3 * h));
            y += (k1 + k2 * 2.0 + k3 * 2.0 + k4) * (h / 6.0);
        }
        self.t_s = t1;
        self.lat_rad = y[0];
        self.lon_rad = y[1];
        self.h_m = y[2];
        ImuIncrement {
            t_s: self.t_s,
            dt_s,
            dtheta_rad: Vector3::new(y[3], y[4], y[5]),
            dv_mps: Vector3::new(y[6], y[7], y[8]),
        }
    }

    pub fn truth(&self) -> NavState {
        let (e, _) = self.motion.euler(self.t_s);
        NavState {
            t_s: self.t_s,
            lat_rad: self.lat_rad,
            lon_rad: self.lon_rad,
            h_m: self.h_m,
            v_ned_mps: self.motion.velocity(self.t_s).0,
            c_bn: dcm_from_euler(e.x, e.y, e.z),
        }
    }
}

/// (horizontal, vertical) position error (m) of `est` against `truth`.
pub fn position_error_m(est: &NavState, truth: &NavState) -> (f64, f64) {
    let n = (est.lat_rad - truth.lat_rad) * (meridian_radius_m(truth.lat_rad) + truth.h_m);
    let e = (est.lon_rad - truth.lon_rad)
        * (transverse_radius_m(truth.lat_rad) + truth.h_m)
        * truth.lat_rad.cos();
    (n.hypot(e), (est.h_m - truth.h_m).abs())
}

/// Angle (rad) of the rotation between two attitude matrices.
pub fn attitude_error_rad(a: &Matrix3<f64>, b: &Matrix3<f64>) -> f64 {
    rotation_vector_from_dcm(&(a * b.transpose())).norm()
}

/// Repeated bends while rolling: the heading rate eases up from zero to `peak_rad_s` over
/// `ease_s` (smoothstep), holds for `hold_s`, eases back down, and stays zero for the rest
/// of each `period_s`; the body rolls at `roll_rate_rad_s` throughout.
pub struct Bends {
    pub speed_mps: f64,
    pub roll_rate_rad_s: f64,
    pub peak_rad_s: f64,
    pub ease_s: f64,
    pub hold_s: f64,
    pub period_s: f64,
}

impl Bends {
    /// (∫ profile, profile) within one period at local time τ.
    fn profile(&self, tau: f64) -> (f64, f64) {
        let e = self.ease_s;
        let up = |u: f64| (e * (u * u * u - 0.5 * u * u * u * u), u * u * (3.0 - 2.0 * u));
        let full = 0.5 * e; // ∫ of one easement
        if tau < e {
            up(tau / e)
        } else if tau < e + self.hold_s {
            (full + (tau - e), 1.0)
        } else if tau < 2.0 * e + self.hold_s {
            let (i, p) = up(1.0 - (tau - e - self.hold_s) / e);
            (full + self.hold_s + (full - i), p)
        } else {
            (2.0 * full + self.hold_s, 0.0)
        }
    }
}

impl Motion for Bends {
    fn euler(&self, t: f64) -> (Vector3<f64>, Vector3<f64>) {
        let k = (t / self.period_s).floor();
        let (i, p) = self.profile(t - k * self.period_s);
        let per_bend = self.ease_s + self.hold_s;
        let psi = self.peak_rad_s * (k * per_bend + i);
        (
            Vector3::new(self.roll_rate_rad_s * t, 0.0, psi),
            Vector3::new(self.roll_rate_rad_s, 0.0, self.peak_rad_s * p),
        )
    }
    fn velocity(&self, t: f64) -> (Vector3<f64>, Vector3<f64>) {
        let (e, de) = self.euler(t);
        let (s, c) = e.z.sin_cos();
        let v = self.speed_mps;
        (
            Vector3::new(v * c, v * s, 0.0),
            Vector3::new(-v * s, v * c, 0.0) * de.z,
        )
    }
}

/// Every number of a nav state as bits, for bit-identity checks.
pub fn nav_bits(s: &NavState) -> Vec<u64> {
    let mut v = vec![
        s.t_s.to_bits(),
        s.lat_rad.to_bits(),
        s.lon_rad.to_bits(),
        s.h_m.to_bits(),
    ];
    v.extend(s.v_ned_mps.iter().map(|x| x.to_bits()));
    v.extend(s.c_bn.iter().map(|x| x.to_bits()));
    v
}
