//! Mechanization adapter: levels in the launcher over the first `align_fraction` of
//! [start] static_s, then integrates every increment and publishes one nav state per
//! increment with the bias-compensated rate and specific force. Epochs before the
//! alignment ends carry empty batches, so the filter still closes them and the feedback
//! gate keeps moving. Corrections arrive through the engine's feedback gate, exactly
//! before the first batch of epoch k + D.

use super::StageContext;
use anyhow::Result;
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
            align: StaticAlignment::new(),
            align_end_s: None,
            last_aligned_t_s: f64::NAN,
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
                            self.align.push(&inc);
                            self.noise.push(&inc);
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
                            self.strapdown.insert(Strapdown::new(nav0, self.config.clone()))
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
                    sd.apply_correction(&c.correction());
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
