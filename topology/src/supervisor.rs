//! Supervisor: one child process per stage.
//!
//! * Before start, removes the iceoryx2 resources of dead nodes of earlier crashed runs.
//! * Launches `<exe> <args…>` per stage, where the args may use the placeholders
//!   `{stage}`, `{run_id}`, `{kind}`, `{restarts}` (default args:
//!   `stage {stage} --run-id {run_id}`). The child also gets `PIGNAV_RUN_ID`,
//!   `PIGNAV_STAGE`, `PIGNAV_RESTARTS` in its environment.
//! * Liveness: child exit status (polled) plus iceoryx2 dead-node detection of the
//!   run's nodes (cleaned at once so producers stop waiting on a dead consumer).
//! * A child that dies (a signal, or an exit code other than 0 and
//!   [`EXIT_FAILED`]) is restarted after `backoff_ms`, at most
//!   `max_restarts` times (counted per stage); beyond that the run is aborted. A child
//!   that exits with [`EXIT_FAILED`] reported an error of its own (bad input, bad
//!   config): the run is aborted at once, since a deterministic replay fails the same way. With
//!   `scope = "run"` (default) every stage is stopped and the whole run is started
//!   again (deterministic replay, so the output stays complete); `scope = "stage"`
//!   restarts only the dead stage (lossy, see [`RestartScope`]).
//! * SIGINT/SIGTERM to the supervisor (or [`StopFlag::stop`]) → SIGTERM to every child,
//!   wait (SIGKILL after a grace period), final dead-node cleanup.

use crate::messages::services;
use crate::runner::EXIT_FAILED;
use crate::spec::{RestartScope, StageSpec, Topology};
use crate::transport::{install_signal_handler, ipc, StopFlag};
use iceoryx2::node::NodeView;
use iceoryx2::prelude::*;
use iceoryx2_bb_posix::process::{Process, ProcessId};
use iceoryx2_bb_posix::signal::Signal;
use std::collections::BTreeMap;
use std::path::PathBuf;
use std::process::{Child, Command, ExitStatus};
use std::time::{Duration, Instant};

/// How to start a stage process.
#[derive(Debug, Clone)]
pub struct StageCommand {
    pub exe: PathBuf,
    /// Arguments with placeholders (see module docs).
    pub args: Vec<String>,
}

impl StageCommand {
    pub fn new(exe: impl Into<PathBuf>) -> Self {
        StageCommand {
            exe: exe.into(),
            args: ["stage", "{stage}", "--run-id", "{run_id}"]
                .iter()
                .map(|s| s.to_string())
                .collect(),
        }
    }
    fn expand(&self, s: &StageSpec, run_id: &str, restarts: u32) -> Vec<String> {
        let args = s.command.as_ref().unwrap_or(&self.args);
        args.iter()
            .map(|a| {
                a.replace("{stage}", &s.name)
                    .replace("{run_id}", run_id)
                    .replace("{kind}", &s.kind)
                    .replace("{restarts}", &restarts.to_string())
            })
            .collect()
    }
}

#[derive(Debug, Clone)]
pub struct SupervisorConfig {
    pub run_id: String,
    pub command: StageCommand,
    /// Whole-run limit; the run is stopped (error) beyond it.
    pub timeout: Duration,
    /// Between SIGTERM and SIGKILL at shutdown.
    pub grace: Duration,
    pub stop: StopFlag,
    /// Optional live event feed (spawns, exits).
    pub events: Option<crossbeam_channel::Sender<SupervisorEvent>>,
}

/// Live supervisor events.
#[derive(Debug, Clone, PartialEq)]
pub enum SupervisorEvent {
    Spawned {
        stage: String,
        pid: u32,
        restarts: u32,
    },
    /// `code` is `None` when the child was killed by a signal.
    Exited {
        stage: String,
        pid: u32,
        code: Option<i32>,
    },
}

impl SupervisorConfig {
    pub fn new(run_id: &str, command: StageCommand) -> Self {
        SupervisorConfig {
            run_id: run_id.to_string(),
            command,
            timeout: Duration::from_secs(3600),
            grace: Duration::from_secs(3),
            stop: StopFlag::new(),
            events: None,
        }
    }
    fn emit(&self, e: SupervisorEvent) {
        if let Some(tx) = &self.events {
            let _ = tx.send(e);
        }
    }
}

/// How one stage ended.
#[derive(Debug, Clone, PartialEq)]
pub struct StageOutcome {
    pub stage: String,
    pub restarts: u32,
    /// PIDs of every launch, in order.
    pub pids: Vec<u32>,
    /// Exit status of the last launch (`None` = signal).
    pub exit_code: Option<i32>,
}

#[derive(Debug, Clone, PartialEq)]
pub enum RunEnd {
    /// Every stage exited 0.
    Completed,
    /// Stopped by a signal or [`StopFlag`].
    Terminated,
    /// A stage exhausted its restarts, or the timeout passed.
    Failed(String),
}

#[derive(Debug, Clone, PartialEq)]
pub struct SupervisorReport {
    pub end: RunEnd,
    pub stages: Vec<StageOutcome>,
    /// Dead iceoryx2 nodes removed before the start.
    pub stale_nodes_removed: usize,
    /// Dead nodes of this run removed during the run.
    pub dead_nodes_removed: usize,
}

struct Slot {
    spec: StageSpec,
    child: Option<Child>,
    restarts: u32,
    pids: Vec<u32>,
    restart_at: Option<Instant>,
    last: Option<ExitStatus>,
    done: bool,
}

/// Removes every dead iceoryx2 node (of any run) — resources left by crashed processes.
/// Returns how many were removed.
pub fn cleanup_dead_nodes() -> usize {
    ipc::quiet_logs();
    let mut dead = Vec::new();
    let _ = Node::<ipc::Ipc>::list(ipc::pignav_config(), |st| {
        if let NodeState::Dead(v) = st {
            dead.push(v);
        }
        CallbackProgression::Continue
    });
    dead.into_iter()
        .filter(|v| v.clone().try_remove_stale_resources().is_ok())
        .count()
}

/// Names of the run's nodes iceoryx2 still knows, alive or dead.
pub fn nodes_of_run(run_id: &str) -> Vec<String> {
    let prefix = format!("{}/{run_id}/", services::ROOT);
    let mut v = Vec::new();
    let _ = Node::<ipc::Ipc>::list(ipc::pignav_config(), |st| {
        let name = match &st {
            NodeState::Alive(a) => a.details().as_ref().map(|x| x.name().as_str().to_string()),
            NodeState::Dead(d) => d.details().as_ref().map(|x| x.name().as_str().to_string()),
            _ => None,
        };
        if let Some(n) = name.filter(|n| n.starts_with(&prefix)) {
            v.push(n);
        }
        CallbackProgression::Continue
    });
    v
}

/// Names of the run's nodes that iceoryx2 reports dead (their process is gone).
pub fn dead_nodes_of_run(run_id: &str) -> Vec<String> {
    let prefix = format!("{}/{run_id}/", services::ROOT);
    let mut v = Vec::new();
    let _ = Node::<ipc::Ipc>::list(ipc::pignav_config(), |st| {
        if let NodeState::Dead(d) = &st {
            if let Some(n) = d.details().as_ref().map(|x| x.name().as_str().to_string()) {
                if n.starts_with(&prefix) {
                    v.push(n);
                }
            }
        }
        CallbackProgression::Continue
    });
    v
}

fn signal(pid: u32, sig: Signal) {
    let _ = Process::from_pid(ProcessId::new(pid as _)).send_signal(sig);
}

/// Runs the topology as child processes until every stage exited 0, a stage failed
/// beyond its restart policy, the timeout passed, or termination was requested.
pub fn supervise(topo: &Topology, cfg: &SupervisorConfig) -> std::io::Result<SupervisorReport> {
    install_signal_handler();
    let stale = cleanup_dead_nodes();
    let mut slots: Vec<Slot> = topo
        .stages
        .iter()
        .map(|s| Slot {
            spec: s.clone(),
            child: None,
            restarts: 0,
            pids: vec![],
            restart_at: None,
            last: None,
            done: false,
        })
        .collect();
    for s in slots.iter_mut() {
        spawn(s, cfg)?;
    }
    let t0 = Instant::now();
    let mut dead_removed = 0;
    let mut last_dead_check = Instant::now();
    let end = loop {
        if cfg.stop.is_stopped() {
            break RunEnd::Terminated;
        }
        if t0.elapsed() > cfg.timeout {
            break RunEnd::Failed(format!("timeout after {:?}", cfg.timeout));
        }
        let mut failure = None;
        let mut crashed = false;
        let mut restart_run: Option<u64> = None;
        for s in slots.iter_mut() {
            if let Some(c) = s.child.as_mut() {
                if let Some(st) = c.try_wait()? {
                    cfg.emit(SupervisorEvent::Exited {
                        stage: s.spec.name.clone(),
                        pid: c.id(),
                        code: st.code(),
                    });
                    s.child = None;
                    s.last = Some(st);
                    if st.success() {
                        s.done = true;
                    } else if st.code() == Some(EXIT_FAILED) {
                        failure = Some(format!(
                            "stage '{}' failed ({st}; not restarted: the error repeats on replay)",
                            s.spec.name
                        ));
                    } else if s.restarts < s.spec.restart.max_restarts {
                        crashed = true;
                        s.restarts += 1;
                        tracing::warn!(stage = %s.spec.name, status = %st, restart = s.restarts, "stage died, restarting");
                        match s.spec.restart.scope {
                            RestartScope::Stage => {
                                s.restart_at =
                                    Some(Instant::now() + Duration::from_millis(s.spec.restart.backoff_ms))
                            }
                            RestartScope::Run => restart_run = Some(s.spec.restart.backoff_ms),
                        }
                    } else {
                        failure = Some(format!(
                            "stage '{}' exited with {st} after {} restart(s)",
                            s.spec.name, s.restarts
                        ));
                    }
                }
            }
        }
        // Ctrl-C reaches the whole process group: children that just exited on it
        // are not crashes to restart.
        if cfg.stop.is_stopped() {
            break RunEnd::Terminated;
        }
        if let Some(f) = failure {
            break RunEnd::Failed(f);
        }
        if let Some(backoff_ms) = restart_run {
            // Whole-run restart: stop the others, clean, relaunch everything from the start.
            shutdown(&mut slots, cfg.grace)?;
            dead_removed += cleanup_dead_nodes();
            let at = Instant::now() + Duration::from_millis(backoff_ms);
            for s in slots.iter_mut() {
                s.done = false;
                s.restart_at = Some(at);
            }
        }
        // A dead consumer blocks its producers until its node is cleaned.
        if crashed || last_dead_check.elapsed() > Duration::from_millis(500) {
            last_dead_check = Instant::now();
            if !dead_nodes_of_run(&cfg.run_id).is_empty() {
                dead_removed += cleanup_dead_nodes();
            }
        }
        for s in slots.iter_mut() {
            if s.restart_at.is_some_and(|t| Instant::now() >= t) {
                s.restart_at = None;
                spawn(s, cfg)?;
            }
        }
        if slots.iter().all(|s| s.done) {
            break RunEnd::Completed;
        }
        std::thread::sleep(Duration::from_millis(10));
    };
    if end != RunEnd::Completed {
        shutdown(&mut slots, cfg.grace)?;
    }
    if end == RunEnd::Terminated {
        tracing::info!("termination requested; stages stopped");
    }
    dead_removed += cleanup_dead_nodes();
    Ok(SupervisorReport {
        end,
        stages: slots
            .iter()
            .map(|s| StageOutcome {
                stage: s.spec.name.clone(),
                restarts: s.restarts,
                pids: s.pids.clone(),
                exit_code: s.last.and_then(|st| st.code()),
            })
            .collect(),
        stale_nodes_removed: stale,
        dead_nodes_removed: dead_removed,
    })
}

fn spawn(s: &mut Slot, cfg: &SupervisorConfig) -> std::io::Result<()> {
    let args = cfg.command.expand(&s.spec, &cfg.run_id, s.restarts);
    let child = Command::new(&cfg.command.exe)
        .args(&args)
        .env("PIGNAV_RUN_ID", &cfg.run_id)
        .env("PIGNAV_STAGE", &s.spec.name)
        .env(crate::runner::ENV_RESTARTS, s.restarts.to_string())
        .spawn()
        .map_err(|e| {
            std::io::Error::new(
                e.kind(),
                format!(
                    "{}: cannot start stage '{}': {e}",
                    cfg.command.exe.display(),
                    s.spec.name
                ),
            )
        })?;
    s.pids.push(child.id());
    cfg.emit(SupervisorEvent::Spawned {
        stage: s.spec.name.clone(),
        pid: child.id(),
        restarts: s.restarts,
    });
    s.child = Some(child);
    Ok(())
}

fn shutdown(slots: &mut [Slot], grace: Duration) -> std::io::Result<()> {
    for s in slots.iter() {
        if let Some(c) = &s.child {
            signal(c.id(), Signal::Terminate);
        }
    }
    let deadline = Instant::now() + grace;
    for s in slots.iter_mut() {
        if let Some(mut c) = s.child.take() {
            loop {
                if let Some(st) = c.try_wait()? {
                    s.last = Some(st);
                    break;
                }
                if Instant::now() > deadline {
                    let _ = c.kill();
                    s.last = Some(c.wait()?);
                    break;
                }
                std::thread::sleep(Duration::from_millis(5));
            }
        }
    }
    Ok(())
}

/// Live PIDs per stage (for monitors and tests).
pub fn pids(report: &SupervisorReport) -> BTreeMap<String, Vec<u32>> {
    report
        .stages
        .iter()
        .map(|s| (s.stage.clone(), s.pids.clone()))
        .collect()
}
