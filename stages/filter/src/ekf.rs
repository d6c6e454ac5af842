//! The closed-loop error-state EKF.
//!
//! Protocol, per IMU sample and per epoch (`epoch_s`, e.g. 10 Hz):
//! 1. [`Ekf::predict`] with the nominal state after the mechanization step and the
//!    bias-compensated increment of that step. It accumulates the mean specific force
//!    and attitude, propagates P every `propagate_interval_s` of data, and returns `true`
//!    when an epoch is due (P is then brought to the epoch time: P_{k|k−1}).
//! 2. Any of the `update_*` methods, all evaluated at the same nominal state; they
//!    accumulate the error estimate x̂ (innovations are taken against z − h(nominal) − H x̂).
//! 3. [`Ekf::feedback`]: the correction to apply to the mechanization; x̂ is reset to
//!    zero (odometer scales and segment holds are corrected inside the filter).
//! 4. [`Ekf::close_epoch`] with the corrected nominal state: returns the epoch record
//!    (for the RTS smoother and the trajectory output).
//!
//! Every update is χ²-gated on its whole innovation vector; rejections are counted.

use crate::bend_guard::{BendGuard, Deflection, DeflectionNoise};
use crate::chi2::chi2_quantile;
use crate::config::{FilterConfig, JunctionModel};
use crate::held_axis::HeldAxis;
use crate::junction::Phase;
use crate::model::{coast_matrix, system_matrix, BiasModel, Linearization, NoiseDensities};
use crate::record::{EpochRecord, HiddenTurn, NavSnapshot};
use crate::state::*;
use crate::wheel_offsets::WheelOffsets;
use crate::FilterError;
use nalgebra::{DMatrix, DVector, Matrix2x3, Matrix3, Vector3};
use pignav_core::attitude::{dcm_from_rotation_vector, skew, wrap_pi};
use pignav_core::earth;
use pignav_core::imu::ImuIncrement;
use pignav_core::runfolder::RunConfig;
use pignav_mechanization::{GapDetector, NavCorrection, NavState, Strapdown};
use serde::{Deserialize, Serialize};

/// Where the PIG stands still, for [`Ekf::update_static`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Standstill {
    /// The `static_s` of run.toml `[start]`.
    Launcher,
    /// The wheels stopped later in the run (`standstill_zupt`), the receiver included.
    Stall,
}

/// The pipe axis's direction and its error model ([`Ekf::pipe_axis`]).
pub(crate) struct PipeAxis {
    pub(crate) pitch_rad: f64,
    pub(crate) heading_rad: f64,
    /// ∂(pitch, heading)/∂ψ, est − true.
    pub(crate) d_att: Matrix2x3<f64>,
    /// ∂(pitch, heading)/∂(misalignment error), est − true.
    pub(crate) d_mis: nalgebra::Matrix2<f64>,
    /// The axis u (NED, unit) and ∂u/∂ψ, ∂u/∂(misalignment error), est − true.
    pub(crate) u_ned: Vector3<f64>,
    pub(crate) du_att: Matrix3<f64>,
    pub(crate) du_mis: nalgebra::Matrix3x2<f64>,
}

impl PipeAxis {
    /// ∂/∂ψ and ∂/∂(misalignment error) of the axis's components along the rows of
    /// `across` (est − true).
    pub(crate) fn sensitivities_across(
        &self,
        across: &Matrix2x3<f64>,
    ) -> (Matrix2x3<f64>, nalgebra::Matrix2<f64>) {
        (across * self.du_att, across * self.du_mis)
    }
}

/// Accepted / rejected counts of one kind of update.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct UpdateCount {
    pub accepted: u64,
    pub rejected: u64,
    /// Refusals since the last accepted update (`lockout_updates`).
    #[serde(default)]
    pub rejected_in_a_row: u64,
}

/// What the filter did and refused, for logs and tests.
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct FilterStats {
    pub epochs: u64,
    pub propagations: u64,
    pub zupt: UpdateCount,
    pub zaru: UpdateCount,
    pub nhc: UpdateCount,
    /// Per wheel row.
    pub odometer: UpdateCount,
    pub position: UpdateCount,
    /// Position references the gate refused that were applied after inflating P
    /// (`reference_inflation_max`).
    #[serde(default)]
    pub position_inflated: u64,
    /// Velocity-type updates applied after a lock-out recovery (`lockout_updates`).
    #[serde(default)]
    pub lockout_recoveries: u64,
    /// Position references applied as the turn an IMU gap hid (`imu_gap_hidden_turn_max_deg`).
    #[serde(default)]
    pub position_reanchored: u64,
    pub hold: UpdateCount,
    /// Wheel readings excluded as slipping, per wheel.
    pub slip_exclusions: [u64; MAX_FILTER_WHEELS],
    /// Odometer intervals whose wheels were compared with the INS (each wheel's reading
    /// then counts once in `odometer` or `slip_exclusions`).
    #[serde(default)]
    pub odometer_intervals: u64,
    pub segments_started: u64,
    /// Turns of a held axis the bend guard found past the gyros' noise; each ends a hold
    /// or restarts the probation after one.
    #[serde(default)]
    pub bend_guard_breaks: u64,
    /// Updates called outside an epoch (between `close_epoch` and the next due epoch).
    pub out_of_epoch_updates: u64,
    /// IMU gaps propagated with the coast model and its inflation ([`Ekf::predict`]).
    #[serde(default)]
    pub imu_gaps: u64,
    /// Levelling updates in the window after an IMU gap ([`Ekf::update_level`]).
    #[serde(default)]
    pub level: UpdateCount,
    /// Epochs given zero-velocity and zero-rate updates at a stall (wheels standing still
    /// outside the launcher, [`Standstill::Stall`]).
    #[serde(default)]
    pub stall_epochs: u64,
}

/// The outcome of one update call.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct UpdateReport {
    /// Rows applied.
    pub rows_used: usize,
    /// Rows refused by the gate or the slip test.
    pub rows_rejected: usize,
    /// Normalized innovation squared of the (last) gated group, when computed.
    pub nis: Option<f64>,
}

impl UpdateReport {
    fn none() -> Self {
        Self {
            rows_used: 0,
            rows_rejected: 0,
            nis: None,
        }
    }
}

/// One linear measurement row: z − h(nominal) ≈ h x + noise of variance `r`.
#[derive(Debug, Clone, Copy)]
struct MeasRow {
    h: Row,
    y: f64,
    r: f64,
}

/// Sums over the current propagation interval.
#[derive(Debug, Clone, Copy, Default, Serialize, Deserialize)]
pub(crate) struct PropAccum {
    pub(crate) dt_s: f64,
    pub(crate) samples: usize,
    pub(crate) f_ned_dt: [f64; 3],
    pub(crate) c_dt: [f64; 9],
    /// Σ C_b^n diag(Δθ) (absent in older snapshots).
    #[serde(default)]
    pub(crate) c_dtheta: [f64; 9],
}

/// Sums of body velocity and compensated angle over an interval (NHC, ZARU, odometer).
#[derive(Debug, Clone, Copy, Default, Serialize, Deserialize)]
pub(crate) struct MotionAccum {
    pub(crate) dt_s: f64,
    pub(crate) vb_dt: [f64; 3],
    pub(crate) dtheta: [f64; 3],
}

impl MotionAccum {
    fn add(&mut self, vb: &Vector3<f64>, inc: &ImuIncrement) {
        self.dt_s += inc.dt_s;
        for i in 0..3 {
            self.vb_dt[i] += vb[i] * inc.dt_s;
            self.dtheta[i] += inc.dtheta_rad[i];
        }
    }
    fn mean_body_velocity(&self) -> Vector3<f64> {
        Vector3::from(self.vb_dt) / self.dt_s
    }
    fn mean_rate(&self) -> Vector3<f64> {
        Vector3::from(self.dtheta) / self.dt_s
    }
    fn plus(&self, o: &MotionAccum) -> MotionAccum {
        MotionAccum {
            dt_s: self.dt_s + o.dt_s,
            vb_dt: std::array::from_fn(|i| self.vb_dt[i] + o.vb_dt[i]),
            dtheta: std::array::from_fn(|i| self.dtheta[i] + o.dtheta[i]),
        }
    }
    /// The share `f` of the interval, the motion taken as uniform inside one IMU step.
    fn scaled(&self, f: f64) -> MotionAccum {
        MotionAccum {
            dt_s: self.dt_s * f,
            vb_dt: self.vb_dt.map(|v| v * f),
            dtheta: self.dtheta.map(|v| v * f),
        }
    }
}

/// The INS motion of one IMU step, ending at `t_end_s`.
#[derive(Debug, Clone, Copy, Default, Serialize, Deserialize)]
pub(crate) struct MotionStep {
    pub(crate) t_end_s: f64,
    pub(crate) motion: MotionAccum,
}

impl MotionStep {
    pub(crate) fn t_start_s(&self) -> f64 {
        self.t_end_s - self.motion.dt_s
    }
    /// (the part up to `t_s`, the part after it).
    fn split_at(&self, t_s: f64) -> (MotionAccum, MotionStep) {
        let f = ((t_s - self.t_start_s()) / self.motion.dt_s).clamp(0.0, 1.0);
        let rest = MotionStep {
            t_end_s: self.t_end_s,
            motion: self.motion.scaled(1.0 - f),
        };
        (self.motion.scaled(f), rest)
    }
}

/// IMU steps kept between odometer samples before the oldest are merged (32 s at 1 kHz):
/// only the newest steps are ever split, at the time of an odometer sample.
pub(crate) const MAX_MOTION_STEPS: usize = 1 << 15;

/// The pitch/heading held in the current straight segment.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Hold {
    pub segment: u64,
    pub pitch_rad: f64,
    pub heading_rad: f64,
    /// Absent with `bend_guard = false` (and in older snapshots).
    #[serde(default)]
    pub guard: Option<BendGuard>,
    /// After the bend guard ended the last hold, nothing is held before this time: the
    /// guard watches the gyros alone until the pipe has been straight for
    /// `bend_guard_probation_s`, and a hold then starts afresh.
    #[serde(default)]
    pub probation_until_t_s: Option<f64>,
    /// The clone model's held axis (absent in older snapshots: built from pitch/heading).
    #[serde(default)]
    pub held: Option<HeldAxis>,
}

impl Hold {
    /// The held axis of the clone model.
    pub fn held_axis(&self) -> HeldAxis {
        self.held
            .unwrap_or_else(|| HeldAxis::from_pitch_heading(self.pitch_rad, self.heading_rad))
    }
}

/// Odometer bookkeeping between odometer updates: the sample the next interval starts at
/// and the INS motion since, step by step, so that an interval runs from one real
/// odometer sample to another whatever the odometer's rate (interpolating the wheel
/// distances to epoch times instead put a 1 Hz odometer's interpolation error of
/// a·T²/8 ≈ 4 cm into every speed).
#[derive(Debug, Clone, Default, Serialize, Deserialize)]
pub(crate) struct OdoState {
    /// (t_s, wheel distances) of the sample the pending interval starts at.
    pub(crate) last_sample: Option<(f64, Vec<f64>)>,
    pub(crate) steps: std::collections::VecDeque<MotionStep>,
}

impl OdoState {
    pub(crate) fn push_step(&mut self, t_end_s: f64, motion: MotionAccum) {
        if self.last_sample.is_none() {
            return;
        }
        self.steps.push_back(MotionStep { t_end_s, motion });
        if self.steps.len() > MAX_MOTION_STEPS {
            if let (Some(a), Some(b)) = (self.steps.pop_front(), self.steps.pop_front()) {
                self.steps.push_front(MotionStep {
                    t_end_s: b.t_end_s,
                    motion: a.motion.plus(&b.motion),
                });
            }
        }
    }

    /// The INS motion from the pending interval's start up to `t_s`.
    pub(crate) fn motion_until(&self, t_s: f64) -> MotionAccum {
        let mut sum = MotionAccum::default();
        for step in &self.steps {
            if step.t_end_s <= t_s {
                sum = sum.plus(&step.motion);
            } else {
                if step.t_start_s() < t_s {
                    sum = sum.plus(&step.split_at(t_s).0);
                }
                break;
            }
        }
        sum
    }

    /// Starts the next interval at the sample (`t_s`, `distances_m`).
    pub(crate) fn restart_at(&mut self, t_s: f64, distances_m: &[f64]) {
        while let Some(step) = self.steps.front().copied() {
            if step.t_end_s <= t_s {
                self.steps.pop_front();
            } else {
                if step.t_start_s() < t_s {
                    self.steps[0] = step.split_at(t_s).1;
                }
                break;
            }
        }
        self.last_sample = Some((t_s, distances_m.to_vec()));
    }
}

/// The error-state EKF.
#[derive(Debug, Clone)]
pub struct Ekf {
    pub(crate) cfg: FilterConfig,
    pub(crate) bias: BiasModel,
    pub(crate) noise: NoiseDensities,
    pub(crate) gyro_arw: f64,
    pub(crate) odo_noise_std_m: f64,
    pub(crate) x: Vector,
    pub(crate) p: Matrix,
    /// P_{k|k−1} at the current epoch.
    pub(crate) p_pred: Matrix,
    /// Transition since the previous epoch (includes a segment-start clone).
    pub(crate) phi_epoch: Matrix,
    /// Sum of the corrections fed back in the current epoch.
    pub(crate) correction_sum: Vector,
    pub(crate) prop: PropAccum,
    pub(crate) epoch_motion: MotionAccum,
    pub(crate) odo: OdoState,
    pub(crate) odo_scale: [f64; MAX_FILTER_WHEELS],
    /// The IMU's misalignment on the pipe axis (rad): pitch and yaw of the axis in the
    /// body frame ([`MIS`]).
    pub(crate) misalignment_rad: [f64; 2],
    pub(crate) hold: Option<Hold>,
    pub(crate) pending_segment: Option<u64>,
    pub(crate) last_nav: NavState,
    pub(crate) next_epoch_t_s: f64,
    pub(crate) in_epoch: bool,
    pub(crate) distance_m: f64,
    pub(crate) stats: FilterStats,
    /// χ² gate per group size (index = rows), from `gate_probability`.
    pub(crate) gates: [f64; MAX_GROUP + 1],
    pub(crate) work: Box<PropagationWork>,
    /// Which IMU steps are gaps (the mechanization's rule on the same intervals).
    pub(crate) gaps: GapDetector,
    /// The levelling window after the last IMU gap, while it is open.
    pub(crate) level: Option<LevelWindow>,
    /// The wheels' offsets across the axis, learnt in turns.
    pub(crate) wheel_offsets: WheelOffsets,
    /// Where the IMU gaps since the last applied position reference ended (at most
    /// [`MAX_PENDING_GAPS`], the latest kept): a turn may hide in each.
    pub(crate) pending_gaps: Vec<GapPoint>,
    /// A turn found hidden in a gap at this epoch, for its record.
    pub(crate) hidden_turn: Option<HiddenTurn>,
    /// How much this epoch's reference inflations scaled the covariance of the run before
    /// it (1: none), for its record.
    pub(crate) history_scale: f64,
}

/// Most gaps remembered between two position references.
pub(crate) const MAX_PENDING_GAPS: usize = 4;

/// A reference applied at least this far (m, horizontally) past a gap clears it of a
/// hidden turn.
const GAP_CLEARED_BY_REFERENCE_M: f64 = 20.0;

/// The nominal position at the end of an IMU gap.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub(crate) struct GapPoint {
    pub(crate) t_s: f64,
    pub(crate) lat_rad: f64,
    pub(crate) lon_rad: f64,
    pub(crate) h_m: f64,
}

/// The nav-frame specific force summed over the current epoch, in the window after an
/// IMU gap (`imu_gap_level_s`) where [`Ekf::update_level`] uses it.
#[derive(Debug, Clone, Copy, Default, Serialize, Deserialize)]
pub(crate) struct LevelWindow {
    pub(crate) until_t_s: f64,
    pub(crate) dt_s: f64,
    pub(crate) f_ned_dt: [f64; 3],
}

/// Most covariance sub-steps across one IMU gap: a clock jump of a day must not cost
/// minutes (beyond 4000 × 25 ms = 100 s a sub-step simply gets longer).
const MAX_GAP_SUBSTEPS: usize = 4000;

/// The extra process noise of an IMU gap over one sub-step: what the PIG could have done
/// that the coast did not (see the `imu_gap_*` settings): a speed change δs along the
/// pipe axis u, a turn δθ of the axis (across u), which rotates the velocity with it, and
/// a roll-angle error δφ about u. With ψ = −δθ − u δφ (C_est = (I + [ψ×]) C) and
/// δv = [v×] δθ − u δs, over a sub-step dt of a gap of length T (white densities σ² T, so
/// the variances added over the gap are (σ T)²):
/// Q_vv = σ_s² uuᵀ + [v×] Q_θ [v×]ᵀ, Q_vψ = −[v×] Q_θ, Q_ψψ = Q_θ + σ_φ² uuᵀ, with
/// Q_θ T² = (σ_turn T)² (I − uuᵀ) + (α/2)² rrᵀ: the turn rate's 1σ over the gap in any
/// direction across the axis, plus half the turn α the coast extrapolated about that
/// turn's own axis r (did the bend go on, or end at once? The same bend, in its own
/// plane: a horizontal corner leaves the heading uncertain, not the pitch). The turn moves
/// attitude and velocity together, so it is invisible to the non-holonomic constraint, as
/// a PIG following its pipe is.
#[derive(Debug, Clone, Copy)]
struct GapNoise {
    vv: Matrix3<f64>,
    va: Matrix3<f64>,
    aa: Matrix3<f64>,
}

impl GapNoise {
    /// `turn_b_rad`: the turn across the axis the coast extrapolated, as a body-frame
    /// rotation vector (its x part, the roll, is not a turn).
    fn new(cfg: &FilterConfig, nav: &NavState, gap_s: f64, dt_s: f64, turn_b_rad: &Vector3<f64>) -> Self {
        let u = nav.c_bn.column(0).into_owned();
        let uu = u * u.transpose();
        let k = gap_s * dt_s;
        let any_turn_var = (cfg.imu_gap_turn_rate_std_deg_s.to_radians() * gap_s).powi(2);
        let r = nav.c_bn * Vector3::new(0.0, turn_b_rad.y, turn_b_rad.z);
        // (α/2)² r̂r̂ᵀ = r rᵀ / 4 with r = α r̂.
        let q_theta =
            ((Matrix3::identity() - uu) * any_turn_var + r * r.transpose() * 0.25) * (k / (gap_s * gap_s));
        let vx = skew(&nav.v_ned_mps);
        Self {
            vv: uu * (cfg.imu_gap_accel_std_mps2.powi(2) * k) + vx * q_theta * vx.transpose(),
            va: -(vx * q_theta),
            aa: q_theta + uu * (cfg.imu_gap_roll_rate_std_deg_s.to_radians().powi(2) * k),
        }
    }
}

/// Largest update group (rows) with a cached gate.
const MAX_GROUP: usize = 8;

/// χ² thresholds for groups of 0..=MAX_GROUP rows.
pub(crate) fn gate_table(p: f64) -> [f64; MAX_GROUP + 1] {
    let mut g = [f64::INFINITY; MAX_GROUP + 1];
    for (m, v) in g.iter_mut().enumerate().skip(1) {
        *v = chi2_quantile(p, m);
    }
    g
}

/// F Δt by rows: each row's nonzeros in ascending column order. Every product below
/// sums, per entry, the same terms in the same order (from 0.0, ascending column) as the
/// dense product with its zero terms skipped, so results do not depend on the layout.
/// Fixed-size, so a propagation allocates nothing.
#[derive(Debug, Clone)]
pub(crate) struct SparseRows {
    len: [usize; N],
    col: [[usize; N]; N],
    val: [[f64; N]; N],
}

impl SparseRows {
    fn empty() -> Self {
        Self {
            len: [0; N],
            col: [[0; N]; N],
            val: [[0.0; N]; N],
        }
    }

    /// The nonzeros of `f`, scaled by `dt_s`.
    #[cfg(test)]
    pub(crate) fn scaled(f: &Matrix, dt_s: f64) -> Self {
        let mut s = Self::empty();
        s.fill_scaled(f, dt_s);
        s
    }

    /// [`SparseRows::scaled`] in place: only the row lengths are reset.
    fn fill_scaled(&mut self, f: &Matrix, dt_s: f64) {
        self.len = [0; N];
        let fs = f.as_slice();
        for j in 0..N {
            for i in 0..N {
                let v = fs[j * N + i];
                if v != 0.0 {
                    let k = self.len[i];
                    self.col[i][k] = j;
                    self.val[i][k] = v * dt_s;
                    self.len[i] = k + 1;
                }
            }
        }
    }

    fn row(&self, i: usize) -> impl Iterator<Item = (usize, f64)> + '_ {
        self.col[i][..self.len[i]]
            .iter()
            .copied()
            .zip(self.val[i][..self.len[i]].iter().copied())
    }

    /// (F Δt) M, both column-major: row i of the product accumulates v · row j of M.
    #[cfg(test)]
    pub(crate) fn mul(&self, m: &Matrix) -> Matrix {
        let (mut out, mut mt) = (Matrix::zeros(), Matrix::zeros());
        self.mul_into(m, &mut mt, &mut out);
        out
    }

    /// [`SparseRows::mul`] into `out`, through Mᵀ in `mt` so that rows of M are
    /// contiguous (the same terms in the same order; every entry of `out` is written).
    fn mul_into(&self, m: &Matrix, mt: &mut Matrix, out: &mut Matrix) {
        m.transpose_to(mt);
        let mts = mt.as_slice();
        let os = out.as_mut_slice();
        for i in 0..N {
            let mut acc = [0.0; N];
            for (j, v) in self.row(i) {
                for (a, x) in acc.iter_mut().zip(&mts[j * N..(j + 1) * N]) {
                    *a += v * x;
                }
            }
            for (c, a) in acc.iter().enumerate() {
                os[c * N + i] = *a;
            }
        }
    }

    /// M (F Δt)ᵀ into `out`: column i gathers v · column j of M over row i's nonzeros.
    fn mul_transposed_right_into(&self, m: &Matrix, out: &mut Matrix) {
        out.fill(0.0);
        let ms = m.as_slice();
        let os = out.as_mut_slice();
        for i in 0..N {
            let dst = &mut os[i * N..(i + 1) * N];
            for (j, v) in self.row(i) {
                for (d, x) in dst.iter_mut().zip(&ms[j * N..(j + 1) * N]) {
                    *d += x * v;
                }
            }
        }
    }

    pub(crate) fn mul_vec(&self, x: &Vector) -> Vector {
        let mut out = Vector::zeros();
        for i in 0..N {
            let mut acc = 0.0;
            for (j, v) in self.row(i) {
                acc += v * x[j];
            }
            out[i] = acc;
        }
        out
    }
}

/// Scratch of one covariance propagation, kept in the filter: at 1 kHz and every 10
/// samples, building and returning these 3.5–7 KB values by value was 8 % of a replay's
/// CPU (memmove).
#[derive(Debug, Clone)]
pub(crate) struct PropagationWork {
    fs: SparseRows,
    scratch: Matrix,
    fp: Matrix,
    fpft: Matrix,
}

impl PropagationWork {
    pub(crate) fn new() -> Self {
        Self {
            fs: SparseRows::empty(),
            scratch: Matrix::zeros(),
            fp: Matrix::zeros(),
            fpft: Matrix::zeros(),
        }
    }
}

/// P ← Φ P Φᵀ for Φ = I + F Δt (Δt inside `fs`): P + (FP + (FP)ᵀ) + (FP)Fᵀ (Groves eq. 3.46
/// expanded), each entry summed in that grouping.
#[cfg(test)]
pub(crate) fn phi_p_phit(p: &mut Matrix, fs: &SparseRows) {
    let mut w = PropagationWork::new();
    phi_p_phit_with(p, fs, &mut w.scratch, &mut w.fp, &mut w.fpft);
}

fn phi_p_phit_with(
    p: &mut Matrix,
    fs: &SparseRows,
    scratch: &mut Matrix,
    fp: &mut Matrix,
    fpft: &mut Matrix,
) {
    fs.mul_into(p, scratch, fp);
    fs.mul_transposed_right_into(fp, fpft);
    let (fps, fpfts) = (fp.as_slice(), fpft.as_slice());
    let ps = p.as_mut_slice();
    for c in 0..N {
        for r in 0..N {
            let k = c * N + r;
            ps[k] += (fps[k] + fps[r * N + c]) + fpfts[k];
        }
    }
}

/// P ← (P − (k phᵀ + ph kᵀ)) + (k kᵀ) s, entry by entry in the grouping of the dense
/// expression (outer products are exact single products), without its four N×N temporaries.
pub(crate) fn joseph_in_place(p: &mut Matrix, k: &Vector, ph: &Vector, s: f64) {
    let ps = p.as_mut_slice();
    for c in 0..N {
        for r in 0..N {
            let pk = &mut ps[c * N + r];
            *pk = (*pk - (k[r] * ph[c] + ph[r] * k[c])) + (k[r] * k[c]) * s;
        }
    }
}

fn fill3(m: &mut Row, at: usize, v: &nalgebra::RowVector3<f64>) {
    m.fixed_view_mut::<1, 3>(0, at).copy_from(v);
}

impl Ekf {
    /// A filter at the launcher: P from `cfg` and the run.toml specs, x̂ = 0.
    pub fn new(cfg: FilterConfig, run: &RunConfig, nav0: &NavState) -> Result<Self, FilterError> {
        cfg.validate()?;
        let imu = &run.imu;
        let bias = BiasModel {
            gyro_tau_s: imu.gyro_bias_tau,
            accel_tau_s: imu.accel_bias_tau,
        };
        let sg = imu.gyro_bias_rad_s();
        let sa = imu.accel_bias_m_s2();
        let noise = NoiseDensities {
            vel: imu.accel_vrw_m_per_s_sqrt_s().powi(2),
            att: imu.gyro_arw_rad_per_sqrt_s().powi(2),
            gyro_bias: 2.0 * sg * sg / imu.gyro_bias_tau,
            accel_bias: 2.0 * sa * sa / imu.accel_bias_tau,
            odo_scale: cfg.odometer_scale_rw_per_sqrt_s.powi(2),
        };
        let mut d = [0.0; N];
        let tilt = cfg.initial_tilt_std_deg.to_radians().powi(2);
        for i in 0..3 {
            d[POS + i] = cfg.start_position_std_m.powi(2);
            d[VEL + i] = cfg.initial_velocity_std_mps.powi(2);
            d[BG + i] = (cfg.initial_bias_factor * sg).powi(2);
            d[BA + i] = (cfg.initial_bias_factor * sa).powi(2);
        }
        d[ATT] = tilt;
        d[ATT + 1] = tilt;
        // Until `launch_axis_prior` puts the surveyed σ on the pipe axis.
        d[ATT + 2] = run.start.heading_std.to_radians().powi(2);
        for w in 0..MAX_FILTER_WHEELS {
            d[ODO + w] = run.odometer.scale_std.powi(2);
        }
        d[CLONE] = cfg.clone_park_std_deg.to_radians().powi(2);
        d[CLONE + 1] = d[CLONE];
        d[MIS] = cfg.imu_pitch_misalignment_std_deg.to_radians().powi(2);
        d[MIS + 1] = cfg.imu_yaw_misalignment_std_deg.to_radians().powi(2);
        for i in 0..3 {
            d[SG + i] = (cfg.gyro_scale_ppm_or_parked() * 1e-6).powi(2);
        }
        let p = Matrix::from_diagonal(&Vector::from_column_slice(&d));
        let cfg_gate = cfg.gate_probability;
        let mut ekf = Self {
            gyro_arw: imu.gyro_arw_rad_per_sqrt_s(),
            odo_noise_std_m: run.odometer.noise_std,
            next_epoch_t_s: nav0.t_s + cfg.epoch_s,
            cfg,
            bias,
            noise,
            x: Vector::zeros(),
            p,
            p_pred: p,
            phi_epoch: Matrix::identity(),
            correction_sum: Vector::zeros(),
            prop: PropAccum::default(),
            epoch_motion: MotionAccum::default(),
            odo: OdoState::default(),
            odo_scale: [0.0; MAX_FILTER_WHEELS],
            misalignment_rad: [0.0; 2],
            hold: None,
            pending_segment: None,
            last_nav: *nav0,
            in_epoch: false,
            distance_m: 0.0,
            stats: FilterStats::default(),
            gates: gate_table(cfg_gate),
            work: Box::new(PropagationWork::new()),
            gaps: GapDetector::new(),
            level: None,
            wheel_offsets: WheelOffsets::default(),
            pending_gaps: Vec::new(),
            hidden_turn: None,
            history_scale: 1.0,
        };
        ekf.launch_axis_prior(nav0, run.start.heading_std.to_radians());
        Ok(ekf)
    }

    /// run.toml's launch heading is the surveyed direction of the first pipe segment, the
    /// pipe's axis, not the IMU's x: its σ belongs to the axis heading, which is the IMU
    /// heading plus the yaw misalignment. With the two independent, the axis would start
    /// √(σ_h² + σ_mis²) uncertain. So ψ_z is drawn as the value that makes the axis heading
    /// error e_h = a·ψ + m·δm (`pipe_axis`) independent of tilt and misalignment, with
    /// σ(e_h) = `heading_std_rad`: P ← T D Tᵀ over (ψ, δm), T the identity but for ψ_z.
    fn launch_axis_prior(&mut self, nav0: &NavState, heading_std_rad: f64) {
        let axis = self.pipe_axis(&nav0.c_bn);
        let (a, m) = (axis.d_att.row(1), axis.d_mis.row(1));
        if a[2].abs() < 1e-3 {
            return; // a launcher pointing straight up or down has no heading to survey
        }
        let idx = [ATT, ATT + 1, ATT + 2, MIS, MIS + 1];
        let mut d = nalgebra::Vector5::from_iterator(idx.iter().map(|&i| self.p[(i, i)]));
        d[2] = heading_std_rad.powi(2);
        // ψ_z = (e_h − a₀ψ_x − a₁ψ_y − m₀δm_p − m₁δm_y) / a₂
        let mut t = nalgebra::Matrix5::identity();
        t[(2, 0)] = -a[0] / a[2];
        t[(2, 1)] = -a[1] / a[2];
        t[(2, 2)] = 1.0 / a[2];
        t[(2, 3)] = -m[0] / a[2];
        t[(2, 4)] = -m[1] / a[2];
        let block = t * nalgebra::Matrix5::from_diagonal(&d) * t.transpose();
        for (r, &i) in idx.iter().enumerate() {
            for (c, &j) in idx.iter().enumerate() {
                self.p[(i, j)] = block[(r, c)];
            }
        }
        self.p_pred = self.p;
    }

    pub fn config(&self) -> &FilterConfig {
        &self.cfg
    }
    pub fn covariance(&self) -> &Matrix {
        &self.p
    }
    pub fn error_state(&self) -> &Vector {
        &self.x
    }
    pub fn stats(&self) -> &FilterStats {
        &self.stats
    }
    /// Lever arm of wheel `w` the odometer update uses: configured, or learnt so far.
    pub fn wheel_lever_arm(&self, w: usize) -> Vector3<f64> {
        if self.cfg.learns_wheel_offsets() {
            self.wheel_offsets.lever_arm(w)
        } else {
            self.cfg.wheel_lever_arm(w)
        }
    }
    /// The wheel-offset calibration ([`crate::wheel_offsets`]).
    pub fn wheel_offsets(&self) -> &WheelOffsets {
        &self.wheel_offsets
    }
    /// Running estimates of the odometer scale errors (measured = (1 + k) true).
    pub fn odometer_scales(&self) -> &[f64; MAX_FILTER_WHEELS] {
        &self.odo_scale
    }
    pub fn hold(&self) -> Option<&Hold> {
        self.hold.as_ref()
    }
    /// Path length of the nominal trajectory since the start (m).
    pub fn distance_m(&self) -> f64 {
        self.distance_m
    }
    /// Start of the next epoch (s).
    pub fn next_epoch_t_s(&self) -> f64 {
        self.next_epoch_t_s
    }

    /// Time update for one IMU sample: `nav` is the nominal state after the step,
    /// `inc` the bias-compensated increment of that step. Returns `true` when an epoch
    /// is due; the caller then updates, feeds back and calls [`Ekf::close_epoch`].
    pub fn predict(&mut self, nav: &NavState, inc: &ImuIncrement) -> bool {
        if !(inc.dt_s > 0.0 && inc.dt_s.is_finite()) {
            return self.in_epoch;
        }
        if self.gaps.observe(inc.dt_s, self.cfg.imu_gap_periods) {
            return self.predict_gap(nav, inc);
        }
        let c = &nav.c_bn;
        let f_ned_dt = c * inc.dv_mps;
        if let Some(l) = self.level.as_mut() {
            l.dt_s += inc.dt_s;
            for i in 0..3 {
                l.f_ned_dt[i] += f_ned_dt[i];
            }
        }
        let a = &mut self.prop;
        a.dt_s += inc.dt_s;
        a.samples += 1;
        for i in 0..3 {
            a.f_ned_dt[i] += f_ned_dt[i];
        }
        for (s, v) in a.c_dt.iter_mut().zip(c.iter()) {
            *s += v * inc.dt_s;
        }
        // Column j of C diag(Δθ) is Δθ_j times C's column j (column-major storage).
        // Unestimated scale states stay parked: nothing couples them.
        if self.cfg.estimates_gyro_scale() {
            for (j, col) in a.c_dtheta.chunks_exact_mut(3).enumerate() {
                for (s, v) in col.iter_mut().zip(c.column(j).iter()) {
                    *s += v * inc.dtheta_rad[j];
                }
            }
        }
        // The step's body-frame displacement is the trapezoid of the body velocities at its
        // two ends, each in its own attitude: the end velocity alone put the INS half a
        // sample ahead of the wheels (a·dt/2 of speed), and both in the end attitude give
        // a bend a sideways velocity of v·Δψ/2.
        let prev = &self.last_nav;
        let vb = (prev.c_bn.tr_mul(&prev.v_ned_mps) + c.tr_mul(&nav.v_ned_mps)) * 0.5;
        self.epoch_motion.add(&vb, inc);
        let mut step = MotionAccum::default();
        step.add(&vb, inc);
        self.odo.push_step(nav.t_s, step);
        self.distance_m += (prev.v_ned_mps.norm() + nav.v_ned_mps.norm()) * 0.5 * inc.dt_s;
        self.last_nav = *nav;
        // 1 ns of slack: ten 400 Hz steps sum to 0.025 s only to rounding.
        if self.prop.dt_s >= self.cfg.propagate_interval_s - 1e-9 {
            self.propagate();
        }
        if !self.in_epoch && nav.t_s >= self.next_epoch_t_s - 1e-9 {
            self.propagate();
            self.p_pred = self.p;
            self.in_epoch = true;
        }
        self.in_epoch
    }

    /// The time update across an IMU gap the mechanization coasted (`nav` after the coast,
    /// `inc` the coasted motion's increment). The samples before the gap close their own
    /// propagation; the gap is propagated in `propagate_interval_s` sub-steps with the
    /// coast's error model ([`coast_matrix`]: velocity and attitude errors held, position
    /// following the velocity) and the gap noise added, so P_{k|k−1} says what went
    /// unmeasured and the odometer, NHC, holds and AGMs that follow can pull the state back
    /// instead of being gated out. The odometer interval and the junction hold restart
    /// after the gap (the INS side of an interval across it is the coast, not a
    /// measurement, and the pipe may have turned unseen), and the levelling window opens
    /// ([`Ekf::update_level`]).
    fn predict_gap(&mut self, nav: &NavState, inc: &ImuIncrement) -> bool {
        self.propagate();
        let gap_s = inc.dt_s;
        // propagate_interval_s may be 0 (every sample): a gap has no samples, so a quarter
        // epoch (the default interval) bounds the sub-step count instead.
        let sub = self.cfg.propagate_interval_s.max(self.cfg.epoch_s / 4.0);
        let n = ((gap_s / sub).ceil() as usize).clamp(1, MAX_GAP_SUBSTEPS);
        let dt = gap_s / n as f64;
        let lin = Linearization {
            lat_rad: nav.lat_rad,
            h_m: nav.h_m,
            v_ned_mps: nav.v_ned_mps,
            // Not used by the coast's F (no specific force is integrated).
            f_ned_mps2: Vector3::zeros(),
            c_bn: nav.c_bn,
            c_bn_diag_rate: Matrix3::zeros(),
        };
        let f = coast_matrix(&lin, &self.bias);
        // The turn the coast extrapolated across the axis: its increment less the
        // navigation frame's rotation, ω_nb^b T = Δθ − C_n^b ω_in^n T (Groves eq. 5.35).
        let w_in = earth::earth_rate_ned(nav.lat_rad)
            + earth::transport_rate_ned(nav.lat_rad, nav.h_m, &nav.v_ned_mps);
        let nb = inc.dtheta_rad - nav.c_bn.tr_mul(&w_in) * gap_s;
        let noise = GapNoise::new(&self.cfg, nav, gap_s, dt, &nb);
        for _ in 0..n {
            self.propagate_over(&f, dt, Some(&noise));
        }
        let vb = nav.c_bn.tr_mul(&nav.v_ned_mps);
        self.epoch_motion.add(&vb, inc);
        self.odo = OdoState::default();
        self.hold = None;
        // No longer than the gap itself: after a short gap the speed is off by σ_a T, too
        // little for its product with the tilt to matter to the NHC (0.04 m/s · 4° after
        // 0.2 s against 0.005 m/s), and the NHC is what keeps a turn's velocity turning.
        self.level = Some(LevelWindow {
            until_t_s: nav.t_s + self.cfg.imu_gap_level_s.min(gap_s),
            ..LevelWindow::default()
        });
        self.distance_m += nav.v_ned_mps.norm() * gap_s;
        self.last_nav = *nav;
        self.stats.imu_gaps += 1;
        if self.pending_gaps.len() == MAX_PENDING_GAPS {
            self.pending_gaps.remove(0);
        }
        self.pending_gaps.push(GapPoint {
            t_s: nav.t_s,
            lat_rad: nav.lat_rad,
            lon_rad: nav.lon_rad,
            h_m: nav.h_m,
        });
        if !self.in_epoch && nav.t_s >= self.next_epoch_t_s - 1e-9 {
            self.p_pred = self.p;
            self.in_epoch = true;
        }
        self.in_epoch
    }

    /// The inputs ended between two epochs: the last predicted sample becomes an epoch (P
    /// brought to it, as [`Ekf::predict`] does when one is due), so the samples after the
    /// last full epoch and a reference that falls among them (a receiver fix at "the last
    /// odometer sample", FORMATS.md) are not lost. False when no sample came since the
    /// last epoch closed.
    pub fn end_on_last_sample(&mut self) -> bool {
        if !self.in_epoch && self.epoch_motion.dt_s > 0.0 {
            self.propagate();
            self.p_pred = self.p;
            self.in_epoch = true;
        }
        self.in_epoch
    }

    /// [`Ekf::predict`] from the mechanization itself: its state and the compensated
    /// increment of its last step. A step the mechanization skipped (its last increment
    /// does not end at the state time) is not counted twice.
    pub fn predict_strapdown(&mut self, sd: &Strapdown) -> bool {
        match sd.last_compensated() {
            Some(inc) if inc.t_s == sd.state().t_s && inc.t_s > self.last_nav.t_s => {
                let inc = *inc;
                self.predict(sd.state(), &inc)
            }
            _ => self.in_epoch,
        }
    }

    /// Propagates P over the accumulated interval: Φ = I + F Δt with F at the mean
    /// specific force and attitude, P ← Φ P Φᵀ + Q Δt (Groves eq. 3.46, 14.82).
    fn propagate(&mut self) {
        let a = self.prop;
        if a.samples == 0 || a.dt_s <= 0.0 {
            return;
        }
        let n = &self.last_nav;
        let lin = Linearization {
            lat_rad: n.lat_rad,
            h_m: n.h_m,
            v_ned_mps: n.v_ned_mps,
            f_ned_mps2: Vector3::from(a.f_ned_dt) / a.dt_s,
            c_bn: Matrix3::from_column_slice(&a.c_dt) / a.dt_s,
            c_bn_diag_rate: Matrix3::from_column_slice(&a.c_dtheta) / a.dt_s,
        };
        let f = system_matrix(&lin, &self.bias);
        self.propagate_over(&f, a.dt_s, None);
        self.prop = PropAccum::default();
    }

    /// One propagation of P, x̂ and Φ_epoch over `dt` with system matrix `f`, with an IMU
    /// gap's extra noise when given (added after the sensor noise, so without it the
    /// arithmetic is that of every other propagation).
    fn propagate_over(&mut self, f: &Matrix, dt: f64, gap: Option<&GapNoise>) {
        // Φ = I + F Δt with F sparse (~60 of N² entries): Φ P Φᵀ = P + Δt(FP + (FP)ᵀ) + Δt² (FP)Fᵀ
        // costs a tenth of the dense triple product, identical to rounding.
        let w = &mut self.work;
        w.fs.fill_scaled(f, dt);
        phi_p_phit_with(&mut self.p, &w.fs, &mut w.scratch, &mut w.fp, &mut w.fpft);
        let q = self.noise.discrete(dt, MAX_FILTER_WHEELS);
        for (i, qi) in q.iter().enumerate() {
            self.p[(i, i)] += qi;
        }
        if let Some(g) = gap {
            for i in 0..3 {
                for j in 0..3 {
                    self.p[(VEL + i, VEL + j)] += g.vv[(i, j)];
                    self.p[(VEL + i, ATT + j)] += g.va[(i, j)];
                    self.p[(ATT + i, VEL + j)] += g.va[(j, i)];
                    self.p[(ATT + i, ATT + j)] += g.aa[(i, j)];
                }
            }
        }
        symmetrize(&mut self.p);
        self.x += w.fs.mul_vec(&self.x);
        // Φ_epoch ← Φ_epoch + (F Δt) Φ_epoch, the product in `fp` (free again).
        w.fs.mul_into(&self.phi_epoch, &mut w.scratch, &mut w.fp);
        self.phi_epoch += w.fp;
        self.stats.propagations += 1;
    }

    fn note_update_time(&mut self) {
        if !self.in_epoch {
            self.stats.out_of_epoch_updates += 1;
            self.propagate();
        }
    }

    /// Gates the group on its χ² NIS, then applies the rows one by one (Joseph form).
    fn apply_group(&mut self, rows: &[MeasRow]) -> (bool, f64) {
        let m = rows.len();
        let mut s = DMatrix::<f64>::zeros(m, m);
        let mut nu = DVector::<f64>::zeros(m);
        for (i, ri) in rows.iter().enumerate() {
            let phi = self.p * ri.h.transpose();
            nu[i] = ri.y - (ri.h * self.x)[0];
            for (j, rj) in rows.iter().enumerate() {
                s[(i, j)] = (rj.h * phi)[0];
            }
            s[(i, i)] += ri.r;
        }
        let nis = match s.clone().cholesky() {
            Some(ch) => nu.dot(&ch.solve(&nu)),
            None => f64::INFINITY,
        };
        let gate = self
            .gates
            .get(m)
            .copied()
            .unwrap_or_else(|| chi2_quantile(self.cfg.gate_probability, m));
        if nis.is_nan() || nis > gate {
            return (false, nis);
        }
        for r in rows {
            self.scalar_update(r);
        }
        (true, nis)
    }

    /// Scalar Joseph update (I − khᵀ)P(I − khᵀ)ᵀ + k r kᵀ, expanded to O(N²)
    /// (Groves eq. 3.58; exact for any gain).
    fn scalar_update(&mut self, r: &MeasRow) {
        let ph = self.p * r.h.transpose();
        let s = (r.h * ph)[0] + r.r;
        if s.is_nan() || s <= 0.0 {
            return;
        }
        let k = ph / s;
        let nu = r.y - (r.h * self.x)[0];
        self.x += k * nu;
        joseph_in_place(&mut self.p, &k, &ph, s);
        symmetrize(&mut self.p);
    }

    /// Zero-velocity and zero-angular-rate update while static: v = 0 and the compensated
    /// mean rate equals the Earth rate resolved in the body frame. In the launcher both
    /// have the lock-out recovery (a turn-on bias run.toml cannot state is learnt there);
    /// at a stall only the zero velocity has it: the wheels stop, but the tool may still
    /// turn about its axis (in a receiver trap, in the flow), and a zero rate the gate
    /// keeps refusing there is the gyros being right; forced through, it would teach the
    /// bias the turn and stop the attitude turning with the tool.
    pub fn update_static(&mut self, nav: &NavState, at: Standstill) -> UpdateReport {
        self.note_update_time();
        if at == Standstill::Stall {
            self.stats.stall_epochs += 1;
        }
        let mut rep = UpdateReport::none();
        let mut rows = Vec::with_capacity(3);
        for i in 0..3 {
            let mut h = Row::zeros();
            h[VEL + i] = -1.0;
            rows.push(MeasRow {
                h,
                y: -nav.v_ned_mps[i],
                r: self.cfg.zupt_std_mps.powi(2),
            });
        }
        self.count_recoverable(&mut rep, &rows, |s| &mut s.zupt);
        let m = self.epoch_motion;
        if m.dt_s > 0.0 {
            let w_ie = earth::earth_rate_ned(nav.lat_rad);
            let pred = nav.c_bn.tr_mul(&w_ie);
            let w = m.mean_rate();
            // Ĉᵀω = Cᵀω + Cᵀ[ω×]ψ (from C_est = (I + [ψ×]) C).
            let h_att = nav.c_bn.transpose() * skew(&w_ie);
            let r = self.gyro_arw.powi(2) / m.dt_s + self.cfg.zaru_extra_std_rad_s.powi(2);
            // y = Ĉᵀω_ie − ω̄ = Cᵀ[ω×]ψ − b_g + noise.
            let rows: Vec<MeasRow> = (0..3)
                .map(|i| {
                    let mut h = Row::zeros();
                    fill3(&mut h, ATT, &h_att.row(i).into_owned());
                    h[BG + i] = -1.0;
                    MeasRow {
                        h,
                        y: pred[i] - w[i],
                        r,
                    }
                })
                .collect();
            match at {
                Standstill::Launcher => self.count_recoverable(&mut rep, &rows, |s| &mut s.zaru),
                Standstill::Stall => self.count(&mut rep, &rows, |s| &mut s.zaru),
            }
        }
        // Odometer bookkeeping restarts when the PIG starts to move.
        self.odo = OdoState::default();
        rep
    }

    fn count(
        &mut self,
        rep: &mut UpdateReport,
        rows: &[MeasRow],
        which: fn(&mut FilterStats) -> &mut UpdateCount,
    ) {
        let (ok, nis) = self.apply_group(rows);
        self.tally(rep, rows.len(), ok, nis, which);
    }

    fn tally(
        &mut self,
        rep: &mut UpdateReport,
        n_rows: usize,
        ok: bool,
        nis: f64,
        which: fn(&mut FilterStats) -> &mut UpdateCount,
    ) {
        let c = which(&mut self.stats);
        if ok {
            c.accepted += 1;
            c.rejected_in_a_row = 0;
            rep.rows_used += n_rows;
        } else {
            c.rejected += 1;
            c.rejected_in_a_row += 1;
            rep.rows_rejected += n_rows;
        }
        rep.nis = Some(nis);
    }

    /// [`Ekf::count`] for the velocity-type updates, with the lock-out recovery of
    /// `lockout_updates`: refused that many times in a row, the update is applied after
    /// inflating the velocity and bias block of P.
    fn count_recoverable(
        &mut self,
        rep: &mut UpdateReport,
        rows: &[MeasRow],
        which: fn(&mut FilterStats) -> &mut UpdateCount,
    ) {
        let (ok, nis) = self.apply_group(rows);
        let locked_out = !ok
            && self.cfg.lockout_updates > 0
            && which(&mut self.stats).rejected_in_a_row + 1 >= self.cfg.lockout_updates;
        if locked_out && self.inflate_dynamics_for(rows) {
            let (ok, nis) = self.apply_group(rows);
            if ok {
                self.stats.lockout_recoveries += 1;
            }
            return self.tally(rep, rows.len(), ok, nis, which);
        }
        self.tally(rep, rows.len(), ok, nis, which);
    }

    /// NIS of `rows` against the current x̂ with `extra` added to P.
    fn nis_with(&self, rows: &[MeasRow], extra: &Matrix) -> f64 {
        // k = 1 multiplies exactly, so this is the plain NIS of P + extra.
        self.nis_of(rows, &(self.p + extra), 1.0)
    }

    /// (k − 1) times the velocity and bias block of P (zero elsewhere): a principal block
    /// of a PSD matrix, so adding it keeps P PSD and only grows it. The attitude is left
    /// out: its heading holds the surveyed launch direction, which nothing in the pipe
    /// gives back.
    fn dynamics_block(&self, k: f64) -> Matrix {
        const IDX: [usize; 9] = [VEL, VEL + 1, VEL + 2, BG, BG + 1, BG + 2, BA, BA + 1, BA + 2];
        let mut d = Matrix::zeros();
        for i in IDX {
            for j in IDX {
                d[(i, j)] = self.p[(i, j)] * (k - 1.0);
            }
        }
        d
    }

    /// Adds the dynamics block of P times the smallest k − 1 that brings the NIS of `rows`
    /// to its expected value (the bias blocks grow with it: a sustained disagreement is
    /// most often a bias or scale the specs understate). Returns false when no
    /// k ≤ `lockout_inflation_max` does it.
    fn inflate_dynamics_for(&mut self, rows: &[MeasRow]) -> bool {
        let target = rows.len() as f64;
        let k_max = self.cfg.lockout_inflation_max;
        let reachable = self.nis_with(rows, &self.dynamics_block(k_max)) <= target; // false for NaN
        if k_max <= 1.0 || !reachable {
            return false;
        }
        let (mut lo, mut hi) = (0.0f64, k_max.log10()); // log10 k
        for _ in 0..50 {
            let mid = 0.5 * (lo + hi);
            if self.nis_with(rows, &self.dynamics_block(10f64.powf(mid))) > target {
                lo = mid;
            } else {
                hi = mid;
            }
        }
        // Extra process noise at this epoch: P_{k|k−1} carries it too, so the record
        // keeps P_{k|k} ≤ P_{k|k−1} for the RTS smoother.
        let d = self.dynamics_block(10f64.powf(hi));
        self.p_pred += d;
        self.p += d;
        true
    }

    /// Rows of the body-frame velocity of a point at lever arm `l`, component `axis`:
    /// ṽ_b = Ĉᵀv̂ + ω×l ⇒ ṽ_b − v_b = Cᵀδv + Cᵀ[v×]ψ (Groves 2013 ch. 16 odometry, ψ as above).
    fn body_velocity_row(nav: &NavState, axis: usize) -> Row {
        let ct = nav.c_bn.transpose();
        let dv = ct.row(axis).into_owned();
        let datt = (ct * skew(&nav.v_ned_mps)).row(axis).into_owned();
        let mut h = Row::zeros();
        fill3(&mut h, VEL, &(-dv));
        fill3(&mut h, ATT, &(-datt));
        h
    }

    /// Levelling after an IMU gap: for `imu_gap_level_s` after it, the PIG's mean
    /// horizontal acceleration across its axis over each epoch is taken as the turn's
    /// centripetal one ± `imu_gap_accel_std_mps2` (along the axis the speed changes, which
    /// the odometer measures). The coast leaves the tilt uncertain by its roll and turn σ,
    /// and a tilt ψ shows at once as a horizontal INS acceleration ψ × f (the accelerometer
    /// levelling of the launcher, while moving); the NHC sees it only as the velocity error
    /// it integrates to, compared as an epoch mean with the velocity at the epoch's end,
    /// which under-reads a fast-growing error by half and left the tilt estimate halfway
    /// with a collapsed covariance. With the nominal â = f̂ⁿ + g − (2ω_ie + ω_en) × v and
    /// f̂ⁿ = (I + [ψ×]) fⁿ + C b_a (Groves eq. 14.65): â − a = −[fⁿ×] ψ + C b_a, along the
    /// horizontal normal to the axis (both horizontal axes when the axis is within 6° of
    /// vertical), with fⁿ that of motion along the axis at constant speed. No-op outside
    /// the window; a jolt the gate refuses is counted.
    pub fn update_level(&mut self, nav: &NavState) -> UpdateReport {
        self.note_update_time();
        let mut rep = UpdateReport::none();
        let Some(l) = self.level else {
            return rep;
        };
        if nav.t_s >= l.until_t_s - 1e-9 {
            self.level = None;
        } else {
            self.level = Some(LevelWindow {
                until_t_s: l.until_t_s,
                ..LevelWindow::default()
            });
        }
        if l.dt_s <= 0.0 {
            return rep;
        }
        let f = Vector3::from(l.f_ned_dt) / l.dt_s;
        let w_ie = earth::earth_rate_ned(nav.lat_rad);
        let w_en = earth::transport_rate_ned(nav.lat_rad, nav.h_m, &nav.v_ned_mps);
        // The specific force of motion along the axis at constant speed, the hypothesis
        // measured against: gravity, Coriolis and the centripetal ω_nb × v of the turn the
        // epoch's gyros measured (Groves eq. 5.54; a corner at 1 m/s pulls 0.75 m/s²
        // sideways, which taken for a tilt put 12° into the pitch).
        let m = self.epoch_motion;
        let a_turn = if m.dt_s > 0.0 {
            let w_nb = m.mean_rate() - nav.c_bn.tr_mul(&(w_ie + w_en));
            // Along the axis only, as the PIG moves (roll rate × a lateral velocity error
            // is no acceleration).
            let v_axis = Vector3::new(m.mean_body_velocity().x, 0.0, 0.0);
            nav.c_bn * w_nb.cross(&v_axis)
        } else {
            Vector3::zeros()
        };
        let f0 =
            a_turn + (w_ie * 2.0 + w_en).cross(&nav.v_ned_mps) - earth::gravity_ned(nav.lat_rad, nav.h_m);
        let a = f - f0;
        // Linearised at f0, not at the measured f: its horizontal part is mostly the tilt
        // error itself, and [f×] at it coupled the heading in (ψ_D f_E in the north row),
        // which then "observed" the heading from the coast's pitch error.
        let fx = skew(&f0);
        let r = self.cfg.imu_gap_accel_std_mps2.powi(2);
        let u = nav.c_bn.column(0);
        let horizontal = u.x.hypot(u.y);
        let dirs = if horizontal > 0.1 {
            vec![Vector3::new(-u.y, u.x, 0.0) / horizontal]
        } else {
            vec![Vector3::x(), Vector3::y()]
        };
        let rows: Vec<MeasRow> = dirs
            .iter()
            .map(|n| {
                let mut h = Row::zeros();
                fill3(&mut h, ATT, &(n.transpose() * fx));
                fill3(&mut h, BA, &(-(n.transpose() * nav.c_bn)));
                MeasRow { h, y: -n.dot(&a), r }
            })
            .collect();
        self.count(&mut rep, &rows, |s| &mut s.level);
        rep
    }

    /// Non-holonomic constraint: zero mean lateral and vertical body velocity over the epoch.
    pub fn update_nhc(&mut self, nav: &NavState) -> UpdateReport {
        self.note_update_time();
        let mut rep = UpdateReport::none();
        let m = self.epoch_motion;
        // Not in the levelling window after an IMU gap: speed and tilt are then both off by
        // far more than the NHC resolves, and their product (a speed error along the old
        // axis seen across the corrected one, 2 m/s × 3° = 0.1 m/s against 0.005) is a
        // second-order term the linear model lacks, which made the NHC "measure" the speed.
        // The window outlasts an odometer interval, so the wheels fix the speed first.
        if m.dt_s <= 0.0 || self.level.is_some() {
            return rep;
        }
        let l = Vector3::from(self.cfg.nhc_lever_arm_m);
        let vb = m.mean_body_velocity() + m.mean_rate().cross(&l);
        // Along the pipe axis u = (1, yaw, −pitch) the velocity has no side or vertical
        // part: g_y = v_y − yaw·v_x = 0, g_z = v_z + pitch·v_x = 0; linearised in the
        // velocity and attitude errors (body_velocity_row) and in the misalignment's.
        let [pitch, yaw] = self.misalignment_rad;
        let hx = Self::body_velocity_row(nav, 0);
        let rows: Vec<MeasRow> = [(1usize, -yaw, MIS + 1), (2, pitch, MIS)]
            .iter()
            .map(|&(ax, k, mis)| {
                let mut h = Self::body_velocity_row(nav, ax) + hx * k;
                h[mis] = if ax == 1 { -vb[0] } else { vb[0] };
                MeasRow {
                    h,
                    y: -(vb[ax] + k * vb[0]),
                    r: self.cfg.nhc_std_mps.powi(2),
                }
            })
            .collect();
        self.count_recoverable(&mut rep, &rows, |s| &mut s.nhc);
        rep
    }

    /// Odometer update from the latest odometer sample: cumulative wheel distances (m)
    /// at `t_sample_s`, at or before the epoch. Once a sample lies `odometer_interval_s`
    /// after the one the interval started at, it compares each wheel's mean speed
    /// (scale-corrected) between the two samples with the INS mean forward speed at that
    /// wheel over the same interval; slipping wheels are excluded first.
    pub fn update_odometer(
        &mut self,
        nav: &NavState,
        t_sample_s: f64,
        wheel_distances_m: &[f64],
    ) -> UpdateReport {
        self.note_update_time();
        let mut rep = UpdateReport::none();
        let wheels = wheel_distances_m.len().min(MAX_FILTER_WHEELS);
        let Some((t0_s, last)) = self.odo.last_sample.clone() else {
            self.odo.restart_at(t_sample_s, &wheel_distances_m[..wheels]);
            return rep;
        };
        if last.len() != wheels {
            self.odo.restart_at(t_sample_s, &wheel_distances_m[..wheels]);
            return rep;
        }
        if t_sample_s - t0_s < self.cfg.odometer_interval_s - 1e-9 {
            return rep;
        }
        let m = self.odo.motion_until(t_sample_s);
        if m.dt_s <= 0.0 {
            self.odo.restart_at(t_sample_s, &wheel_distances_m[..wheels]);
            return rep;
        }
        let t = t_sample_s - t0_s;
        let w_mean = m.mean_rate();
        let vb = m.mean_body_velocity();
        let mut speeds = Vec::with_capacity(wheels);
        let mut ins = Vec::with_capacity(wheels);
        for w in 0..wheels {
            let raw = (wheel_distances_m[w] - last[w]) / t;
            speeds.push(raw / (1.0 + self.odo_scale[w]));
            ins.push(vb.x + w_mean.cross(&self.wheel_lever_arm(w)).x);
        }
        let keep = self.slip_screen(&speeds, &ins);
        self.stats.odometer_intervals += 1;
        let base_r = 2.0 * self.odo_noise_std_m.powi(2) / (t * t) + self.cfg.odometer_extra_std_mps.powi(2);
        if self.cfg.learns_wheel_offsets() {
            // After the screen and before the updates: this interval is judged by what
            // the earlier ones taught, and teaches against the INS it was judged by.
            let residual: Vec<f64> = speeds.iter().map(|s| s - vb.x).collect();
            self.wheel_offsets.learn(&residual, vb.x, &w_mean, base_r);
        }
        for w in 0..wheels {
            if !keep[w] {
                self.stats.slip_exclusions[w] += 1;
                rep.rows_rejected += 1;
                continue;
            }
            let mut h = Self::body_velocity_row(nav, 0);
            h[ODO + w] = speeds[w];
            let row = MeasRow {
                h,
                y: speeds[w] - ins[w],
                r: base_r / (1.0 + self.odo_scale[w]).powi(2),
            };
            let mut sub = UpdateReport::none();
            self.count_recoverable(&mut sub, &[row], |s| &mut s.odometer);
            rep.rows_used += sub.rows_used;
            rep.rows_rejected += sub.rows_rejected;
            rep.nis = sub.nis;
        }
        self.odo.restart_at(t_sample_s, &wheel_distances_m[..wheels]);
        rep
    }

    /// The wheels to use: those agreeing, within the slip threshold, with the reading
    /// the most wheels agree with. Wheels are compared by their residuals against the INS
    /// at each wheel (speed − INS speed there), so lever arms and the INS's own error
    /// cancel. The INS only breaks a tie (two wheels that disagree: the one it agrees
    /// with, else the nearer), never outvotes agreeing wheels: after an IMU gap in a
    /// corner its speed ran away at g·sin(0.5°) and, as the upper of a two-voter
    /// "median", it excluded both agreeing wheels for 40 s (32 m off). A lone wheel is
    /// kept: the χ² gate judges it against the INS with the INS's covariance, and its
    /// refusals count towards the lock-out recovery, which a slip exclusion does not.
    fn slip_screen(&self, speeds: &[f64], ins: &[f64]) -> Vec<bool> {
        let residual: Vec<f64> = speeds.iter().zip(ins).map(|(s, i)| s - i).collect();
        let tol = |w: usize| self.cfg.slip_threshold_mps + self.cfg.slip_threshold_rel * speeds[w].abs();
        let agree = |a: usize, b: usize| (residual[a] - residual[b]).abs() <= tol(b);
        let support = |w: usize| (0..speeds.len()).filter(|&j| agree(j, w)).count();
        // Most support first, then agreement with the INS, then nearness to it.
        let rank = |w: usize| (support(w), residual[w].abs() <= tol(w), -residual[w].abs());
        let best = (0..speeds.len()).max_by(|&a, &b| {
            let (ra, rb) = (rank(a), rank(b));
            ra.0.cmp(&rb.0).then(ra.1.cmp(&rb.1)).then(ra.2.total_cmp(&rb.2))
        });
        (0..speeds.len())
            .map(|w| best.is_some_and(|b| agree(w, b)))
            .collect()
    }

    /// Position update (AGM, launcher, receiver): the PIG was at (lat, lon, h) at `t_meas_s`,
    /// with 1σ `std_m` per axis; the epoch's velocity bridges t_meas to the nominal time.
    pub fn update_position(
        &mut self,
        nav: &NavState,
        lat_rad: f64,
        lon_rad: f64,
        h_m: f64,
        t_meas_s: f64,
        std_m: f64,
    ) -> UpdateReport {
        self.note_update_time();
        let mut rep = UpdateReport::none();
        let rm = earth::meridian_radius_m(nav.lat_rad) + nav.h_m;
        let rn = earth::transverse_radius_m(nav.lat_rad) + nav.h_m;
        let dt = nav.t_s - t_meas_s;
        let meas_minus_nom = Vector3::new(
            (lat_rad - nav.lat_rad) * rm,
            wrap_pi(lon_rad - nav.lon_rad) * rn * nav.lat_rad.cos(),
            -(h_m - nav.h_m),
        ) + nav.v_ned_mps * dt;
        let rows: Vec<MeasRow> = (0..3)
            .map(|i| {
                let mut h = Row::zeros();
                h[POS + i] = -1.0;
                h[VEL + i] = dt;
                MeasRow {
                    h,
                    y: meas_minus_nom[i],
                    r: std_m * std_m,
                }
            })
            .collect();
        self.count(&mut rep, &rows, |s| &mut s.position);
        // After a coasted gap a refused reference is first tried as the turn the gap hid:
        // a P scaled up to explain it instead takes part of the turn and leaves the rest.
        if rep.rows_used == 0
            && (self.reanchor_hidden_turn(nav, &rows, &meas_minus_nom, std_m) || self.inflate_for(&rows))
        {
            // The gate refused a surveyed reference: the covariance, not the marker, is
            // wrong. Applied after the inflation it counts as accepted.
            self.stats.position.rejected -= 1;
            let mut again = UpdateReport::none();
            self.count(&mut again, &rows, |s| &mut s.position);
            rep = again;
        }
        if rep.rows_used > 0 {
            // An applied reference far enough past a gap shows that no turn hid in it (one
            // of 1° would have moved it by decimetres); a close one does not (the PIG had
            // hardly left the bend), so that gap stays suspect.
            self.pending_gaps.retain(|g| {
                let l = Self::lever_from_gap(nav, g);
                l.x.hypot(l.y) < GAP_CLEARED_BY_REFERENCE_M
            });
        }
        rep
    }

    /// How the error state at `nav` moves per radian of a turn about the vertical that
    /// the IMU gap ending at `lever_m` (NED, from the gap's point to `nav`) hid: the
    /// coast's path after it is the true one turned by −α about the gap's point, so with
    /// θ = α ẑ (x̂ = estimate − truth, C_est = (I + [ψ×]) C): δp = [(p − p_gap)×] θ,
    /// δv = [v×] θ, ψ = −θ (the gap noise's model, `GapNoise`, with the lever from the
    /// gap's point).
    fn hidden_turn_direction(lever_m: &Vector3<f64>, v_ned_mps: &Vector3<f64>) -> Vector {
        let z = Vector3::z();
        let mut j = Vector::zeros();
        let (dp, dv) = (lever_m.cross(&z), v_ned_mps.cross(&z));
        for i in 0..3 {
            j[POS + i] = dp[i];
            j[VEL + i] = dv[i];
            j[ATT + i] = -z[i];
        }
        j
    }

    /// NED vector (m) from the gap's end `g` to `nav`.
    fn lever_from_gap(nav: &NavState, g: &GapPoint) -> Vector3<f64> {
        let rm = earth::meridian_radius_m(nav.lat_rad) + nav.h_m;
        let rn = earth::transverse_radius_m(nav.lat_rad) + nav.h_m;
        Vector3::new(
            (nav.lat_rad - g.lat_rad) * rm,
            wrap_pi(nav.lon_rad - g.lon_rad) * rn * nav.lat_rad.cos(),
            -(nav.h_m - g.h_m),
        )
    }

    /// A position reference refused after coasted IMU gaps, tried as the turn about the
    /// vertical one of them hid. A turn α at the gap's point moves the reference, seen
    /// from that point, by α at an unchanged distance (the odometer measured the path),
    /// so α is the horizontal angle between the lever to the nominal position and the
    /// lever to the reference, and far too large a turn for the linear model (a 45° bend
    /// leaves 0.29 of the lever along the track, which no covariance on the linear δp
    /// reaches). The exact error of that turn is put in x̂ (position, velocity and heading
    /// turned about the gap's point), P gains that jump's outer product and the turn mode
    /// with σ = 1° + 10 % of α (booked in P_{k|k−1} like the lock-out recovery), the
    /// segment hold restarts from
    /// the turned heading, and the reference is applied on top. Refused (nothing kept)
    /// when the lever is under 20 σ of the reference, the distances differ by more than
    /// 10 % + 1 m, the turn is beyond `imu_gap_hidden_turn_max_deg` or the gate still
    /// refuses.
    fn reanchor_hidden_turn(
        &mut self,
        nav: &NavState,
        rows: &[MeasRow],
        meas_minus_nom: &Vector3<f64>,
        std_m: f64,
    ) -> bool {
        let max = self.cfg.imu_gap_hidden_turn_max_deg.to_radians();
        let horizontal = |v: &Vector3<f64>| Vector3::new(v.x, v.y, 0.0);
        // The gap whose turn explains the reference best: the smallest mismatch of
        // distances, then the smallest turn.
        let mut best: Option<(f64, f64, Vector3<f64>, GapPoint)> = None;
        for g in &self.pending_gaps {
            let lever = Self::lever_from_gap(nav, g);
            let (a, b) = (horizontal(&lever), horizontal(&(lever + meas_minus_nom)));
            let mismatch = (b.norm() - a.norm()).abs();
            // A lever of 20 σ resolves the turn to 3°; a shorter one is left to the next
            // reference (the gap stays pending).
            if a.norm() < 20.0 * std_m || mismatch > 0.1 * a.norm() + 1.0 {
                continue;
            }
            let alpha = (a.x * b.y - a.y * b.x).atan2(a.dot(&b));
            if alpha.abs() > max {
                continue;
            }
            if best
                .as_ref()
                .is_none_or(|(m, al, _, _)| (mismatch, alpha.abs()) < (*m, al.abs()))
            {
                best = Some((mismatch, alpha, lever, *g));
            }
        }
        let Some((_, alpha, lever, gap)) = best else {
            return false;
        };
        let (x0, p0, pp0, hold0, pending0) = (self.x, self.p, self.p_pred, self.hold, self.pending_segment);
        let turn = dcm_from_rotation_vector(&(Vector3::z() * alpha));
        let lever_true = turn * lever;
        let v_true = turn * nav.v_ned_mps;
        let mut jump = Vector::zeros();
        for i in 0..3 {
            jump[POS + i] = lever[i] - lever_true[i];
            jump[VEL + i] = nav.v_ned_mps[i] - v_true[i];
        }
        jump[ATT + 2] = -alpha;
        self.x += jump;
        let sigma = 1f64.to_radians() + 0.1 * alpha.abs();
        let j = Self::hidden_turn_direction(&lever_true, &v_true);
        // The jump itself is booked as this epoch's process noise too: the smoother then
        // leaves the epochs before it alone (without it, the 0.29-of-the-lever along-track
        // part of a 45° turn went back into the run before the gap as 100 m of error).
        let d = j * j.transpose() * (sigma * sigma) + jump * jump.transpose();
        self.p += d;
        self.p_pred += d;
        if let Some(h) = self.hold.take() {
            self.pending_segment = Some(h.segment);
        }
        let gate = self.gates[rows.len().min(MAX_GROUP)];
        // A NaN NIS explains nothing either.
        if self.nis_of(rows, &self.p, 1.0).partial_cmp(&gate) != Some(std::cmp::Ordering::Less) {
            (self.x, self.p, self.p_pred, self.hold, self.pending_segment) = (x0, p0, pp0, hold0, pending0);
            return false;
        }
        self.hidden_turn = Some(HiddenTurn {
            t_gap_s: gap.t_s,
            turn_rad: alpha,
            lat_rad: gap.lat_rad,
            lon_rad: gap.lon_rad,
            h_m: gap.h_m,
        });
        self.stats.position_reanchored += 1;
        true
    }

    /// NIS of `rows` against the current x̂ with P scaled by `k`.
    fn nis_scaled(&self, rows: &[MeasRow], k: f64) -> f64 {
        self.nis_of(rows, &self.p, k)
    }

    /// NIS of `rows` against the current x̂ with innovation covariance k·HPHᵀ + R.
    fn nis_of(&self, rows: &[MeasRow], p: &Matrix, k: f64) -> f64 {
        let m = rows.len();
        let mut s = DMatrix::<f64>::zeros(m, m);
        let mut nu = DVector::<f64>::zeros(m);
        for (i, ri) in rows.iter().enumerate() {
            let ph = p * ri.h.transpose();
            nu[i] = ri.y - (ri.h * self.x)[0];
            for (j, rj) in rows.iter().enumerate() {
                s[(i, j)] = k * (rj.h * ph)[0];
            }
            s[(i, i)] += ri.r;
        }
        match s.cholesky() {
            Some(ch) => nu.dot(&ch.solve(&nu)),
            None => f64::INFINITY,
        }
    }

    /// Scales the whole P (correlations kept, so the reference also corrects the
    /// heading and the biases) by the smallest k whose NIS equals its expected value m
    /// (a one-off fading-memory step, Simon 2006 §7.4). Returns false when no
    /// k ≤ `reference_inflation_max` does it: a reference far outside anything the filter
    /// can explain stays rejected.
    fn inflate_for(&mut self, rows: &[MeasRow]) -> bool {
        let target = rows.len() as f64;
        let k_max = self.cfg.reference_inflation_max;
        let reachable = self.nis_scaled(rows, k_max) <= target; // false for NaN too
        if k_max <= 1.0 || !reachable {
            return false;
        }
        let (mut lo, mut hi) = (0.0f64, k_max.log10()); // log10 k
        for _ in 0..50 {
            let mid = 0.5 * (lo + hi);
            if self.nis_scaled(rows, 10f64.powf(mid)) > target {
                lo = mid;
            } else {
                hi = mid;
            }
        }
        let k = 10f64.powf(hi);
        // The filter was too sure of the whole run, not surprised at this epoch (a launcher
        // heading off by ten times run.toml's heading_std): P_{k|k−1} and P_{k|k} scale
        // alike and the record says by how much, so the smoother scales the epochs before
        // it too. Its gains into them are then what they were, and it spreads the
        // reference's correction over the stretch; booked as process noise at this epoch,
        // the gain into it fell by k and the stretch before kept its error (23 m at a
        // 5° heading error, against 1.3 m).
        self.p_pred *= k;
        self.p *= k;
        self.history_scale *= k;
        self.stats.position_inflated += 1;
        true
    }

    /// Junction hold for this epoch. In a new straight segment the hold is (re)started at
    /// the end of this epoch; inside a segment it is applied (chapter eq. 17–18 H1/H2
    /// pitch/azimuth rows, or the cloned form); in a junction nothing happens (eq. 19–20).
    pub fn update_junction_hold(&mut self, nav: &NavState, phase: Phase) -> UpdateReport {
        self.note_update_time();
        let mut rep = UpdateReport::none();
        if self.cfg.junction_model == JunctionModel::None {
            return rep;
        }
        // Inside a junction nothing is held; the hold survives a weld (same segment id after it).
        let Phase::Straight { segment } = phase else {
            return rep;
        };
        // Nor right after an IMU gap: a hold started there would keep the coast's attitude
        // before the levelling has settled it (with a hold restarted at the gap's end, a 10 s
        // gap in a straight had 232 hold rows refused). It restarts once the window closes.
        if self.level.is_some() {
            return rep;
        }
        let Some(hold) = self.hold.filter(|h| h.segment == segment) else {
            self.pending_segment = Some(segment);
            return rep;
        };
        if let Some(g) = hold.guard {
            if let Some(turn) = self.bend_guard_turn(&g) {
                if hold.probation_until_t_s.is_none() {
                    self.undo_hold(nav, &g, &turn);
                }
                self.hold = Some(self.probation_hold(nav, segment));
                self.stats.bend_guard_breaks += 1;
                return rep;
            }
        }
        if let Some(until) = hold.probation_until_t_s {
            if nav.t_s >= until {
                // Straight for the probation: the hold starts afresh from here.
                self.hold = None;
                self.pending_segment = Some(segment);
            }
            return rep;
        }
        let axis = self.pipe_axis(&nav.c_bn);
        let r = self.cfg.hold_std_deg.to_radians().powi(2);
        let clone = self.cfg.junction_model == JunctionModel::Clone;
        // The chapter's rows (eq. 17–18) hold Euler pitch and heading; the clone model
        // holds the axis vector ([`crate::held_axis`]), right at any pitch.
        let (y, d_att, d_mis) = if clone {
            let held = hold.held_axis();
            let (d_att, d_mis) = axis.sensitivities_across(&held.across());
            (held.residual(&axis.u_ned), d_att, d_mis)
        } else {
            let y = [
                hold.pitch_rad - axis.pitch_rad,
                wrap_pi(hold.heading_rad - axis.heading_rad),
            ];
            (y, axis.d_att, axis.d_mis)
        };
        let rows: Vec<MeasRow> = (0..2)
            .map(|i| {
                let mut h = Row::zeros();
                fill3(&mut h, ATT, &(-d_att.row(i).into_owned()));
                h[MIS] = -d_mis[(i, 0)];
                h[MIS + 1] = -d_mis[(i, 1)];
                if clone {
                    h[CLONE + i] = 1.0;
                }
                MeasRow { h, y: y[i], r }
            })
            .collect();
        let before = self.x;
        self.count(&mut rep, &rows, |s| &mut s.hold);
        let dx = self.x - before;
        if let Some(g) = self.hold.as_mut().and_then(|h| h.guard.as_mut()) {
            let v3 = |at: usize| Vector3::new(dx[at], dx[at + 1], dx[at + 2]);
            g.add_hold_correction(&v3(ATT), &v3(BG));
        }
        rep
    }

    /// The most significant turn of the held axis past the gyros' noise, if any
    /// ([`crate::bend_guard`]).
    fn bend_guard_turn(&self, g: &BendGuard) -> Option<Deflection> {
        // The χ² quantile of 2 degrees of freedom is −2 ln p.
        let chi2 = -2.0 * self.cfg.bend_guard_false_alarm.ln();
        g.turned(
            &self.deflection_noise(),
            chi2,
            self.cfg.bend_guard_min_deg.to_radians(),
        )
    }

    /// The run.toml gyro specs as the guard's noise model.
    fn deflection_noise(&self) -> DeflectionNoise {
        DeflectionNoise {
            arw_rad2_per_s: self.gyro_arw.powi(2),
            bias_rw_rad2_per_s3: self.noise.gyro_bias,
            // The PIG's wobble at either end of the window.
            wobble_rad2: 2.0 * self.cfg.hold_std_deg.to_radians().powi(2),
        }
    }

    /// Undoes what the holds did over the window the bend guard caught: the attitude goes
    /// to the axis the gyros turned the window's start to, corrected by every other
    /// update (the velocity turns with it), and the gyro bias loses what the holds taught
    /// it. C_true = R(−ψ) C_est, so a turn ρ is ψ = −ρ.
    fn undo_hold(&mut self, nav: &NavState, g: &BendGuard, turn: &Deflection) {
        let u = self.pipe_axis_ned(&nav.c_bn);
        let rho = turn.axis_correction(&u, &g.now);
        let bias = turn.hold_bias(&g.now);
        let v_turned = dcm_from_rotation_vector(&rho) * nav.v_ned_mps;
        let mut jump = Vector::zeros();
        for i in 0..3 {
            jump[VEL + i] = nav.v_ned_mps[i] - v_turned[i];
            jump[ATT + i] = -rho[i];
            jump[BG + i] = -bias[i];
        }
        self.x += jump;
        // The attitude is now the gyros' over the window: as uncertain across the axis
        // as the guard's own variance for it. (The jump's outer product, booked as a
        // hidden turn's is, coupled the heading to the bias along the jump, and the
        // next holds walked the heading back at 1 mrad/s; booking nothing left the
        // smoothed track 2× worse than this on the slow run.)
        let var = BendGuard::deflection_var(&self.deflection_noise(), &turn.from, nav.t_s);
        let across = (Matrix3::identity() - u * u.transpose()) * var;
        for r in 0..3 {
            for c in 0..3 {
                self.p[(ATT + r, ATT + c)] += across[(r, c)];
                self.p_pred[(ATT + r, ATT + c)] += across[(r, c)];
            }
        }
    }

    /// Pitch and heading (rad) of the pipe axis, u = C (1, yaw, −pitch) with the
    /// misalignment estimate, and their errors' sensitivities (est − true) to ψ and to
    /// the misalignment error (true − est, [`MIS`]). The holds hold the pipe's axis: a
    /// misaligned IMU's own x axis circles it as the tool rolls.
    pub(crate) fn pipe_axis(&self, c_bn: &Matrix3<f64>) -> PipeAxis {
        let u_b = self.pipe_axis_body();
        let (n, u_hat) = (u_b.norm(), u_b.normalize());
        let u = c_bn * u_hat;
        let h2 = u.x * u.x + u.y * u.y;
        // ∂(pitch, heading)/∂u of pitch = −asin(u_z), heading = atan2(u_y, u_x).
        let j_u = Matrix2x3::new(0.0, 0.0, -1.0 / h2.sqrt(), -u.y / h2, u.x / h2, 0.0);
        // u_est − u_true = ψ × u − C ∂û_b/∂m δm, with ∂u_b/∂(pitch, yaw) = (0, 0, −1),
        // (0, 1, 0) and the unit vector's derivative (I − ûûᵀ) ∂u_b / |u_b|.
        let across = Matrix3::identity() - u_hat * u_hat.transpose();
        let du_dm = c_bn * across * nalgebra::Matrix3x2::new(0.0, 0.0, 0.0, 1.0, -1.0, 0.0) / n;
        let (du_att, du_mis) = (-skew(&u), -du_dm);
        PipeAxis {
            pitch_rad: (-u.z).clamp(-1.0, 1.0).asin(),
            heading_rad: u.y.atan2(u.x),
            d_att: j_u * du_att,
            d_mis: j_u * du_mis,
            u_ned: u,
            du_att,
            du_mis,
        }
    }

    /// The pipe axis in the body frame, (1, yaw, −pitch) of the misalignment estimate (not
    /// unit).
    fn pipe_axis_body(&self) -> Vector3<f64> {
        let [pitch_m, yaw_m] = self.misalignment_rad;
        Vector3::new(1.0, yaw_m, -pitch_m)
    }

    /// The pipe axis in NED (unit) at the attitude `c_bn`.
    fn pipe_axis_ned(&self, c_bn: &Matrix3<f64>) -> Vector3<f64> {
        c_bn * self.pipe_axis_body().normalize()
    }

    /// A hold that holds nothing for `bend_guard_probation_s` while its guard watches.
    fn probation_hold(&self, nav: &NavState, segment: u64) -> Hold {
        let axis = self.pipe_axis(&nav.c_bn);
        Hold {
            segment,
            pitch_rad: axis.pitch_rad,
            heading_rad: axis.heading_rad,
            guard: Some(self.new_guard(nav)),
            probation_until_t_s: Some(nav.t_s + self.cfg.bend_guard_probation_s),
            held: None,
        }
    }

    /// A bend guard starting at `nav`.
    fn new_guard(&self, nav: &NavState) -> BendGuard {
        BendGuard::start(
            nav.t_s,
            &self.pipe_axis_ned(&nav.c_bn),
            self.bias_var_across(),
            self.cfg.bend_guard_mark_s,
        )
    }

    /// The larger variance of the gyro bias across the axis (body y, z): the PIG rolls.
    fn bias_var_across(&self) -> f64 {
        self.p[(BG + 1, BG + 1)].max(self.p[(BG + 2, BG + 2)])
    }

    /// Adds the epoch's gyros to the hold's guard.
    fn turn_bend_guard(&mut self, nav: &NavState) {
        let m = self.epoch_motion;
        let bias_var = self.bias_var_across();
        let axis = self.pipe_axis_ned(&nav.c_bn);
        let Some(g) = self.hold.as_mut().and_then(|h| h.guard.as_mut()) else {
            return;
        };
        if m.dt_s <= 0.0 {
            return;
        }
        let w_in = earth::earth_rate_ned(nav.lat_rad)
            + earth::transport_rate_ned(nav.lat_rad, nav.h_m, &nav.v_ned_mps);
        let rate_nb = m.mean_rate() - nav.c_bn.tr_mul(&w_in);
        g.add_epoch(nav.t_s, &nav.c_bn, &axis, &rate_nb, m.dt_s, bias_var);
    }

    /// The correction to feed back now; resets x̂ to zero. Odometer scales and the
    /// segment hold are corrected here.
    pub fn feedback(&mut self) -> NavCorrection {
        let x = self.x;
        let v3 = |at: usize| Vector3::new(x[at], x[at + 1], x[at + 2]);
        for w in 0..MAX_FILTER_WHEELS {
            self.odo_scale[w] += x[ODO + w];
        }
        for i in 0..2 {
            self.misalignment_rad[i] += x[MIS + i];
        }
        if let Some(h) = self.hold.as_mut() {
            if self.cfg.junction_model == JunctionModel::Clone {
                let held = h.held_axis().corrected([x[CLONE], x[CLONE + 1]]);
                (h.pitch_rad, h.heading_rad) = held.pitch_heading();
                h.held = Some(held);
            }
            if let Some(g) = h.guard.as_mut() {
                g.add_feedback(&v3(ATT));
            }
        }
        self.correction_sum += x;
        self.x = Vector::zeros();
        correction_of_state(&x)
    }

    /// Ends the epoch: `nav` is the nominal state after the feedback was applied. Returns
    /// the record (x̂_{k|k} fed back, P_{k|k}, P_{k|k−1}, Φ_{k−1→k}); starts a pending
    /// segment hold (which clones into the next interval's transition).
    pub fn close_epoch(&mut self, nav: &NavState) -> EpochRecord {
        if self.x.iter().any(|v| *v != 0.0) {
            // A caller that skipped feedback still gets a consistent record.
            let _ = self.feedback();
        }
        let rec = EpochRecord {
            t_s: nav.t_s,
            distance_m: self.distance_m,
            nav: NavSnapshot::from(nav),
            correction: self.correction_sum,
            p_post: self.p,
            p_pred: self.p_pred,
            phi: self.phi_epoch,
            hidden_turn: self.hidden_turn.take(),
            history_scale: std::mem::replace(&mut self.history_scale, 1.0),
        };
        self.phi_epoch = Matrix::identity();
        self.correction_sum = Vector::zeros();
        self.turn_bend_guard(nav);
        if let Some(segment) = self.pending_segment.take() {
            self.start_hold(nav, segment);
        }
        self.epoch_motion = MotionAccum::default();
        self.in_epoch = false;
        self.stats.epochs += 1;
        while self.next_epoch_t_s <= nav.t_s + 1e-9 {
            self.next_epoch_t_s += self.cfg.epoch_s;
        }
        self.last_nav = *nav;
        rec
    }

    /// Holds the corrected nominal pitch/heading. The clone model also copies the
    /// attitude error into the clone states: x_c = H_e ψ, P ← J P Jᵀ (stochastic cloning,
    /// Roumeliotis & Burdick 2002), and J enters the next interval's Φ.
    fn start_hold(&mut self, nav: &NavState, segment: u64) {
        let axis = self.pipe_axis(&nav.c_bn);
        let clone = self.cfg.junction_model == JunctionModel::Clone;
        let held = HeldAxis::from_pitch_heading(axis.pitch_rad, axis.heading_rad);
        self.hold = Some(Hold {
            segment,
            pitch_rad: axis.pitch_rad,
            heading_rad: axis.heading_rad,
            guard: self.cfg.bend_guard.then(|| self.new_guard(nav)),
            probation_until_t_s: None,
            held: clone.then_some(held),
        });
        self.stats.segments_started += 1;
        if !clone {
            return;
        }
        let (d_att, d_mis) = axis.sensitivities_across(&held.across());
        let mut j = Matrix::identity();
        for i in 0..2 {
            for c in 0..N {
                j[(CLONE + i, c)] = 0.0;
            }
            for c in 0..3 {
                j[(CLONE + i, ATT + c)] = d_att[(i, c)];
            }
            for c in 0..2 {
                j[(CLONE + i, MIS + c)] = d_mis[(i, c)];
            }
        }
        self.p = j * self.p * j.transpose();
        symmetrize(&mut self.p);
        self.x = j * self.x;
        self.phi_epoch = j * self.phi_epoch;
    }
}
