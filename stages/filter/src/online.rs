//! The filter as an online stage, with closed-loop feedback across a fixed delay.
//!
//! Consumes the mechanization's nav states (with their bias-compensated increments),
//! odometer readings, AGM passages and the junction detector's output (finalised
//! junctions plus a watermark "classified up to t"); emits per navigation epoch an
//! [`EpochRecord`] for the smoother and, once per engine epoch, the correction the
//! mechanization applies D engine epochs later.
//!
//! Feedback across the delay (pattern "fixed-offset correction" of the team notes): the
//! filter works on a *virtual* nominal state, the mechanization's state corrected by an
//! offset `S` (error-state vector). Feedback of the EKF moves x̂ into `S` (so x̂ resets as in
//! a plain closed loop); `S` propagates with the filter's Φ like any error; each engine
//! epoch the filter sends `a = S − U`, where `U` is what it sent but the mechanization has
//! not applied yet; when the mechanization applies `a` (at the epoch boundary D epochs
//! later), `S` drops by `a`. So nothing is lost to the delay and the result depends only on
//! the data, never on scheduling. With D = 0 this is the ordinary closed loop.
//!
//! Samples are processed only once the detector has classified them and the `hold_margin_s`
//! after them (a junction starting within the margin already stops holds) and the odometer
//! stream has passed them, so each update sees the same data in every run and however the
//! streams are cut into messages.

use crate::ekf::{Ekf, Standstill};
use crate::junction::{JunctionSpan, Phase, SegmentTracker};
use crate::odometer::{distances_ahead, epoch_wheels, stood_still, EpochWheels, GAP_SLACK_S};
use crate::record::EpochRecord;
use crate::state::{correction_of_state, state_of_correction, Vector};
use crate::{FilterConfig, FilterError};
use pignav_core::imu::ImuIncrement;
use pignav_core::runfolder::{AgmRecord, OdometerRecord, RunConfig, MAX_WHEELS};
use pignav_mechanization::{NavCorrection, NavState, PreparedCorrection};
use std::collections::VecDeque;

/// What the online filter emits.
#[derive(Debug, Clone)]
pub enum FilterOutput {
    /// Correction decided at the end of engine epoch `epoch`, to be applied before `epoch + D`.
    Correction { epoch: u64, correction: NavCorrection },
    /// A closed navigation epoch; `reference`: an absolute position update was used.
    Epoch {
        record: Box<EpochRecord>,
        reference: bool,
    },
}

/// Fixed facts of the run the filter needs besides run.toml.
#[derive(Debug, Clone, Copy)]
pub struct RunTiming {
    /// First IMU time: the launcher's static period runs from here for [start] static_s.
    pub t_first_s: f64,
    /// Receiver arrival time for the [end] fix ([end] t, or the last odometer sample).
    pub t_end_s: Option<f64>,
}

#[derive(Debug, Clone)]
struct NavItem {
    epoch: u64,
    sample: Option<(NavState, ImuIncrement)>,
    t_s: f64,
}

/// The online filter stage's algorithm.
#[derive(Debug)]
pub struct OnlineFilter {
    cfg: FilterConfig,
    run: RunConfig,
    timing: RunTiming,
    delay_epochs: u64,
    use_junctions: bool,
    ekf: Option<Ekf>,
    queue: VecDeque<NavItem>,
    odometer: VecDeque<OdometerRecord>,
    odometer_frontier_s: f64,
    /// Every odometer sample before this time is in: the engine delivers an epoch's
    /// odometer messages before the next epoch's nav batch, so when a nav batch of a new
    /// epoch arrives, the samples before the last nav state of the earlier epochs are.
    odometer_complete_s: f64,
    /// (epoch, time) of the last nav state (or empty batch) received.
    last_nav: Option<(u64, f64)>,
    agms: VecDeque<AgmRecord>,
    segments: SegmentTracker,
    junction_watermark_s: f64,
    open_junction_start_s: Option<f64>,
    finished_inputs: bool,
    /// Queue items that may be processed without waiting for the detector or the
    /// odometer: the ones before an IMU gap marker.
    forced: usize,
    current_epoch: Option<u64>,
    offset: FeedbackOffset,
    unapplied: VecDeque<(u64, Vector)>,
    prev_wheels: Option<[f64; MAX_WHEELS]>,
    wheels: usize,
    start_used: bool,
    end_used: bool,
    /// The mechanization state of the last sample stepped, for the epoch the end of the
    /// inputs closes there ([`Ekf::end_on_last_sample`]).
    last_mech: Option<NavState>,
    agm_std_m: f64,
}

/// The offset `S` of the module docs, with it as a correction prepared at each change: it
/// changes about once an epoch and is applied to every sample.
#[derive(Debug)]
struct FeedbackOffset {
    error: Vector,
    correction: PreparedCorrection,
}

impl FeedbackOffset {
    fn zero() -> Self {
        let error = Vector::zeros();
        Self {
            error,
            correction: PreparedCorrection::new(correction_of_state(&error)),
        }
    }

    fn error(&self) -> Vector {
        self.error
    }

    fn set(&mut self, error: Vector) {
        self.error = error;
        self.correction = PreparedCorrection::new(correction_of_state(&error));
    }

    fn correction(&self) -> &PreparedCorrection {
        &self.correction
    }
}

impl OnlineFilter {
    pub fn new(
        cfg: FilterConfig,
        run: &RunConfig,
        timing: RunTiming,
        delay_epochs: u64,
        use_junctions: bool,
    ) -> Result<Self, FilterError> {
        cfg.validate()?;
        let agm_std_m = run
            .agm
            .as_ref()
            .map_or(0.0, |a| a.position_std)
            .hypot(cfg.agm_extra_std_m);
        let margin = cfg.hold_margin_s;
        Ok(Self {
            cfg,
            run: run.clone(),
            timing,
            delay_epochs,
            use_junctions,
            ekf: None,
            queue: VecDeque::new(),
            odometer: VecDeque::new(),
            odometer_frontier_s: f64::NEG_INFINITY,
            odometer_complete_s: f64::NEG_INFINITY,
            last_nav: None,
            agms: VecDeque::new(),
            segments: SegmentTracker::new(Vec::new(), margin),
            junction_watermark_s: if use_junctions {
                f64::NEG_INFINITY
            } else {
                f64::INFINITY
            },
            open_junction_start_s: None,
            finished_inputs: false,
            forced: 0,
            current_epoch: None,
            offset: FeedbackOffset::zero(),
            unapplied: VecDeque::new(),
            prev_wheels: None,
            wheels: 0,
            start_used: false,
            end_used: false,
            last_mech: None,
            agm_std_m,
        })
    }

    pub fn ekf(&self) -> Option<&Ekf> {
        self.ekf.as_ref()
    }

    /// Odometer wheels in the run (0 before the first odometer row).
    pub fn wheels(&self) -> usize {
        self.wheels
    }

    /// One batch of nav states of engine epoch `epoch` (empty while the mechanization
    /// aligns); `batch_t_s` orders empty batches.
    pub fn on_nav(
        &mut self,
        epoch: u64,
        batch_t_s: f64,
        samples: impl IntoIterator<Item = (NavState, ImuIncrement)>,
        out: &mut Vec<FilterOutput>,
    ) -> Result<(), FilterError> {
        if let Some((e, t)) = self.last_nav {
            if epoch > e {
                self.odometer_complete_s = self.odometer_complete_s.max(t);
            }
        }
        self.last_nav = Some((epoch, batch_t_s));
        let mut any = false;
        for (nav, inc) in samples {
            self.last_nav = Some((epoch, nav.t_s));
            any = true;
            self.queue.push_back(NavItem {
                epoch,
                t_s: nav.t_s,
                sample: Some((nav, inc)),
            });
        }
        if !any {
            self.queue.push_back(NavItem {
                epoch,
                t_s: batch_t_s,
                sample: None,
            });
            // A whole epoch without IMU samples: the detector cannot classify the samples
            // before it until the IMU resumes, and the IMU cannot resume while the
            // mechanization waits for this filter's corrections. So those samples go on
            // unclassified (no hold update: the junction phase is assumed), which is the
            // safe side, and the loop keeps moving. Deterministic: it depends only on the
            // message sequence.
            if self.queue.iter().any(|i| i.sample.is_some()) {
                self.forced = self.queue.len();
            }
        }
        self.drain(out)
    }

    pub fn on_odometer(
        &mut self,
        rec: &OdometerRecord,
        out: &mut Vec<FilterOutput>,
    ) -> Result<(), FilterError> {
        self.wheels = rec.wheels.min(MAX_WHEELS);
        self.odometer_frontier_s = rec.t;
        self.odometer.push_back(*rec);
        self.drain(out)
    }

    pub fn on_agm(&mut self, rec: &AgmRecord) {
        self.agms.push_back(rec.clone());
    }

    /// A junction the detector finalised.
    pub fn on_junction(&mut self, span: JunctionSpan) {
        if self.use_junctions {
            self.segments.push_span(span);
        }
    }

    /// The detector's progress: every sample up to `watermark_s` is classified; a junction
    /// that started at `open_start_s` is still open.
    pub fn on_junction_progress(
        &mut self,
        watermark_s: Option<f64>,
        open_start_s: Option<f64>,
        out: &mut Vec<FilterOutput>,
    ) -> Result<(), FilterError> {
        if self.use_junctions {
            if let Some(w) = watermark_s {
                self.junction_watermark_s = self.junction_watermark_s.max(w);
            }
            self.open_junction_start_s = open_start_s;
        }
        self.drain(out)
    }

    /// Every input ended: process the rest and close the last epoch.
    pub fn finish(&mut self, out: &mut Vec<FilterOutput>) -> Result<(), FilterError> {
        self.finished_inputs = true;
        self.drain(out)?;
        if let (Some(mech), Some(ekf)) = (self.last_mech, self.ekf.as_mut()) {
            if ekf.end_on_last_sample() {
                let virtual_nav = mech.corrected_by(self.offset.correction());
                // The inputs' last sample closes the run: a reference up to an epoch
                // after it (a receiver fix at the last odometer row, a few ms past the
                // last IMU row) is the velocity's extrapolation over that time away.
                let reach_s = self.cfg.epoch_s;
                self.close_due_epoch(&mech, &virtual_nav, false, reach_s, out);
            }
        }
        if let Some(e) = self.current_epoch.take() {
            self.send_correction(e, out);
        }
        Ok(())
    }

    /// The position references the run named but the filter never reached (after
    /// [`OnlineFilter::finish`]): AGM passages and the receiver fix more than an epoch
    /// after the last IMU sample.
    pub fn unapplied_references(&self) -> (Vec<&AgmRecord>, Option<f64>) {
        let end = self
            .timing
            .t_end_s
            .filter(|_| self.run.end.is_some() && !self.end_used);
        (self.agms.iter().collect(), end)
    }

    /// The phase of `t_s` depends on every junction starting up to `t_s + hold_margin_s`
    /// (see [`SegmentTracker::phase`]): waiting for the detector to have classified that far
    /// makes it independent of how far the detector happened to be (which depended on the
    /// message batch size).
    fn ready(&self, t_s: f64) -> bool {
        // The odometer up to the standstill look-ahead: every sample up to the first after
        // it is in, or none follows it within an epoch.
        let t_ahead = t_s + self.cfg.standstill_lookahead_s;
        self.finished_inputs
            || (t_s + self.cfg.hold_margin_s <= self.junction_watermark_s
                && (t_ahead <= self.odometer_frontier_s || self.odometer_gap_proven(t_ahead)))
    }

    fn drain(&mut self, out: &mut Vec<FilterOutput>) -> Result<(), FilterError> {
        while let Some(item) = self.queue.front() {
            let forced = self.forced > 0;
            // An epoch marker carries no sample to classify: only its order matters.
            if !forced && item.sample.is_some() && !self.ready(item.t_s) {
                break;
            }
            let item = self.queue.pop_front().unwrap_or_else(|| unreachable!());
            self.forced = self.forced.saturating_sub(1);
            self.enter_epoch(item.epoch, out);
            if let Some((nav, inc)) = item.sample {
                self.step(&nav, &inc, forced, out)?;
            }
        }
        Ok(())
    }

    /// Engine-epoch bookkeeping before the first sample of `epoch`.
    fn enter_epoch(&mut self, epoch: u64, out: &mut Vec<FilterOutput>) {
        match self.current_epoch {
            Some(e) if e == epoch => return,
            Some(e) => self.send_correction(e, out),
            None => {}
        }
        self.current_epoch = Some(epoch);
        // The mechanization applied every correction due by this epoch right before it.
        while let Some((k, a)) = self.unapplied.front() {
            if k + self.delay_epochs > epoch {
                break;
            }
            self.offset.set(self.offset.error() - a);
            self.unapplied.pop_front();
        }
    }

    fn send_correction(&mut self, epoch: u64, out: &mut Vec<FilterOutput>) {
        let pending: Vector = self.unapplied.iter().map(|(_, a)| a).sum();
        let a = self.offset.error() - pending;
        self.unapplied.push_back((epoch, a));
        out.push(FilterOutput::Correction {
            epoch,
            correction: correction_of_state(&a),
        });
    }

    /// What the epoch at `t_s` knows of the wheels, as the offline driver's
    /// `OdoInterp::at`: `None` before the first sample, and while neither a sample after
    /// `t_s` nor the proof that none comes within an epoch is in.
    fn wheels_at(&mut self, t_s: f64) -> Option<EpochWheels> {
        while self.odometer.len() > 2 && self.odometer[1].t <= t_s {
            self.odometer.pop_front();
        }
        let a = self.odometer.front().filter(|a| a.t <= t_s)?;
        let (a, b) = match self.odometer.get(1) {
            Some(b) if b.t <= t_s => (b, None),
            b => (a, b),
        };
        match b {
            Some(b) => Some(epoch_wheels(a, Some(b), t_s, self.cfg.epoch_s)),
            None if self.odometer_gap_proven(t_s) => Some(epoch_wheels(a, None, t_s, self.cfg.epoch_s)),
            None => None,
        }
    }

    /// No odometer sample comes within an epoch after `t_s`: every sample before
    /// `odometer_complete_s` is in and none of them follows `t_s` (or the inputs ended).
    fn odometer_gap_proven(&self, t_s: f64) -> bool {
        self.finished_inputs || t_s + self.cfg.epoch_s + GAP_SLACK_S < self.odometer_complete_s
    }

    fn phase(&mut self, t_s: f64) -> Phase {
        if let Some(s) = self.open_junction_start_s {
            if t_s >= s - self.cfg.hold_margin_s {
                return Phase::Junction;
            }
        }
        self.segments.phase(t_s)
    }

    fn step(
        &mut self,
        mech: &NavState,
        inc: &ImuIncrement,
        unclassified: bool,
        out: &mut Vec<FilterOutput>,
    ) -> Result<(), FilterError> {
        let virtual_nav = mech.corrected_by(self.offset.correction());
        let ekf = match &mut self.ekf {
            Some(e) => e,
            None => self
                .ekf
                .insert(Ekf::new(self.cfg.clone(), &self.run, &virtual_nav)?),
        };
        self.last_mech = Some(*mech);
        if !ekf.predict(&virtual_nav, inc) {
            return Ok(());
        }
        self.close_due_epoch(mech, &virtual_nav, unclassified, 0.0, out);
        Ok(())
    }

    /// The updates, feedback and record of the epoch the EKF found due at `virtual_nav`
    /// (the mechanization's `mech` with the corrections it has not applied yet); position
    /// references up to `reach_s` after it are applied in it.
    fn close_due_epoch(
        &mut self,
        mech: &NavState,
        virtual_nav: &NavState,
        unclassified: bool,
        reach_s: f64,
        out: &mut Vec<FilterOutput>,
    ) {
        let reference = self.epoch_updates(virtual_nav, unclassified, reach_s);
        let Some(ekf) = self.ekf.as_mut() else {
            return;
        };
        let c = ekf.feedback();
        self.offset.set(self.offset.error() + state_of_correction(&c));
        let after = mech.corrected_by(self.offset.correction());
        let record = ekf.close_epoch(&after);
        // The offset is an error like any other: it propagates with the epoch's Φ.
        self.offset.set(record.phi * self.offset.error());
        out.push(FilterOutput::Epoch {
            record: Box::new(record),
            reference,
        });
    }

    /// The updates of one navigation epoch (as the offline driver does them), with the
    /// position references up to `reach_s` after it; true when one was used.
    fn epoch_updates(&mut self, nav: &NavState, unclassified: bool, reach_s: f64) -> bool {
        let t = nav.t_s;
        let fix = self.wheels_at(t);
        let d = fix.and_then(|(d, _)| d);
        let phase = if unclassified {
            Phase::Junction
        } else {
            self.phase(t)
        };
        let cfg = self.cfg.clone();
        let wheels = self.wheels;
        let ahead = distances_ahead(&self.odometer, t + cfg.standstill_lookahead_s, cfg.epoch_s);
        let standstill = stood_still(
            self.prev_wheels,
            d,
            ahead,
            wheels,
            cfg.standstill_speed_mps * cfg.epoch_s,
        );
        self.prev_wheels = d;
        let t_static_end = self.timing.t_first_s + self.run.start.static_s;
        let Some(ekf) = self.ekf.as_mut() else {
            return false;
        };
        let mut reference = false;
        if t <= t_static_end {
            ekf.update_static(nav, Standstill::Launcher);
            if t + cfg.epoch_s > t_static_end && !self.start_used {
                let s = &self.run.start;
                ekf.update_position(
                    nav,
                    s.lat.to_radians(),
                    s.lon.to_radians(),
                    s.h,
                    t,
                    cfg.start_position_std_m,
                );
                self.start_used = true;
                reference = true;
            }
        } else {
            if cfg.standstill_zupt && standstill {
                ekf.update_static(nav, Standstill::Stall);
            } else {
                ekf.update_level(nav);
                ekf.update_nhc(nav);
                if let Some((_, f)) = fix {
                    ekf.update_odometer(nav, f.t_s, &f.d[..wheels]);
                }
            }
            if self.use_junctions {
                ekf.update_junction_hold(nav, phase);
            }
        }
        while let Some(a) = self.agms.front().filter(|a| a.t <= t + reach_s) {
            ekf.update_position(
                nav,
                a.lat.to_radians(),
                a.lon.to_radians(),
                a.h,
                a.t,
                self.agm_std_m,
            );
            self.agms.pop_front();
            reference = true;
        }
        if let (Some(e), Some(te)) = (&self.run.end, self.timing.t_end_s) {
            if !self.end_used && t + reach_s >= te {
                ekf.update_position(
                    nav,
                    e.lat.to_radians(),
                    e.lon.to_radians(),
                    e.h,
                    te,
                    cfg.end_position_std_m,
                );
                self.end_used = true;
                reference = true;
            }
        }
        reference
    }
}
