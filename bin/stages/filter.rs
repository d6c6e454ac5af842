//! Filter adapter: nav states, odometer, AGMs and the detector's junctions into the
//! online EKF ([`pignav_filter::OnlineFilter`]); corrections back to the mechanization
//! and epoch records (plus the detected junctions, for `junctions.csv`) on to the
//! smoother. Everything sent while handling a message carries that message's key, so
//! both output streams stay ordered.

use super::detector::code;
use super::StageContext;
use anyhow::Result;
use nalgebra::Vector3;
use pignav_core::imu::ImuIncrement;
use pignav_core::runfolder::{names, ImuReader, OdometerReader, RunFolder};
use pignav_filter::{FilterOutput, JunctionKind, JunctionSpan, OnlineFilter, RunTiming};
use pignav_mechanization::NavState;
use pignav_topology::messages::{record_kind, CorrectionWire, Header, JunctionWire, RecordWire};
use pignav_topology::{Message, Outputs, StageLogic};

const NAV: usize = 0;
const ODOMETER: usize = 1;
const AGM: usize = 2;
const JUNCTIONS: usize = 3;
const CORRECTION: usize = 0;
const ESTIMATE: usize = 1;

pub struct FilterStage {
    filter: OnlineFilter,
    delay_epochs: u64,
    prev_t_s: Option<f64>,
    last_header: Header,
    outputs: Vec<FilterOutput>,
    bytes: Vec<u8>,
    samples: Vec<(NavState, ImuIncrement)>,
    /// AGMs and the receiver fix the run never reached (counted at the end).
    references_unapplied: u64,
    /// run.toml's static period was cut to where the wheels turned (0 or 1).
    launcher_period_cut: u64,
}

/// Launch and arrival times the filter needs from the run folder.
fn run_timing(run: &RunFolder) -> Result<RunTiming> {
    let t_first_s = match ImuReader::open(&run.path(names::IMU))?.next() {
        Some(r) => r?.t,
        None => anyhow::bail!("{}: no data rows", run.path(names::IMU).display()),
    };
    let t_end_s = match &run.config.end {
        None => None,
        Some(e) if e.t.is_some() => e.t,
        Some(_) => {
            let mut last = None;
            for r in OdometerReader::open(&run.path(names::ODOMETER))? {
                last = Some(r?.t);
            }
            last
        }
    };
    Ok(RunTiming { t_first_s, t_end_s })
}

impl FilterStage {
    pub fn new(ctx: &StageContext) -> Result<Self> {
        // One gap rule for both stages: the filter inflates exactly the steps the
        // mechanization coasted.
        let mut filter_config = ctx.config.filter.clone();
        filter_config.imu_gap_periods = ctx.config.mechanization.imu_gap_periods;
        let filter = OnlineFilter::new(
            filter_config,
            &ctx.run.config,
            run_timing(&ctx.run)?,
            ctx.delay_epochs,
            ctx.junctions,
        )?;
        Ok(Self {
            filter,
            delay_epochs: ctx.delay_epochs,
            prev_t_s: None,
            last_header: Header::default(),
            outputs: Vec::new(),
            bytes: Vec::new(),
            samples: Vec::new(),
            references_unapplied: 0,
            launcher_period_cut: u64::from(ctx.early_launch.is_some()),
        })
    }

    fn flush(&mut self, key: Header, out: &mut Outputs<'_>) -> Result<()> {
        for o in self.outputs.drain(..) {
            match o {
                FilterOutput::Correction { epoch, correction } => {
                    let h = Header { epoch, ..key };
                    out.send(
                        CORRECTION,
                        CorrectionWire::new(h, epoch + self.delay_epochs, &correction),
                    )?;
                }
                FilterOutput::Epoch { record, reference } => {
                    self.bytes.clear();
                    record.encode(&mut self.bytes);
                    let kind = if reference {
                        record_kind::EPOCH_REFERENCE
                    } else {
                        record_kind::EPOCH
                    };
                    out.send(
                        ESTIMATE,
                        RecordWire::new(key, kind, &self.bytes).map_err(anyhow::Error::msg)?,
                    )?;
                }
            }
        }
        Ok(())
    }

    fn on_junction(&mut self, j: &JunctionWire, out: &mut Outputs<'_>) -> Result<()> {
        let opt = |v: f64| (!v.is_nan()).then_some(v);
        if j.junction_kind == code::PROGRESS {
            return Ok(self.filter.on_junction_progress(
                opt(j.t_end_s),
                opt(j.t_start_s),
                &mut self.outputs,
            )?);
        }
        let kind = match j.junction_kind {
            code::WELD => JunctionKind::Weld,
            _ => JunctionKind::Bend,
        };
        self.filter.on_junction(JunctionSpan {
            t_start_s: j.t_start_s,
            t_end_s: j.t_end_s,
            kind,
        });
        let row = [
            j.t_start_s,
            j.t_end_s,
            j.distance_start_m,
            j.distance_end_m,
            j.heading_change_rad.to_degrees(),
            j.pitch_change_rad.to_degrees(),
        ];
        let bytes: Vec<u8> = row.iter().flat_map(|v| v.to_le_bytes()).collect();
        out.send(
            ESTIMATE,
            RecordWire::new(j.header, record_kind::JUNCTION, &bytes).map_err(anyhow::Error::msg)?,
        )
    }
}

/// A wheel the slip screen excluded in most intervals is not slipping now and then: it
/// is dead, blocked or counts with the wrong pulse constant. The run goes on with the
/// others; the operator should hear of it by name.
fn warn_of_wheels_mostly_excluded(stats: &pignav_filter::FilterStats) {
    let intervals = stats.odometer_intervals;
    for (w, &excluded) in stats.slip_exclusions.iter().enumerate() {
        if intervals >= 10 && 2 * excluded > intervals {
            tracing::warn!(
                "odometer.csv: wheel d{} was excluded as slipping in {excluded} of {intervals} odometer intervals \
                 (dead, blocked, or a wrong pulse constant?); the other wheels carried the run",
                w + 1
            );
        }
    }
}

impl StageLogic for FilterStage {
    fn on_message(&mut self, input: usize, msg: &Message, out: &mut Outputs<'_>) -> Result<()> {
        let key = *msg.header();
        self.last_header = key;
        match (input, msg) {
            (NAV, Message::NavState(batch)) => {
                let mut samples = std::mem::take(&mut self.samples);
                samples.clear();
                for s in batch.states() {
                    let dt_s = self.prev_t_s.map_or(0.0, |p| s.t_s - p);
                    self.prev_t_s = Some(s.t_s);
                    let inc = ImuIncrement {
                        t_s: s.t_s,
                        dt_s,
                        dtheta_rad: Vector3::from(s.w_b_rad_s) * dt_s,
                        dv_mps: Vector3::from(s.f_b_mps2) * dt_s,
                    };
                    samples.push((s.nav_state(), inc));
                }
                let res = self
                    .filter
                    .on_nav(key.epoch, key.origin_t_s, samples.drain(..), &mut self.outputs);
                // The buffer is reused by the next batch: no allocation per message.
                self.samples = samples;
                res?;
            }
            (ODOMETER, Message::Odometer(batch)) => {
                for r in batch.records() {
                    self.filter.on_odometer(&r, &mut self.outputs)?;
                }
            }
            (AGM, Message::Agm(a)) => self.filter.on_agm(&a.to_record()),
            (JUNCTIONS, Message::Junction(j)) => self.on_junction(j, out)?,
            (i, m) => anyhow::bail!("filter: unexpected {:?} on input {i}", m.msg_type()),
        }
        self.flush(key, out)
    }

    fn on_end(&mut self, out: &mut Outputs<'_>) -> Result<()> {
        self.filter.finish(&mut self.outputs)?;
        let (agms, end_t_s) = self.filter.unapplied_references();
        for a in &agms {
            tracing::warn!(
                "AGM {} at t={} s lies more than an epoch after the last IMU sample: not applied",
                a.id,
                a.t
            );
        }
        if let Some(t) = end_t_s {
            tracing::warn!(
                "run.toml [end]: the receiver fix at t={t} s lies more than an epoch after the last IMU sample: not applied"
            );
        }
        self.references_unapplied = agms.len() as u64 + u64::from(end_t_s.is_some());
        if let Some(ekf) = self.filter.ekf() {
            warn_of_wheels_mostly_excluded(ekf.stats());
        }
        if let Some(ekf) = self.filter.ekf().filter(|e| e.config().learns_wheel_offsets()) {
            let cal = ekf.wheel_offsets();
            if cal.used > 0 {
                let arms: Vec<String> = (0..self.filter.wheels())
                    .map(|w| {
                        let l = ekf.wheel_lever_arm(w);
                        format!("d{}: y {:+.3} z {:+.3}", w + 1, l.y, l.z)
                    })
                    .collect();
                tracing::info!(
                    "wheel offsets learnt from {} odometer intervals (m, body right/down of the axis): {}",
                    cal.used,
                    arms.join(", ")
                );
            }
        }
        self.flush(self.last_header, out)
    }

    /// Updates the χ² gate refused (position = AGMs, launcher and receiver fixes; the
    /// static ZUPT/ZARU in the launcher and at stalls; the non-holonomic constraint; the
    /// junction holds), and IMU gaps propagated with the gap noise.
    fn counters(&self) -> Vec<(String, u64)> {
        let s = self.filter.ekf().map(|e| e.stats().clone()).unwrap_or_default();
        vec![
            ("position_updates_rejected".into(), s.position.rejected),
            ("position_updates_inflated".into(), s.position_inflated),
            ("position_updates_reanchored".into(), s.position_reanchored),
            ("odometer_updates_rejected".into(), s.odometer.rejected),
            ("nhc_updates_rejected".into(), s.nhc.rejected),
            ("zupt_updates_rejected".into(), s.zupt.rejected),
            ("zaru_updates_rejected".into(), s.zaru.rejected),
            ("hold_updates_rejected".into(), s.hold.rejected),
            ("hold_segments_bent".into(), s.bend_guard_breaks),
            ("lockout_recoveries".into(), s.lockout_recoveries),
            ("slip_exclusions".into(), s.slip_exclusions.iter().sum()),
            ("references_unapplied".into(), self.references_unapplied),
            ("launcher_period_cut".into(), self.launcher_period_cut),
            ("imu_gaps_inflated".into(), s.imu_gaps),
            (
                "wheel_offset_intervals_refused".into(),
                self.filter.ekf().map_or(0, |e| e.wheel_offsets().refused),
            ),
        ]
    }

    /// Epochs given zero-velocity updates at a stall: a PIG that stops (in the receiver,
    /// behind a valve) is no fault of the recording.
    fn tallies(&self) -> Vec<(String, u64)> {
        let stall_epochs = self.filter.ekf().map_or(0, |e| e.stats().stall_epochs);
        vec![("stall_epochs".into(), stall_epochs)]
    }
}
