//! Where the ingest stage's sensor events come from: the run folder's files
//! ([`RunReplay`]) or, with `pignav run --udp ADDR`, live frames on a UDP socket
//! ([`LiveReplay`]). Both give the same `SensorEvent` stream, so nothing downstream of
//! the ingest knows which it is.

use super::StageContext;
use crate::operator::{IngestStatus, ReplayBar, StatusPublisher, INGEST_STATUS};
use anyhow::{Context, Result};
use pignav_core::runfolder::names;
use pignav_ingest::live::{LiveConfig, LiveReplay};
use pignav_ingest::{IngestStats, RunReplay, SampleLimits, SensorEvent};
use std::path::Path;

/// The operator's view of the source (`crate::operator`): off unless stderr is a terminal.
pub enum EventSource {
    /// A file replay, with its progress bar.
    Files(Box<RunReplay>, Option<ReplayBar>),
    /// Live frames, publishing their losses for the status line.
    Live(Box<LiveReplay>, Option<StatusPublisher>),
}

impl EventSource {
    /// Live when the context names a UDP address (the socket is bound here, so frames
    /// sent after the "listening" line on stderr are received).
    pub fn open(ctx: &StageContext) -> Result<Self> {
        let operator = &ctx.config.operator;
        // The mechanization's limits on an increment apply to every raw sample here, so a
        // pignav.toml that changes them changes both.
        let mech = &ctx.config.mechanization;
        let limits = SampleLimits {
            max_rate_rad_s: mech.max_rate_rad_s,
            max_specific_force_mps2: mech.max_specific_force_mps2,
        };
        let Some(addr) = ctx.udp else {
            // A paced replay shows the status line instead of the bar.
            let bar =
                (operator.progress && !operator.status).then(|| ReplayBar::new(&ctx.run.path(names::IMU)));
            return Ok(Self::Files(
                Box::new(RunReplay::with_limits(&ctx.run, limits)?),
                bar,
            ));
        };
        let config = LiveConfig {
            limits,
            ..LiveConfig::default()
        };
        let live = LiveReplay::bind(addr, &config).with_context(|| format!("--udp {addr}: cannot bind"))?;
        eprintln!(
            "live ingest: listening on {} (SO_RCVBUF {} bytes)",
            live.local_addr(),
            live.stats().recv_buffer_bytes
        );
        let status = operator
            .status
            .then(|| StatusPublisher::new(&ctx.out.join(names::LATENCY_DIR), INGEST_STATUS));
        Ok(Self::Live(Box::new(live), status))
    }

    pub fn is_live(&self) -> bool {
        matches!(self, Self::Live(..))
    }

    /// Odometer wheels when known up front (files); 0 live, where the frames tell.
    pub fn wheels(&self) -> u32 {
        match self {
            Self::Files(r, _) => r.wheels() as u32,
            Self::Live(..) => 0,
        }
    }

    pub fn stats(&self) -> IngestStats {
        match self {
            Self::Files(r, _) => r.stats(),
            Self::Live(..) => IngestStats::default(),
        }
    }

    /// The live losses as stage counters (`<stage>.counters.csv`); none for files.
    pub fn live_counters(&self) -> Vec<(String, u64)> {
        let Self::Live(live, _) = self else {
            return Vec::new();
        };
        let s = live.stats();
        vec![
            (LOST.into(), s.lost),
            ("live_gaps".into(), s.gaps),
            ("live_queue_dropped".into(), s.queue_dropped),
            ("live_malformed".into(), s.malformed),
            ("live_rejected".into(), s.rejected),
            ("live_no_end_of_run".into(), u64::from(!s.end_of_run)),
        ]
    }
}

const LOST: &str = "live_lost";

impl Iterator for EventSource {
    type Item = Result<SensorEvent>;

    fn next(&mut self) -> Option<Self::Item> {
        match self {
            Self::Files(r, bar) => {
                let e = r.next();
                if let Some(bar) = bar {
                    match &e {
                        Some(Ok(ev)) => bar.on_event(ev.t_s()),
                        _ => bar.finish(),
                    }
                }
                e.map(|e| e.map_err(anyhow::Error::from))
            }
            Self::Live(l, status) => {
                let e = l.next();
                if let Some(p) = status.as_mut().filter(|p| p.due()) {
                    let s = l.stats();
                    p.publish(&IngestStatus {
                        lost: s.lost,
                        queue_dropped: s.queue_dropped,
                        malformed: s.malformed,
                    });
                }
                e.map(|e| e.context("live ingest: socket"))
            }
        }
    }
}

/// The run-summary line of a live run, from the ingest stage's counters file in `latency_dir`.
pub fn summary_line(latency_dir: &Path, ingest_stage: &str) -> Option<String> {
    let text = std::fs::read_to_string(latency_dir.join(format!("{ingest_stage}.counters.csv"))).ok()?;
    let counters: Vec<(&str, &str)> = text
        .lines()
        .skip(1)
        .filter_map(|l| {
            let mut f = l.split(',').skip(1);
            Some((f.next()?, f.next()?))
        })
        .filter(|(name, _)| name.starts_with("live_"))
        .collect();
    let lost = counters.iter().find(|(n, _)| *n == LOST)?.1;
    let rest: Vec<String> = counters
        .iter()
        .filter(|(n, _)| *n != LOST)
        .map(|(n, v)| format!("{} {v}", n.trim_start_matches("live_").replace('_', " ")))
        .collect();
    Some(format!("live ingest: {lost} frames lost ({})", rest.join(", ")))
}
