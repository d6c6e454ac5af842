//! Writer adapter: result rows into the files of the result folder and `run.mcap`; at
//! the end the findings are positioned on the best track and the centreline and the
//! pipe tally are written.

use super::StageContext;
use anyhow::{Context, Result};
use pignav_core::runfolder::{names, write_csv, JunctionRow, RunFolder, TrajectoryRow};
use pignav_topology::messages::row_kind;
use pignav_topology::{Message, Outputs, StageLogic};
use pignav_writer::{
    best_track, position_features, tally_for_result, write_centreline, McapRecorder, ResultWriter,
    TallyConfig, Track,
};
use std::path::PathBuf;

pub struct WriterStage {
    run: RunFolder,
    out: PathBuf,
    files: Option<ResultWriter>,
    mcap: Option<McapRecorder>,
}

impl WriterStage {
    pub fn new(ctx: &StageContext) -> Result<Self> {
        let files = ResultWriter::create(&ctx.out, ctx.smoother != crate::SmootherMode::None)
            .with_context(|| format!("{}: cannot create the result folder", ctx.out.display()))?;
        let mcap = McapRecorder::create(&ctx.out.join(names::MCAP))?;
        Ok(Self {
            run: ctx.run.clone(),
            out: ctx.out.clone(),
            files: Some(files),
            mcap: Some(mcap),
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
        write_centreline(&track, &positioned, 1.0, &centreline)?;
        let diameter = self.run.config.pipe.as_ref().and_then(|p| p.outer_diameter_m);
        tally_for_result(&self.out, diameter, &TallyConfig::default())?;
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
        Ok(())
    }

    fn on_end(&mut self, _out: &mut Outputs<'_>) -> Result<()> {
        self.finish_outputs()
    }
}
