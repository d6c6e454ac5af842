//! freeze/thaw: a serde snapshot of the whole filter (checkpoint, restart, replay).
//! Thawing a frozen filter and feeding it the same inputs gives bit-identical output.

use crate::config::FilterConfig;
use crate::ekf::{Ekf, FilterStats, Hold, MotionAccum, OdoState, PropAccum};
use crate::model::{BiasModel, NoiseDensities};
use crate::record::NavSnapshot;
use crate::state::{matrix_from_slice, matrix_to_vec, vector_from_slice, MAX_FILTER_WHEELS};
use crate::FilterError;
use serde::{Deserialize, Serialize};

#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct EkfSnapshot {
    pub config: FilterConfig,
    gyro_tau_s: f64,
    accel_tau_s: f64,
    noise: [f64; 5],
    gyro_arw: f64,
    odo_noise_std_m: f64,
    x: Vec<f64>,
    p: Vec<f64>,
    p_pred: Vec<f64>,
    phi_epoch: Vec<f64>,
    correction_sum: Vec<f64>,
    prop: PropAccum,
    epoch_motion: MotionAccum,
    odo: OdoState,
    odo_scale: [f64; MAX_FILTER_WHEELS],
    /// Absent in older snapshots (whose state had no misalignment).
    #[serde(default)]
    misalignment_rad: [f64; 2],
    hold: Option<Hold>,
    pending_segment: Option<u64>,
    last_nav: NavSnapshot,
    next_epoch_t_s: f64,
    in_epoch: bool,
    distance_m: f64,
    stats: FilterStats,
    /// Absent in older snapshots: the nominal IMU interval is learnt afresh.
    #[serde(default)]
    gaps: pignav_mechanization::GapDetector,
    #[serde(default)]
    level: Option<crate::ekf::LevelWindow>,
    #[serde(default)]
    wheel_offsets: crate::wheel_offsets::WheelOffsets,
    #[serde(default)]
    pending_gaps: Vec<crate::ekf::GapPoint>,
    #[serde(default)]
    hidden_turn: Option<crate::record::HiddenTurn>,
    /// Absent in older snapshots, taken at epoch ends: no inflation pending.
    #[serde(default = "unit_scale")]
    history_scale: f64,
    /// `config.imu_gap_periods`, which is no config key (set by the engine).
    #[serde(default = "default_gap_periods")]
    imu_gap_periods: f64,
}

fn unit_scale() -> f64 {
    1.0
}

fn default_gap_periods() -> f64 {
    pignav_mechanization::gap::DEFAULT_GAP_PERIODS
}

impl Ekf {
    pub fn freeze(&self) -> EkfSnapshot {
        let n = &self.noise;
        EkfSnapshot {
            config: self.cfg.clone(),
            gyro_tau_s: self.bias.gyro_tau_s,
            accel_tau_s: self.bias.accel_tau_s,
            noise: [n.vel, n.att, n.gyro_bias, n.accel_bias, n.odo_scale],
            gyro_arw: self.gyro_arw,
            odo_noise_std_m: self.odo_noise_std_m,
            x: self.x.as_slice().to_vec(),
            p: matrix_to_vec(&self.p),
            p_pred: matrix_to_vec(&self.p_pred),
            phi_epoch: matrix_to_vec(&self.phi_epoch),
            correction_sum: self.correction_sum.as_slice().to_vec(),
            prop: self.prop,
            epoch_motion: self.epoch_motion,
            odo: self.odo.clone(),
            odo_scale: self.odo_scale,
            misalignment_rad: self.misalignment_rad,
            hold: self.hold,
            pending_segment: self.pending_segment,
            last_nav: NavSnapshot::from(&self.last_nav),
            next_epoch_t_s: self.next_epoch_t_s,
            in_epoch: self.in_epoch,
            distance_m: self.distance_m,
            stats: self.stats.clone(),
            gaps: self.gaps.clone(),
            level: self.level,
            wheel_offsets: self.wheel_offsets.clone(),
            pending_gaps: self.pending_gaps.clone(),
            hidden_turn: self.hidden_turn,
            history_scale: self.history_scale,
            imu_gap_periods: self.cfg.imu_gap_periods,
        }
    }

    pub fn thaw(s: EkfSnapshot) -> Result<Self, FilterError> {
        s.config.validate()?;
        let bad = |what: &str| FilterError::Snapshot(format!("{what}: wrong length"));
        Ok(Self {
            bias: BiasModel {
                gyro_tau_s: s.gyro_tau_s,
                accel_tau_s: s.accel_tau_s,
            },
            noise: NoiseDensities {
                vel: s.noise[0],
                att: s.noise[1],
                gyro_bias: s.noise[2],
                accel_bias: s.noise[3],
                odo_scale: s.noise[4],
            },
            gyro_arw: s.gyro_arw,
            odo_noise_std_m: s.odo_noise_std_m,
            x: vector_from_slice(&s.x).ok_or_else(|| bad("x"))?,
            p: matrix_from_slice(&s.p).ok_or_else(|| bad("p"))?,
            p_pred: matrix_from_slice(&s.p_pred).ok_or_else(|| bad("p_pred"))?,
            phi_epoch: matrix_from_slice(&s.phi_epoch).ok_or_else(|| bad("phi_epoch"))?,
            correction_sum: vector_from_slice(&s.correction_sum).ok_or_else(|| bad("correction_sum"))?,
            prop: s.prop,
            epoch_motion: s.epoch_motion,
            odo: s.odo,
            odo_scale: s.odo_scale,
            misalignment_rad: s.misalignment_rad,
            hold: s.hold,
            pending_segment: s.pending_segment,
            last_nav: s.last_nav.to_nav(),
            next_epoch_t_s: s.next_epoch_t_s,
            in_epoch: s.in_epoch,
            distance_m: s.distance_m,
            stats: s.stats,
            gates: crate::ekf::gate_table(s.config.gate_probability),
            work: Box::new(crate::ekf::PropagationWork::new()),
            gaps: s.gaps,
            level: s.level,
            wheel_offsets: s.wheel_offsets,
            pending_gaps: s.pending_gaps,
            hidden_turn: s.hidden_turn,
            history_scale: s.history_scale,
            cfg: FilterConfig {
                imu_gap_periods: s.imu_gap_periods,
                ..s.config
            },
        })
    }
}
