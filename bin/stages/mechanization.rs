//! Mechanization adapter: levels in the launcher over the first `align_fraction` of
//! [start] static_s, then integrates every increment and publishes one nav state per
//! increment with the bias-compensated rate and specific force. Epochs before the
//! alignment ends carry empty batches, so the filter still closes them and the feedback
//! gate keeps moving. Corrections arrive through the engine's feedback gate, exactly
//! before the first batch of epoch k + D.

use super::StageContext;
use anyhow::Result;
use nalgebra::Vector3;
use pignav_core::runfolder::StartConfig;
use pignav_mechanization::{StaticAlignment, Strapdown, StrapdownConfig};
use pignav_topology::messages::{NavStateBatch, NavStateWire};
use pignav_topology::{Message, Outputs, StageLogic};

const IMU: usize = 0;
const CORRECTION: usize = 1;
const NAV: usize = 0;

/// Static gyro noise beyond this many times the `run.toml` ARW is not a gyro of that spec:
/// rates given in deg/s where rad/s belong come out at 57×.
const MAX_STATIC_NOISE_RATIO: f64 = 20.0;

/// A correction beyond these is not an estimate but a diverged filter: no PIG moves at
/// 1 km/s, and none is lost by 1000 km. Applying it would run the state off the Earth
/// (into NaN a few steps later), so the run stops with the figures instead.
const MAX_VELOCITY_CORRECTION_MPS: f64 = 1e3;
const MAX_POSITION_CORRECTION_M: f64 = 1e6;

/// Refuses a correction a working filter cannot send (see the limits above).
fn check_plausible(c: &pignav_mechanization::NavCorrection, t_s: f64) -> Result<()> {
    let (dv, dr) = (c.velocity_error_ned_mps.norm(), c.position_error_ned_m.norm());
    if dv.is_finite()
        && dr.is_finite()
        && dv <= MAX_VELOCITY_CORRECTION_MPS
        && dr <= MAX_POSITION_CORRECTION_M
    {
        return Ok(());
    }
    anyhow::bail!(
        "the filter diverged at t={t_s} s: it asked for a velocity correction of {dv:.3e} m/s and a position \
         correction of {dr:.3e} m; the IMU and odometer cannot be reconciled with run.toml's specs"
    )
}

/// Running per-axis statistics of the launcher's gyro rates.
#[derive(Debug, Default)]
struct StaticNoise {
    n: f64,
    sum: [f64; 3],
    sum_sq: [f64; 3],
    dt_sum_s: f64,
}

impl StaticNoise {
    fn push(&mut self, inc: &pignav_core::imu::ImuIncrement) {
        let w = inc.rate_rad_s();
        self.n += 1.0;
        self.dt_sum_s += inc.dt_s;
        for i in 0..3 {
            self.sum[i] += w[i];
            self.sum_sq[i] += w[i] * w[i];
        }
    }

    /// RMS over the axes of the sample standard deviation (rad/s).
    fn std_rad_s(&self) -> f64 {
        let var: f64 = (0..3)
            .map(|i| (self.sum_sq[i] / self.n - (self.sum[i] / self.n).powi(2)).max(0.0))
            .sum::<f64>()
            / 3.0;
        var.sqrt()
    }
}

pub struct MechanizationStage {
    imu_path: std::path::PathBuf,
    gyro_arw_rad_per_sqrt_s: f64,
    noise: StaticNoise,
    start: StartConfig,
    config: StrapdownConfig,
    align_fraction: f64,
    align: StaticAlignment,
    align_end_s: Option<f64>,
    last_aligned_t_s: f64,
    /// Launcher gaps already logged.
    gaps_logged: u64,
    strapdown: Option<Strapdown>,
}

impl MechanizationStage {
    pub fn new(ctx: &StageContext) -> Self {
        Self {
            imu_path: ctx.run.path(pignav_core::runfolder::names::IMU),
            gyro_arw_rad_per_sqrt_s: ctx.run.config.imu.gyro_arw_rad_per_sqrt_s(),
            noise: StaticNoise::default(),
            start: ctx.run.config.start.clone(),
            config: ctx.config.mechanization.clone(),
            align_fraction: ctx.config.engine.align_fraction,
            align: StaticAlignment::with_gap_periods(ctx.config.mechanization.imu_gap_periods),
            align_end_s: None,
            last_aligned_t_s: f64::NAN,
            gaps_logged: 0,
            strapdown: None,
        }
    }
}

impl StageLogic for MechanizationStage {
    fn on_message(&mut self, input: usize, msg: &Message, out: &mut Outputs<'_>) -> Result<()> {
        match (input, msg) {
            (IMU, Message::Imu(batch)) => {
                let mut nav = NavStateBatch::empty(batch.header);
                for inc in batch.increments() {
                    let align_end = *self
                        .align_end_s
                        .get_or_insert(inc.t_s - inc.dt_s + self.align_fraction * self.start.static_s);
                    let sd = match &mut self.strapdown {
                        Some(sd) => sd,
                        None if inc.t_s <= align_end => {
                            if self.align.push(&inc) {
                                self.noise.push(&inc);
                            } else if self.align.gaps_skipped() > self.gaps_logged {
                                self.gaps_logged = self.align.gaps_skipped();
                                tracing::warn!(
                                    "IMU gap of {:.6} s after t={} in the launcher: left out of the alignment",
                                    inc.dt_s,
                                    inc.t_s - inc.dt_s
                                );
                            }
                            self.last_aligned_t_s = inc.t_s;
                            continue;
                        }
                        None => {
                            self.check_static_noise()?;
                            let nav0 =
                                self.align
                                    .finish(&self.start, self.last_aligned_t_s)
                                    .map_err(|e| {
                                        anyhow::anyhow!("{}: launcher alignment: {e}", self.start_file())
                                    })?;
                            let mut sd = Strapdown::new(nav0, self.config.clone());
                            sd.continue_gap_detector(self.align.gap_detector().clone());
                            if let Some(b) = self.align.gyro_bias(&nav0) {
                                sd.set_biases(b, Vector3::zeros());
                            }
                            self.strapdown.insert(sd)
                        }
                    };
                    let rejected = sd.stats().rejected();
                    let coasted = sd.stats().coasted_gaps;
                    let state = *sd.step(&inc);
                    if sd.stats().rejected() > rejected {
                        // skipped and counted: no nav state (it would repeat the last time)
                        continue;
                    }
                    if sd.stats().coasted_gaps > coasted {
                        tracing::warn!(
                            "IMU gap of {:.6} s after t={} coasted (speed held, roll and turn \
                             extrapolated; {:.0} nominal intervals)",
                            inc.dt_s,
                            inc.t_s - inc.dt_s,
                            inc.dt_s / sd.nominal_dt_s().unwrap_or(inc.dt_s)
                        );
                    }
                    let comp = sd.last_compensated().copied().unwrap_or(inc);
                    nav.push(NavStateWire::new(
                        &state,
                        &comp.specific_force_mps2(),
                        &comp.rate_rad_s(),
                    ));
                }
                out.send(NAV, nav)
            }
            (CORRECTION, Message::Correction(c)) => {
                if let Some(sd) = &mut self.strapdown {
                    let corr = c.correction();
                    check_plausible(&corr, sd.state().t_s)?;
                    sd.apply_correction(&corr);
                }
                Ok(())
            }
            (i, m) => anyhow::bail!("mechanization: unexpected {:?} on input {i}", m.msg_type()),
        }
    }

    fn counters(&self) -> Vec<(String, u64)> {
        let s = self.strapdown.as_ref().map(|sd| *sd.stats()).unwrap_or_default();
        vec![
            ("increments_rejected_non_finite".into(), s.rejected_non_finite),
            ("increments_rejected_dt".into(), s.rejected_dt),
            ("increments_rejected_out_of_order".into(), s.rejected_out_of_order),
            ("increments_rejected_implausible".into(), s.rejected_implausible),
            ("corrections_rejected".into(), s.rejected_corrections),
            ("imu_gaps_coasted".into(), s.coasted_gaps),
        ]
    }
}

impl MechanizationStage {
    fn start_file(&self) -> &'static str {
        "run.toml [start]"
    }

    /// The launcher's gyro noise against the datasheet ARW: catches rates in the wrong
    /// unit before they become a wrong track.
    fn check_static_noise(&self) -> Result<()> {
        if self.noise.n < 100.0 {
            return Ok(());
        }
        let dt_s = self.noise.dt_sum_s / self.noise.n;
        // White rate noise of density ARW sampled every dt: σ = ARW / √dt.
        let expected = self.gyro_arw_rad_per_sqrt_s / dt_s.sqrt();
        let measured = self.noise.std_rad_s();
        if measured > MAX_STATIC_NOISE_RATIO * expected {
            anyhow::bail!(
                "{}: field 'gx': static gyro noise {measured:.3e} rad/s is {:.0}x what run.toml [imu] gyro_arw \
                 allows ({expected:.3e} rad/s at {:.0} Hz): rates in deg/s instead of rad/s?",
                self.imu_path.display(),
                measured / expected,
                1.0 / dt_s
            );
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use pignav_mechanization::NavCorrection;

    fn correction(dv_mps: f64, dr_m: f64) -> NavCorrection {
        NavCorrection {
            position_error_ned_m: Vector3::new(dr_m, 0.0, 0.0),
            velocity_error_ned_mps: Vector3::new(0.0, dv_mps, 0.0),
            attitude_error_rad: Vector3::zeros(),
            ..Default::default()
        }
    }

    #[test]
    fn a_diverged_filters_correction_stops_the_run_with_its_figures() {
        assert!(check_plausible(&correction(5.0, 300.0), 1.0).is_ok());
        let e = check_plausible(&correction(1.5e3, 2.0), 330.5)
            .unwrap_err()
            .to_string();
        assert_eq!(
            e,
            "the filter diverged at t=330.5 s: it asked for a velocity correction of 1.500e3 m/s and a position \
             correction of 2.000e0 m; the IMU and odometer cannot be reconciled with run.toml's specs"
        );
        assert!(check_plausible(&correction(0.0, 2e6), 1.0).is_err());
        assert!(check_plausible(&correction(f64::NAN, 0.0), 1.0).is_err());
    }
}
