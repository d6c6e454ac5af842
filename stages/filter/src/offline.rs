//! Offline driver: a run folder in, forward EKF epochs out, in one thread.
//!
//! Reads `run.toml`, `imu.csv`, `odometer.csv` and `agm.csv` as streams; levels in the
//! launcher ([start] static_s of data through `StaticAlignment`), then runs the
//! mechanization and the EKF from the first IMU sample: zero-velocity/zero-rate updates
//! while static (and whenever every wheel stands still), odometer + NHC while moving,
//! junction holds from the given spans, AGM passages, the launcher position at the end of
//! the static phase and the receiver position ([end], at `t` or the last odometer sample).

use crate::ekf::{Ekf, FilterStats, Standstill};
use crate::junction::{JunctionSpan, SegmentTracker};
use crate::odometer::{distances_ahead, epoch_wheels, stood_still, EpochWheels};
use crate::record::EpochRecord;
use crate::{FilterConfig, FilterError};
use nalgebra::Vector3;
use pignav_core::imu::IncrementBuilder;
use pignav_core::runfolder::{OdometerReader, OdometerRecord, RunFolder, TrajectoryRow, MAX_WHEELS};
use pignav_mechanization::{StaticAlignment, StepStats, Strapdown, StrapdownConfig};
use std::collections::VecDeque;

/// One forward epoch as the driver hands it out.
#[derive(Debug)]
pub struct EpochOutput<'a> {
    pub record: &'a EpochRecord,
    pub row: TrajectoryRow,
    /// An absolute position reference (launcher, AGM, receiver) was used at this epoch.
    pub reference: bool,
}

/// Counters of a finished run.
#[derive(Debug, Clone, PartialEq)]
pub struct OfflineSummary {
    pub epochs: u64,
    pub filter: FilterStats,
    pub strapdown: StepStats,
    pub imu_gaps: u64,
    pub agms_used: u64,
    pub end_used: bool,
}

/// Everything of a run kept in memory (short runs and tests; see [`run_offline_streaming`]
/// for long ones: a record is ~11 kB).
#[derive(Debug)]
pub struct OfflineResult {
    pub rows: Vec<TrajectoryRow>,
    pub records: Vec<EpochRecord>,
    /// Indices into `records` of the epochs where a position reference was used.
    pub references: Vec<usize>,
    pub summary: OfflineSummary,
}

/// Runs the forward filter over a run folder, keeping every row and record.
pub fn run_offline(
    run: &RunFolder,
    cfg: &FilterConfig,
    junctions: Option<&[JunctionSpan]>,
) -> Result<OfflineResult, FilterError> {
    let mut rows = Vec::new();
    let mut records = Vec::new();
    let mut references = Vec::new();
    let summary = run_offline_streaming(run, cfg, junctions, &mut |e| {
        if e.reference {
            references.push(records.len());
        }
        rows.push(e.row);
        records.push(e.record.clone());
        Ok(())
    })?;
    Ok(OfflineResult {
        rows,
        records,
        references,
        summary,
    })
}

/// The odometer samples around each epoch, read ahead as far as the standstill look-ahead.
struct OdoInterp {
    reader: OdometerReader,
    /// From the last sample at or before the latest epoch on, read up to the first one
    /// after the epoch's look-ahead.
    samples: VecDeque<OdometerRecord>,
    done: bool,
}

impl OdoInterp {
    fn new(reader: OdometerReader) -> Self {
        Self {
            reader,
            samples: VecDeque::new(),
            done: false,
        }
    }

    /// What the epoch at `t_s` knows of the wheels ([`epoch_wheels`]; `None` before the
    /// first sample) and their distances `lookahead_s` later ([`distances_ahead`]).
    fn at(&mut self, t_s: f64, epoch_s: f64, lookahead_s: f64) -> Result<Option<EpochView>, FilterError> {
        let t_ahead = t_s + lookahead_s;
        while !self.done && self.samples.back().is_none_or(|n| n.t <= t_ahead) {
            match self.reader.next() {
                Some(r) => self.samples.push_back(r?),
                None => self.done = true,
            }
        }
        while self.samples.len() > 1 && self.samples[1].t <= t_s {
            self.samples.pop_front();
        }
        let Some(a) = self.samples.front().filter(|a| a.t <= t_s) else {
            return Ok(None);
        };
        let b = self.samples.get(1);
        let ahead = distances_ahead(&self.samples, t_ahead, epoch_s);
        Ok(Some((epoch_wheels(a, b, t_s, epoch_s), ahead)))
    }
}

/// An epoch's wheels and their distances at its look-ahead.
type EpochView = (EpochWheels, Option<[f64; MAX_WHEELS]>);

/// Time of the last odometer sample (the receiver arrival when [end] t is omitted).
fn last_odometer_t(run: &RunFolder) -> Result<Option<f64>, FilterError> {
    let mut last = None;
    for r in run.odometer()? {
        last = Some(r?.t);
    }
    Ok(last)
}

/// Initial state and gyro bias from the launcher's static data.
fn align(
    run: &RunFolder,
    gap_periods: f64,
) -> Result<(pignav_mechanization::NavState, Vector3<f64>), FilterError> {
    let mut imu = run.imu()?;
    let mut builder = IncrementBuilder::new(imu.form());
    let mut align = StaticAlignment::with_gap_periods(gap_periods);
    let mut t_first = None;
    for rec in imu.by_ref() {
        let rec = rec?;
        let t0 = *t_first.get_or_insert(rec.t);
        if rec.t > t0 + run.config.start.static_s {
            break;
        }
        if let Some(inc) = builder.push(&rec) {
            align.push(&inc);
        }
    }
    let t0 = t_first
        .ok_or_else(|| FilterError::Config(format!("{}: no IMU data", run.path("imu.csv").display())))?;
    let nav0 = align
        .finish(&run.config.start, t0)
        .map_err(|e| FilterError::Config(e.to_string()))?;
    Ok((nav0, align.gyro_bias(&nav0).unwrap_or_default()))
}

/// Runs the forward filter, handing each epoch to `sink` as it closes.
pub fn run_offline_streaming(
    run: &RunFolder,
    cfg: &FilterConfig,
    junctions: Option<&[JunctionSpan]>,
    sink: &mut dyn FnMut(EpochOutput<'_>) -> Result<(), FilterError>,
) -> Result<OfflineSummary, FilterError> {
    let rc = &run.config;
    let (nav0, gyro_bias) = align(run, cfg.imu_gap_periods)?;
    let t_static_end = nav0.t_s + rc.start.static_s;
    let sd_cfg = StrapdownConfig {
        imu_gap_periods: cfg.imu_gap_periods,
        ..StrapdownConfig::default()
    };
    let mut sd = Strapdown::new(nav0, sd_cfg);
    sd.set_biases(gyro_bias, Vector3::zeros());
    let mut ekf = Ekf::new(cfg.clone(), rc, &nav0)?;
    let agms = run.agms()?;
    let agm_std = rc
        .agm
        .as_ref()
        .map_or(0.0, |a| a.position_std)
        .hypot(cfg.agm_extra_std_m);
    let end_t = match &rc.end {
        Some(e) => e.t.or(last_odometer_t(run)?),
        None => None,
    };
    let mut tracker = junctions.map(|j| SegmentTracker::new(j.to_vec(), cfg.hold_margin_s));
    let mut odo = OdoInterp::new(run.odometer()?);
    let wheels = odo.reader.wheels();
    let mut imu = run.imu()?;
    let mut builder = IncrementBuilder::new(imu.form());
    let (mut next_agm, mut agms_used, mut end_used, mut start_used) = (0usize, 0u64, false, false);
    let mut prev_d: Option<[f64; MAX_WHEELS]> = None;
    let mut epochs = 0u64;
    let mut ended = false;
    while !ended {
        match imu.next() {
            Some(rec) => {
                let Some(inc) = builder.push(&rec?) else { continue };
                sd.step(&inc);
                if !ekf.predict_strapdown(&sd) {
                    continue;
                }
            }
            // As the online filter's `finish`: the samples after the last full epoch close one.
            None if ekf.end_on_last_sample() => ended = true,
            None => break,
        }
        let nav = *sd.state();
        let t = nav.t_s;
        let mut reference = false;
        let view = odo.at(t, cfg.epoch_s, cfg.standstill_lookahead_s)?;
        let fix = view.map(|(w, _)| w);
        let d = fix.and_then(|(d, _)| d);
        let ahead = view.and_then(|(_, a)| a);
        let standstill = stood_still(prev_d, d, ahead, wheels, cfg.standstill_speed_mps * cfg.epoch_s);
        prev_d = d;
        if t <= t_static_end {
            ekf.update_static(&nav, Standstill::Launcher);
            if t + cfg.epoch_s > t_static_end && !start_used {
                let s = &rc.start;
                ekf.update_position(
                    &nav,
                    s.lat.to_radians(),
                    s.lon.to_radians(),
                    s.h,
                    t,
                    cfg.start_position_std_m,
                );
                start_used = true;
                reference = true;
            }
        } else {
            if cfg.standstill_zupt && standstill {
                ekf.update_static(&nav, Standstill::Stall);
            } else {
                ekf.update_level(&nav);
                ekf.update_nhc(&nav);
                if let Some((_, f)) = fix {
                    ekf.update_odometer(&nav, f.t_s, &f.d[..wheels]);
                }
            }
            if let Some(tr) = tracker.as_mut() {
                let phase = tr.phase(t);
                ekf.update_junction_hold(&nav, phase);
            }
        }
        // As the online filter's: the last epoch takes the references up to an epoch after it.
        let reach_s = if ended { cfg.epoch_s } else { 0.0 };
        while let Some(a) = agms.get(next_agm).filter(|a| a.t <= t + reach_s) {
            ekf.update_position(&nav, a.lat.to_radians(), a.lon.to_radians(), a.h, a.t, agm_std);
            next_agm += 1;
            agms_used += 1;
            reference = true;
        }
        if let (Some(e), Some(te)) = (&rc.end, end_t) {
            if !end_used && t + reach_s >= te {
                ekf.update_position(
                    &nav,
                    e.lat.to_radians(),
                    e.lon.to_radians(),
                    e.h,
                    te,
                    cfg.end_position_std_m,
                );
                end_used = true;
                reference = true;
            }
        }
        let c = ekf.feedback();
        sd.apply_correction(&c);
        let record = ekf.close_epoch(sd.state());
        epochs += 1;
        sink(EpochOutput {
            row: record.trajectory_row(),
            record: &record,
            reference,
        })?;
    }
    Ok(OfflineSummary {
        epochs,
        filter: ekf.stats().clone(),
        strapdown: *sd.stats(),
        imu_gaps: imu.gap_count(),
        agms_used,
        end_used,
    })
}
