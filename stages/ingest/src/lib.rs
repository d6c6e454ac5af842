//! Sensor ingest stage.
//!
//! Consumes a run folder's sensor files (`imu.csv` in either form, `odometer.csv`,
//! `agm.csv`) as streams and emits one time-ordered stream of [`SensorEvent`]s: IMU
//! increments, odometer readings and AGM passages. Equal timestamps are ordered IMU,
//! odometer, AGM, so the order never depends on anything but the files.
//!
//! Live acquisition: [`udp`] is the binary frame layout the hardware sends over UDP, and
//! [`live::LiveReplay`] turns a bound socket's frames into the same event stream.

pub mod live;
pub mod udp;

use pignav_core::imu::{ImuIncrement, IncrementBuilder};
use pignav_core::runfolder::{AgmRecord, ImuGap, ImuReader, OdometerReader, OdometerRecord, RunFolder};
use pignav_core::InputError;
use std::collections::VecDeque;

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
            SensorEvent::Imu(_) => 0,
            SensorEvent::Odometer(_) => 1,
            SensorEvent::Agm(_) => 2,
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
}

/// Replays a run folder as a merged, time-ordered stream.
#[derive(Debug)]
pub struct RunReplay {
    imu: ImuReader,
    increments: IncrementBuilder,
    odometer: OdometerReader,
    agms: VecDeque<AgmRecord>,
    next_imu: Option<ImuIncrement>,
    next_odometer: Option<OdometerRecord>,
    imu_done: bool,
    odometer_done: bool,
    stats: IngestStats,
    failed: bool,
}

impl RunReplay {
    pub fn open(run: &RunFolder) -> Result<Self, InputError> {
        let imu = run.imu()?;
        let increments = IncrementBuilder::new(imu.form());
        Ok(Self {
            imu,
            increments,
            odometer: run.odometer()?,
            agms: run.agms()?.into(),
            next_imu: None,
            next_odometer: None,
            imu_done: false,
            odometer_done: false,
            stats: IngestStats::default(),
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
                    self.next_imu = self.increments.push(&rec);
                }
            }
        }
        Ok(())
    }

    fn fill_odometer(&mut self) -> Result<(), InputError> {
        if self.next_odometer.is_none() && !self.odometer_done {
            match self.odometer.next() {
                None => self.odometer_done = true,
                Some(rec) => {
                    self.stats.odometer_rows += 1;
                    self.next_odometer = Some(rec?);
                }
            }
        }
        Ok(())
    }

    fn next_event(&mut self) -> Result<Option<SensorEvent>, InputError> {
        self.fill_imu()?;
        self.fill_odometer()?;
        let candidates = [
            self.next_imu.map(SensorEvent::Imu),
            self.next_odometer.map(SensorEvent::Odometer),
            self.agms.front().cloned().map(SensorEvent::Agm),
        ];
        let best = candidates
            .into_iter()
            .flatten()
            .min_by(|a, b| a.t_s().total_cmp(&b.t_s()).then(a.rank().cmp(&b.rank())));
        match &best {
            Some(SensorEvent::Imu(_)) => self.next_imu = None,
            Some(SensorEvent::Odometer(_)) => self.next_odometer = None,
            Some(SensorEvent::Agm(_)) => {
                self.agms.pop_front();
                self.stats.agm_rows += 1;
            }
            None => {}
        }
        Ok(best)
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
