//! IMU samples as every stage consumes them: increments over a sample interval.
//!
//! `imu.csv` comes in two forms (FORMATS.md); both become [`ImuIncrement`]s here, in one
//! place, so the mechanization, the filter and the junction detector see the same data.

use crate::runfolder::{ImuForm, ImuRecord};
use nalgebra::Vector3;

/// Angle and velocity increments (body FRD) over the interval (t − dt, t].
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct ImuIncrement {
    /// End of the interval (s, acquisition clock).
    pub t_s: f64,
    /// Interval length (s).
    pub dt_s: f64,
    /// ∫ω_ib^b dt (rad).
    pub dtheta_rad: Vector3<f64>,
    /// ∫f_ib^b dt (m/s).
    pub dv_mps: Vector3<f64>,
}

impl ImuIncrement {
    /// Mean angular rate over the interval (rad/s).
    pub fn rate_rad_s(&self) -> Vector3<f64> {
        self.dtheta_rad / self.dt_s
    }
    /// Mean specific force over the interval (m/s²).
    pub fn specific_force_mps2(&self) -> Vector3<f64> {
        self.dv_mps / self.dt_s
    }
}

/// Turns a stream of `imu.csv` rows (either form) into increments.
///
/// Increments form: each row already is the increment over (t_prev, t]. Rates form: the
/// rates are sampled at `t`, so the increment over (t_prev, t] is the trapezoid of the two
/// samples. Either way the first row only opens the first interval and yields nothing.
#[derive(Debug, Clone)]
pub struct IncrementBuilder {
    form: ImuForm,
    prev: Option<ImuRecord>,
}

impl IncrementBuilder {
    pub fn new(form: ImuForm) -> Self {
        Self { form, prev: None }
    }

    /// The increment that ends at `rec.t`, if an interval is open.
    pub fn push(&mut self, rec: &ImuRecord) -> Option<ImuIncrement> {
        let prev = self.prev.replace(*rec)?;
        let dt_s = rec.t - prev.t;
        let v = |a: [f64; 3]| Vector3::new(a[0], a[1], a[2]);
        let (dtheta_rad, dv_mps) = match self.form {
            ImuForm::Increments => (v(rec.gyro), v(rec.accel)),
            ImuForm::Rates => (
                (v(prev.gyro) + v(rec.gyro)) * (0.5 * dt_s),
                (v(prev.accel) + v(rec.accel)) * (0.5 * dt_s),
            ),
        };
        Some(ImuIncrement {
            t_s: rec.t,
            dt_s,
            dtheta_rad,
            dv_mps,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rates_become_trapezoid_increments() {
        let mut b = IncrementBuilder::new(ImuForm::Rates);
        let r0 = ImuRecord {
            t: 1.0,
            gyro: [0.1, 0.0, 0.0],
            accel: [0.0, 0.0, -9.8],
        };
        let r1 = ImuRecord {
            t: 1.01,
            gyro: [0.3, 0.0, 0.0],
            accel: [1.0, 0.0, -9.8],
        };
        assert!(b.push(&r0).is_none());
        let inc = b.push(&r1).unwrap();
        assert_eq!(inc.t_s, 1.01);
        assert!((inc.dt_s - 0.01).abs() < 1e-15);
        assert!((inc.dtheta_rad.x - 0.002).abs() < 1e-15);
        assert!((inc.dv_mps.x - 0.005).abs() < 1e-15);
        assert!((inc.dv_mps.z + 0.098).abs() < 1e-15);
    }

    #[test]
    fn increments_pass_through() {
        let mut b = IncrementBuilder::new(ImuForm::Increments);
        let r0 = ImuRecord {
            t: 0.0,
            ..Default::default()
        };
        let r1 = ImuRecord {
            t: 0.0025,
            gyro: [1e-4, 2e-4, 3e-4],
            accel: [0.0, 0.0, -0.0245],
        };
        b.push(&r0);
        let inc = b.push(&r1).unwrap();
        assert_eq!(inc.dtheta_rad, Vector3::new(1e-4, 2e-4, 3e-4));
        assert_eq!(inc.dv_mps.z, -0.0245);
        assert_eq!(inc.dt_s, 0.0025);
    }
}
