//! Filter settings (a `[filter]` table of pignav.toml). Sensor noise comes from run.toml;
//! these are the modelling choices the run folder does not give.

use nalgebra::Vector3;
use serde::{Deserialize, Serialize};

/// Which junction-hold model to use inside straight pipe segments.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum JunctionModel {
    /// Chapter eq. 17–20: the hold value is the SINS pitch/heading at the segment start,
    /// treated as exact (its error at that instant is frozen in).
    Chapter,
    /// Stochastic cloning: the start-of-segment pitch/heading error is a state, so the
    /// hold keeps the uncertainty it had at the segment start and is refined by it.
    #[default]
    Clone,
    /// No junction holds (ablation).
    None,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct FilterConfig {
    /// Output / smoothing epoch (s): updates, feedback and records happen at epochs.
    pub epoch_s: f64,
    /// Seconds of IMU data per covariance propagation (the transition is accumulated in
    /// between; an epoch boundary always propagates). 0.025 s is every 10 samples at 400 Hz
    /// and every 25 at 1 kHz; 0 propagates at every sample.
    pub propagate_interval_s: f64,
    /// χ² gate probability for innovations (per update group).
    pub gate_probability: f64,
    // --- launcher ---
    /// 1σ of the surveyed launcher position (m), per axis.
    pub start_position_std_m: f64,
    /// 1σ of the receiver position (m), per axis.
    pub end_position_std_m: f64,
    /// Initial 1σ of roll and pitch after levelling (deg).
    pub initial_tilt_std_deg: f64,
    /// Initial 1σ of velocity (m/s).
    pub initial_velocity_std_mps: f64,
    /// Multiplier on the run.toml bias instability for the initial bias 1σ (turn-on bias).
    pub initial_bias_factor: f64,
    /// 1σ of each gyro axis's scale error (ppm), estimated as a constant; run.toml has
    /// no field for it. 0 leaves the scale states out of the estimate.
    pub gyro_scale_std_ppm: f64,
    /// Zero-velocity update 1σ (m/s) while static.
    pub zupt_std_mps: f64,
    /// Extra 1σ (rad/s) on the zero-angular-rate update (vibration, Earth-rate model).
    pub zaru_extra_std_rad_s: f64,
    // --- odometer / NHC ---
    /// Odometer speed update interval (s); a multiple of `epoch_s` works best.
    pub odometer_interval_s: f64,
    /// Lever arm (body FRD, m) of each wheel's contact point from the IMU. Empty (the
    /// default): learnt in turns when `wheel_offset_calibration` is on
    /// ([`crate::wheel_offsets`]).
    pub wheel_lever_arms_m: Vec<[f64; 3]>,
    /// Learn the wheels' offsets across the axis from the turns (default true); only
    /// when `wheel_lever_arms_m` is not given.
    pub wheel_offset_calibration: bool,
    /// Extra 1σ of the wheel speed (m/s): mounting, wheel bounce.
    pub odometer_extra_std_mps: f64,
    /// Random walk of each wheel's scale factor (1/√s).
    pub odometer_scale_rw_per_sqrt_s: f64,
    /// A wheel whose speed differs by more than this (m/s) plus `slip_threshold_rel` ×
    /// speed from the reading most wheels agree with is excluded (slip); the INS breaks
    /// ties between disagreeing wheels (see `Ekf::slip_screen`).
    pub slip_threshold_mps: f64,
    pub slip_threshold_rel: f64,
    /// Non-holonomic constraint 1σ on lateral and vertical body velocity (m/s), applied
    /// each epoch as white noise. 0.005: a PIG centred by its cups (a robot on its wheels)
    /// does not slide; 0.02 made the filter pessimistic (mean position NEES ≈ 2 of 3 on
    /// pipeline-short, cross-track σ 2–3 × the error) and the corridor smoother worse.
    pub nhc_std_mps: f64,
    /// Lever arm (body FRD, m) of the point whose lateral/vertical velocity is zero.
    pub nhc_lever_arm_m: [f64; 3],
    /// Prior 1σ (deg) of the IMU's misalignment on the pipe axis in pitch, estimated as a
    /// constant state (gravity makes it quick to learn); a tiny value (1e-6) takes the
    /// IMU's x axis for the pipe's in that plane.
    pub imu_pitch_misalignment_std_deg: f64,
    /// The same in yaw. Only speed changes and the holds of a rolling tool tell it from a
    /// heading error; the launch heading's σ is put on the axis (`Ekf::launch_axis_prior`),
    /// so a wide prior costs nothing where the IMU is aligned (docs/ACCURACY.md, session 16).
    pub imu_yaw_misalignment_std_deg: f64,
    /// Zero-velocity/zero-rate updates whenever every wheel stood still over the epoch
    /// (a stalled PIG), not only in the launcher.
    pub standstill_zupt: bool,
    /// A wheel "stands still" when it moved less than this speed × epoch (m/s).
    pub standstill_speed_mps: f64,
    /// How far past an epoch (s) the wheels must still stand for its standstill updates:
    /// a PIG that starts to creep gets none while it is slower than the threshold. The
    /// online filter waits for the odometer this far ahead; `hold_margin_s` waits as long.
    pub standstill_lookahead_s: f64,
    // --- AGMs ---
    /// Extra 1σ (m) added to run.toml [agm] position_std (marker timing, pass geometry).
    pub agm_extra_std_m: f64,
    /// A position reference (launcher, AGM, receiver) the χ² gate refuses is applied after
    /// scaling the whole P by the factor k that makes its NIS nominal, when k is at most
    /// this (100: σ × 10; the survey is trusted over a covariance that has become
    /// overconfident, as the chapter's junction model does, but a marker far outside ten
    /// times the filter's σ, e.g. a wrong marker id, stays refused and counted). ≤ 1
    /// disables it.
    pub reference_inflation_max: f64,
    /// The largest turn (deg) an IMU gap may have hidden. A position reference refused
    /// after a coasted gap, and not explained by `reference_inflation_max` either, is
    /// tried against a turn about the vertical at the gap's point of up to this
    /// (`Ekf::update_position`): a 0.25 s hole swallowing a 45° factory bend left the
    /// heading 45° off and every later AGM refused. 0 turns it off.
    pub imu_gap_hidden_turn_max_deg: f64,
    /// A velocity-type update (launcher ZUPT/ZARU, non-holonomic constraint, odometer row)
    /// the gate refuses this many times in a row is a filter locked out by its own
    /// overconfidence, not an outlier (an IMU error run.toml cannot express, e.g. a
    /// turn-on bias or a scale-factor error, or a dropout): the velocity and bias
    /// block of P is inflated by the smallest k that makes the update's NIS nominal
    /// and the update is applied. 0 disables it.
    pub lockout_updates: u64,
    /// Largest k of a lock-out recovery (1e8: σ × 10⁴); beyond it the update stays refused.
    pub lockout_inflation_max: f64,
    // --- junction holds ---
    pub junction_model: JunctionModel,
    /// 1σ of the pitch/heading hold (deg): PIG wobble inside a straight pipe.
    pub hold_std_deg: f64,
    /// Seconds after a junction ends before holds resume, and before one starts when they stop.
    pub hold_margin_s: f64,
    /// Initial 1σ (deg) parked on unused clone states.
    pub clone_park_std_deg: f64,
    /// The bend guard ([`crate::bend_guard`]): a held segment whose axis the gyros turn
    /// past what their noise allows ends, and the holds' corrections are undone.
    pub bend_guard: bool,
    /// Its false-alarm probability per epoch in a straight pipe (χ², 2 degrees of
    /// freedom). 1e-7: at 10 epochs/s about one false alarm in 100 days of straight pipe
    /// that matches run.toml's gyro specs.
    pub bend_guard_false_alarm: f64,
    /// ... and the least deflection it calls a bend (deg), whatever the specs say: a
    /// joint's misalignment at a girth weld is a few tenths of a degree at most.
    pub bend_guard_min_deg: f64,
    /// Spacing of its window starts (s); it looks back [`crate::bend_guard::MARKS`] of
    /// them (8 × 8 s: a 1.5° bend at 740 m radius, passed at 0.2 m/s, turns 0.4° in 64 s).
    pub bend_guard_mark_s: f64,
    /// After it ends a hold, the seconds of straight pipe (no window past its threshold)
    /// before a new hold starts: inside a bend the guard only sees a turn past its
    /// threshold, and a hold started there would hold the rest of the bend straight.
    pub bend_guard_probation_s: f64,
    // --- IMU gaps ---
    /// A step longer than this many nominal IMU intervals is a gap the mechanization
    /// coasted across. Not a `[filter]` key: the engine copies `[mechanization]
    /// imu_gap_periods` here, so both stages call the same steps gaps (a snapshot keeps
    /// it beside the config).
    #[serde(skip)]
    pub imu_gap_periods: f64,
    /// 1σ of the PIG's acceleration along its axis while the IMU is silent (m/s²). The
    /// coast holds the speed; over a gap of T it may have changed by this × T (a white
    /// acceleration of density σ²T: speed 1σ σT, along-track position σT²/√3). 0.2: a
    /// PIG's speed swings by about 1 m/s over several seconds in stalls and surges
    /// (pipeline-short: 1–3 m/s). Also the 1σ of the epoch-mean horizontal acceleration
    /// taken as zero by the levelling after a gap.
    pub imu_gap_accel_std_mps2: f64,
    /// 1σ of the pipe axis's turn rate (pitch and heading) while the IMU is silent (deg/s):
    /// the coast holds the axis's direction, so over T it may be off by this × T. 1: a
    /// field bend of a few degrees over several seconds is within 1σ; a factory bend
    /// (tens of degrees in a second) inside a gap is beyond any linear model.
    pub imu_gap_turn_rate_std_deg_s: f64,
    /// 1σ error of the roll rate the coast rolls on (deg/s): a PIG's roll rate follows its
    /// speed (pipeline-short: 6 ± 3 °/m), so a 0.3 m/s speed change moves it by 2 °/s.
    pub imu_gap_roll_rate_std_deg_s: f64,
    /// Seconds after an IMU gap during which each epoch levels the tilt from the
    /// accelerometer ([`crate::Ekf::update_level`]). 1 s: ten epochs pin a coast's
    /// degrees of tilt to a fraction of a degree, after which the NHC and odometer hold it.
    pub imu_gap_level_s: f64,
}

impl Default for FilterConfig {
    fn default() -> Self {
        Self {
            epoch_s: 0.1,
            propagate_interval_s: 0.025,
            gate_probability: 0.9999,
            start_position_std_m: 0.05,
            end_position_std_m: 0.05,
            initial_tilt_std_deg: 1.0,
            initial_velocity_std_mps: 0.01,
            initial_bias_factor: 1.0,
            gyro_scale_std_ppm: 0.0,
            zupt_std_mps: 0.005,
            zaru_extra_std_rad_s: 1e-5,
            odometer_interval_s: 0.5,
            wheel_lever_arms_m: Vec::new(),
            wheel_offset_calibration: true,
            odometer_extra_std_mps: 0.005,
            odometer_scale_rw_per_sqrt_s: 1e-6,
            slip_threshold_mps: 0.05,
            slip_threshold_rel: 0.05,
            nhc_std_mps: 0.005,
            nhc_lever_arm_m: [0.0; 3],
            imu_pitch_misalignment_std_deg: 1.0,
            imu_yaw_misalignment_std_deg: 1.0,
            standstill_zupt: true,
            standstill_speed_mps: 0.002,
            standstill_lookahead_s: 0.3,
            agm_extra_std_m: 0.0,
            reference_inflation_max: 100.0,
            imu_gap_hidden_turn_max_deg: 90.0,
            lockout_updates: 10,
            lockout_inflation_max: 1e8,
            junction_model: JunctionModel::Clone,
            hold_std_deg: 0.05,
            hold_margin_s: 0.3,
            clone_park_std_deg: 10.0,
            bend_guard: true,
            bend_guard_false_alarm: 1e-7,
            bend_guard_min_deg: 0.1,
            bend_guard_mark_s: 8.0,
            bend_guard_probation_s: 16.0,
            imu_gap_periods: pignav_mechanization::gap::DEFAULT_GAP_PERIODS,
            imu_gap_accel_std_mps2: 0.2,
            imu_gap_turn_rate_std_deg_s: 1.0,
            imu_gap_roll_rate_std_deg_s: 2.0,
            imu_gap_level_s: 1.0,
        }
    }
}

impl FilterConfig {
    /// Whether the gyro scale states are estimated (`gyro_scale_std_ppm` > 0).
    pub fn estimates_gyro_scale(&self) -> bool {
        self.gyro_scale_std_ppm > 0.0
    }

    /// The scale states' initial σ (ppm): `gyro_scale_std_ppm`, or when that is 0 a σ
    /// they are parked at uncoupled (a zero variance would make P singular, and the
    /// smoother inverts it).
    pub fn gyro_scale_ppm_or_parked(&self) -> f64 {
        if self.estimates_gyro_scale() {
            self.gyro_scale_std_ppm
        } else {
            1000.0
        }
    }

    /// Whether the wheels' lever arms are learnt rather than configured.
    pub fn learns_wheel_offsets(&self) -> bool {
        self.wheel_offset_calibration && self.wheel_lever_arms_m.is_empty()
    }

    /// Configured lever arm of wheel `i` (zero when not configured).
    pub fn wheel_lever_arm(&self, i: usize) -> Vector3<f64> {
        self.wheel_lever_arms_m
            .get(i)
            .map(|a| Vector3::new(a[0], a[1], a[2]))
            .unwrap_or_else(Vector3::zeros)
    }

    /// Checks values that would make the filter meaningless; names the field.
    pub fn validate(&self) -> Result<(), crate::FilterError> {
        let bad = |field: &str, msg: &str| Err(crate::FilterError::Config(format!("filter.{field}: {msg}")));
        let positive = [
            ("epoch_s", self.epoch_s),
            ("start_position_std_m", self.start_position_std_m),
            ("end_position_std_m", self.end_position_std_m),
            ("initial_tilt_std_deg", self.initial_tilt_std_deg),
            ("initial_velocity_std_mps", self.initial_velocity_std_mps),
            ("initial_bias_factor", self.initial_bias_factor),
            ("zupt_std_mps", self.zupt_std_mps),
            ("odometer_interval_s", self.odometer_interval_s),
            ("nhc_std_mps", self.nhc_std_mps),
            ("hold_std_deg", self.hold_std_deg),
            ("clone_park_std_deg", self.clone_park_std_deg),
            ("bend_guard_min_deg", self.bend_guard_min_deg),
            ("bend_guard_mark_s", self.bend_guard_mark_s),
            ("bend_guard_probation_s", self.bend_guard_probation_s),
            ("imu_gap_accel_std_mps2", self.imu_gap_accel_std_mps2),
            ("imu_gap_turn_rate_std_deg_s", self.imu_gap_turn_rate_std_deg_s),
            ("imu_gap_roll_rate_std_deg_s", self.imu_gap_roll_rate_std_deg_s),
            ("imu_gap_level_s", self.imu_gap_level_s),
        ];
        for (name, v) in positive {
            if !(v.is_finite() && v > 0.0) {
                return bad(name, &format!("must be positive, got {v}"));
            }
        }
        if !(self.propagate_interval_s.is_finite()
            && (0.0..=self.epoch_s).contains(&self.propagate_interval_s))
        {
            return bad(
                "propagate_interval_s",
                &format!(
                    "must be in [0, epoch_s = {}], got {}",
                    self.epoch_s, self.propagate_interval_s
                ),
            );
        }
        if !(self.gyro_scale_std_ppm.is_finite() && (0.0..=1e5).contains(&self.gyro_scale_std_ppm)) {
            return bad(
                "gyro_scale_std_ppm",
                &format!("must be in [0, 100000] ppm, got {}", self.gyro_scale_std_ppm),
            );
        }
        if !(self.gate_probability > 0.0 && self.gate_probability < 1.0) {
            return bad("gate_probability", "must be in (0, 1)");
        }
        for (name, v) in [
            (
                "imu_pitch_misalignment_std_deg",
                self.imu_pitch_misalignment_std_deg,
            ),
            ("imu_yaw_misalignment_std_deg", self.imu_yaw_misalignment_std_deg),
        ] {
            if !(v > 0.0 && v <= 10.0) {
                return bad(
                    name,
                    "must be in (0, 10] (1e-6 takes the IMU's x axis for the pipe's)",
                );
            }
        }
        if !(self.standstill_lookahead_s.is_finite() && (0.0..=10.0).contains(&self.standstill_lookahead_s)) {
            return bad(
                "standstill_lookahead_s",
                &format!("must be in [0, 10] s, got {}", self.standstill_lookahead_s),
            );
        }
        if !(self.bend_guard_false_alarm > 0.0 && self.bend_guard_false_alarm < 1.0) {
            return bad("bend_guard_false_alarm", "must be in (0, 1)");
        }
        Ok(())
    }
}
