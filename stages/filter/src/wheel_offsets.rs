//! Online calibration of where the odometer wheels sit across the pipe axis.
//!
//! In a turn a wheel off the axis rolls faster or slower than the axis itself: its speed
//! is v + (ω × l)ₓ = v + ω_y l_z − ω_z l_y (l its lever arm, body FRD). The corridor
//! robot's wheels sit ±0.2 m off the axis, so in its 43 °/s corners they read ±0.15 m/s
//! apart, more than the slip threshold; a PIG's wheels ride its cups, a tight bend reads
//! tens of percent apart. run.toml cannot state lever arms (FORMATS.md), so unless
//! pignav.toml gives `[filter] wheel_lever_arms_m` the filter learns them.
//!
//! Only the wheels' spread about their mean is learnt, not where their centroid sits:
//! each wheel's residual against the INS less the mean residual of all wheels cancels the
//! INS's own speed error, which the odometer itself keeps small and so cannot be told
//! apart from a common offset. The centroid is taken on the IMU's axis, as a PIG's
//! symmetric wheels and a robot with the IMU between its wheels have it. With d_w that
//! spread, per wheel a Bayesian linear regression (Gelb 1974 §4.2, the information form)
//! d_w = k_w v − ω_z y_w + ω_y z_w + noise, with k_w a scale difference the EKF's own scale
//! states carry (kept here only so it does not leak into y, z). Straight pipe leaves the
//! prior (zero offsets, 1σ [`PRIOR_OFFSET_STD_M`]); one corner fixes them to millimetres.
//! An interval with a slipping or dead wheel is skipped whole, so a wheel that stays dead
//! stops the learning: the filter keeps what it learnt before (at worst the prior, which is
//! the filter without calibration).

use crate::state::MAX_FILTER_WHEELS;
use nalgebra::{Matrix3, Vector3};
use serde::{Deserialize, Serialize};

/// Prior 1σ of a wheel's offset across the axis (m): a vehicle's half track.
pub const PRIOR_OFFSET_STD_M: f64 = 0.3;
/// Prior 1σ of the wheels' scale difference the regression carries as a nuisance.
const PRIOR_SCALE_STD: f64 = 0.02;
/// An interval whose spread is further than this many σ from the prediction (slip, a
/// weld jolt) teaches nothing.
const GATE_SIGMAS: f64 = 5.0;

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct WheelOffsets {
    /// Per wheel, the information matrix (row-major 3×3) and vector of the regression on
    /// (k, y, z).
    info: [[f64; 9]; MAX_FILTER_WHEELS],
    info_vec: [[f64; 3]; MAX_FILTER_WHEELS],
    /// Intervals learnt from, and refused by the gate.
    pub used: u64,
    pub refused: u64,
}

impl Default for WheelOffsets {
    fn default() -> Self {
        let prior = [
            PRIOR_SCALE_STD.powi(-2),
            0.0,
            0.0,
            0.0,
            PRIOR_OFFSET_STD_M.powi(-2),
            0.0,
            0.0,
            0.0,
            PRIOR_OFFSET_STD_M.powi(-2),
        ];
        Self {
            info: [prior; MAX_FILTER_WHEELS],
            info_vec: [[0.0; 3]; MAX_FILTER_WHEELS],
            used: 0,
            refused: 0,
        }
    }
}

impl WheelOffsets {
    fn info_matrix(&self, w: usize) -> Matrix3<f64> {
        Matrix3::from_row_slice(&self.info[w])
    }

    /// Mean and covariance of (k, y, z) for wheel `w`.
    fn posterior(&self, w: usize) -> (Vector3<f64>, Matrix3<f64>) {
        let cov = self.info_matrix(w).try_inverse().unwrap_or_else(Matrix3::zeros);
        (cov * Vector3::from(self.info_vec[w]), cov)
    }

    /// The lever arm of wheel `w` as learnt so far (x = 0: along the axis it does not
    /// change the wheel's speed).
    pub fn lever_arm(&self, w: usize) -> Vector3<f64> {
        if w >= MAX_FILTER_WHEELS {
            return Vector3::zeros();
        }
        let (m, _) = self.posterior(w);
        Vector3::new(0.0, m.y, m.z)
    }

    /// Learns from one odometer interval: `residual_mps[w]` = wheel w's scale-corrected
    /// speed less the INS forward speed at the IMU, `speed_mps` that INS speed,
    /// `rate_b_rad_s` the mean body rate over the interval, `noise_var` the variance of
    /// one wheel's speed. Needs two wheels or more; an interval any wheel of which the
    /// gate refuses is skipped whole (its mean carries the outlier into every spread).
    pub fn learn(
        &mut self,
        residual_mps: &[f64],
        speed_mps: f64,
        rate_b_rad_s: &Vector3<f64>,
        noise_var: f64,
    ) {
        let n = residual_mps.len().min(MAX_FILTER_WHEELS);
        if n < 2 || !residual_mps.iter().all(|r| r.is_finite()) || !noise_var.is_finite() {
            return;
        }
        let mean = residual_mps[..n].iter().sum::<f64>() / n as f64;
        let phi = Vector3::new(speed_mps, -rate_b_rad_s.z, rate_b_rad_s.y);
        if !phi.iter().all(|v| v.is_finite()) {
            return;
        }
        // The spread about the mean has (1 − 1/n) of one wheel's variance.
        let r = noise_var * (1.0 - 1.0 / n as f64);
        let spread = |w: usize| residual_mps[w] - mean;
        let plausible = (0..n).all(|w| {
            let (m, cov) = self.posterior(w);
            let var = (phi.transpose() * cov * phi)[0] + r;
            (spread(w) - phi.dot(&m)).abs() <= GATE_SIGMAS * var.sqrt()
        });
        if !plausible {
            self.refused += 1;
            return;
        }
        for w in 0..n {
            let add = phi * phi.transpose() / r;
            let info = self.info_matrix(w) + add;
            self.info[w].copy_from_slice(info.transpose().as_slice());
            let v = Vector3::from(self.info_vec[w]) + phi * (spread(w) / r);
            self.info_vec[w] = [v.x, v.y, v.z];
        }
        self.used += 1;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A corner at `yaw_rate` (rad/s, positive right) at 1 m/s: each wheel's residual
    /// against the INS is −ω_z y_w plus `noise`.
    fn corner(cal: &mut WheelOffsets, offsets_m: &[f64], yaw_rate: f64, noise: &[f64]) {
        let res: Vec<f64> = offsets_m
            .iter()
            .zip(noise)
            .map(|(y, e)| -yaw_rate * y + e)
            .collect();
        cal.learn(&res, 1.0, &Vector3::new(0.0, 0.0, yaw_rate), 3.3e-5);
    }

    #[test]
    fn straight_pipe_leaves_the_prior_and_one_corner_finds_the_track() {
        let mut cal = WheelOffsets::default();
        for _ in 0..50 {
            corner(&mut cal, &[-0.2, 0.2], 0.0, &[0.001, -0.001]);
        }
        // No turn: nothing to learn about the offsets.
        assert!(cal.lever_arm(0).norm() < 1e-9 && cal.lever_arm(1).norm() < 1e-9);
        // Four 0.5 s intervals of a 43 °/s corner with 6 mm/s of wheel noise.
        let noise = [[0.006, -0.004], [-0.005, 0.002], [0.003, 0.006], [-0.002, -0.005]];
        for e in &noise {
            corner(&mut cal, &[-0.2, 0.2], 0.75, e);
        }
        assert_eq!((cal.used, cal.refused), (54, 0));
        for (w, want) in [(0, -0.2), (1, 0.2)] {
            let got = cal.lever_arm(w).y;
            assert!((got - want).abs() < 0.01, "wheel {w}: {got} m, want {want} m");
        }
    }

    #[test]
    fn a_slipping_wheel_teaches_nothing_and_one_wheel_nothing_at_all() {
        let mut cal = WheelOffsets::default();
        for _ in 0..4 {
            corner(&mut cal, &[-0.2, 0.2], 0.75, &[0.0, 0.0]);
        }
        let before = cal.clone();
        // Wheel 0 slips 0.4 m/s on a straight: far outside what an offset could explain.
        corner(&mut cal, &[-0.2, 0.2], 0.0, &[-0.4, 0.0]);
        assert_eq!(cal.refused, 1);
        assert_eq!(cal.info, before.info);
        let mut lone = WheelOffsets::default();
        corner(&mut lone, &[0.2], 0.75, &[0.0]);
        assert_eq!((lone.used, lone.refused), (0, 0));
        assert_eq!(lone.lever_arm(0), Vector3::zeros());
    }
}
