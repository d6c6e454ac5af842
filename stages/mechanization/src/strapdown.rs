//! The strapdown mechanization: one IMU increment in, one [`NavState`] out.
//!
//! Algorithm (Savage 1998, Strapdown Inertial Navigation Integration Algorithm Design I/II;
//! Groves 2013 §5.4–5.5), every term second-order accurate or better:
//! - attitude, body side: φ = Δθ_k + (1/12) Δθ_{k−1} × Δθ_k (two-sample coning, Groves
//!   eq. 5.97–5.98), C_b(k)^b(k−1) = Rodrigues(φ) exactly;
//! - attitude, navigation side: ζ = (ω_ie^n + ω_en^n) dt at the interval midpoint,
//!   C_n(k−1)^n(k) = Rodrigues(−ζ); C_b^n(k) = C_n(k−1)^n(k) C_b^n(k−1) C_b(k)^b(k−1);
//! - velocity: Δv_sf^b = C̄(Δθ) Δv + (1/12)(Δθ_{k−1} × Δv_k + Δv_{k−1} × Δθ_k), where
//!   C̄ = ∫₀¹ exp(s[Δθ×]) ds is the exact constant-rate rotation compensation (Groves
//!   §5.5, precision specific-force transformation; its first-order part is ½ Δθ × Δv)
//!   and the second term is sculling;
//!   Δv_sf^n = (I − ½[ζ×]) C_b^n(k−1) Δv_sf^b; gravity and Coriolis at the midpoint;
//! - position: trapezoid of old and new velocity through `geodetic_rates` at the midpoint.
//!
//! Unequal intervals: the coning/sculling terms assume a rate linear in time across the two
//! intervals; for dt_k ≠ dt_{k−1} they are rescaled by 2 dt_k² / (dt_{k−1}(dt_k + dt_{k−1}))
//! (= 1 for equal intervals), and dropped when the ratio exceeds `max_dt_ratio`.
//!
//! Bad increments (non-finite, dt ≤ 0, not later than the state, implausible magnitude)
//! are skipped and counted in [`StepStats`]; they never reach the state. An increment whose
//! start does not meet the state's time is integrated (its own dt) and counted as a
//! discontinuity; the coning/sculling history is dropped across it.
//!
//! IMU gaps ([`crate::GapDetector`]: an increment longer than `imu_gap_periods` nominal
//! intervals) are not integrated: the increment is not an integral of the motion over the
//! gap (ingest builds it from the samples on either side), and integrating it let
//! gravity act for the whole gap against one sample's specific force (98 m/s down after
//! 10 s). The state coasts instead on the most plausible motion of a PIG: the speed
//! held, the PIG rolling on about its axis at the roll rate of the last real increment,
//! the axis turning on at that increment's turn rate decaying over [`TURN_DECAY_S`] (a
//! bend ends), the velocity turning with the axis, position from that velocity. Counted in [`StepStats::coasted_gaps`]; the filter
//! inflates its covariance for the motion that could have happened instead. The roll rate
//! drifts with the PIG's speed and the pipe may bend unseen, so the coast ends with
//! degrees of tilt (8° of roll, 2.3° of pitch after 10 s on pipeline-short); the first
//! quiet increment after the gap (|f| within [`RELEVEL_TOLERANCE_MPS2`] of gravity) sets
//! the roll from its specific force, and after gaps of [`RELEVEL_PITCH_MIN_GAP_S`] or more
//! the pitch too, turning the velocity with the axis ([`StepStats::relevelled_gaps`]). The filter's corrections arrive a feedback delay
//! later, and over that delay a tilt of degrees integrates second-order velocity errors
//! (½ψ²g: 0.1 m/s² at 8°) that its linear error model cannot carry.
//!
//! The first increment (and the first after a discontinuity) has no Δθ_{k−1}: its coning
//! and sculling terms are zero, a one-time error of (1/12)|Δθ_{k−1} × Δθ_k| (≈ 4e-9 rad
//! when starting mid-way in a 4 rad/s rolling turn at 400 Hz, nothing from the launcher).

use crate::{GapDetector, NavState};
use nalgebra::{Matrix3, Vector3};
use pignav_core::attitude::{dcm_from_rotation_vector, orthonormalize, wrap_pi};
use pignav_core::earth::LocalEarth;
use pignav_core::imu::ImuIncrement;
use serde::{Deserialize, Serialize};

/// A post-gap increment levels the tilt when its specific force magnitude is within this
/// of the unaccelerated one (m/s²): a cross-axis acceleration of 0.5 m/s² tilts the
/// levelled roll by at most a/g ≈ 3°; a weld jolt or a tight bend's centripetal
/// acceleration is refused and the next increment tried.
pub const RELEVEL_TOLERANCE_MPS2: f64 = 0.5;

/// Time constant (s) of the turn rate across the axis in a coast: the turn measured just
/// before the gap goes on, decaying, for about this long. A PIG's bends last about a
/// second (a 3D factory bend at 2 m/s: 0.4–1.2 s; the corridor robot's 90° corners 2 s),
/// so a 0.2 s hole in a corner is bridged to 90 % of its turn instead of none, and a
/// 10 s hole adds at most one second's worth of it.
pub const TURN_DECAY_S: f64 = 1.0;

/// Gaps at least this long (s) level the pitch too. A speed change under way tilts a
/// levelled pitch by a/g (1.7° at 0.3 m/s², the 0.1 s gap of tests/bad_input_cli.rs: 105
/// wheel rows gated out), while a coast holds the axis through whatever the pipe did: after
/// 2 s of a field bend (~1 °/s) the held pitch is off by as much, after 10 s through
/// pipeline-short's −4° bend by 2.3°. Shorter gaps level the roll only, which along-axis
/// acceleration does not touch.
pub const RELEVEL_PITCH_MIN_GAP_S: f64 = 2.0;

/// Seconds after a gap during which increments are tried for levelling (then the coast's
/// roll stays, for the filter to correct).
pub const RELEVEL_WINDOW_S: f64 = 0.1;

/// Settings of the mechanization (a `[mechanization]` table of pignav.toml).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct StrapdownConfig {
    /// Re-orthonormalise C_b^n every n steps (0: never). Default 100: the drift of a
    /// product of exact Rodrigues matrices is ~1e-16 per step, so 100 steps keep it
    /// ≤ 1e-14 while costing < 1 ns per step.
    pub orthonormalize_every_n: u32,
    /// Two-sample coning correction (default true). Off only for studies.
    pub coning: bool,
    /// Two-sample sculling correction (default true). Off only for studies.
    pub sculling: bool,
    /// Largest dt_k/dt_{k−1} (or inverse) for which the previous increment still feeds the
    /// coning/sculling terms (default 4): beyond it the linear-rate model across both
    /// intervals is not credible and the step is taken as a first step.
    pub max_dt_ratio: f64,
    /// An increment whose start differs from the state time by more than this (s) counts
    /// as a discontinuity (default 1e-6 s: timestamps print with µs resolution).
    pub time_tolerance_s: f64,
    /// Increments with a mean rate above this (rad/s) are rejected as implausible
    /// (default 100 rad/s, three times the range of a 2000 °/s MEMS gyro).
    pub max_rate_rad_s: f64,
    /// Increments with a mean specific force above this (m/s²) are rejected as
    /// implausible (default 2000 m/s², ≈ 200 g, the range of shock-rated MEMS).
    pub max_specific_force_mps2: f64,
    /// An increment longer than this many nominal intervals (the median of the stream's
    /// first 16) is a gap and is coasted (default 10, [`crate::gap::DEFAULT_GAP_PERIODS`]).
    /// `inf` turns coasting off (the increment is integrated as data).
    pub imu_gap_periods: f64,
}

impl Default for StrapdownConfig {
    fn default() -> Self {
        Self {
            orthonormalize_every_n: 100,
            coning: true,
            sculling: true,
            max_dt_ratio: 4.0,
            time_tolerance_s: 1e-6,
            max_rate_rad_s: 100.0,
            max_specific_force_mps2: 2000.0,
            imu_gap_periods: crate::gap::DEFAULT_GAP_PERIODS,
        }
    }
}

/// Counters of accepted and skipped input.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(default)]
pub struct StepStats {
    /// Increments integrated.
    pub accepted: u64,
    /// Skipped: a non-finite field.
    pub rejected_non_finite: u64,
    /// Skipped: dt ≤ 0.
    pub rejected_dt: u64,
    /// Skipped: end time not later than the state time.
    pub rejected_out_of_order: u64,
    /// Skipped: rate or specific force beyond the configured limits.
    pub rejected_implausible: u64,
    /// Integrated, but the increment's start did not meet the state time.
    pub discontinuities: u64,
    /// Corrections ignored because a component was not finite.
    pub rejected_corrections: u64,
    /// IMU gaps coasted across instead of integrated (not counted in `accepted`).
    pub coasted_gaps: u64,
    /// Coasted gaps whose tilt was levelled from the first quiet increment after them.
    pub relevelled_gaps: u64,
}

impl StepStats {
    /// All skipped increments.
    pub fn rejected(&self) -> u64 {
        self.rejected_non_finite + self.rejected_dt + self.rejected_out_of_order + self.rejected_implausible
    }
}

enum Reject {
    NonFinite,
    Dt,
    OutOfOrder,
    Implausible,
}

/// The strapdown mechanization stage.
#[derive(Debug, Clone)]
pub struct Strapdown {
    config: StrapdownConfig,
    state: NavState,
    gyro_bias_rad_s: Vector3<f64>,
    /// Running gyro scale estimate per axis: raw − bias = scale ⊙ true (1 = none).
    gyro_scale: Vector3<f64>,
    accel_bias_mps2: Vector3<f64>,
    /// The last increment after bias compensation.
    last: Option<ImuIncrement>,
    /// Whether `last` is adjacent to the next increment (feeds coning/sculling).
    history_valid: bool,
    /// (L̇, λ̇, ḣ) of the last step, to extrapolate the midpoint position.
    geodetic_rate_prev: Vector3<f64>,
    /// Mean NED acceleration of the last step, to extrapolate the midpoint velocity.
    accel_ned_prev_mps2: Vector3<f64>,
    steps_since_orthonormalize: u32,
    stats: StepStats,
    gaps: GapDetector,
    /// Until when after a coasted gap an increment may level the tilt.
    relevel_until_t_s: Option<f64>,
    /// The gap was long enough to level the pitch too ([`RELEVEL_PITCH_MIN_GAP_S`]).
    relevel_pitch: bool,
}

impl Strapdown {
    pub fn new(initial: NavState, config: StrapdownConfig) -> Self {
        Self {
            config,
            state: initial,
            gyro_bias_rad_s: Vector3::zeros(),
            gyro_scale: Vector3::repeat(1.0),
            accel_bias_mps2: Vector3::zeros(),
            last: None,
            history_valid: false,
            geodetic_rate_prev: Vector3::zeros(),
            accel_ned_prev_mps2: Vector3::zeros(),
            steps_since_orthonormalize: 0,
            stats: StepStats::default(),
            gaps: GapDetector::new(),
            relevel_until_t_s: None,
            relevel_pitch: false,
        }
    }

    /// Goes on with a gap rule learnt before this strapdown started (the launcher's), so
    /// that a gap right at its start is one: with a fresh rule, 1.1 s lost across the end
    /// of the levelling window was integrated as data and let gravity act alone (10 m
    /// smoothed on pipeline-short).
    pub fn continue_gap_detector(&mut self, gaps: GapDetector) {
        self.gaps = gaps;
    }

    pub fn state(&self) -> &NavState {
        &self.state
    }

    pub fn config(&self) -> &StrapdownConfig {
        &self.config
    }

    pub fn stats(&self) -> &StepStats {
        &self.stats
    }

    pub fn gyro_bias_rad_s(&self) -> Vector3<f64> {
        self.gyro_bias_rad_s
    }

    pub fn accel_bias_mps2(&self) -> Vector3<f64> {
        self.accel_bias_mps2
    }

    /// The running gyro scale estimate per axis (raw − bias = scale ⊙ true).
    pub fn gyro_scale(&self) -> Vector3<f64> {
        self.gyro_scale
    }

    /// The last increment after bias compensation (the filter needs f^b and ω^b for its F
    /// matrix). `None` before the first accepted increment.
    pub fn last_compensated(&self) -> Option<&ImuIncrement> {
        self.last.as_ref()
    }

    /// Sets the running bias estimates (e.g. from a previous run's calibration).
    pub fn set_biases(&mut self, gyro_rad_s: Vector3<f64>, accel_mps2: Vector3<f64>) {
        self.gyro_bias_rad_s = gyro_rad_s;
        self.accel_bias_mps2 = accel_mps2;
    }

    /// One IMU increment (bias-compensated inside with the running bias estimates).
    /// A bad increment is skipped and counted in [`Strapdown::stats`].
    pub fn step(&mut self, inc: &ImuIncrement) -> &NavState {
        if let Err(r) = self.check(inc) {
            let s = &mut self.stats;
            match r {
                Reject::NonFinite => s.rejected_non_finite += 1,
                Reject::Dt => s.rejected_dt += 1,
                Reject::OutOfOrder => s.rejected_out_of_order += 1,
                Reject::Implausible => s.rejected_implausible += 1,
            }
            return &self.state;
        }
        if (inc.t_s - inc.dt_s - self.state.t_s).abs() > self.config.time_tolerance_s {
            self.stats.discontinuities += 1;
            self.history_valid = false;
        }
        if self.gaps.observe(inc.dt_s, self.config.imu_gap_periods) {
            self.coast(inc.t_s, inc.dt_s);
            self.stats.coasted_gaps += 1;
            return &self.state;
        }
        let comp = ImuIncrement {
            t_s: inc.t_s,
            dt_s: inc.dt_s,
            dtheta_rad: (inc.dtheta_rad - self.gyro_bias_rad_s * inc.dt_s).component_div(&self.gyro_scale),
            dv_mps: inc.dv_mps - self.accel_bias_mps2 * inc.dt_s,
        };
        if let Some(until) = self.relevel_until_t_s {
            self.relevel(&comp, until);
        }
        self.integrate(&comp);
        self.last = Some(comp);
        self.history_valid = true;
        self.stats.accepted += 1;
        &self.state
    }

    fn check(&self, inc: &ImuIncrement) -> Result<(), Reject> {
        let finite = inc.t_s.is_finite()
            && inc.dt_s.is_finite()
            && inc.dtheta_rad.iter().all(|x| x.is_finite())
            && inc.dv_mps.iter().all(|x| x.is_finite());
        if !finite {
            return Err(Reject::NonFinite);
        }
        if inc.dt_s <= 0.0 {
            return Err(Reject::Dt);
        }
        if inc.t_s <= self.state.t_s {
            return Err(Reject::OutOfOrder);
        }
        if inc.dtheta_rad.norm() > self.config.max_rate_rad_s * inc.dt_s
            || inc.dv_mps.norm() > self.config.max_specific_force_mps2 * inc.dt_s
        {
            return Err(Reject::Implausible);
        }
        Ok(())
    }

    /// Previous compensated increment and the interval-ratio scale of the two-sample terms.
    fn history(&self, dt_s: f64) -> (Vector3<f64>, Vector3<f64>, f64) {
        match (&self.last, self.history_valid) {
            (Some(p), true) => {
                let ratio = dt_s / p.dt_s;
                let r = self.config.max_dt_ratio;
                if ratio > r || ratio * r < 1.0 {
                    return (Vector3::zeros(), Vector3::zeros(), 0.0);
                }
                // Linear rate across both intervals (Savage 1998 two-sample, unequal dt).
                let scale = 2.0 * dt_s * dt_s / (p.dt_s * (dt_s + p.dt_s));
                (p.dtheta_rad, p.dv_mps, scale)
            }
            _ => (Vector3::zeros(), Vector3::zeros(), 0.0),
        }
    }

    fn integrate(&mut self, inc: &ImuIncrement) {
        let dt = inc.dt_s;
        let dth = &inc.dtheta_rad;
        let dv = &inc.dv_mps;
        let (dth_p, dv_p, scale) = self.history(dt);
        let s = self.state;

        // Body side: two-sample coning, Groves eq. 5.97–5.98 / Savage 1998 vol. I ch. 7.
        let phi = if self.config.coning {
            dth + dth_p.cross(dth) * (scale / 12.0)
        } else {
            *dth
        };
        let c_bb = dcm_from_rotation_vector(&phi);

        // Specific-force velocity increment in b(k−1): rotation compensation + sculling.
        let mut dv_sf_b = dv + rotation_compensation(dth, dv);
        if self.config.sculling {
            // Two-sample sculling, Savage 1998 vol. I ch. 7 / Groves §5.5.
            dv_sf_b += (dth_p.cross(dv) + dv_p.cross(dth)) * (scale / 12.0);
        }

        // Midpoint of the interval, extrapolated from the last step (second-order).
        let half = 0.5 * dt;
        let lat_mid = s.lat_rad + half * self.geodetic_rate_prev.x;
        let h_mid = s.h_m + half * self.geodetic_rate_prev.z;
        let v_pred = s.v_ned_mps + self.accel_ned_prev_mps2 * half;
        // One sin/cos and sqrt serve the radii, gravity and both rates at the midpoint.
        let earth = LocalEarth::new(lat_mid, h_mid);
        let w_ie = earth.earth_rate_ned();
        let w_en = earth.transport_rate_ned(&v_pred);
        let zeta = (w_ie + w_en) * dt;

        // Resolve in n(k): mean of C_n(k−1)^n(t) over the interval is I − ½[ζ×] (Groves §5.5).
        let dv_b_in_n = s.c_bn * dv_sf_b;
        let dv_sf_n = dv_b_in_n - zeta.cross(&dv_b_in_n) * 0.5;
        let g = earth.gravity_ned();
        let v_mid = s.v_ned_mps + (dv_sf_n + g * dt) * 0.5;
        // Groves §5.4 velocity equation: gravity and Coriolis at the midpoint.
        let dv_n = dv_sf_n + (g - (w_ie * 2.0 + w_en).cross(&v_mid)) * dt;
        let v_new = s.v_ned_mps + dv_n;

        // Exact separation of body and navigation-frame rotations (Savage 1998 vol. I ch. 7).
        let c_nn = dcm_from_rotation_vector(&(-zeta));
        let mut c_bn = c_nn * s.c_bn * c_bb;
        self.steps_since_orthonormalize += 1;
        let n = self.config.orthonormalize_every_n;
        if n > 0 && self.steps_since_orthonormalize >= n {
            c_bn = orthonormalize(&c_bn);
            self.steps_since_orthonormalize = 0;
        }

        // Trapezoidal position, Groves eq. 5.56 at the midpoint latitude/height.
        let rates = earth.geodetic_rates(&((s.v_ned_mps + v_new) * 0.5));
        let mut lon = s.lon_rad + rates.y * dt;
        if lon.abs() > std::f64::consts::PI {
            lon = wrap_pi(lon);
        }
        self.state = NavState {
            t_s: inc.t_s,
            lat_rad: s.lat_rad + rates.x * dt,
            lon_rad: lon,
            h_m: s.h_m + rates.z * dt,
            v_ned_mps: v_new,
            c_bn,
        };
        self.geodetic_rate_prev = rates;
        self.accel_ned_prev_mps2 = dv_n / dt;
    }

    /// The nominal interval of the stream once fixed (see [`GapDetector`]).
    pub fn nominal_dt_s(&self) -> Option<f64> {
        self.gaps.nominal_dt_s()
    }

    /// After a coasted gap: levels the roll (and after a long gap the pitch) from this
    /// increment's specific force when it is quiet (see [`RELEVEL_TOLERANCE_MPS2`]); the
    /// window closes when it did, or at `until`.
    fn relevel(&mut self, comp: &ImuIncrement, until: f64) {
        if comp.t_s > until {
            self.relevel_until_t_s = None;
            return;
        }
        let s = self.state;
        let earth = LocalEarth::new(s.lat_rad, s.h_m);
        let w_ie = earth.earth_rate_ned();
        let w_en = earth.transport_rate_ned(&s.v_ned_mps);
        // The specific force of motion along the axis at constant speed, Groves eq. 5.54
        // with v̇ the centripetal ω_nb × v of the turn this increment measures (a corner
        // taken at 1 m/s on a 1.3 m radius pulls 0.75 m/s² sideways: taken for gravity it
        // tilted the roll by 4°, and the velocity stopped turning).
        let w_nb_b = comp.rate_rad_s() - s.c_bn.tr_mul(&(w_ie + w_en));
        // Along the axis only: the coast's velocity may be off the (levelled) axis, and the
        // roll rate times that offset is no acceleration of the PIG.
        let v_axis = Vector3::new(s.c_bn.tr_mul(&s.v_ned_mps).x, 0.0, 0.0);
        let a_turn = s.c_bn * w_nb_b.cross(&v_axis);
        let f0 = a_turn - earth.gravity_ned() + (w_ie * 2.0 + w_en).cross(&s.v_ned_mps);
        // Mean specific force resolved at the increment's start attitude, with the body's
        // rotation over the increment compensated (Groves §5.5; without it a 15 °/s roll
        // tilts the levelling by half an increment's roll, 3e-4 rad at 400 Hz).
        let f_n = s.c_bn * (comp.dv_mps + rotation_compensation(&comp.dtheta_rad, &comp.dv_mps)) / comp.dt_s;
        if (f_n.norm() - f0.norm()).abs() > RELEVEL_TOLERANCE_MPS2 {
            return;
        }
        // Roll first: the angle about the body axis between the measured and the expected
        // specific force's (y, z) parts, roll = atan2(−f_y, −f_z) (Groves eq. 5.101), which
        // the PIG's acceleration along its axis (f_x) does not touch. C_b^n R_x(δφ): the
        // body turned about its own axis.
        let f_b = s.c_bn.tr_mul(&f_n);
        let f0_b = s.c_bn.tr_mul(&f0);
        let d_roll = wrap_pi((-f_b.y).atan2(-f_b.z) - (-f0_b.y).atan2(-f0_b.z));
        let c_rolled = s.c_bn * dcm_from_rotation_vector(&Vector3::new(d_roll, 0.0, 0.0));
        self.state.c_bn = c_rolled;
        if self.relevel_pitch {
            // Then what is left, the axis's tilt: the rotation taking the measured direction
            // onto the expected one, about an axis normal to both (near-vertical) vectors,
            // so the heading stays (done after the roll, the heading would otherwise take
            // the product of the roll and pitch errors: degrees after a 10 s coast). The
            // velocity turns with it: a PIG moves along its axis, and the axis's tilt error
            // is the pipe's unseen bend, which turned the velocity as much (the coast held
            // both).
            let (a, b) = ((c_rolled * f_b).normalize(), f0.normalize());
            let axis = a.cross(&b);
            let sin = axis.norm();
            if sin > 0.0 {
                let angle = sin.atan2(a.dot(&b));
                let r = dcm_from_rotation_vector(&(axis * (angle / sin)));
                self.state.c_bn = r * c_rolled;
                self.state.v_ned_mps = r * s.v_ned_mps;
            }
        }
        self.relevel_until_t_s = None;
        self.stats.relevelled_gaps += 1;
    }

    /// Coasts across an IMU gap ending at `t_s`, `dt_s` long (see the module notes). The
    /// increment's own Δθ and Δv are not used; what is recorded as the last compensated
    /// increment is the one the coasted motion implies, so the filter linearises about it.
    fn coast(&mut self, t_s: f64, dt_s: f64) {
        let s = self.state;
        // Midpoint latitude and height from the last step's rates (the speed is held).
        let half = 0.5 * dt_s;
        let lat_mid = s.lat_rad + half * self.geodetic_rate_prev.x;
        let h_mid = s.h_m + half * self.geodetic_rate_prev.z;
        let earth = LocalEarth::new(lat_mid, h_mid);
        let w_ie = earth.earth_rate_ned();
        let w_in = w_ie + earth.transport_rate_ned(&s.v_ned_mps);
        // Body rate relative to the local-level frame from the last real increment:
        // ω_nb^b = ω_ib^b − C_n^b ω_in^n (Groves eq. 5.35).
        let w_nb = self
            .last
            .map_or(Vector3::zeros(), |p| p.rate_rad_s() - s.c_bn.tr_mul(&w_in));
        // The roll goes on at its rate; the turn across the axis decays with
        // TURN_DECAY_S (∫ e^{−t/τ} dt over the gap): a bend goes on for a short gap and
        // ends within a long one.
        let turn_s = TURN_DECAY_S * (1.0 - (-dt_s / TURN_DECAY_S).exp());
        let phi = Vector3::new(w_nb.x * dt_s, w_nb.y * turn_s, w_nb.z * turn_s);
        let mut c_bn = s.c_bn * dcm_from_rotation_vector(&phi);
        self.steps_since_orthonormalize += 1;
        let n = self.config.orthonormalize_every_n;
        if n > 0 && self.steps_since_orthonormalize >= n {
            c_bn = orthonormalize(&c_bn);
            self.steps_since_orthonormalize = 0;
        }
        // The velocity turns with the axis (a PIG moves along it): the smallest rotation
        // taking the old axis onto the new one. Position from the mean of the two
        // velocities, Groves eq. 5.56 at the midpoint.
        let (u0, u1) = (s.c_bn.column(0).into_owned(), c_bn.column(0).into_owned());
        let axis = u0.cross(&u1);
        let sin = axis.norm();
        let v = if sin > 0.0 {
            dcm_from_rotation_vector(&(axis * (sin.atan2(u0.dot(&u1)) / sin))) * s.v_ned_mps
        } else {
            s.v_ned_mps
        };
        let rates = earth.geodetic_rates(&((s.v_ned_mps + v) * 0.5));
        let mut lon = s.lon_rad + rates.y * dt_s;
        if lon.abs() > std::f64::consts::PI {
            lon = wrap_pi(lon);
        }
        self.state = NavState {
            t_s,
            lat_rad: s.lat_rad + rates.x * dt_s,
            lon_rad: lon,
            h_m: s.h_m + rates.z * dt_s,
            v_ned_mps: v,
            c_bn,
        };
        // What an IMU would have measured on the coasted motion, resolved at the end
        // attitude: ω_ib^b = φ / T + C_n^b ω_in^n; f^b = C_n^b (−g + (2ω_ie + ω_en) × v),
        // the specific force of unaccelerated motion (Groves eq. 5.54 with v̇ = 0). The
        // filter reads the extrapolated turn back from it.
        let w_ib_b = phi / dt_s + c_bn.tr_mul(&w_in);
        let f_b = c_bn.tr_mul(&(-earth.gravity_ned() + (w_ie + w_in).cross(&v)));
        self.last = Some(ImuIncrement {
            t_s,
            dt_s,
            dtheta_rad: w_ib_b * dt_s,
            dv_mps: f_b * dt_s,
        });
        // No coning/sculling history across a gap: the next increment starts afresh.
        self.history_valid = false;
        self.relevel_until_t_s = Some(t_s + RELEVEL_WINDOW_S);
        self.relevel_pitch = dt_s >= RELEVEL_PITCH_MIN_GAP_S;
        self.geodetic_rate_prev = rates;
        self.accel_ned_prev_mps2 = Vector3::zeros();
    }

    /// Closed-loop feedback (see [`crate::NavCorrection`] for the sign conventions).
    /// A correction with a non-finite component is ignored and counted.
    pub fn apply_correction(&mut self, c: &crate::NavCorrection) {
        if !c.is_finite() {
            self.stats.rejected_corrections += 1;
            return;
        }
        self.state = self.state.corrected(c);
        self.gyro_bias_rad_s += c.gyro_bias_delta_rad_s;
        // Multiplied, not added: a zero delta leaves the estimate exactly as it was.
        self.gyro_scale
            .component_mul_assign(&(Vector3::repeat(1.0) + c.gyro_scale_delta));
        self.accel_bias_mps2 += c.accel_bias_delta_mps2;
    }

    /// A plain serde snapshot that restores bit-identical behaviour through [`Strapdown::thaw`].
    pub fn freeze(&self) -> StrapdownSnapshot {
        let s = &self.state;
        StrapdownSnapshot {
            config: self.config.clone(),
            t_s: s.t_s,
            lat_rad: s.lat_rad,
            lon_rad: s.lon_rad,
            h_m: s.h_m,
            v_ned_mps: s.v_ned_mps.into(),
            c_bn_rows: [
                [s.c_bn[(0, 0)], s.c_bn[(0, 1)], s.c_bn[(0, 2)]],
                [s.c_bn[(1, 0)], s.c_bn[(1, 1)], s.c_bn[(1, 2)]],
                [s.c_bn[(2, 0)], s.c_bn[(2, 1)], s.c_bn[(2, 2)]],
            ],
            gyro_bias_rad_s: self.gyro_bias_rad_s.into(),
            gyro_scale: self.gyro_scale.into(),
            accel_bias_mps2: self.accel_bias_mps2.into(),
            last_compensated: self.last.map(|i| IncrementSnapshot {
                t_s: i.t_s,
                dt_s: i.dt_s,
                dtheta_rad: i.dtheta_rad.into(),
                dv_mps: i.dv_mps.into(),
            }),
            history_valid: self.history_valid,
            geodetic_rate_prev: self.geodetic_rate_prev.into(),
            accel_ned_prev_mps2: self.accel_ned_prev_mps2.into(),
            steps_since_orthonormalize: self.steps_since_orthonormalize,
            stats: self.stats,
            gaps: self.gaps.clone(),
            relevel_until_t_s: self.relevel_until_t_s,
            relevel_pitch: self.relevel_pitch,
        }
    }

    /// Restores a [`Strapdown::freeze`] snapshot.
    pub fn thaw(s: &StrapdownSnapshot) -> Self {
        let r = &s.c_bn_rows;
        let state = NavState {
            t_s: s.t_s,
            lat_rad: s.lat_rad,
            lon_rad: s.lon_rad,
            h_m: s.h_m,
            v_ned_mps: s.v_ned_mps.into(),
            c_bn: Matrix3::new(
                r[0][0], r[0][1], r[0][2], r[1][0], r[1][1], r[1][2], r[2][0], r[2][1], r[2][2],
            ),
        };
        Self {
            config: s.config.clone(),
            state,
            gyro_bias_rad_s: s.gyro_bias_rad_s.into(),
            gyro_scale: s.gyro_scale.into(),
            accel_bias_mps2: s.accel_bias_mps2.into(),
            last: s.last_compensated.as_ref().map(|i| ImuIncrement {
                t_s: i.t_s,
                dt_s: i.dt_s,
                dtheta_rad: i.dtheta_rad.into(),
                dv_mps: i.dv_mps.into(),
            }),
            history_valid: s.history_valid,
            geodetic_rate_prev: s.geodetic_rate_prev.into(),
            accel_ned_prev_mps2: s.accel_ned_prev_mps2.into(),
            steps_since_orthonormalize: s.steps_since_orthonormalize,
            stats: s.stats,
            gaps: s.gaps.clone(),
            relevel_until_t_s: s.relevel_until_t_s,
            relevel_pitch: s.relevel_pitch,
        }
    }
}

fn unit_scale() -> [f64; 3] {
    [1.0; 3]
}

/// (C̄ − I) Δv with C̄ = ∫₀¹ exp(s[Δθ×]) ds = I + (1−cos a)/a² [Δθ×] + (1 − sin a / a)/a² [Δθ×]²,
/// a = |Δθ| (Groves §5.5): exact for a constant rate, so its second-order part
/// (1/6) Δθ × (Δθ × Δv) — a systematic error in a pitching bend otherwise — is kept.
fn rotation_compensation(dth: &Vector3<f64>, dv: &Vector3<f64>) -> Vector3<f64> {
    let a2 = dth.norm_squared();
    // Taylor series to a⁶ below a = 0.1: truncation < 3e-15 relative.
    let (f1, f2) = if a2 < 1e-2 {
        (
            0.5 - a2 * (1.0 / 24.0 - a2 * (1.0 / 720.0 - a2 / 40_320.0)),
            1.0 / 6.0 - a2 * (1.0 / 120.0 - a2 * (1.0 / 5040.0 - a2 / 362_880.0)),
        )
    } else {
        let a = a2.sqrt();
        ((1.0 - a.cos()) / a2, (1.0 - a.sin() / a) / a2)
    };
    let c1 = dth.cross(dv);
    c1 * f1 + dth.cross(&c1) * f2
}

/// An [`ImuIncrement`] in plain serde form.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct IncrementSnapshot {
    pub t_s: f64,
    pub dt_s: f64,
    pub dtheta_rad: [f64; 3],
    pub dv_mps: [f64; 3],
}

/// Everything [`Strapdown`] carries between steps, as plain numbers (a checkpoint).
/// Text formats must round-trip f64 exactly (serde_json needs its `float_roundtrip`
/// feature; TOML and JSON via ryu print shortest-exact).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StrapdownSnapshot {
    pub config: StrapdownConfig,
    pub t_s: f64,
    pub lat_rad: f64,
    pub lon_rad: f64,
    pub h_m: f64,
    pub v_ned_mps: [f64; 3],
    /// C_b^n, row-major.
    pub c_bn_rows: [[f64; 3]; 3],
    pub gyro_bias_rad_s: [f64; 3],
    /// Absent in older snapshots: no scale estimated.
    #[serde(default = "unit_scale")]
    pub gyro_scale: [f64; 3],
    pub accel_bias_mps2: [f64; 3],
    pub last_compensated: Option<IncrementSnapshot>,
    pub history_valid: bool,
    pub geodetic_rate_prev: [f64; 3],
    pub accel_ned_prev_mps2: [f64; 3],
    pub steps_since_orthonormalize: u32,
    pub stats: StepStats,
    /// The gap rule's nominal interval (absent in older snapshots: learnt afresh).
    #[serde(default)]
    pub gaps: GapDetector,
    /// Open levelling window after a coasted gap.
    #[serde(default)]
    pub relevel_until_t_s: Option<f64>,
    /// Whether that levelling includes the pitch.
    #[serde(default)]
    pub relevel_pitch: bool,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rotation_compensation_series_and_closed_form_agree() {
        let dv = Vector3::new(0.01, -0.02, -0.0245);
        let axis = Vector3::new(0.3, -0.5, 0.8).normalize();
        // Just below / above the switch at a = 0.1.
        let below = rotation_compensation(&(axis * (0.1 - 1e-12)), &dv);
        let above = rotation_compensation(&(axis * (0.1 + 1e-12)), &dv);
        assert!((below - above).norm() < 1e-16 * 1e3, "{}", (below - above).norm());
        // Constant rate: C̄ Δv equals the fine quadrature of exp(s[Δθ×]) Δv.
        let dth = axis * 0.7;
        let n = 20_000;
        let mut q = Vector3::zeros();
        for i in 0..n {
            let s = (i as f64 + 0.5) / n as f64;
            q += dcm_from_rotation_vector(&(dth * s)) * dv / n as f64;
        }
        let exact = dv + rotation_compensation(&dth, &dv);
        // Midpoint rule error ≈ a²/(24 n²) |Δv| ≈ 4e-12.
        assert!((q - exact).norm() < 1e-11, "{}", (q - exact).norm());
    }

    #[test]
    fn dt_scale_is_one_for_equal_intervals() {
        let mut sd = Strapdown::new(
            NavState {
                t_s: 0.0,
                lat_rad: 0.5,
                lon_rad: 0.0,
                h_m: 0.0,
                v_ned_mps: Vector3::zeros(),
                c_bn: Matrix3::identity(),
            },
            StrapdownConfig::default(),
        );
        sd.last = Some(ImuIncrement {
            t_s: 0.0,
            dt_s: 0.0025,
            ..Default::default()
        });
        sd.history_valid = true;
        assert_eq!(sd.history(0.0025).2, 1.0);
        assert!((sd.history(0.005).2 - 2.0 * 0.005 * 0.005 / (0.0025 * 0.0075)).abs() < 1e-15);
        assert_eq!(sd.history(0.0025 * 4.5).2, 0.0);
        assert_eq!(sd.history(0.0025 / 4.5).2, 0.0);
    }
}
