//! Smoother adapter: filter epoch records in, result rows out. Every forward row goes
//! on at once; smoothed rows follow as the smoother publishes them (after the lag in
//! `fixed-lag`, at each reference in `agm-segment`, at the end in `full`); junction rows
//! pass through for `junctions.csv`.

use super::StageContext;
use crate::SmootherMode as Cli;
use anyhow::Result;
use pignav_core::runfolder::TrajectoryRow;
use pignav_filter::EpochRecord;
use pignav_smoother::{Smoother, SmootherMode};
use pignav_topology::messages::{record_kind, row_kind, Header, RowBatch, RowWire};
use pignav_topology::{Message, Outputs, StageLogic};

const ROWS: usize = 0;

pub struct SmootherStage {
    smoother: Option<Smoother>,
    /// Draw a bar over the end-of-run pass (`crate::operator`).
    progress: bool,
    rows: Vec<RowWire>,
    last_header: Header,
}

impl SmootherStage {
    pub fn new(ctx: &StageContext) -> Result<Self> {
        let mut cfg = ctx.config.smoother.clone();
        let smoother = match ctx.smoother {
            Cli::None => None,
            Cli::FixedLag => {
                cfg.mode = SmootherMode::FixedLag;
                Some(Smoother::new(cfg)?)
            }
            // `full` from the command line keeps an `agm-segment` choice of pignav.toml:
            // both smooth the whole run, the latter publishes stretch by stretch.
            Cli::Full => {
                if cfg.mode == SmootherMode::FixedLag {
                    cfg.mode = SmootherMode::Full;
                }
                Some(Smoother::new(cfg)?)
            }
        };
        Ok(Self {
            smoother,
            progress: ctx.config.operator.progress,
            rows: Vec::new(),
            last_header: Header::default(),
        })
    }

    fn flush(&mut self, key: Header, out: &mut Outputs<'_>) -> Result<()> {
        for chunk in self.rows.chunks(pignav_topology::messages::ROW_BATCH) {
            let mut b = RowBatch::empty(key);
            for r in chunk {
                b.push(*r);
            }
            out.send(ROWS, b)?;
        }
        self.rows.clear();
        Ok(())
    }
}

fn smoothed_sink(rows: &mut Vec<RowWire>) -> impl FnMut(TrajectoryRow) + '_ {
    move |r| {
        rows.push(RowWire {
            kind: row_kind::SMOOTHED,
            _pad: 0,
            values: r.to_array(),
        })
    }
}

impl StageLogic for SmootherStage {
    fn on_message(&mut self, input: usize, msg: &Message, out: &mut Outputs<'_>) -> Result<()> {
        let Message::Record(rec) = msg else {
            anyhow::bail!("smoother: unexpected {:?} on input {input}", msg.msg_type());
        };
        self.last_header = rec.header;
        match rec.header.kind {
            record_kind::EPOCH | record_kind::EPOCH_REFERENCE => {
                let wrong_size =
                    || anyhow::anyhow!("smoother: epoch record of {} bytes has the wrong size", rec.len);
                // Only fixed-lag keeps records in memory; the other modes spill the bytes as
                // received and the forward row reads just the words it shows, so nothing is
                // decoded or re-encoded per epoch.
                let fixed_lag = self
                    .smoother
                    .as_ref()
                    .is_some_and(|s| s.config().mode == SmootherMode::FixedLag);
                let (row, record) = if fixed_lag {
                    let r = EpochRecord::decode(rec.payload()).ok_or_else(wrong_size)?;
                    (r.trajectory_row(), Some(r))
                } else {
                    let row = EpochRecord::encoded_trajectory_row(rec.payload()).ok_or_else(wrong_size)?;
                    (row, None)
                };
                self.rows.push(RowWire {
                    kind: row_kind::FORWARD,
                    _pad: 0,
                    values: row.to_array(),
                });
                let reference = rec.header.kind == record_kind::EPOCH_REFERENCE;
                let mut later = rec.header;
                if self
                    .smoother
                    .as_ref()
                    .is_some_and(|s| s.push_runs_pass(row.t, reference))
                {
                    // The forward row is the real-time answer: out before the pass. The
                    // smoothed rows are a lag late by design and stay out of the latency
                    // histograms (no ingest stamp).
                    self.flush(rec.header, out)?;
                    out.publish_now()?;
                    later.ingest_mono_ns = 0;
                }
                if let Some(s) = &mut self.smoother {
                    let mut sink = smoothed_sink(&mut self.rows);
                    match record {
                        Some(r) => s.push(r, &mut sink)?,
                        None => s.push_encoded(rec.payload(), &mut sink)?,
                    }
                    if reference {
                        s.mark_reference(&mut sink)?;
                    }
                }
                return self.flush(later, out);
            }
            record_kind::JUNCTION => {
                let mut values = [0.0; 14];
                for (v, c) in values.iter_mut().zip(rec.payload().chunks_exact(8)) {
                    *v = f64::from_le_bytes(c.try_into().unwrap_or([0; 8]));
                }
                self.rows.push(RowWire {
                    kind: row_kind::JUNCTION,
                    _pad: 0,
                    values,
                });
            }
            k => anyhow::bail!("smoother: unknown record kind {k}"),
        }
        self.flush(rec.header, out)
    }

    fn on_end(&mut self, out: &mut Outputs<'_>) -> Result<()> {
        if let Some(s) = &mut self.smoother {
            let mut sink = smoothed_sink(&mut self.rows);
            if self.progress {
                let bar = crate::operator::SmoothingBar::new();
                s.finish_with_progress(&mut sink, &mut |p| bar.update(p))?;
            } else {
                s.finish(&mut sink)?;
            }
        }
        self.flush(self.last_header, out)
    }
}
