//! Strapdown mechanization stage.
//!
//! Consumes IMU increments ([`pignav_core::imu::ImuIncrement`]) and closed-loop
//! corrections ([`NavCorrection`]) from the filter; emits the navigation state
//! ([`NavState`]) after every increment. WGS84, local-level NED.
//!
//! - [`Strapdown`]: the mechanization (two-sample coning and sculling, exact Rodrigues
//!   attitude, midpoint gravity/Coriolis, trapezoidal position), with freeze/thaw.
//! - [`StaticAlignment`]: launcher levelling from static increments plus the surveyed
//!   heading of `run.toml` `[start]`.
//! - [`GapDetector`]: which increments are IMU gaps (coasted here, inflated in the filter).
//!
//! INTERFACE CONTRACT (implemented by the mechanization work; other stages code against it).

mod alignment;
pub mod gap;
mod strapdown;

pub use alignment::{AlignError, StaticAlignment, ALIGN_GRAVITY_TOLERANCE, ALIGN_MAX_RATE_RAD_S};
pub use gap::GapDetector;
pub use strapdown::{
    IncrementSnapshot, StepStats, Strapdown, StrapdownConfig, StrapdownSnapshot, RELEVEL_PITCH_MIN_GAP_S,
    RELEVEL_TOLERANCE_MPS2, RELEVEL_WINDOW_S, TURN_DECAY_S,
};

use nalgebra::{Matrix3, Vector3};
use pignav_core::attitude::{dcm_from_euler, dcm_from_rotation_vector, rotation_vector_from_dcm, wrap_pi};
use pignav_core::earth::{meridian_radius_m, transverse_radius_m};
use pignav_core::runfolder::TruthRow;

/// Whole-state navigation solution at `t_s`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct NavState {
    pub t_s: f64,
    pub lat_rad: f64,
    pub lon_rad: f64,
    pub h_m: f64,
    pub v_ned_mps: Vector3<f64>,
    /// C_b^n: resolves body FRD vectors in NED.
    pub c_bn: Matrix3<f64>,
}

impl NavState {
    /// The state of a truth track (`truth.csv` rows, time-ordered) at `t_s`, interpolated
    /// linearly between the rows around it (the FORMATS.md scoring rule; angles the short
    /// way round). `None` outside the track.
    pub fn from_truth(truth: &[TruthRow], t_s: f64) -> Option<NavState> {
        let i = truth.partition_point(|r| r.t < t_s);
        let (a, b) = (truth.get(i.checked_sub(1)?)?, truth.get(i)?);
        let f = (t_s - a.t) / (b.t - a.t);
        let l = |x: f64, y: f64| x + f * (y - x);
        let ang = |x: f64, y: f64| x.to_radians() + f * wrap_pi((y - x).to_radians());
        Some(NavState {
            t_s,
            lat_rad: l(a.lat, b.lat).to_radians(),
            lon_rad: l(a.lon, b.lon).to_radians(),
            h_m: l(a.h, b.h),
            v_ned_mps: Vector3::new(l(a.vn, b.vn), l(a.ve, b.ve), l(a.vd, b.vd)),
            c_bn: dcm_from_euler(
                ang(a.roll, b.roll),
                ang(a.pitch, b.pitch),
                ang(a.heading, b.heading),
            ),
        })
    }
}

/// Closed-loop feedback from the error-state filter. Error convention (estimate minus
/// truth): position `est = true + δr` (δr in NED metres), velocity `est = true + δv`,
/// attitude `C_est = R(ψ) C_true` with R the rotation of vector ψ (NED, rad). Applying
/// the correction removes these errors; the biases are *added* to the running estimates
/// that are subtracted from every later increment.
///
/// The metres ↔ (lat, lon, h) conversion of δr uses the radii of curvature at the
/// *estimate* (the only state the filter knows): δr_N = δL (R_M + h), δr_E = δλ (R_N + h)
/// cos L, δr_D = −δh, all evaluated at the estimate's L and h (the scaling of Groves
/// eq. 5.56). [`NavCorrection::from_error`] and
/// [`NavState::corrected`] are exact inverses under this convention.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct NavCorrection {
    pub position_error_ned_m: Vector3<f64>,
    pub velocity_error_ned_mps: Vector3<f64>,
    pub attitude_error_rad: Vector3<f64>,
    pub gyro_bias_delta_rad_s: Vector3<f64>,
    /// Relative: the running gyro scale estimate is multiplied by (1 + δ) per axis.
    pub gyro_scale_delta: Vector3<f64>,
    pub accel_bias_delta_mps2: Vector3<f64>,
}

impl NavCorrection {
    /// The navigation part of the correction that turns `estimate` into `truth`
    /// (bias deltas zero): the error of `estimate` in the convention above.
    pub fn from_error(estimate: &NavState, truth: &NavState) -> Self {
        let (rm, rn_cos) = curvilinear_scales(estimate);
        let position_error_ned_m = Vector3::new(
            (estimate.lat_rad - truth.lat_rad) * rm,
            wrap_pi(estimate.lon_rad - truth.lon_rad) * rn_cos,
            truth.h_m - estimate.h_m,
        );
        Self {
            position_error_ned_m,
            velocity_error_ned_mps: estimate.v_ned_mps - truth.v_ned_mps,
            // C_est C_trueᵀ = R(ψ).
            attitude_error_rad: rotation_vector_from_dcm(&(estimate.c_bn * truth.c_bn.transpose())),
            ..Self::default()
        }
    }

    /// True when every component is finite (a filter that diverged must not poison the state).
    pub fn is_finite(&self) -> bool {
        [
            self.position_error_ned_m,
            self.velocity_error_ned_mps,
            self.attitude_error_rad,
            self.gyro_bias_delta_rad_s,
            self.gyro_scale_delta,
            self.accel_bias_delta_mps2,
        ]
        .iter()
        .all(|v| v.iter().all(|x| x.is_finite()))
    }
}

impl NavState {
    /// The state with the navigation errors of `c` removed (biases are not part of the
    /// state). Exact inverse of [`NavCorrection::from_error`].
    pub fn corrected(&self, c: &NavCorrection) -> NavState {
        self.corrected_by(&PreparedCorrection::new(*c))
    }

    /// [`NavState::corrected`] with the correction's rotation computed once, for a
    /// correction applied to many states (bit-identical to `corrected`).
    pub fn corrected_by(&self, p: &PreparedCorrection) -> NavState {
        let c = &p.correction;
        let (rm, rn_cos) = curvilinear_scales(self);
        let dr = &c.position_error_ned_m;
        let c_bn = p.attitude_fix * self.c_bn;
        NavState {
            t_s: self.t_s,
            lat_rad: self.lat_rad - dr.x / rm,
            lon_rad: wrap_pi(self.lon_rad - dr.y / rn_cos),
            h_m: self.h_m + dr.z,
            v_ned_mps: self.v_ned_mps - c.velocity_error_ned_mps,
            c_bn,
        }
    }

    /// (roll, pitch, heading) in rad, heading in (−π, π].
    pub fn euler_rad(&self) -> (f64, f64, f64) {
        pignav_core::attitude::euler_from_dcm(&self.c_bn)
    }

    /// True when every field is finite.
    pub fn is_finite(&self) -> bool {
        self.t_s.is_finite()
            && self.lat_rad.is_finite()
            && self.lon_rad.is_finite()
            && self.h_m.is_finite()
            && self.v_ned_mps.iter().all(|x| x.is_finite())
            && self.c_bn.iter().all(|x| x.is_finite())
    }
}

/// A [`NavCorrection`] with the rotation that removes its attitude error, for applying it
/// to many states: the filter applies one correction to every sample of an epoch.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PreparedCorrection {
    // Private with `attitude_fix`, which is derived from it: the two cannot part.
    correction: NavCorrection,
    /// R(−ψ): C_true = R(ψ)ᵀ C_est = R(−ψ) C_est; Rodrigues keeps it exactly orthonormal.
    attitude_fix: Matrix3<f64>,
}

impl PreparedCorrection {
    pub fn new(correction: NavCorrection) -> Self {
        Self {
            correction,
            attitude_fix: dcm_from_rotation_vector(&(-correction.attitude_error_rad)),
        }
    }
}

/// Metres per radian of latitude and of longitude at the state: (R_M + h, (R_N + h) cos L).
fn curvilinear_scales(s: &NavState) -> (f64, f64) {
    (
        meridian_radius_m(s.lat_rad) + s.h_m,
        (transverse_radius_m(s.lat_rad) + s.h_m) * s.lat_rad.cos(),
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use pignav_core::attitude::{dcm_from_euler, euler_from_dcm};

    fn state() -> NavState {
        NavState {
            t_s: 12.5,
            lat_rad: 45f64.to_radians(),
            lon_rad: (-75f64).to_radians(),
            h_m: 80.0,
            v_ned_mps: Vector3::new(1.2, -0.4, 0.05),
            c_bn: dcm_from_euler(0.1, -0.05, 1.0),
        }
    }

    #[test]
    fn correction_round_trip_recovers_truth() {
        let truth = state();
        // A known error: 3 m N, −2 m E, 0.5 m D; 0.1 m/s; 2 mrad tilt, 10 mrad heading.
        let est = NavState {
            lat_rad: truth.lat_rad + 3.0 / 6.37e6,
            lon_rad: truth.lon_rad - 2.0 / 4.5e6,
            h_m: truth.h_m - 0.5,
            v_ned_mps: truth.v_ned_mps + Vector3::new(0.1, -0.1, 0.02),
            c_bn: dcm_from_rotation_vector(&Vector3::new(2e-3, -1e-3, 1e-2)) * truth.c_bn,
            ..truth
        };
        let c = NavCorrection::from_error(&est, &truth);
        assert!((c.attitude_error_rad - Vector3::new(2e-3, -1e-3, 1e-2)).norm() < 1e-15);
        assert!((c.velocity_error_ned_mps - Vector3::new(0.1, -0.1, 0.02)).norm() < 1e-15);
        assert!((c.position_error_ned_m.z - 0.5).abs() < 1e-12);
        // North error is 3 m scaled by (R_M + h) at the estimate over the nominal 6.37e6 m.
        let rm = meridian_radius_m(est.lat_rad) + est.h_m;
        assert!((c.position_error_ned_m.x - 3.0 * rm / 6.37e6).abs() < 1e-9);
        let back = est.corrected(&c);
        assert!((back.lat_rad - truth.lat_rad).abs() < 1e-15);
        assert!((back.lon_rad - truth.lon_rad).abs() < 1e-15);
        assert!((back.h_m - truth.h_m).abs() < 1e-12);
        assert!((back.v_ned_mps - truth.v_ned_mps).norm() < 1e-12);
        assert!((back.c_bn - truth.c_bn).norm() < 1e-12);
        assert_eq!(back.t_s, truth.t_s);
    }

    #[test]
    fn correction_signs_follow_estimate_minus_truth() {
        let est = state();
        let (r0, p0, y0) = euler_from_dcm(&est.c_bn);
        let c = NavCorrection {
            position_error_ned_m: Vector3::new(10.0, 0.0, 1.0),
            velocity_error_ned_mps: Vector3::new(1.0, 0.0, 0.0),
            attitude_error_rad: Vector3::new(0.0, 0.0, 0.01),
            ..Default::default()
        };
        let t = est.corrected(&c);
        // Estimate 10 m north of truth → truth is south; 1 m "down" error → truth is higher.
        assert!(t.lat_rad < est.lat_rad);
        assert!((t.h_m - est.h_m - 1.0).abs() < 1e-12);
        assert!((t.v_ned_mps.x - 0.2).abs() < 1e-12);
        // ψ about down: estimate heading too large by 0.01 rad.
        let (r1, p1, y1) = euler_from_dcm(&t.c_bn);
        assert!((y0 - y1 - 0.01).abs() < 1e-12, "{y0} {y1}");
        assert!((r0 - r1).abs() < 1e-12 && (p0 - p1).abs() < 1e-12);
    }

    #[test]
    fn non_finite_correction_is_detected() {
        let mut c = NavCorrection::default();
        assert!(c.is_finite());
        c.accel_bias_delta_mps2.y = f64::NAN;
        assert!(!c.is_finite());
    }

    #[test]
    fn truth_is_interpolated_linearly_with_heading_the_short_way_round() {
        let row = |t: f64, lat: f64, vn: f64, heading: f64| TruthRow {
            t,
            lat,
            lon: 10.0,
            h: 100.0,
            vn,
            ve: 0.0,
            vd: 0.0,
            roll: 0.0,
            pitch: 0.0,
            heading,
        };
        let truth = [row(0.0, 50.0, 1.0, 359.0), row(1.0, 50.001, 3.0, 1.0)];
        let s = NavState::from_truth(&truth, 0.25).unwrap();
        assert!((s.lat_rad.to_degrees() - 50.00025).abs() < 1e-12);
        assert!((s.v_ned_mps.x - 1.5).abs() < 1e-12);
        // 359° → 1° passes north: at a quarter of the way, 359.5°
        let (_, _, heading) = pignav_core::attitude::euler_from_dcm(&s.c_bn);
        assert!(
            (wrap_pi(heading).to_degrees() + 0.5).abs() < 1e-9,
            "{}",
            heading.to_degrees()
        );
        assert_eq!(NavState::from_truth(&truth, -0.1), None);
        assert_eq!(NavState::from_truth(&truth, 1.1), None);
    }
}
