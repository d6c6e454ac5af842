//! Writer adapter: result rows into the files of the result folder and `run.mcap`; at
//! the end the findings are positioned on the best track and the centreline and the
//! pipe tally are written. With `--live` the recording's channels are also served as a
//! Foxglove WebSocket; during a live or paced run the forward states feed the operator's
//! status line (`crate::operator`).

use super::StageContext;
use crate::operator::{p99_ms, StatusPublisher, WriterStatus, WRITER_STATUS};
use anyhow::{Context, Result};
use pignav_core::runfolder::{names, write_csv, JunctionRow, RunFolder, TrajectoryRow};
use pignav_topology::messages::{mono_now_ns, row_kind};
use pignav_topology::{Message, Outputs, StageLogic};
use pignav_writer::{
    best_track, position_features, tally_for_result, write_centreline, McapRecorder, ResultWriter, Track,
    WriterConfig,
};
use std::path::PathBuf;

pub struct WriterStage {
    run: RunFolder,
    out: PathBuf,
    config: WriterConfig,
    files: Option<ResultWriter>,
    mcap: Option<McapRecorder>,
    status: Option<Status>,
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
        let config = ctx.config.writer.clone();
        let files = ResultWriter::create(&ctx.out, ctx.smoother != crate::SmootherMode::None)
            .with_context(|| format!("{}: cannot create the result folder", ctx.out.display()))?;
        #[allow(unused_mut)]
        let mut mcap = McapRecorder::create_with(&ctx.out.join(names::MCAP), &config.mcap)?;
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
        Ok(Self {
            run: ctx.run.clone(),
            out: ctx.out.clone(),
            config,
            files: Some(files),
            mcap: Some(mcap),
            status,
        })
    }

    /// Findings, centreline and tally from the finished tracks; then the recording.
    fn finish_outputs(&mut self) -> Result<()> {
        if let Some(f) = self.files.take() {
            f.finish()?;
        }
        let track = best_track(&self.out);
        let features = self.run.features()?;
        let (positioned, _missing) = position_features(&features, &self.run.path(names::ODOMETER), &track)?;
        write_csv(&self.out.join(names::FEATURES_OUT), &positioned)?;
        let centreline = self.out.join(names::CENTRELINE);
        write_centreline(&track, &positioned, self.config.centreline_spacing_m, &centreline)?;
        let diameter = self.run.config.pipe.as_ref().and_then(|p| p.outer_diameter_m);
        tally_for_result(&self.out, diameter, &self.config.tally)?;
        if let Some(mut m) = self.mcap.take() {
            for f in &positioned {
                m.record_feature(f)?;
            }
            m.record_centreline(&std::fs::read_to_string(&centreline)?)?;
            m.finish()?;
        }
        Ok(())
    }
}

impl StageLogic for WriterStage {
    fn on_message(&mut self, input: usize, msg: &Message, _out: &mut Outputs<'_>) -> Result<()> {
        let Message::Rows(batch) = msg else {
            anyhow::bail!("writer: unexpected {:?} on input {input}", msg.msg_type());
        };
        let (Some(files), Some(mcap)) = (self.files.as_mut(), self.mcap.as_mut()) else {
            anyhow::bail!("writer: rows after the end");
        };
        for r in batch.rows() {
            match r.kind {
                row_kind::FORWARD => {
                    let row = TrajectoryRow::from_array(&r.values);
                    files.on_forward(&row)?;
                    mcap.record_track(Track::Forward, &row)?;
                    if let Some(s) = &mut self.status {
                        s.on_forward(&row);
                    }
                }
                row_kind::SMOOTHED => {
                    let row = TrajectoryRow::from_array(&r.values);
                    files.on_smoothed(&row)?;
                    mcap.record_track(Track::Smoothed, &row)?;
                }
                row_kind::JUNCTION => {
                    let v = &r.values;
                    let row = JunctionRow {
                        t_start: v[0],
                        t_end: v[1],
                        distance_start: v[2],
                        distance_end: v[3],
                        heading_change: v[4],
                        pitch_change: v[5],
                    };
                    files.on_junction(&row)?;
                    mcap.record_junction(&row)?;
                }
                k => anyhow::bail!("writer: unknown row kind {k}"),
            }
        }
        if let Some(s) = &mut self.status {
            s.after_batch(batch.header.ingest_mono_ns);
        }
        Ok(())
    }

    fn on_end(&mut self, _out: &mut Outputs<'_>) -> Result<()> {
        self.finish_outputs()
    }
}
