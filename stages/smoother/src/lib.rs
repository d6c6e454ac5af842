//! Rauch–Tung–Striebel smoothing of pignav's closed-loop error-state EKF.
//!
//! Consumes the filter's per-epoch [`EpochRecord`]s (in time order) and emits smoothed
//! [`TrajectoryRow`]s in time order, in one of three modes:
//! - `fixed-lag`: online; an epoch is published once `lag_s` of later data has been seen
//!   (backward pass over the in-memory window, whose size is lag/epoch records), in blocks
//!   of `publish_block_s`: one pass publishes every epoch it has the lag for;
//! - `full`: the whole run backward at [`Smoother::finish`]; records are spilled to a
//!   temporary file and read back in reverse, so memory does not grow with run length;
//! - `agm-segment`: each [`Smoother::mark_reference`] (an AGM or the receiver was just used
//!   by the filter) re-smooths back to the previous reference and publishes that stretch.
//!
//! # RTS on a closed-loop error state
//! Let nₖ⁺ be the nominal (mechanization) state at epoch k *after* feedback, and
//! eₖ = nₖ⁺ − sₖ its error against the truth s (NavCorrection's convention). The forward
//! filter's estimate of eₖ given data up to k is zero (the reset), with covariance P_{k|k}.
//! Between epochs the nominal is propagated, nₖ₊₁⁻, and its error obeys the linear model
//! eₖ₊₁⁻ = Φₖ eₖ + wₖ, cov wₖ = Qₖ, so E[eₖ₊₁⁻ | Y_k] = 0, cov P_{k+1|k}. The update at k+1
//! estimates x̂ₖ₊₁ = E[eₖ₊₁⁻ | Y_{k+1}] and feeds it back: nₖ₊₁⁺ = nₖ₊₁⁻ − x̂ₖ₊₁, hence
//! eₖ₊₁⁻ = eₖ₊₁ + x̂ₖ₊₁ — a shift known once Y_{k+1} is, which leaves covariances alone.
//! The RTS recursion (Rauch, Tung & Striebel 1965) on the pre-reset errors reads
//! E[eₖ | Y_N] = E[eₖ | Y_k] + Cₖ (E[eₖ₊₁⁻ | Y_N] − E[eₖ₊₁⁻ | Y_k]), Cₖ = P_{k|k} Φₖᵀ P_{k+1|k}⁻¹;
//! with E[eₖ | Y_k] = 0, E[eₖ₊₁⁻ | Y_k] = 0 and E[eₖ₊₁⁻ | Y_N] = δₖ₊₁ + x̂ₖ₊₁ this becomes
//!
//!   δₖ = Cₖ (δₖ₊₁ + x̂ₖ₊₁),   Pₖˢ = P_{k|k} + Cₖ (Pₖ₊₁ˢ − P_{k+1|k}) Cₖᵀ,   δ_N = 0, P_Nˢ = P_{N|N},
//!
//! where δₖ = E[eₖ | Y_N] is the smoothed error *relative to the corrected nominal*, and the
//! smoothed state is nₖ⁺ with δₖ removed. Each record k carries what this needs: nₖ⁺,
//! x̂ₖ (the feedback at k), P_{k|k}, and the arriving Φ_{k−1} and P_{k|k−1}. Linear jumps of
//! the state at an epoch (a junction-clone start) are folded into the next Φ by the filter.
//! The test `rts_matches_batch_least_squares_on_a_closed_loop_linear_system` checks this
//! against the batch information-form solution to 1e-9.

pub mod rts;
pub mod spill;

pub use rts::{rts_gain, rts_step, smooth_in_memory, smoothed_cov, smoothed_delta, Smoothed};

use pignav_core::runfolder::TrajectoryRow;
use pignav_filter::record::RECORD_F64S;
use pignav_filter::{remove_error, trajectory_row, EpochRecord};
use serde::{Deserialize, Serialize};
use spill::Spill;
use std::collections::VecDeque;
use std::path::PathBuf;

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "kebab-case")]
pub enum SmootherMode {
    FixedLag,
    #[default]
    Full,
    AgmSegment,
}

/// Smoother settings (a `[smoother]` table of pignav.toml).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct SmootherConfig {
    pub mode: SmootherMode,
    /// Fixed-lag: seconds of later data before an epoch is published.
    pub lag_s: f64,
    /// Fixed-lag: a backward pass runs once the window spans `lag_s + publish_block_s` and
    /// publishes every epoch with at least `lag_s` of later data, so a block of epochs
    /// shares one pass (the pass is memory-bound: 300 gains of 3.5 KB at 30 s). Each epoch
    /// is published `lag_s` to `lag_s + publish_block_s` after it; 0 = one pass per epoch.
    pub publish_block_s: f64,
    /// Directory of the spill files (default: the system temporary directory).
    pub spill_dir: Option<PathBuf>,
    /// Records read per block when going backward through a spill file.
    pub read_block_records: usize,
    /// Fixed-lag: run the smoothed-covariance recursion over the window for every
    /// published epoch (2 N³ per record per epoch). Off (default): the mean is exact, the
    /// published σ is the forward filter's, an upper bound of the smoothed σ.
    pub fixed_lag_covariance: bool,
}

impl Default for SmootherConfig {
    fn default() -> Self {
        Self {
            mode: SmootherMode::Full,
            lag_s: 30.0,
            publish_block_s: 1.0,
            spill_dir: None,
            read_block_records: 64,
            fixed_lag_covariance: false,
        }
    }
}

#[derive(Debug, thiserror::Error)]
pub enum SmootherError {
    #[error("smoother: {0}")]
    Io(#[from] std::io::Error),
    #[error("smoother: config: {0}")]
    Config(String),
    #[error("smoother: spill file: {0}")]
    Corrupt(String),
    #[error("smoother: {0}")]
    Order(String),
}

const ROW_F64S: usize = 14;

fn encode_row(r: &TrajectoryRow) -> Vec<u8> {
    r.to_array().iter().flat_map(|v| v.to_le_bytes()).collect()
}

fn decode_row(b: &[u8]) -> TrajectoryRow {
    let mut v = [0.0; ROW_F64S];
    for (x, c) in v.iter_mut().zip(b.chunks_exact(8)) {
        *x = f64::from_le_bytes(c.try_into().unwrap_or([0; 8]));
    }
    TrajectoryRow::from_array(&v)
}

/// `row` turned back by a turn a later record (of `later`) found hidden in a gap the row
/// follows (see [`pignav_filter::HiddenTurn`]). Fixed-lag mode can only mend the rows
/// still in its window when the reference comes.
fn turned_back<'a>(
    mut row: TrajectoryRow,
    later: impl IntoIterator<Item = &'a EpochRecord>,
) -> TrajectoryRow {
    let turn = later
        .into_iter()
        .find_map(|r| r.hidden_turn.filter(|t| row.t > t.t_gap_s && row.t < r.t_s));
    if let Some(t) = turn {
        t.apply(&mut row);
    }
    row
}

/// The smoothed trajectory row of a record.
pub fn smoothed_row(rec: &EpochRecord, s: &Smoothed) -> TrajectoryRow {
    trajectory_row(&remove_error(&rec.nav, &s.delta), rec.distance_m, &s.cov)
}

/// Where the end-of-run pass of `full` / `agm-segment` is ([`Smoother::finish_with_progress`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Progress {
    pub phase: Phase,
    /// Steps done of `total`: the backward RTS steps, then the rows read back in time
    /// order and published, so `total` = 2 × the records of the stretch.
    pub done: u64,
    pub total: u64,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Phase {
    Backward,
    Publish,
    Done,
}

impl Progress {
    /// Reports every `STEP` steps and at each phase change, so a caller's progress bar
    /// costs nothing next to an RTS step.
    fn reporter(records: u64, sink: &mut dyn FnMut(Progress)) -> impl FnMut(Phase) + '_ {
        const STEP: u64 = 256;
        let total = 2 * records;
        let mut done = 0;
        let mut last = None;
        move |phase| {
            if phase != Phase::Done {
                done += 1;
            }
            if phase == Phase::Done || done % STEP == 0 || last != Some(phase) {
                last = Some(phase);
                sink(Progress {
                    phase,
                    done: if phase == Phase::Done { total } else { done },
                    total,
                });
            }
        }
    }
}

/// The RTS smoother stage.
#[derive(Debug)]
pub struct Smoother {
    cfg: SmootherConfig,
    window: VecDeque<EpochRecord>,
    /// gains[k] = C between window[k] and window[k+1] (one fewer than the window).
    gains: VecDeque<pignav_filter::state::Matrix>,
    /// Smoothed estimates of the block being published, newest first (kept for its
    /// capacity).
    block: Vec<Smoothed>,
    records: Option<Spill>,
    rows: Option<Spill>,
    published: u64,
    last_t_s: Option<f64>,
}

impl Smoother {
    pub fn new(cfg: SmootherConfig) -> Result<Self, SmootherError> {
        if cfg.mode == SmootherMode::FixedLag {
            for (name, v) in [("lag_s", cfg.lag_s), ("publish_block_s", cfg.publish_block_s)] {
                if !(v.is_finite() && v >= 0.0) {
                    return Err(SmootherError::Config(format!("{name} must be ≥ 0, got {v}")));
                }
            }
        }
        let (records, rows) = if cfg.mode == SmootherMode::FixedLag {
            (None, None)
        } else {
            let dir = cfg.spill_dir.clone().unwrap_or_else(std::env::temp_dir);
            (
                Some(Spill::create(&dir, "records", RECORD_F64S * 8)?),
                Some(Spill::create(&dir, "rows", ROW_F64S * 8)?),
            )
        };
        Ok(Self {
            cfg,
            window: VecDeque::new(),
            gains: VecDeque::new(),
            block: Vec::new(),
            records,
            rows,
            published: 0,
            last_t_s: None,
        })
    }

    pub fn config(&self) -> &SmootherConfig {
        &self.cfg
    }

    /// Rows published so far.
    pub fn published(&self) -> u64 {
        self.published
    }

    /// Records held (window or spill) and not yet published.
    pub fn pending(&self) -> u64 {
        self.window.len() as u64 + self.records.as_ref().map_or(0, |s| s.len())
    }

    /// Whether pushing a record at `t_s` (an AGM reference if `reference`) runs a backward
    /// pass: the stage then sends the forward row first, so the real-time answer does not
    /// wait for the pass.
    pub fn push_runs_pass(&self, t_s: f64, reference: bool) -> bool {
        match self.cfg.mode {
            SmootherMode::FixedLag => self
                .window
                .front()
                .is_some_and(|f| t_s - f.t_s >= self.cfg.lag_s + self.cfg.publish_block_s),
            SmootherMode::AgmSegment => reference,
            SmootherMode::Full => false,
        }
    }

    /// Adds the next epoch record; fixed-lag mode may publish older epochs through `out`.
    /// A record not later than the previous one is refused.
    pub fn push(
        &mut self,
        rec: EpochRecord,
        out: &mut dyn FnMut(TrajectoryRow),
    ) -> Result<(), SmootherError> {
        self.check_order(rec.t_s)?;
        match self.cfg.mode {
            SmootherMode::FixedLag => {
                if let Some(prev) = self.window.back() {
                    self.gains.push_back(rts_gain(prev, &rec));
                }
                self.window.push_back(rec);
                self.publish_lagged(out);
            }
            _ => {
                let mut bytes = Vec::with_capacity(RECORD_F64S * 8);
                rec.encode(&mut bytes);
                if let Some(s) = self.records.as_mut() {
                    s.push(&bytes)?;
                }
            }
        }
        Ok(())
    }

    /// [`Smoother::push`] of a record in its [`EpochRecord::encode`] form (as the stage
    /// receives it): `full` and `agm-segment` spill the bytes as they are, with no decode
    /// and re-encode per epoch; `fixed-lag` decodes. Wrong length: `Corrupt`.
    pub fn push_encoded(
        &mut self,
        bytes: &[u8],
        out: &mut dyn FnMut(TrajectoryRow),
    ) -> Result<(), SmootherError> {
        let bad = || {
            SmootherError::Corrupt(format!(
                "record of {} bytes, want {}",
                bytes.len(),
                RECORD_F64S * 8
            ))
        };
        if self.cfg.mode == SmootherMode::FixedLag {
            return self.push(EpochRecord::decode(bytes).ok_or_else(bad)?, out);
        }
        let t_s = EpochRecord::encoded_t_s(bytes).ok_or_else(bad)?;
        self.check_order(t_s)?;
        if let Some(s) = self.records.as_mut() {
            s.push(bytes)?;
        }
        Ok(())
    }

    /// Refuses a record not later than the previous one; remembers its time.
    fn check_order(&mut self, t_s: f64) -> Result<(), SmootherError> {
        if let Some(t) = self.last_t_s {
            if t_s.is_nan() || t_s <= t {
                return Err(SmootherError::Order(format!(
                    "record at t={t_s} after t={t}: records must be time-ordered"
                )));
            }
        }
        self.last_t_s = Some(t_s);
        Ok(())
    }

    /// The filter just used an absolute reference (AGM, receiver) at the last pushed
    /// record: in `agm-segment` mode, re-smooth back to the previous reference and publish.
    pub fn mark_reference(&mut self, out: &mut dyn FnMut(TrajectoryRow)) -> Result<(), SmootherError> {
        if self.cfg.mode == SmootherMode::AgmSegment {
            self.smooth_spill(out, &mut |_| {})?;
        }
        Ok(())
    }

    /// End of the run: publishes everything not yet published.
    pub fn finish(&mut self, out: &mut dyn FnMut(TrajectoryRow)) -> Result<(), SmootherError> {
        self.finish_with_progress(out, &mut |_| {})
    }

    /// [`Smoother::finish`], reporting how far the end-of-run pass is (for a progress
    /// bar). The rows are those of `finish`; `progress` only observes.
    pub fn finish_with_progress(
        &mut self,
        out: &mut dyn FnMut(TrajectoryRow),
        progress: &mut dyn FnMut(Progress),
    ) -> Result<(), SmootherError> {
        match self.cfg.mode {
            SmootherMode::FixedLag => {
                self.gains.clear();
                let recs: Vec<EpochRecord> = self.window.drain(..).collect();
                for (i, (rec, s)) in recs.iter().zip(smooth_in_memory(&recs)).enumerate() {
                    out(turned_back(smoothed_row(rec, &s), &recs[i + 1..]));
                    self.published += 1;
                }
                Ok(())
            }
            _ => self.smooth_spill(out, progress),
        }
    }

    /// Once the window spans the lag plus a block, one backward pass from the newest
    /// record publishes (oldest first) every epoch with at least the lag of later data.
    fn publish_lagged(&mut self, out: &mut dyn FnMut(TrajectoryRow)) {
        let (Some(front), Some(back)) = (self.window.front(), self.window.back()) else {
            return;
        };
        let (t_end, lag) = (back.t_s, self.cfg.lag_s);
        if t_end - front.t_s < lag + self.cfg.publish_block_s || self.window.len() < 2 {
            return;
        }
        let due = self
            .window
            .iter()
            .take(self.window.len() - 1)
            .take_while(|r| t_end - r.t_s >= lag)
            .count();
        let n = self.window.len();
        let mut s = Smoothed::terminal(&self.window[n - 1]);
        let mut published = std::mem::take(&mut self.block);
        published.clear();
        for k in (0..n - 1).rev() {
            let c = &self.gains[k];
            s.delta = smoothed_delta(c, &self.window[k + 1], &s.delta);
            if self.cfg.fixed_lag_covariance {
                s.cov = smoothed_cov(c, &self.window[k], &self.window[k + 1], &s);
            }
            s.scale *= self.window[k + 1].history_scale;
            if k < due {
                // Only the published epochs' σ is used: no copy per step of the window.
                let cov = if self.cfg.fixed_lag_covariance {
                    s.cov
                } else {
                    self.window[k].p_post
                };
                published.push(Smoothed {
                    delta: s.delta,
                    cov,
                    scale: s.scale,
                });
            }
        }
        for s in published.iter().rev() {
            let Some(rec) = self.window.pop_front() else {
                break;
            };
            out(turned_back(smoothed_row(&rec, s), &self.window));
            self.published += 1;
            self.gains.pop_front();
        }
        self.block = published;
    }

    /// Backward over every spilled record (newest terminal), rows spilled in reverse and
    /// read back in time order; both files are then emptied.
    fn smooth_spill(
        &mut self,
        out: &mut dyn FnMut(TrajectoryRow),
        progress: &mut dyn FnMut(Progress),
    ) -> Result<(), SmootherError> {
        let block = self.cfg.read_block_records;
        let (Some(records), Some(rows)) = (self.records.as_mut(), self.rows.as_mut()) else {
            return Ok(());
        };
        if records.is_empty() {
            return Ok(());
        }
        let mut report = Progress::reporter(records.len(), progress);
        {
            let mut rd = records.reverse(0, block)?;
            let decode = |b: &[u8]| {
                EpochRecord::decode(b)
                    .ok_or_else(|| SmootherError::Corrupt("record of the wrong size".into()))
            };
            let mut next = match rd.next_record()? {
                Some(b) => decode(b)?,
                None => return Ok(()),
            };
            let mut s = Smoothed::terminal(&next);
            rows.push(&encode_row(&smoothed_row(&next, &s)))?;
            // Backward, a record that found a turn hidden in a gap is met before the
            // epochs it turns.
            let mut turn = next.hidden_turn;
            report(Phase::Backward);
            while let Some(b) = rd.next_record()? {
                let rec = decode(b)?;
                s = rts_step(&rec, &next, &s);
                let mut row = smoothed_row(&rec, &s);
                turn = turn.filter(|t| rec.t_s > t.t_gap_s);
                if let Some(t) = &turn {
                    t.apply(&mut row);
                }
                rows.push(&encode_row(&row))?;
                turn = rec.hidden_turn.or(turn);
                next = rec;
                report(Phase::Backward);
            }
        }
        {
            let mut rd = rows.reverse(0, block * 64)?;
            while let Some(b) = rd.next_record()? {
                out(decode_row(b));
                self.published += 1;
                report(Phase::Publish);
            }
        }
        report(Phase::Done);
        rows.clear()?;
        records.clear()?;
        Ok(())
    }

    /// A snapshot for checkpoint/restart. Spilled records stay in their file, which
    /// from now on outlives this smoother: the thawed one reopens and owns it.
    pub fn freeze(&mut self) -> Result<SmootherSnapshot, SmootherError> {
        let (spill_path, spill_count) = match self.records.as_mut() {
            Some(s) => {
                s.flush()?;
                s.keep_on_drop();
                (Some(s.path().to_path_buf()), s.len())
            }
            None => (None, 0),
        };
        let window = self
            .window
            .iter()
            .map(|r| {
                let mut b = Vec::new();
                r.encode(&mut b);
                b.chunks_exact(8)
                    .map(|c| f64::from_le_bytes(c.try_into().unwrap_or([0; 8])))
                    .collect()
            })
            .collect();
        Ok(SmootherSnapshot {
            config: self.cfg.clone(),
            window,
            spill_path,
            spill_count,
            published: self.published,
            last_t_s: self.last_t_s,
        })
    }

    pub fn thaw(s: SmootherSnapshot) -> Result<Self, SmootherError> {
        let mut me = Self::new(s.config.clone())?;
        for w in &s.window {
            let bytes: Vec<u8> = w.iter().flat_map(|v| v.to_le_bytes()).collect();
            let rec = EpochRecord::decode(&bytes)
                .ok_or_else(|| SmootherError::Corrupt("snapshot record".into()))?;
            // Gains are a deterministic function of the records: recomputed, not stored.
            if let Some(prev) = me.window.back() {
                me.gains.push_back(rts_gain(prev, &rec));
            }
            me.window.push_back(rec);
        }
        if let Some(p) = &s.spill_path {
            me.records = Some(Spill::reopen(p, RECORD_F64S * 8, s.spill_count)?);
        }
        me.published = s.published;
        me.last_t_s = s.last_t_s;
        Ok(me)
    }
}

/// Serde snapshot of a [`Smoother`].
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct SmootherSnapshot {
    pub config: SmootherConfig,
    /// Fixed-lag window, records as f64 words.
    window: Vec<Vec<f64>>,
    spill_path: Option<PathBuf>,
    spill_count: u64,
    published: u64,
    last_t_s: Option<f64>,
}

#[cfg(test)]
mod tests;
