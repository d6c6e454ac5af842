//! Writer adapter: result rows into the files of the result folder and `run.mcap`, and
//! the raw sensor streams (ingest's IMU, odometer and AGM outputs, taps) into `run.mcap`
//! in an order fixed by the data (`RawInputOrder`); at the end the findings are
//! positioned on the best track and the centreline and the pipe tally are written. With
//! `--live` the recording's channels are also served as a Foxglove WebSocket; during a
//! live or paced run the forward states feed the operator's status line
//! (`crate::operator`).

use super::StageContext;
use crate::operator::{p99_ms, StatusPublisher, WriterStatus, WRITER_STATUS};
use anyhow::{Context, Result};
use crossbeam_channel::{Receiver, Sender, TryRecvError};
use hdrhistogram::Histogram;
use pignav_core::runfolder::{
    names, read_all, write_csv, FeatureRecord, JunctionRow, RunFolder, TallyRow, TrajectoryRow,
};
use pignav_topology::latency;
use pignav_topology::messages::{mono_now_ns, row_kind, RowBatch, RowWire, FLAG_FINAL};
use pignav_topology::{Message, Outputs, StageLogic};
use pignav_writer::{
    best_track, position_features, tally_for_result, write_centreline, McapRecorder, RawInput, RawInputOrder,
    ResultWriter, Track, WriterConfig,
};
use std::path::PathBuf;

/// Inputs in the order of the topology's `[[stage]] name = "writer"`.
const ROWS: usize = 0;
const IMU: usize = 1;
const ODOMETER: usize = 2;
const AGM: usize = 3;

/// Name of `run.mcap`'s metadata record describing the run.
const RUN_METADATA: &str = "pignav.run";

/// What the recording says of its run: the run folder's `run.toml` (its sensor specs and
/// references) as read, and what produced it. No path or clock: the same input gives the
/// same bytes wherever it lies.
fn run_metadata(ctx: &StageContext) -> Result<std::collections::BTreeMap<String, String>> {
    let run_toml = ctx.run.path(names::RUN_TOML);
    let text =
        std::fs::read_to_string(&run_toml).with_context(|| format!("{}: cannot read", run_toml.display()))?;
    let mut entries: std::collections::BTreeMap<String, String> = [
        ("run.toml".to_string(), text),
        (
            "pignav_version".to_string(),
            env!("CARGO_PKG_VERSION").to_string(),
        ),
        ("smoother".to_string(), ctx.smoother.as_str().to_string()),
        ("junction_holds".to_string(), ctx.junctions.to_string()),
    ]
    .into();
    // The run.toml above is the recorder's; this says which static period was used.
    if let Some(e) = &ctx.early_launch {
        entries.insert("launcher_period_cut".to_string(), e.to_string());
    }
    Ok(entries)
}

pub struct WriterStage {
    run: RunFolder,
    out: PathBuf,
    config: WriterConfig,
    disk: DiskSide,
    status: Option<Status>,
    /// The run's findings, read when the stage starts so that a bad `features.csv` stops
    /// the run at once, not after it has been processed.
    features: Vec<FeatureRecord>,
    /// Findings outside the distance the track covers, extrapolated from its ends.
    features_extrapolated: u64,
    /// Record the raw sensor streams (`[writer.mcap] raw_inputs`).
    raw_inputs: bool,
}

/// One message for the disk side.
enum DiskBatch {
    Rows {
        rows: Vec<RowWire>,
        epoch: u64,
        ingest_mono_ns: u64,
        is_final: bool,
    },
    Raw {
        epoch: u64,
        samples: Vec<RawInput>,
    },
}

/// The result files and `run.mcap` with the latency of writing them, inline or on a
/// thread of their own ([`DiskSide`]). On the thread a slow disk or an MCAP chunk being
/// compressed (up to a few ms every `flush_every_s`) never holds the next message of the
/// real-time path; the rows reach it in message order, so the bytes are the same.
struct Disk {
    files: ResultWriter,
    mcap: McapRecorder,
    /// Raw samples until the rows of a later epoch (`None`: `raw_inputs = false`). Ordered
    /// here, on the disk side, so the real-time path only hands them over.
    raw: Option<RawInputOrder>,
    /// Per message: the time to write its rows, and its age once they are written.
    service_ns: Histogram<u64>,
    age_ns: Histogram<u64>,
}

impl Disk {
    fn write(&mut self, rows: &[RowWire]) -> Result<()> {
        for r in rows {
            match r.kind {
                row_kind::FORWARD => {
                    let row = TrajectoryRow::from_array(&r.values);
                    self.files.on_forward(&row)?;
                    self.mcap.record_track(Track::Forward, &row)?;
                }
                row_kind::SMOOTHED => {
                    let row = TrajectoryRow::from_array(&r.values);
                    self.files.on_smoothed(&row)?;
                    self.mcap.record_track(Track::Smoothed, &row)?;
                }
                row_kind::JUNCTION => {
                    let row = junction_row(&r.values);
                    self.files.on_junction(&row)?;
                    self.mcap.record_junction(&row)?;
                }
                k => anyhow::bail!("writer: unknown row kind {k}"),
            }
        }
        Ok(())
    }

    /// Holds one message's raw samples until the rows of a later epoch.
    fn hold_raw(&mut self, epoch: u64, samples: Vec<RawInput>) {
        if let Some(raw) = &mut self.raw {
            raw.push(epoch, samples);
        }
    }

    /// Records the raw samples of the epochs before `epoch` (not in the histograms: those
    /// time the result rows).
    fn write_raw_before(&mut self, epoch: u64) -> Result<()> {
        let Some(raw) = &mut self.raw else {
            return Ok(());
        };
        for r in raw.release_before(epoch) {
            self.mcap.record_raw(&r)?;
        }
        Ok(())
    }

    /// Drains the queue every [`DISK_POLL`] instead of waiting on it: a wake-up per
    /// message would have the writer's send wake this thread, which on 2 cores then takes
    /// the core from the real-time path it was meant to get out of.
    fn run(mut self, batches: Receiver<DiskBatch>) -> Result<Disk> {
        loop {
            match batches.try_recv() {
                Ok(DiskBatch::Rows {
                    rows,
                    epoch,
                    ingest_mono_ns,
                    is_final,
                }) => self.write_batch(&rows, epoch, ingest_mono_ns, is_final)?,
                Ok(DiskBatch::Raw { epoch, samples }) => self.hold_raw(epoch, samples),
                Err(TryRecvError::Empty) => std::thread::sleep(DISK_POLL),
                Err(TryRecvError::Disconnected) => return Ok(self),
            }
        }
    }

    fn write_batch(
        &mut self,
        rows: &[RowWire],
        epoch: u64,
        ingest_mono_ns: u64,
        is_final: bool,
    ) -> Result<()> {
        self.write_raw_before(epoch)?;
        let t0 = mono_now_ns();
        self.write(rows)?;
        let t1 = mono_now_ns();
        latency::record(&mut self.service_ns, t1.saturating_sub(t0));
        if ingest_mono_ns != 0 && !is_final {
            latency::record(&mut self.age_ns, t1.saturating_sub(ingest_mono_ns));
        }
        Ok(())
    }
}

fn junction_row(v: &[f64; 14]) -> JunctionRow {
    JunctionRow {
        t_start: v[0],
        t_end: v[1],
        distance_start: v[2],
        distance_end: v[3],
        heading_change: v[4],
        pitch_change: v[5],
    }
}

/// Batches queued for the disk thread before the stage waits for it (lossless
/// back-pressure: a disk slower than the run for that long slows the run down).
const DISK_QUEUE: usize = 256;
/// How often the disk thread looks for rows: well inside what a file reader notices, and
/// at `--speed max` a queue of [`DISK_QUEUE`] batches lasts longer than this.
const DISK_POLL: std::time::Duration = std::time::Duration::from_millis(5);

/// Where the rows are written. On a disk thread when the run is paced or live, so the
/// real-time path never waits for the disk; inline at `--speed max`, where writing is the
/// slower side, the hand-over queue would always be full and every message would cost a
/// wake-up (1 h replay: ~6 % slower through the thread). The bytes are the same.
enum DiskSide {
    Inline(Option<Box<Disk>>),
    Thread(DiskThread),
}

impl DiskSide {
    fn new(disk: Disk, real_time: bool) -> Result<Self> {
        Ok(if real_time {
            DiskSide::Thread(DiskThread::spawn(disk)?)
        } else {
            DiskSide::Inline(Some(Box::new(disk)))
        })
    }

    /// Writes one message's rows, or hands them to the thread (a copy only then).
    fn send(&mut self, rows: &[RowWire], epoch: u64, ingest_mono_ns: u64, is_final: bool) -> Result<()> {
        match self {
            DiskSide::Inline(Some(d)) => d.write_batch(rows, epoch, ingest_mono_ns, is_final),
            DiskSide::Inline(None) => anyhow::bail!("writer: rows after the end"),
            DiskSide::Thread(t) => t.send(DiskBatch::Rows {
                rows: rows.to_vec(),
                epoch,
                ingest_mono_ns,
                is_final,
            }),
        }
    }

    /// Hands one message's raw samples to the disk side, behind what was sent before.
    fn send_raw(&mut self, epoch: u64, samples: Vec<RawInput>) -> Result<()> {
        match self {
            DiskSide::Inline(Some(d)) => {
                d.hold_raw(epoch, samples);
                Ok(())
            }
            DiskSide::Inline(None) => anyhow::bail!("writer: raw inputs after the end"),
            DiskSide::Thread(t) => t.send(DiskBatch::Raw { epoch, samples }),
        }
    }

    /// Everything sent is written; the files and recording back.
    fn join(&mut self) -> Result<Disk> {
        match self {
            DiskSide::Inline(d) => d
                .take()
                .map(|d| *d)
                .context("writer: the files were already closed"),
            DiskSide::Thread(t) => t.join(),
        }
    }
}

struct DiskThread {
    tx: Option<Sender<DiskBatch>>,
    handle: Option<std::thread::JoinHandle<Result<Disk>>>,
}

impl DiskThread {
    fn spawn(disk: Disk) -> Result<Self> {
        let (tx, rx) = crossbeam_channel::bounded(DISK_QUEUE);
        let handle = std::thread::Builder::new()
            .name("writer-disk".into())
            .spawn(move || disk.run(rx))
            .context("writer: cannot start the disk thread")?;
        Ok(Self {
            tx: Some(tx),
            handle: Some(handle),
        })
    }

    fn send(&mut self, b: DiskBatch) -> Result<()> {
        let Some(tx) = &self.tx else {
            anyhow::bail!("writer: rows after the end");
        };
        if tx.send(b).is_err() {
            // The thread stopped on an error: that error, not the closed channel.
            return match self.join() {
                Err(e) => Err(e),
                Ok(_) => Err(anyhow::anyhow!("writer: the disk thread ended early")),
            };
        }
        Ok(())
    }

    /// Waits until everything sent is written; the files and recording back.
    fn join(&mut self) -> Result<Disk> {
        self.tx = None;
        let handle = self
            .handle
            .take()
            .context("writer: the disk thread already ended")?;
        handle
            .join()
            .map_err(|_| anyhow::anyhow!("writer: the disk thread panicked"))?
    }
}

/// The status line's figures as the forward rows arrive.
struct Status {
    publisher: StatusPublisher,
    now: WriterStatus,
    /// Ages (ns) of the batches with forward rows since the last publish.
    ages_ns: Vec<u64>,
    t_first_s: Option<f64>,
    forward_in_batch: bool,
}

impl Status {
    fn on_forward(&mut self, row: &TrajectoryRow) {
        self.forward_in_batch = true;
        let s = &mut self.now;
        s.t_first_s = *self.t_first_s.get_or_insert(row.t);
        s.t_s = row.t;
        s.distance_m = row.distance;
        s.speed_mps = (row.vn * row.vn + row.ve * row.ve + row.vd * row.vd).sqrt();
        s.sigma_h_m = (row.std_n * row.std_n + row.std_e * row.std_e).sqrt();
    }

    /// Smoothed rows published at the end carry an old ingest time: only a batch with
    /// forward rows measures the pipeline's latency.
    fn after_batch(&mut self, ingest_mono_ns: u64) {
        if std::mem::take(&mut self.forward_in_batch) && ingest_mono_ns != 0 {
            self.ages_ns.push(mono_now_ns().saturating_sub(ingest_mono_ns));
        }
        if self.publisher.due() {
            self.now.age_p99_ms = p99_ms(&mut self.ages_ns);
            self.ages_ns.clear();
            self.publisher.publish(&self.now);
        }
    }
}

impl WriterStage {
    pub fn new(ctx: &StageContext) -> Result<Self> {
        let features = ctx.run.features()?;
        let config = ctx.config.writer.clone();
        let raw_inputs = config.mcap.raw_inputs;
        let files = ResultWriter::create(&ctx.out, ctx.smoother != crate::SmootherMode::None)
            .with_context(|| format!("{}: cannot create the result folder", ctx.out.display()))?;
        let mut mcap = McapRecorder::create_with(&ctx.out.join(names::MCAP), &config.mcap)?;
        mcap.record_metadata(RUN_METADATA, run_metadata(ctx)?)?;
        let live = ctx.config.operator.live;
        crate::operator::check_live(live)?;
        #[cfg(feature = "live")]
        if let Some(addr) = live {
            mcap.serve_live(&addr.ip().to_string(), addr.port())?;
        }
        let status = ctx.config.operator.status.then(|| Status {
            publisher: StatusPublisher::new(&ctx.out.join(names::LATENCY_DIR), WRITER_STATUS),
            now: WriterStatus::default(),
            ages_ns: Vec::new(),
            t_first_s: None,
            forward_in_batch: false,
        });
        let disk = Disk {
            files,
            mcap,
            raw: raw_inputs.then(RawInputOrder::new),
            service_ns: latency::histogram(),
            age_ns: latency::histogram(),
        };
        let disk = DiskSide::new(disk, ctx.paced_or_live())?;
        Ok(Self {
            run: ctx.run.clone(),
            out: ctx.out.clone(),
            config,
            disk,
            status,
            features,
            features_extrapolated: 0,
            raw_inputs,
        })
    }

    /// Findings, centreline and tally from the finished tracks; then the recording.
    fn finish_outputs(&mut self, out: &mut Outputs<'_>) -> Result<()> {
        let mut disk = self.disk.join()?;
        disk.write_raw_before(u64::MAX)?;
        let Disk {
            files,
            mut mcap,
            service_ns,
            age_ns,
            ..
        } = disk;
        out.add_latency("disk_service", &service_ns);
        out.add_latency("disk_age", &age_ns);
        files.finish()?;
        let track = best_track(&self.out);
        let (positioned, extrapolated) =
            position_features(&self.features, &self.run.path(names::ODOMETER), &track)?;
        self.features_extrapolated = extrapolated as u64;
        write_csv(&self.out.join(names::FEATURES_OUT), &positioned)?;
        let centreline = self.out.join(names::CENTRELINE);
        write_centreline(&track, &positioned, self.config.centreline_spacing_m, &centreline)?;
        let diameter = self.run.config.pipe.as_ref().and_then(|p| p.outer_diameter_m);
        tally_for_result(&self.out, diameter, &self.config.tally)?;
        for f in &positioned {
            mcap.record_feature(f)?;
        }
        for joint in read_all::<TallyRow>(&self.out.join(names::TALLY))? {
            mcap.record_tally_joint(&joint)?;
        }
        mcap.record_centreline(&std::fs::read_to_string(&centreline)?)?;
        mcap.finish()?;
        Ok(())
    }
}

impl StageLogic for WriterStage {
    fn on_message(&mut self, input: usize, msg: &Message, _out: &mut Outputs<'_>) -> Result<()> {
        let epoch = msg.header().epoch;
        match (input, msg) {
            (ROWS, Message::Rows(batch)) => self.on_rows(batch),
            (IMU, Message::Imu(b)) => self.send_raw(epoch, || b.increments().map(RawInput::Imu).collect()),
            (ODOMETER, Message::Odometer(b)) => {
                self.send_raw(epoch, || b.records().map(RawInput::Odometer).collect())
            }
            (AGM, Message::Agm(a)) => self.send_raw(epoch, || vec![RawInput::Agm(a.to_record())]),
            _ => anyhow::bail!("writer: unexpected {:?} on input {input}", msg.msg_type()),
        }
    }

    fn on_end(&mut self, out: &mut Outputs<'_>) -> Result<()> {
        self.finish_outputs(out)
    }

    fn counters(&self) -> Vec<(String, u64)> {
        vec![("features_extrapolated".into(), self.features_extrapolated)]
    }
}

impl WriterStage {
    /// One tap message's samples to the disk side (built only when they are recorded).
    fn send_raw(&mut self, epoch: u64, samples: impl FnOnce() -> Vec<RawInput>) -> Result<()> {
        if self.raw_inputs {
            self.disk.send_raw(epoch, samples())?;
        }
        Ok(())
    }

    fn on_rows(&mut self, batch: &RowBatch) -> Result<()> {
        let rows = batch.rows();
        if let Some(k) = rows.iter().map(|r| r.kind).find(|k| !row_kind::ALL.contains(k)) {
            anyhow::bail!("writer: unknown row kind {k}");
        }
        if let Some(s) = &mut self.status {
            for r in rows.iter().filter(|r| r.kind == row_kind::FORWARD) {
                s.on_forward(&TrajectoryRow::from_array(&r.values));
            }
        }
        self.disk.send(
            rows,
            batch.header.epoch,
            batch.header.ingest_mono_ns,
            batch.header.flags & FLAG_FINAL != 0,
        )?;
        if let Some(s) = &mut self.status {
            s.after_batch(batch.header.ingest_mono_ns);
        }
        Ok(())
    }
}
