//! Ingest adapter: a run folder's merged sensor stream cut into per-epoch batches.
//!
//! Per epoch it sends the IMU increments (one or more `ImuBatch`es), the odometer
//! readings (`OdometerBatch`, or a watermark when the epoch has none) and the AGM
//! passages (`AgmWire`s, then a watermark), so every consumer's merge can move on.

use super::live::EventSource;
use super::{epoch_of, StageContext};
use anyhow::Result;
use pignav_core::runfolder::OdometerRecord;
use pignav_ingest::SensorEvent;
use pignav_topology::messages::{
    mono_now_ns, AgmWire, Header, ImuBatch, OdometerBatch, Wire, FLAG_WATERMARK,
};
use pignav_topology::{Message, Outputs, StageLogic};
use std::time::Instant;

const IMU: usize = 0;
const ODOMETER: usize = 1;
const AGM: usize = 2;

pub struct IngestStage {
    replay: EventSource,
    epoch_s: f64,
    imu_batch_samples: usize,
    t0_s: Option<f64>,
    speed: Option<f64>,
    wall_start: Option<(Instant, f64)>,
    pending: Option<SensorEvent>,
    /// The epoch being assembled (kept for its capacity).
    epoch_events: Vec<SensorEvent>,
    /// The epoch after the last one released.
    next_epoch: u64,
    wheels: u32,
    /// Wheels read with their sign turned (`RunFolder::reversed_wheels`).
    wheels_reversed: u64,
}

impl IngestStage {
    pub fn new(ctx: &StageContext) -> Result<Self> {
        let replay = EventSource::open(ctx)?;
        let wheels = replay.wheels();
        // Live frames arrive at the hardware's pace already.
        let speed = if replay.is_live() { None } else { ctx.speed };
        Ok(Self {
            replay,
            epoch_s: ctx.config.engine.epoch_s,
            imu_batch_samples: ctx.config.engine.imu_batch_samples,
            t0_s: None,
            speed,
            wall_start: None,
            pending: None,
            epoch_events: Vec::new(),
            next_epoch: 0,
            wheels,
            wheels_reversed: ctx.run.reversed_wheels.len() as u64,
        })
    }

    fn next_event(&mut self) -> Result<Option<SensorEvent>> {
        if let Some(e) = self.pending.take() {
            return Ok(Some(e));
        }
        self.replay.next().transpose()
    }

    /// Sleeps until `t_s` is due on the wall clock at the replay speed.
    fn pace(&mut self, t_s: f64) {
        let Some(f) = self.speed else { return };
        let (start, t_first) = *self.wall_start.get_or_insert((Instant::now(), t_s));
        let due = std::time::Duration::from_secs_f64(((t_s - t_first) / f).max(0.0));
        if let Some(wait) = due.checked_sub(start.elapsed()) {
            std::thread::sleep(wait);
        }
    }
    /// Publishes one epoch's events (in file order) as batches, then its watermarks and
    /// close. An epoch without events goes out as an empty IMU batch at `start_s` and
    /// watermarks.
    fn release(
        &mut self,
        epoch: u64,
        start_s: f64,
        events: &mut Vec<SensorEvent>,
        out: &mut Outputs<'_>,
    ) -> Result<()> {
        let now = mono_now_ns();
        let header = |t: f64| Header::new(epoch, t, now);
        let first_t = events.first().map_or(start_s, SensorEvent::t_s);
        let mut imu = ImuBatch::empty(header(first_t));
        let mut odo = OdometerBatch::empty(header(first_t), self.wheels);
        let mut last_t = first_t;
        for e in events.drain(..) {
            last_t = e.t_s();
            match e {
                SensorEvent::Imu(inc) => {
                    if imu.n as usize >= self.imu_batch_samples || !imu.push(&inc) {
                        out.send(IMU, imu)?;
                        imu = ImuBatch::empty(header(inc.t_s));
                        imu.push(&inc);
                    }
                    imu.header.origin_t_s = inc.t_s;
                }
                SensorEvent::Odometer(rec) => {
                    // Live, the frames tell the wheel count (the same on every frame).
                    self.wheels = rec.wheels as u32;
                    odo.wheels = self.wheels;
                    push_odometer(&mut odo, &rec, out, header(rec.t))?
                }
                SensorEvent::Agm(a) => {
                    let wire = AgmWire::from_record(header(a.t), &a).map_err(anyhow::Error::msg)?;
                    out.send(AGM, wire)?;
                }
            }
        }
        let end = header(last_t);
        // An epoch without IMU samples (a dropout, or the IMU file ended first) still
        // sends an empty batch as data: the mechanization and the filter then see the
        // gap and keep the feedback loop moving instead of waiting for samples.
        if imu.n == 0 {
            imu.header = end;
        }
        out.send(IMU, imu)?;
        if odo.n > 0 {
            out.send(ODOMETER, odo)?;
        } else {
            out.send(ODOMETER, watermark::<OdometerBatch>(end))?;
        }
        out.send(AGM, watermark::<AgmWire>(end))?;
        // The next epoch has begun, so this one is complete: consumers need not wait for
        // the next epoch's traffic to pass it. The last epoch is never closed, so what
        // the stages send when the run ends stays in order after it.
        if self.pending.is_some() {
            out.close_epoch(epoch)?;
        }
        Ok(())
    }
}

impl IngestStage {
    fn release_silent_epoch(&mut self, t0_s: f64, out: &mut Outputs<'_>) -> Result<bool> {
        let epoch = self.next_epoch;
        self.next_epoch += 1;
        let start_s = epoch as f64 * self.epoch_s + t0_s;
        self.pace(start_s + self.epoch_s);
        out.mark_arrival();
        self.release(epoch, start_s, &mut Vec::new(), out)?;
        Ok(true)
    }
}

impl StageLogic for IngestStage {
    fn on_message(&mut self, _input: usize, _msg: &Message, _out: &mut Outputs<'_>) -> Result<()> {
        anyhow::bail!("ingest has no inputs")
    }

    /// One epoch per call. The epoch's rows are read and parsed before the pacing sleep,
    /// as a live recorder has them when the epoch's last sample arrives: the release then
    /// only builds and publishes batches (at real time parsing after the sleep put ~0.3 ms
    /// on every epoch's end-to-end age). The parse waits for the middle of the epoch: right
    /// after a release it took a core from the stages the release had just woken.
    fn produce(&mut self, out: &mut Outputs<'_>) -> Result<bool> {
        let Some(first) = self.next_event()? else {
            return Ok(false);
        };
        let t0 = *self.t0_s.get_or_insert(first.t_s());
        let epoch = epoch_of(first.t_s(), t0, self.epoch_s);
        if epoch > self.next_epoch {
            // Every sensor silent for a whole epoch (a recorder's dropout): the epoch still
            // goes out, empty, so the stages' feedback gates move on through the silence.
            self.pending = Some(first);
            return self.release_silent_epoch(t0, out);
        }
        self.next_epoch = epoch + 1;
        let end_s = (epoch + 1) as f64 * self.epoch_s + t0;
        if self.wall_start.is_some() {
            self.pace(end_s - self.epoch_s / 2.0);
        }
        let mut events = std::mem::take(&mut self.epoch_events);
        events.clear();
        let mut event = Some(first);
        while let Some(e) = event.take() {
            if epoch_of(e.t_s(), t0, self.epoch_s) != epoch {
                self.pending = Some(e);
                break;
            }
            events.push(e);
            event = self.next_event()?;
        }
        self.pace(end_s);
        out.mark_arrival();
        let res = self.release(epoch, end_s - self.epoch_s, &mut events, out);
        self.epoch_events = events;
        res?;
        Ok(true)
    }

    fn counters(&self) -> Vec<(String, u64)> {
        let stats = self.replay.stats();
        let mut c = vec![
            ("imu_gaps".into(), stats.imu_gaps),
            ("imu_same_time_rows".into(), stats.imu_same_time_rows),
            ("odometer_same_time_rows".into(), stats.odometer_same_time_rows),
            ("imu_saturated".into(), stats.imu_saturated),
            ("odometer_gaps".into(), stats.odometer_gaps),
            ("after_imu_end".into(), stats.after_imu_end),
            ("odometer_wheels_reversed".into(), self.wheels_reversed),
        ];
        c.extend(self.replay.live_counters());
        c
    }
}

fn push_odometer(
    batch: &mut OdometerBatch,
    rec: &OdometerRecord,
    out: &mut Outputs<'_>,
    h: Header,
) -> Result<()> {
    if !batch.push(rec) {
        let full = std::mem::replace(batch, OdometerBatch::empty(h, batch.wheels));
        out.send(ODOMETER, full)?;
        batch.push(rec);
    }
    batch.header.origin_t_s = rec.t;
    Ok(())
}

/// A progress-only message: "nothing earlier than `h` follows on this stream".
pub fn watermark<T: Wire>(h: Header) -> T {
    let mut m = T::marker(h);
    m.header_mut().flags |= FLAG_WATERMARK;
    m
}
