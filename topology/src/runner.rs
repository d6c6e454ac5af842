//! Running a topology: all stages as threads of one process (crossbeam), or one stage
//! as its own process (iceoryx2). Both call the same [`run_stage`].

use crate::latency::{write_stage_counters, StageLatency};
use crate::messages::{services, Message};
use crate::spec::{StageSpec, Topology};
use crate::stage::{run_stage, LoopConfig, StageError, StageLogic, StageReport};
use crate::transport::chan::{ChanPublisher, ChanSubscriber};
use crate::transport::{ipc, Publisher, StopFlag, Subscriber, TransportError};
use std::collections::HashMap;
use std::path::PathBuf;
use std::time::Duration;

/// Exit code of a stage process that stopped on SIGINT/SIGTERM before its end of stream.
pub const EXIT_TERMINATED: i32 = 3;
/// Exit code of a stage process that failed.
pub const EXIT_FAILED: i32 = 1;

/// Builds the logic of a stage from its spec (dispatch on `spec.kind`).
pub type LogicFactory<'f> = dyn Fn(&StageSpec) -> anyhow::Result<Box<dyn StageLogic + Send>> + Sync + 'f;

#[derive(Debug, Clone)]
pub struct RunOptions {
    /// Where `<stage>.hgrm` etc. go; `None` = not written.
    pub latency_dir: Option<PathBuf>,
    pub handshake_timeout: Duration,
    pub idle_tick: Duration,
    pub stop: StopFlag,
}
impl Default for RunOptions {
    fn default() -> Self {
        RunOptions {
            latency_dir: None,
            handshake_timeout: Duration::from_secs(10),
            idle_tick: Duration::from_millis(100),
            stop: StopFlag::new(),
        }
    }
}

/// Environment variable the supervisor sets: how often this stage was restarted.
pub const ENV_RESTARTS: &str = "PIGNAV_RESTARTS";

/// Writes the latency files and `<stage>.counters.csv`: the loss counters, `restarts`,
/// the logic's recoveries (each nonzero loss or recovery is logged as a warning) and its
/// tallies (not logged).
fn finish_stage(
    lat: &StageLatency,
    rep: &StageReport,
    logic: &dyn StageLogic,
    restarts: u64,
    opts: &RunOptions,
) -> Result<(), StageError> {
    let recoveries = logic.counters();
    if rep.total_loss() > 0 {
        tracing::warn!(stage = %rep.stage, gaps = ?rep.gaps, resets = ?rep.resets, lost = ?rep.lost, "messages lost");
    }
    for (name, n) in recoveries.iter().filter(|c| c.1 > 0) {
        tracing::warn!("stage {}: recovered from bad input: {name} = {n}", rep.stage);
    }
    let mut counters = rep.loss_counters();
    counters.push(("restarts".into(), restarts));
    counters.extend(recoveries);
    counters.extend(logic.tallies());
    if let Some(d) = &opts.latency_dir {
        let io = |e: std::io::Error| StageError::Logic {
            stage: lat.stage.clone(),
            source: anyhow::anyhow!("{}: cannot write latency files: {e}", d.display()),
        };
        lat.write(d).map_err(io)?;
        write_stage_counters(d, &rep.stage, &counters).map_err(io)?;
    }
    Ok(())
}

/// Threads mode: every stage in its own thread, edges are bounded crossbeam channels
/// with the topology's queue sizes. The first failing stage stops the others.
pub fn run_threads(
    topo: &Topology,
    factory: &LogicFactory<'_>,
    opts: &RunOptions,
) -> Result<Vec<StageReport>, StageError> {
    type Tx = crossbeam_channel::Sender<Message>;
    let mut txs: HashMap<(String, String), Vec<Tx>> = HashMap::new();
    let mut rxs: HashMap<(String, usize), crossbeam_channel::Receiver<Message>> = HashMap::new();
    for s in &topo.stages {
        for o in &s.outputs {
            let v = txs.entry((s.name.clone(), o.name.clone())).or_default();
            for c in topo.consumers(&s.name, &o.name) {
                let (tx, rx) = crossbeam_channel::bounded(c.queue);
                v.push(tx);
                rxs.insert((c.stage, c.input), rx);
            }
        }
    }
    let mut logics = Vec::new();
    for s in &topo.stages {
        let logic = factory(s).map_err(|e| StageError::Logic {
            stage: s.name.clone(),
            source: e,
        })?;
        logics.push(logic);
    }
    let stop = opts.stop.clone();
    let results: Vec<Result<StageReport, StageError>> = std::thread::scope(|scope| {
        let mut handles = Vec::new();
        for (s, mut logic) in topo.stages.iter().zip(logics) {
            let ins: Vec<Box<dyn Subscriber<Message> + Send>> = (0..s.inputs.len())
                .map(|k| {
                    let rx = rxs
                        .remove(&(s.name.clone(), k))
                        .expect("every input has a channel");
                    let name = format!("{}.{}", s.inputs[k].from_stage, s.inputs[k].from_output);
                    Box::new(ChanSubscriber::new(name, rx, stop.clone()))
                        as Box<dyn Subscriber<Message> + Send>
                })
                .collect();
            let outs: Vec<Box<dyn Publisher<Message> + Send>> = s
                .outputs
                .iter()
                .map(|o| {
                    let t = txs.remove(&(s.name.clone(), o.name.clone())).unwrap_or_default();
                    Box::new(ChanPublisher::new(
                        format!("{}.{}", s.name, o.name),
                        t,
                        stop.clone(),
                    )) as Box<dyn Publisher<Message> + Send>
                })
                .collect();
            let stop = stop.clone();
            let cfg = LoopConfig {
                idle_tick: opts.idle_tick,
                stop: stop.clone(),
            };
            handles.push(scope.spawn(move || {
                let mut lat = StageLatency::new(&s.name);
                let ins: Vec<Box<dyn Subscriber<Message>>> = ins
                    .into_iter()
                    .map(|b| b as Box<dyn Subscriber<Message>>)
                    .collect();
                let outs: Vec<Box<dyn Publisher<Message>>> = outs
                    .into_iter()
                    .map(|b| b as Box<dyn Publisher<Message>>)
                    .collect();
                let r = run_stage(s, logic.as_mut(), ins, outs, &mut lat, &cfg);
                if r.is_err() {
                    stop.stop();
                }
                r.and_then(|rep| finish_stage(&lat, &rep, logic.as_ref(), 0, opts).map(|_| rep))
            }));
        }
        handles
            .into_iter()
            .map(|h| {
                h.join().unwrap_or_else(|_| {
                    Err(TransportError::Ipc {
                        what: "thread".into(),
                        detail: "panicked".into(),
                    }
                    .into())
                })
            })
            .collect()
    });
    // Report the root cause, not the shutdowns and hang-ups it triggered in other stages.
    let mut reports = Vec::new();
    let mut first_shutdown = None;
    for r in results {
        match r {
            Ok(rep) => reports.push(rep),
            Err(e) if e.is_shutdown() || is_hang_up(&e) => first_shutdown = first_shutdown.or(Some(e)),
            Err(e) => return Err(e),
        }
    }
    match first_shutdown {
        Some(e) => Err(e),
        None => Ok(reports),
    }
}

/// A channel closed because the stage at its other end stopped: in threads mode always
/// the consequence of that stage's own error, never a root cause.
fn is_hang_up(e: &StageError) -> bool {
    let hang_up = |t: &TransportError| {
        matches!(
            t,
            TransportError::Disconnected(_) | TransportError::ConsumerGone(_)
        )
    };
    match e {
        StageError::Transport(t) => hang_up(t),
        StageError::Logic { source, .. } => source.downcast_ref::<TransportError>().is_some_and(hang_up),
        StageError::Contract { .. } => false,
    }
}

/// Processes mode: runs stage `stage` of `topo` in this process over iceoryx2.
/// Returns after the end of stream passed through (or on SIGINT/SIGTERM:
/// `Err(..)` with [`StageError::is_shutdown`]).
pub fn run_stage_process(
    topo: &Topology,
    stage: &str,
    run_id: &str,
    logic: &mut dyn StageLogic,
    opts: &RunOptions,
) -> Result<StageReport, StageError> {
    let spec = topo.stage(stage).ok_or_else(|| StageError::Contract {
        stage: stage.to_string(),
        input: String::new(),
        message: "no such stage in the topology".into(),
    })?;
    let node = ipc::create_node(&services::node(run_id, stage))?;
    let (ins, outs) = ipc::open_stage_ports(&node, topo, run_id, stage, opts.handshake_timeout)?;
    let ins: Vec<Box<dyn Subscriber<Message>>> = ins
        .into_iter()
        .map(|b| b as Box<dyn Subscriber<Message>>)
        .collect();
    let outs: Vec<Box<dyn Publisher<Message>>> = outs
        .into_iter()
        .map(|b| b as Box<dyn Publisher<Message>>)
        .collect();
    let mut lat = StageLatency::new(stage);
    let cfg = LoopConfig {
        idle_tick: opts.idle_tick,
        stop: opts.stop.clone(),
    };
    let rep = run_stage(spec, logic, ins, outs, &mut lat, &cfg)?;
    let restarts = std::env::var(ENV_RESTARTS)
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(0);
    finish_stage(&lat, &rep, logic, restarts, opts)?;
    Ok(rep)
}

/// Exit code for a stage process result: 0, [`EXIT_TERMINATED`] or [`EXIT_FAILED`].
pub fn exit_code(r: &Result<StageReport, StageError>) -> i32 {
    match r {
        Ok(_) => 0,
        Err(e) if e.is_shutdown() => EXIT_TERMINATED,
        Err(_) => EXIT_FAILED,
    }
}
