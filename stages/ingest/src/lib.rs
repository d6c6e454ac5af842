//! Sensor ingest stage.
//!
//! Consumes a run folder's sensor files (`imu.csv` in either form, `odometer.csv`,
//! `agm.csv`) as streams and emits one time-ordered stream of [`SensorEvent`]s: IMU
//! increments, odometer readings and AGM passages. Equal timestamps are ordered IMU,
//! odometer, AGM, so the order never depends on anything but the files.
//!
//! Live acquisition: [`udp`] is the binary frame layout the hardware sends over UDP, and
//! [`live::LiveReplay`] turns a bound socket's frames into the same event stream.
//!
//! Saturated samples: a rates-form sample (`imu.csv` or a live frame) whose rate or
//! specific force is beyond [`SampleLimits`] is skipped, logged and counted, and the next
//! increment spans from the last good sample (as across a gap). The mechanization's range
//! check sees only increments: a trapezoid increment averages a saturated sample with its
//! neighbour, so a sample up to twice the limit would pass it. Increments-form rows are
//! the increments themselves and are left to that check.

pub mod live;
pub mod udp;

use pignav_core::imu::{ImuIncrement, IncrementBuilder};
use pignav_core::runfolder::{
    AgmRecord, ImuForm, ImuGap, ImuReader, ImuRecord, OdometerReader, OdometerRecord, RunFolder,
};
use pignav_core::InputError;
use serde::{Deserialize, Serialize};
use std::collections::VecDeque;

/// Saturated samples logged one by one; later ones are counted only.
const SATURATED_LOGGED: u64 = 16;

/// Odometer rows further apart than this are a gap, logged and counted: a dropout, or a
/// distance-triggered logger at a stall. The filter goes on through it with the last row
/// (pignav_filter::odometer), but the operator should know the wheels went unheard. A
/// 1 Hz odometer is not a gap.
pub const ODOMETER_GAP_S: f64 = 1.5;

/// Odometer gaps logged one by one; later ones are counted only.
const ODOMETER_GAPS_LOGGED: u64 = 16;

/// Plausibility limits of one rates-form IMU sample (norms of the 3-vectors). The
/// defaults equal the mechanization's limits on an increment's mean (`[mechanization]`
/// `max_rate_rad_s`, `max_specific_force_mps2`), so a sample is refused exactly when an
/// increment made of it alone would be.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SampleLimits {
    /// |ω| above this (rad/s) is saturated. Default 100 rad/s.
    pub max_rate_rad_s: f64,
    /// |f| above this (m/s²) is saturated. Default 2000 m/s² (≈ 200 g).
    pub max_specific_force_mps2: f64,
}

impl Default for SampleLimits {
    fn default() -> Self {
        Self {
            max_rate_rad_s: 100.0,
            max_specific_force_mps2: 2000.0,
        }
    }
}

impl SampleLimits {
    /// Why a rates-form sample is saturated: the column of its largest component (the
    /// accelerometer first) and the message; None when it is within the limits. A
    /// non-finite value never gets here (the readers refuse it).
    pub fn saturation(&self, rec: &ImuRecord) -> Option<(&'static str, String)> {
        let norm = |v: [f64; 3]| v.iter().map(|x| x * x).sum::<f64>().sqrt();
        let largest = |v: [f64; 3], names: [&'static str; 3]| {
            let i = (0..3)
                .max_by(|&a, &b| v[a].abs().total_cmp(&v[b].abs()))
                .unwrap_or(0);
            names[i]
        };
        let (f, w) = (norm(rec.accel), norm(rec.gyro));
        if f > self.max_specific_force_mps2 {
            let field = largest(rec.accel, ["ax", "ay", "az"]);
            let msg = format!(
                "saturated sample: |f| = {f:.1} m/s² > {} m/s², skipped",
                self.max_specific_force_mps2
            );
            return Some((field, msg));
        }
        if w > self.max_rate_rad_s {
            let field = largest(rec.gyro, ["gx", "gy", "gz"]);
            let msg = format!(
                "saturated sample: |ω| = {w:.1} rad/s > {} rad/s, skipped",
                self.max_rate_rad_s
            );
            return Some((field, msg));
        }
        None
    }
}

/// Tie-break ranks for equal times: IMU, odometer, AGM.
const RANK_IMU: u8 = 0;
const RANK_ODOMETER: u8 = 1;
const RANK_AGM: u8 = 2;

/// One sensor record in acquisition-time order.
#[derive(Debug, Clone, PartialEq)]
pub enum SensorEvent {
    Imu(ImuIncrement),
    Odometer(OdometerRecord),
    Agm(AgmRecord),
}

impl SensorEvent {
    pub fn t_s(&self) -> f64 {
        match self {
            SensorEvent::Imu(i) => i.t_s,
            SensorEvent::Odometer(o) => o.t,
            SensorEvent::Agm(a) => a.t,
        }
    }

    /// Tie-break rank for equal times.
    fn rank(&self) -> u8 {
        match self {
            SensorEvent::Imu(_) => RANK_IMU,
            SensorEvent::Odometer(_) => RANK_ODOMETER,
            SensorEvent::Agm(_) => RANK_AGM,
        }
    }
}

/// Counters the ingest reports at the end of a run.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct IngestStats {
    pub imu_rows: u64,
    pub odometer_rows: u64,
    pub agm_rows: u64,
    pub imu_gaps: u64,
    pub first_gaps: Vec<ImuGap>,
    /// Rows at the time of the row before, folded in ([`pignav_core::runfolder::ImuReader`]).
    pub imu_same_time_rows: u64,
    /// Odometer rows at the time of the row before, dropped.
    pub odometer_same_time_rows: u64,
    /// Rates-form samples beyond [`SampleLimits`], skipped (the increment bridges them).
    pub imu_saturated: u64,
    /// Intervals between odometer rows longer than [`ODOMETER_GAP_S`].
    pub odometer_gaps: u64,
    /// Odometer rows and AGM passages after the IMU's last sample (beyond the one
    /// odometer row the filter needs to interpolate there): no navigation solution
    /// exists at their times, so they are logged, counted and not delivered.
    pub after_imu_end: u64,
}

/// Replays a run folder as a merged, time-ordered stream.
#[derive(Debug)]
pub struct RunReplay {
    imu: ImuReader,
    increments: IncrementBuilder,
    odometer: OdometerReader,
    agms: VecDeque<AgmRecord>,
    agm_path: std::path::PathBuf,
    next_imu: Option<ImuIncrement>,
    next_odometer: Option<OdometerRecord>,
    last_odometer_t_s: Option<f64>,
    last_imu_t_s: Option<f64>,
    /// The first odometer row after the IMU's last sample went out.
    odometer_tail_sent: bool,
    odometer_after_end_logged: bool,
    imu_done: bool,
    odometer_done: bool,
    stats: IngestStats,
    limits: SampleLimits,
    failed: bool,
}

impl RunReplay {
    /// The run folder with the default [`SampleLimits`].
    pub fn open(run: &RunFolder) -> Result<Self, InputError> {
        Self::with_limits(run, SampleLimits::default())
    }

    pub fn with_limits(run: &RunFolder, limits: SampleLimits) -> Result<Self, InputError> {
        let imu = run.imu()?;
        let increments = IncrementBuilder::new(imu.form());
        Ok(Self {
            imu,
            increments,
            odometer: run.odometer()?,
            agms: run.agms()?.into(),
            agm_path: run.path("agm.csv"),
            next_imu: None,
            next_odometer: None,
            last_odometer_t_s: None,
            last_imu_t_s: None,
            odometer_tail_sent: false,
            odometer_after_end_logged: false,
            imu_done: false,
            odometer_done: false,
            stats: IngestStats::default(),
            limits,
            failed: false,
        })
    }

    /// Number of odometer wheels in the run.
    pub fn wheels(&self) -> usize {
        self.odometer.wheels()
    }

    /// Counters so far (complete once the stream has ended).
    pub fn stats(&self) -> IngestStats {
        let mut s = self.stats.clone();
        s.imu_gaps = self.imu.gap_count();
        s.imu_same_time_rows = self.imu.same_time().rows;
        s.odometer_same_time_rows = self.odometer.same_time().rows;
        s.first_gaps = self.imu.gaps().iter().take(16).copied().collect();
        s
    }

    fn fill_imu(&mut self) -> Result<(), InputError> {
        while self.next_imu.is_none() && !self.imu_done {
            match self.imu.next() {
                None => self.imu_done = true,
                Some(rec) => {
                    let rec = rec?;
                    self.stats.imu_rows += 1;
                    if self.is_saturated(&rec) {
                        continue;
                    }
                    self.next_imu = self.increments.push(&rec);
                }
            }
        }
        Ok(())
    }

    /// Logs (the first few) and counts a saturated rates-form sample.
    fn is_saturated(&mut self, rec: &ImuRecord) -> bool {
        if self.imu.form() != ImuForm::Rates {
            return false;
        }
        let Some((field, msg)) = self.limits.saturation(rec) else {
            return false;
        };
        self.stats.imu_saturated += 1;
        if self.stats.imu_saturated <= SATURATED_LOGGED {
            let (path, line) = self.imu.path_and_line();
            let e = InputError::new(path, Some(line), Some(field), msg);
            tracing::warn!("{e}");
        }
        true
    }

    fn fill_odometer(&mut self) -> Result<(), InputError> {
        if self.next_odometer.is_none() && !self.odometer_done {
            match self.odometer.next() {
                None => self.odometer_done = true,
                Some(rec) => {
                    let rec = rec?;
                    self.stats.odometer_rows += 1;
                    self.note_odometer_gap(rec.t);
                    self.next_odometer = Some(rec);
                }
            }
        }
        Ok(())
    }

    /// Logs (the first few) and counts an interval to the odometer row at `t_s` longer
    /// than [`ODOMETER_GAP_S`].
    fn note_odometer_gap(&mut self, t_s: f64) {
        if let Some(before) = self.last_odometer_t_s.replace(t_s) {
            if t_s - before > ODOMETER_GAP_S {
                self.stats.odometer_gaps += 1;
                if self.stats.odometer_gaps <= ODOMETER_GAPS_LOGGED {
                    let (path, line) = self.odometer.path_and_line();
                    let msg = format!("gap of {:.3} s without a row after t={before}", t_s - before);
                    tracing::warn!("{}", InputError::new(path, Some(line), Some("t"), msg));
                }
            }
        }
    }

    /// The earliest pending event by (time, rank). The choice is made on times and ranks
    /// alone, so only the chosen record is moved (an AGM's id is never cloned).
    fn next_event(&mut self) -> Result<Option<SensorEvent>, InputError> {
        loop {
            self.fill_imu()?;
            self.fill_odometer()?;
            let candidates = [
                self.next_imu.as_ref().map(|i| (i.t_s, RANK_IMU)),
                self.next_odometer.as_ref().map(|o| (o.t, RANK_ODOMETER)),
                self.agms.front().map(|a| (a.t, RANK_AGM)),
            ];
            let best = candidates
                .into_iter()
                .flatten()
                .min_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
            let event = match best {
                Some((_, RANK_IMU)) => self.next_imu.take().map(SensorEvent::Imu),
                Some((_, RANK_ODOMETER)) => self.next_odometer.take().map(SensorEvent::Odometer),
                Some(_) => {
                    self.stats.agm_rows += 1;
                    self.agms.pop_front().map(SensorEvent::Agm)
                }
                None => None,
            };
            match event {
                Some(e) if self.after_imu_end(&e) => self.drop_after_imu_end(&e),
                e => {
                    if let Some(SensorEvent::Imu(i)) = &e {
                        self.last_imu_t_s = Some(i.t_s);
                    }
                    return Ok(e);
                }
            }
        }
    }

    /// Whether `e` lies after the IMU's last sample, where no navigation solution exists.
    /// The first odometer row there is kept: the filter interpolates the wheels at the
    /// last sample between it and the row before.
    fn after_imu_end(&mut self, e: &SensorEvent) -> bool {
        let Some(last_imu_t_s) = self
            .last_imu_t_s
            .filter(|_| self.imu_done && self.next_imu.is_none())
        else {
            return false;
        };
        if e.t_s() <= last_imu_t_s {
            return false;
        }
        match e {
            SensorEvent::Odometer(_) if !self.odometer_tail_sent => {
                self.odometer_tail_sent = true;
                false
            }
            _ => true,
        }
    }

    /// Logs (the first of each kind, and every AGM) and counts an event after the IMU's
    /// last sample.
    fn drop_after_imu_end(&mut self, e: &SensorEvent) {
        self.stats.after_imu_end += 1;
        let last = self.last_imu_t_s.unwrap_or(f64::NAN);
        match e {
            SensorEvent::Agm(a) => {
                let msg = format!(
                    "AGM {} passed at t={} s, after the IMU's last sample (t={last} s): not applied",
                    a.id, a.t
                );
                tracing::warn!("{}", InputError::new(&self.agm_path, None, Some("t"), msg));
            }
            SensorEvent::Odometer(o) if !std::mem::replace(&mut self.odometer_after_end_logged, true) => {
                let (path, line) = self.odometer.path_and_line();
                let msg = format!(
                    "the IMU ended at t={last} s; this row (t={}) and the later ones are not used",
                    o.t
                );
                tracing::warn!("{}", InputError::new(path, Some(line), Some("t"), msg));
            }
            _ => {}
        }
    }
}

impl Iterator for RunReplay {
    type Item = Result<SensorEvent, InputError>;

    /// The next event; after an error the stream ends (the error is final).
    fn next(&mut self) -> Option<Self::Item> {
        if self.failed {
            return None;
        }
        match self.next_event() {
            Ok(e) => e.map(Ok),
            Err(e) => {
                self.failed = true;
                Some(Err(e))
            }
        }
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use std::fs;

    const RUN_TOML: &str = "format_version = 1\n[start]\nlat = 45.0\nlon = -75.0\nh = 80.0\nheading = 90.0\nheading_std = 0.5\nstatic_s = 1.0\n[imu]\ngyro_arw = 0.3\ngyro_bias_instability = 5\ngyro_bias_tau = 300\naccel_vrw = 0.05\naccel_bias_instability = 50\naccel_bias_tau = 300\n[odometer]\nscale_std = 0.01\nnoise_std = 0.02\n[agm]\nposition_std = 0.1\n";

    pub(crate) fn folder(imu: &str, odo: &str, agm: Option<&str>) -> (tempfile::TempDir, RunFolder) {
        let d = tempfile::tempdir().unwrap();
        fs::write(d.path().join("run.toml"), RUN_TOML).unwrap();
        fs::write(d.path().join("imu.csv"), imu).unwrap();
        fs::write(d.path().join("odometer.csv"), odo).unwrap();
        if let Some(a) = agm {
            fs::write(d.path().join("agm.csv"), a).unwrap();
        }
        let run = RunFolder::open(d.path()).unwrap();
        (d, run)
    }

    #[test]
    fn merges_by_time_with_imu_first_on_ties() {
        let imu = "t,gx,gy,gz,ax,ay,az\n0.0,0,0,0,0,0,-9.8\n0.1,0,0,0,0,0,-9.8\n0.2,0,0,0,0,0,-9.8\n";
        let odo = "t,d1,d2\n0.1,0.0,0.0\n0.15,0.1,0.1\n";
        let agm = "t,id,lat,lon,h\n0.2,AGM1,45.0,-75.0,80.0\n";
        let (_d, run) = folder(imu, odo, Some(agm));
        let events: Vec<SensorEvent> = RunReplay::open(&run).unwrap().map(Result::unwrap).collect();
        let kinds: Vec<(u8, f64)> = events.iter().map(|e| (e.rank(), e.t_s())).collect();
        assert_eq!(kinds, vec![(0, 0.1), (1, 0.1), (1, 0.15), (0, 0.2), (2, 0.2)]);
        let SensorEvent::Imu(i) = &events[0] else {
            panic!("not imu")
        };
        assert!((i.dv_mps.z + 0.98).abs() < 1e-12);
    }

    #[test]
    fn after_the_imus_last_sample_only_the_next_odometer_row_is_delivered() {
        let imu = "t,gx,gy,gz,ax,ay,az\n0.0,0,0,0,0,0,-9.8\n0.1,0,0,0,0,0,-9.8\n0.2,0,0,0,0,0,-9.8\n";
        let odo = "t,d1\n0.1,0\n0.2,0\n0.25,0.1\n0.3,0.2\n0.4,0.3\n";
        let agm = "t,id,lat,lon,h\n0.2,AGM1,45.0,-75.0,80.0\n0.5,LATE,45.0,-75.0,80.0\n";
        let (_d, run) = folder(imu, odo, Some(agm));
        let mut replay = RunReplay::open(&run).unwrap();
        let kinds: Vec<(u8, f64)> = replay
            .by_ref()
            .map(|e| e.unwrap())
            .map(|e| (e.rank(), e.t_s()))
            .collect();
        // The row at the last sample's time and the first one after it (the filter
        // interpolates the wheels at 0.2 s between them); 0.3, 0.4 and the AGM at 0.5 are
        // beyond any navigation solution.
        assert_eq!(
            kinds,
            vec![(0, 0.1), (1, 0.1), (0, 0.2), (1, 0.2), (2, 0.2), (1, 0.25)]
        );
        assert_eq!(replay.stats().after_imu_end, 3);
    }

    #[test]
    fn odometer_rows_more_than_the_gap_apart_are_counted_and_still_delivered() {
        let imu = "t,gx,gy,gz,ax,ay,az\n0.0,0,0,0,0,0,-9.8\n9.0,0,0,0,0,0,-9.8\n";
        // 1 s apart (a 1 Hz logger: no gap), then 3 s and 1.6 s without a row (two gaps).
        let odo = "t,d1\n0,0\n1,1\n2,2\n5,2.1\n6.6,3\n7.6,4\n";
        let (_d, run) = folder(imu, odo, None);
        let mut replay = RunReplay::open(&run).unwrap();
        let odometer_rows = replay
            .by_ref()
            .filter(|e| matches!(e, Ok(SensorEvent::Odometer(_))))
            .count();
        assert_eq!(odometer_rows, 6);
        assert_eq!(replay.stats().odometer_gaps, 2);
    }

    fn imu_events(run: &RunFolder) -> (Vec<ImuIncrement>, IngestStats) {
        let mut replay = RunReplay::open(run).unwrap();
        let incs = replay
            .by_ref()
            .filter_map(|e| match e.unwrap() {
                SensorEvent::Imu(i) => Some(i),
                _ => None,
            })
            .collect();
        (incs, replay.stats())
    }

    /// Rates form at 100 Hz, at rest (f = −9.8 on z), with sample `k` replaced by `row`.
    fn rates_with(k: usize, row: &str) -> String {
        let mut s = String::from("t,gx,gy,gz,ax,ay,az\n");
        for i in 0..6 {
            let t = i as f64 * 0.01;
            if i == k {
                s += &format!("{t},{row}\n");
            } else {
                s += &format!("{t},0,0,0,0,0,-9.8\n");
            }
        }
        s
    }

    #[test]
    fn a_saturated_accelerometer_sample_is_skipped_and_bridged() {
        // 3000 m/s² on one sample: each trapezoid increment around it has a mean of
        // (3000 − 9.8)/2 ≈ 1495 m/s² on z, under the mechanization's 2000 m/s² limit, so
        // only a per-sample check can see it.
        let (_d, run) = folder(&rates_with(3, "0,0,0,0,0,3000"), "t,d1\n0,0\n", None);
        let (incs, stats) = imu_events(&run);
        assert_eq!(stats.imu_saturated, 1);
        assert_eq!(stats.imu_rows, 6);
        let spans: Vec<(f64, f64)> = incs.iter().map(|i| (i.t_s, i.dt_s)).collect();
        assert_eq!(spans.len(), 4, "{spans:?}");
        // The increment after the skipped sample spans (0.02, 0.04] from its neighbours.
        let bridge = incs[2];
        assert_eq!(bridge.t_s, 0.04);
        assert!((bridge.dt_s - 0.02).abs() < 1e-15, "{}", bridge.dt_s);
        assert!(
            (bridge.dv_mps.z + 9.8 * bridge.dt_s).abs() < 1e-12,
            "{}",
            bridge.dv_mps.z
        );
        assert!(incs.iter().all(|i| i.specific_force_mps2().norm() < 9.81));
    }

    #[test]
    fn a_saturated_gyro_sample_is_skipped_the_same_way() {
        let (_d, run) = folder(&rates_with(2, "0,150,0,0,0,-9.8"), "t,d1\n0,0\n", None);
        let (incs, stats) = imu_events(&run);
        assert_eq!(stats.imu_saturated, 1);
        assert_eq!(incs.len(), 4);
        assert!(incs.iter().all(|i| i.dtheta_rad.norm() == 0.0));
        assert_eq!(
            SampleLimits::default().saturation(&ImuRecord {
                t: 0.0,
                gyro: [0.0, 150.0, 0.0],
                accel: [0.0, 0.0, -9.8]
            }),
            Some((
                "gy",
                "saturated sample: |ω| = 150.0 rad/s > 100 rad/s, skipped".into()
            ))
        );
    }

    #[test]
    fn samples_at_the_limits_pass_and_increments_form_rows_are_left_to_the_mechanization() {
        let at = SampleLimits::default();
        let rec = |g: f64, a: f64| ImuRecord {
            t: 0.0,
            gyro: [g, 0.0, 0.0],
            accel: [0.0, 0.0, a],
        };
        assert_eq!(at.saturation(&rec(100.0, -2000.0)), None);
        assert_eq!(at.saturation(&rec(0.0, -2000.001)).unwrap().0, "az");
        // Increments form: 40 m/s in 0.01 s is 4000 m/s², refused later by the
        // mechanization on the increment itself.
        let inc = "t,dthx,dthy,dthz,dvx,dvy,dvz\n0,0,0,0,0,0,0\n0.01,0,0,0,40,0,0\n0.02,0,0,0,0,0,-0.098\n";
        let (_d, run) = folder(inc, "t,d1\n0,0\n", None);
        let (incs, stats) = imu_events(&run);
        assert_eq!((stats.imu_saturated, incs.len()), (0, 2));
        assert_eq!(incs[0].dv_mps.x, 40.0);
    }

    #[test]
    fn an_error_mid_stream_is_reported_once_and_ends_the_stream() {
        let imu = "t,gx,gy,gz,ax,ay,az\n0.0,0,0,0,0,0,-9.8\n0.1,0,0,x,0,0,-9.8\n";
        let odo = "t,d1\n0.05,0.0\n";
        let (d, run) = folder(imu, odo, None);
        let mut replay = RunReplay::open(&run).unwrap();
        let e = replay.find_map(Result::err).unwrap();
        assert_eq!(
            e.to_string(),
            format!(
                "{}:3: field 'gz': not a number: 'x'",
                d.path().join("imu.csv").display()
            )
        );
        assert!(replay.next().is_none());
    }
}
