//! Launcher alignment: consumes the static increments of the launcher phase and
//! `run.toml` `[start]`; emits the initial [`NavState`] (levelled from the mean specific
//! force, heading surveyed, position from `[start]`, velocity zero).

use crate::{GapDetector, NavState};
use nalgebra::Vector3;
use pignav_core::attitude::dcm_from_euler;
use pignav_core::earth::{earth_rate_ned, normal_gravity};
use pignav_core::imu::ImuIncrement;
use pignav_core::runfolder::StartConfig;

/// Largest relative deviation of |mean f| from normal gravity for a static launcher
/// (5 %: covers a 50 mg accelerometer bias, rejects a moving PIG).
pub const ALIGN_GRAVITY_TOLERANCE: f64 = 0.05;
/// Largest mean angular rate (rad/s) for a static launcher (0.01 rad/s ≈ 0.6 °/s: well
/// above MEMS gyro bias plus Earth rate, well below any handling motion).
pub const ALIGN_MAX_RATE_RAD_S: f64 = 0.01;

/// Why the alignment cannot produce an initial state.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum AlignError {
    #[error("alignment: no static IMU increments accumulated")]
    NoData,
    #[error("run.toml: field 'start.{field}': {message}")]
    BadStart { field: &'static str, message: String },
    #[error(
        "alignment: launcher not static: mean specific force {measured_mps2:.4} m/s² vs gravity {expected_mps2:.4} m/s², mean rate {rate_rad_s:.2e} rad/s"
    )]
    NotStatic {
        measured_mps2: f64,
        expected_mps2: f64,
        rate_rad_s: f64,
    },
}

/// Accumulates static increments; [`StaticAlignment::finish`] levels from their mean.
#[derive(Debug, Clone)]
pub struct StaticAlignment {
    sum_dtheta_rad: Vector3<f64>,
    sum_dv_mps: Vector3<f64>,
    sum_dt_s: f64,
    accepted: u64,
    rejected: u64,
    /// IMU gaps ([`GapDetector`], `gap_periods` nominal intervals) left out.
    gaps: GapDetector,
    gap_periods: f64,
    gaps_skipped: u64,
}

impl Default for StaticAlignment {
    fn default() -> Self {
        Self::with_gap_periods(crate::gap::DEFAULT_GAP_PERIODS)
    }
}

impl StaticAlignment {
    pub fn new() -> Self {
        Self::default()
    }

    /// With the mechanization's `imu_gap_periods`, so both call the same steps gaps.
    pub fn with_gap_periods(gap_periods: f64) -> Self {
        Self {
            sum_dtheta_rad: Vector3::zeros(),
            sum_dv_mps: Vector3::zeros(),
            sum_dt_s: 0.0,
            accepted: 0,
            rejected: 0,
            gaps: GapDetector::new(),
            gap_periods,
            gaps_skipped: 0,
        }
    }

    /// Adds one increment and returns whether it was taken. A non-finite one or dt ≤ 0
    /// is skipped and counted; so is an IMU gap, whose increment is no integral over it
    /// (one sample's Δv over a 1 s hole read as 9.15 m/s² of gravity and failed the
    /// launcher as "not static").
    pub fn push(&mut self, inc: &ImuIncrement) -> bool {
        let ok = inc.dt_s.is_finite()
            && inc.dt_s > 0.0
            && inc.dtheta_rad.iter().all(|x| x.is_finite())
            && inc.dv_mps.iter().all(|x| x.is_finite());
        if !ok {
            self.rejected += 1;
            return false;
        }
        if self.gaps.observe(inc.dt_s, self.gap_periods) {
            self.gaps_skipped += 1;
            return false;
        }
        self.sum_dtheta_rad += inc.dtheta_rad;
        self.sum_dv_mps += inc.dv_mps;
        self.sum_dt_s += inc.dt_s;
        self.accepted += 1;
        true
    }

    /// Increments accumulated and skipped (invalid ones).
    pub fn counts(&self) -> (u64, u64) {
        (self.accepted, self.rejected)
    }

    /// IMU gaps left out of the levelling.
    pub fn gaps_skipped(&self) -> u64 {
        self.gaps_skipped
    }

    /// The gap rule as learnt in the launcher (its nominal interval), for the strapdown
    /// that takes over ([`crate::Strapdown::continue_gap_detector`]).
    pub fn gap_detector(&self) -> &GapDetector {
        &self.gaps
    }

    /// Static time accumulated (s).
    pub fn duration_s(&self) -> f64 {
        self.sum_dt_s
    }

    /// Mean specific force f^b (m/s²), `None` before any increment.
    pub fn mean_specific_force(&self) -> Option<Vector3<f64>> {
        (self.accepted > 0).then(|| self.sum_dv_mps / self.sum_dt_s)
    }

    /// Mean angular rate ω_ib^b (rad/s), `None` before any increment.
    pub fn mean_rate(&self) -> Option<Vector3<f64>> {
        (self.accepted > 0).then(|| self.sum_dtheta_rad / self.sum_dt_s)
    }

    /// The gyro bias the launcher shows: the mean rate minus the Earth rate resolved in the
    /// aligned body frame (Groves §14.2.1; the heading's error moves it by at most
    /// Ω_ie·σ_heading, 0.13 °/h for 0.5°). It removes a turn-on bias that run.toml cannot
    /// state before the filter's zero-rate updates see it, which would otherwise refuse them.
    pub fn gyro_bias(&self, nav0: &NavState) -> Option<Vector3<f64>> {
        Some(self.mean_rate()? - nav0.c_bn.transpose() * earth_rate_ned(nav0.lat_rad))
    }

    /// The initial state at `t_s`: roll = atan2(−f_y, −f_z), pitch = atan2(f_x,
    /// √(f_y² + f_z²)) (Groves eq. 5.101-ish, levelling), heading from `[start] heading`.
    pub fn finish(&self, start: &StartConfig, t_s: f64) -> Result<NavState, AlignError> {
        check_start(start)?;
        let f = self.mean_specific_force().ok_or(AlignError::NoData)?;
        let rate = self.mean_rate().ok_or(AlignError::NoData)?;
        let lat_rad = start.lat.to_radians();
        let expected = normal_gravity(lat_rad, start.h);
        let measured = f.norm();
        if (measured - expected).abs() > ALIGN_GRAVITY_TOLERANCE * expected
            || rate.norm() > ALIGN_MAX_RATE_RAD_S
        {
            return Err(AlignError::NotStatic {
                measured_mps2: measured,
                expected_mps2: expected,
                rate_rad_s: rate.norm(),
            });
        }
        let roll = (-f.y).atan2(-f.z);
        let pitch = f.x.atan2(f.y.hypot(f.z));
        Ok(NavState {
            t_s,
            lat_rad,
            lon_rad: start.lon.to_radians(),
            h_m: start.h,
            v_ned_mps: Vector3::zeros(),
            c_bn: dcm_from_euler(roll, pitch, start.heading.to_radians()),
        })
    }
}

/// The ranges `RunConfig` validates, re-checked because a `StartConfig` can be built by hand.
fn check_start(s: &StartConfig) -> Result<(), AlignError> {
    let check = |field: &'static str, v: f64, lo: f64, hi: f64| {
        if v.is_finite() && (lo..=hi).contains(&v) {
            Ok(())
        } else {
            Err(AlignError::BadStart {
                field,
                message: format!("{v} is outside [{lo}, {hi}]"),
            })
        }
    };
    check("lat", s.lat, -90.0, 90.0)?;
    check("lon", s.lon, -180.0, 180.0)?;
    check("h", s.h, -11_000.0, 9_000.0)?;
    check("heading", s.heading, -360.0, 360.0)
}

#[cfg(test)]
mod tests {
    use super::*;
    use pignav_core::attitude::euler_from_dcm;
    use pignav_core::earth::gravity_ned;

    fn start() -> StartConfig {
        StartConfig {
            lat: 45.0,
            lon: -75.0,
            h: 80.0,
            heading: 90.0,
            heading_std: 0.5,
            static_s: 60.0,
        }
    }

    /// Exact static increments for a body at (roll, pitch, heading) at `start`.
    fn static_increments(roll: f64, pitch: f64, heading: f64, n: usize) -> Vec<ImuIncrement> {
        let lat = 45f64.to_radians();
        let c_bn = dcm_from_euler(roll, pitch, heading);
        let f_b = c_bn.transpose() * -gravity_ned(lat, 80.0);
        let w_b = c_bn.transpose() * pignav_core::earth::earth_rate_ned(lat);
        let dt = 0.0025;
        (1..=n)
            .map(|k| ImuIncrement {
                t_s: k as f64 * dt,
                dt_s: dt,
                dtheta_rad: w_b * dt,
                dv_mps: f_b * dt,
            })
            .collect()
    }

    #[test]
    fn levels_from_exact_static_increments() {
        for &(roll, pitch) in &[(0.0, 0.0), (0.3, -0.2), (-2.5, 1.1), (3.0, 0.05)] {
            let mut a = StaticAlignment::new();
            for inc in static_increments(roll, pitch, 2.0, 24_000) {
                a.push(&inc);
            }
            let s = a.finish(&start(), 60.0).unwrap();
            let (r, p, y) = euler_from_dcm(&s.c_bn);
            assert!((r - roll).abs() < 1e-9, "roll {r} vs {roll}");
            assert!((p - pitch).abs() < 1e-9, "pitch {p} vs {pitch}");
            // Heading comes from run.toml, not from the (unobservable) body heading.
            assert!((y - 90f64.to_radians()).abs() < 1e-12);
            assert_eq!(
                (s.lat_rad, s.lon_rad, s.h_m),
                (45f64.to_radians(), (-75f64).to_radians(), 80.0)
            );
            assert_eq!(s.v_ned_mps, Vector3::zeros());
            assert_eq!(s.t_s, 60.0);
        }
    }

    #[test]
    fn an_imu_gap_in_the_launcher_is_left_out() {
        // 12 s of levelling with 1 s of rows lost after 10 s: the row after the hole holds
        // one sample's Δθ, Δv over the whole second, 1/400 of gravity's.
        let mut incs = static_increments(0.3, -0.2, 2.0, 4_800);
        let hole = incs[4000..4400].iter().map(|i| i.dt_s).sum::<f64>();
        incs[4400].dt_s += hole;
        incs.drain(4000..4400);
        let mut a = StaticAlignment::new();
        let taken = incs.iter().filter(|inc| a.push(inc)).count();
        assert_eq!((taken, a.gaps_skipped()), (incs.len() - 1, 1));
        let s = a.finish(&start(), 60.0).unwrap();
        let (r, p, _) = euler_from_dcm(&s.c_bn);
        assert!((r - 0.3).abs() < 1e-9 && (p + 0.2).abs() < 1e-9, "{r} {p}");
        // Taken as data, the gap row's dt dilutes gravity by 1 s in 12, beyond the 5 %
        // tolerance: "not static" (the run.toml error pignav run used to stop with).
        let mut blind = StaticAlignment::with_gap_periods(f64::INFINITY);
        for inc in &incs {
            blind.push(inc);
        }
        assert!(matches!(
            blind.finish(&start(), 60.0),
            Err(AlignError::NotStatic { .. })
        ));
    }

    #[test]
    fn bad_heading_and_missing_data_are_errors() {
        let mut a = StaticAlignment::new();
        assert_eq!(a.finish(&start(), 0.0), Err(AlignError::NoData));
        for inc in static_increments(0.0, 0.0, 0.0, 10) {
            a.push(&inc);
        }
        for bad in [f64::NAN, 400.0, -361.0, f64::INFINITY] {
            let s = StartConfig {
                heading: bad,
                ..start()
            };
            match a.finish(&s, 0.0) {
                Err(AlignError::BadStart { field, .. }) => assert_eq!(field, "heading"),
                other => panic!("heading {bad}: {other:?}"),
            }
        }
        let msg = a
            .finish(
                &StartConfig {
                    heading: 400.0,
                    ..start()
                },
                0.0,
            )
            .unwrap_err()
            .to_string();
        assert_eq!(msg, "run.toml: field 'start.heading': 400 is outside [-360, 360]");
        // -90° is a valid heading (RunConfig accepts [-360, 360]).
        assert!(a
            .finish(
                &StartConfig {
                    heading: -90.0,
                    ..start()
                },
                0.0
            )
            .is_ok());
    }

    #[test]
    fn moving_launcher_and_bad_increments() {
        let mut a = StaticAlignment::new();
        for mut inc in static_increments(0.0, 0.0, 0.0, 100) {
            inc.dv_mps *= 1.2; // 20 % too much specific force: accelerating.
            a.push(&inc);
        }
        a.push(&ImuIncrement {
            dt_s: f64::NAN,
            ..Default::default()
        });
        a.push(&ImuIncrement {
            dt_s: 0.0,
            ..Default::default()
        });
        assert_eq!(a.counts(), (100, 2));
        assert!(matches!(
            a.finish(&start(), 0.0),
            Err(AlignError::NotStatic { .. })
        ));
    }
}
