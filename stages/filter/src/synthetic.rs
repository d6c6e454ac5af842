//! A tiny exact run folder for tests of this crate and its users (not the simulator):
//! a level PIG that rests in the launcher, accelerates uniformly, then cruises along a
//! fixed heading; error-free IMU (rates form) from the analytic kinematics (Groves eq.
//! 5.54 inverted), odometer wheels with given scale errors.

use nalgebra::Vector3;
use pignav_core::attitude::dcm_from_euler;
use pignav_core::earth;
use pignav_core::runfolder::{
    write_imu, write_odometer, AgmSpec, EndConfig, ImuForm, ImuRecord, ImuSpec, OdometerRecord, OdometerSpec,
    RunConfig, StartConfig, MAX_WHEELS,
};
use std::path::Path;

#[derive(Debug, Clone)]
pub struct StraightRun {
    pub lat_deg: f64,
    pub lon_deg: f64,
    pub h_m: f64,
    pub heading_deg: f64,
    pub static_s: f64,
    pub accel_s: f64,
    pub speed_mps: f64,
    pub cruise_s: f64,
    pub imu_hz: f64,
    pub odometer_hz: f64,
    /// Scale error of each wheel: reading = (1 + k) × true distance.
    pub wheel_scales: Vec<f64>,
    /// Write a receiver [end] at the final position.
    pub with_end: bool,
    /// run.toml's surveyed heading minus the true one (deg): an unobservable error.
    pub surveyed_heading_error_deg: f64,
}

impl Default for StraightRun {
    fn default() -> Self {
        Self {
            lat_deg: 45.0,
            lon_deg: -75.0,
            h_m: 80.0,
            heading_deg: 90.0,
            static_s: 20.0,
            accel_s: 2.0,
            speed_mps: 1.0,
            cruise_s: 60.0,
            imu_hz: 200.0,
            odometer_hz: 50.0,
            wheel_scales: vec![0.0, 0.0],
            with_end: true,
            surveyed_heading_error_deg: 0.0,
        }
    }
}

impl StraightRun {
    pub fn duration_s(&self) -> f64 {
        self.static_s + self.accel_s + self.cruise_s
    }

    /// (distance m, speed m/s, acceleration m/s²) at `t_s`.
    pub fn motion(&self, t_s: f64) -> (f64, f64, f64) {
        let a = self.speed_mps / self.accel_s;
        let tm = t_s - self.static_s;
        if tm <= 0.0 {
            (0.0, 0.0, 0.0)
        } else if tm <= self.accel_s {
            (0.5 * a * tm * tm, a * tm, a)
        } else {
            (
                0.5 * a * self.accel_s.powi(2) + self.speed_mps * (tm - self.accel_s),
                self.speed_mps,
                0.0,
            )
        }
    }

    /// True (lat rad, lon rad, h m) at `t_s` (rhumb line; radii at the start, exact to
    /// micrometres over the test distances).
    pub fn position(&self, t_s: f64) -> (f64, f64, f64) {
        let (s, _, _) = self.motion(t_s);
        let lat0 = self.lat_deg.to_radians();
        let psi = self.heading_deg.to_radians();
        let rm = earth::meridian_radius_m(lat0) + self.h_m;
        let lat = lat0 + s * psi.cos() / rm;
        let rn = earth::transverse_radius_m(lat0) + self.h_m;
        let lon = self.lon_deg.to_radians() + s * psi.sin() / (rn * lat0.cos());
        (lat, lon, self.h_m)
    }

    /// Writes run.toml, imu.csv and odometer.csv into `dir`.
    pub fn write(&self, dir: &Path) -> std::io::Result<()> {
        let (lat_e, lon_e, h_e) = self.position(self.duration_s());
        let cfg = RunConfig {
            format_version: 1,
            start: StartConfig {
                lat: self.lat_deg,
                lon: self.lon_deg,
                h: self.h_m,
                heading: self.heading_deg + self.surveyed_heading_error_deg,
                heading_std: 0.2_f64.max(self.surveyed_heading_error_deg.abs()),
                static_s: self.static_s,
            },
            end: self.with_end.then(|| EndConfig {
                lat: lat_e.to_degrees(),
                lon: lon_e.to_degrees(),
                h: h_e,
                t: Some(self.duration_s()),
            }),
            imu: ImuSpec {
                gyro_arw: 0.1,
                gyro_bias_instability: 2.0,
                gyro_bias_tau: 300.0,
                accel_vrw: 0.02,
                accel_bias_instability: 20.0,
                accel_bias_tau: 300.0,
            },
            odometer: OdometerSpec {
                scale_std: 0.01,
                noise_std: 0.001,
            },
            agm: Some(AgmSpec { position_std: 0.1 }),
            pipe: None,
        };
        cfg.write(&dir.join("run.toml"))?;
        let c_bn = dcm_from_euler(0.0, 0.0, self.heading_deg.to_radians());
        let dir_n = c_bn * Vector3::x();
        let n_imu = (self.duration_s() * self.imu_hz).round() as usize;
        let imu: Vec<ImuRecord> = (0..=n_imu)
            .map(|k| {
                let t = k as f64 / self.imu_hz;
                let (_, v, a) = self.motion(t);
                let (lat, _, h) = self.position(t);
                let v_n = dir_n * v;
                let w_ie = earth::earth_rate_ned(lat);
                let w_en = earth::transport_rate_ned(lat, h, &v_n);
                // f = v̇ − g + (2ω_ie + ω_en) × v (Groves eq. 5.54), attitude fixed in NED.
                let f_n = dir_n * a - earth::gravity_ned(lat, h) + (w_ie * 2.0 + w_en).cross(&v_n);
                let w_b = c_bn.tr_mul(&(w_ie + w_en));
                let f_b = c_bn.tr_mul(&f_n);
                ImuRecord {
                    t,
                    gyro: [w_b.x, w_b.y, w_b.z],
                    accel: [f_b.x, f_b.y, f_b.z],
                }
            })
            .collect();
        write_imu(&dir.join("imu.csv"), ImuForm::Rates, &imu)?;
        let n_odo = (self.duration_s() * self.odometer_hz).round() as usize;
        let wheels = self.wheel_scales.len().min(MAX_WHEELS);
        let odo: Vec<OdometerRecord> = (0..=n_odo)
            .map(|k| {
                let t = k as f64 / self.odometer_hz;
                let (s, _, _) = self.motion(t);
                let mut d = [0.0; MAX_WHEELS];
                for (i, v) in d.iter_mut().enumerate().take(wheels) {
                    *v = (1.0 + self.wheel_scales[i]) * s;
                }
                OdometerRecord { t, wheels, d }
            })
            .collect();
        write_odometer(&dir.join("odometer.csv"), wheels, &odo)
    }
}
