//! `pignav run`, `pignav stage` and `pignav demo`: build the stage context and hand the
//! declared topology to the engine, as threads or as one process per stage.

use crate::config::PignavConfig;
use crate::operator::{OperatorOptions, StatusLine};
use crate::stages::{make_logic, StageContext};
use crate::{Mode, SmootherMode, Speed};
use anyhow::{Context, Result};
use pignav_core::runfolder::{names, RunFolder};
use pignav_topology::latency::{table, write_summary};
use pignav_topology::runner::{exit_code, run_stage_process, run_threads, RunOptions};
use pignav_topology::stage::StageError;
use pignav_topology::supervisor::{supervise, RunEnd, StageCommand, SupervisorConfig};
use pignav_topology::Topology;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

/// Flags shared by `run` and `stage` (a stage process gets the same ones).
#[derive(clap::Args, Debug, Clone)]
pub struct PipelineArgs {
    /// Run folder (FORMATS.md).
    #[arg(long)]
    pub input: PathBuf,
    /// Result folder.
    #[arg(long)]
    pub out: PathBuf,
    /// Stage tunings (pignav.toml).
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Topology file; default: the one shipped with the binary.
    #[arg(long)]
    pub topology: Option<PathBuf>,
    /// Replay pace: max, realtime or a factor of wall-clock time.
    #[arg(long, default_value = "max")]
    pub speed: Speed,
    #[arg(long, value_enum, default_value_t = SmootherMode::Full)]
    pub smoother: SmootherMode,
    /// Ablation: no junction-based azimuth/pitch holds.
    #[arg(long)]
    pub no_junctions: bool,
    /// Live ingest: bind this UDP address and take the sensor stream from its frames
    /// (until the end-of-run frame); --input still gives run.toml, agm and features.
    #[arg(long)]
    pub udp: Option<std::net::SocketAddr>,
    /// Serve the run's channels (those of run.mcap) as a Foxglove WebSocket on this
    /// loopback address while the run lasts; needs a build with `--features live`.
    #[arg(long, value_name = "ADDR", num_args = 0..=1,
          default_missing_value = crate::operator::LIVE_DEFAULT)]
    pub live: Option<std::net::SocketAddr>,
    /// Draw progress bars on stderr (`pignav run` sets it for its stage processes when
    /// its stderr is a terminal and not --quiet).
    #[arg(long, hide = true)]
    pub progress: bool,
}

#[derive(clap::Args, Debug)]
pub struct RunArgs {
    #[command(flatten)]
    pub pipeline: PipelineArgs,
    #[arg(long, value_enum, default_value_t = Mode::Processes)]
    pub mode: Mode,
}

#[derive(clap::Args, Debug)]
pub struct StageArgs {
    /// Stage name in the topology.
    pub name: String,
    #[arg(long)]
    pub run_id: String,
    #[command(flatten)]
    pub pipeline: PipelineArgs,
}

fn topology(args: &PipelineArgs) -> Result<Topology> {
    match &args.topology {
        Some(p) => Topology::load(p),
        None => Ok(Topology::default_pignav()),
    }
}

/// The feedback delay the mechanization's correction input declares.
fn feedback_delay(topo: &Topology) -> u64 {
    topo.stages
        .iter()
        .flat_map(|s| s.inputs.iter())
        .find_map(|i| i.feedback_delay_epochs)
        .unwrap_or(0)
}

/// The smallest feedback delay that cannot deadlock: the mechanization at epoch E waits
/// for the filter's correction of E − D, the filter handles an epoch once the detector
/// has classified `hold_margin_s` past it (the detector may lag the mechanization by up
/// to `max_latency_s`) and the odometer has passed `standstill_lookahead_s` past it (the
/// ingest sends an epoch's odometer with the epoch); so D ≥ 1 + max(hold_margin_s +
/// max_latency_s, standstill_lookahead_s) / epoch_s.
fn min_feedback_delay(config: &PignavConfig) -> u64 {
    let lag_s = (config.filter.hold_margin_s + config.detector.max_latency_s)
        .max(config.filter.standstill_lookahead_s);
    1 + (lag_s / config.engine.epoch_s - 1e-9).ceil().max(0.0) as u64
}

fn context(args: &PipelineArgs, topo: &Topology) -> Result<StageContext> {
    let mut run = RunFolder::open(&args.input)?;
    run.check_headers(args.udp.is_none())?;
    // Every stage process opens the folder and cuts the period alike. Live, the sensor
    // stream is not there yet to check: run.toml and the wheels are taken at their word.
    let early_launch = match args.udp {
        Some(_) => None,
        None => {
            run.check_odometer_direction()?;
            run.early_launch()?
        }
    };
    if let Some(e) = &early_launch {
        run.config.start.static_s = e.static_s;
    }
    let mut config = PignavConfig::load(args.config.as_deref())?;
    let (delay, needed) = (feedback_delay(topo), min_feedback_delay(&config));
    if delay < needed {
        anyhow::bail!(
            "topology: feedback_delay_epochs = {delay} is less than the {needed} epochs the filter may lag the \
             mechanization (1 + max([filter] hold_margin_s {} + [detector] max_latency_s {}, [filter] \
             standstill_lookahead_s {}) / [engine] epoch_s {}): the feedback loop would deadlock",
            config.filter.hold_margin_s,
            config.detector.max_latency_s,
            config.filter.standstill_lookahead_s,
            config.engine.epoch_s
        );
    }
    let paced_or_live = args.udp.is_some() || args.speed != Speed::Max;
    config.operator = OperatorOptions::new(args.progress, paced_or_live, args.live);
    Ok(StageContext {
        run,
        out: args.out.clone(),
        config,
        speed: match args.speed {
            Speed::Max => None,
            Speed::Factor(f) => Some(f),
        },
        smoother: args.smoother,
        junctions: !args.no_junctions,
        delay_epochs: delay,
        udp: args.udp,
        early_launch,
    })
}

fn stage_args(args: &PipelineArgs) -> Vec<String> {
    let mut v = vec![
        "--input".to_owned(),
        args.input.display().to_string(),
        "--out".to_owned(),
        args.out.display().to_string(),
        "--speed".to_owned(),
        match args.speed {
            Speed::Max => "max".to_owned(),
            Speed::Factor(f) => f.to_string(),
        },
        "--smoother".to_owned(),
        args.smoother.as_str().to_owned(),
    ];
    if let Some(c) = &args.config {
        v.extend(["--config".to_owned(), c.display().to_string()]);
    }
    if let Some(t) = &args.topology {
        v.extend(["--topology".to_owned(), t.display().to_string()]);
    }
    if args.no_junctions {
        v.push("--no-junctions".to_owned());
    }
    if let Some(a) = &args.udp {
        v.extend(["--udp".to_owned(), a.to_string()]);
    }
    if let Some(a) = &args.live {
        v.extend(["--live".to_owned(), a.to_string()]);
    }
    if args.progress {
        v.push("--progress".to_owned());
    }
    v
}

/// A run id unique on this machine, so concurrent runs never share shared memory.
fn run_id() -> String {
    let nanos = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.subsec_nanos())
        .unwrap_or(0);
    format!("r{}x{nanos:x}", std::process::id())
}

pub fn run(args: &RunArgs, quiet: bool) -> Result<()> {
    let mut pipeline = args.pipeline.clone();
    pipeline.progress |= crate::operator::terminal_wanted(quiet);
    let p = &pipeline;
    crate::operator::check_live(p.live)?;
    let topo = topology(p)?;
    let ctx = context(p, &topo)?;
    // Once here, not in every stage process that opens the folder too.
    for key in &ctx.run.unknown_keys {
        tracing::warn!("{key}");
    }
    if let Some(e) = &ctx.early_launch {
        tracing::warn!("{}: {e}", ctx.run.path(names::RUN_TOML).display());
    }
    for w in &ctx.run.reversed_wheels {
        tracing::warn!(
            "{}: field 'd{}': the wheel counts backwards while the others count forwards (a reversed \
             encoder or sign): read with its sign turned",
            ctx.run.path(names::ODOMETER).display(),
            w + 1
        );
    }
    // Before any stage starts: stage threads and processes inherit the CPU set.
    pin_to_cpus(&ctx.config.engine.cpus).context("pignav.toml: field 'engine.cpus'")?;
    std::fs::create_dir_all(&p.out).with_context(|| format!("{}: cannot create", p.out.display()))?;
    let latency_dir = p.out.join(names::LATENCY_DIR);
    std::fs::create_dir_all(&latency_dir)?;
    let opts = RunOptions {
        latency_dir: Some(latency_dir.clone()),
        idle_tick: ctx.config.engine.idle_tick(ctx.paced_or_live()),
        ..RunOptions::default()
    };
    if let (Some(addr), false) = (p.live, quiet) {
        eprintln!(
            "live view: Foxglove WebSocket on ws://{addr} while the run lasts \
             (Foxglove: Open connection → Foxglove WebSocket)"
        );
    }
    let (events_tx, events_rx) = crossbeam_channel::unbounded();
    let status = ctx.config.operator.status.then(|| {
        let events = (args.mode == Mode::Processes).then_some(events_rx);
        StatusLine::start(&latency_dir, p.udp.is_some(), events)
    });
    let started = Instant::now();
    match args.mode {
        Mode::Threads => {
            run_threads(&topo, &|spec| make_logic(spec, &ctx), &opts).map_err(|e| anyhow::anyhow!("{e}"))?;
        }
        Mode::Processes => {
            let mut cmd = StageCommand::new(std::env::current_exe()?);
            cmd.args.extend(stage_args(p));
            if quiet {
                // The stages log on their own stderr: --quiet must reach them too.
                cmd.args.push("--quiet".to_owned());
            }
            let mut cfg = SupervisorConfig::new(&run_id(), cmd);
            cfg.timeout = Duration::from_secs(24 * 3600);
            if status.is_some() {
                cfg.events = Some(events_tx);
            }
            let rep = supervise(&topo, &cfg)?;
            match rep.end {
                RunEnd::Completed => {}
                RunEnd::Terminated => anyhow::bail!("run terminated by a signal"),
                RunEnd::Failed(why) => anyhow::bail!("{why}"),
            }
        }
    }
    let wall = started.elapsed();
    drop(status);
    let names: Vec<&str> = topo.stages.iter().map(|s| s.name.as_str()).collect();
    let rows = write_summary(&latency_dir, &names, &topo.sinks()).map_err(anyhow::Error::msg)?;
    let imu_period_us = ctx.config.engine.epoch_s * 1e6;
    let latency_table = table(&rows, imu_period_us);
    if !quiet {
        crate::say(format_args!(
            "{} → {} in {:.2} s ({:?} mode)",
            p.input.display(),
            p.out.display(),
            wall.as_secs_f64(),
            args.mode
        ))?;
        crate::say(latency_table.trim_end())?;
        crate::say(loss_line(&latency_dir.join("counters.csv")))?;
        if p.udp.is_some() {
            let ingest = topo
                .stages
                .iter()
                .find(|s| s.kind == "ingest")
                .map(|s| s.name.as_str());
            if let Some(line) = ingest.and_then(|i| crate::stages::live::summary_line(&latency_dir, i)) {
                crate::say(line)?;
            }
        }
    }
    Ok(())
}

/// The CPUs the calling thread may run on.
fn allowed_cpus() -> Result<Vec<usize>> {
    use nix::sched::{sched_getaffinity, CpuSet};
    let allowed =
        sched_getaffinity(nix::unistd::Pid::from_raw(0)).context("cannot read this process's CPU set")?;
    Ok((0..CpuSet::count())
        .filter(|&c| allowed.is_set(c).unwrap_or(false))
        .collect())
}

/// Restricts the calling thread, and every thread and process it starts later, to `cpus`
/// (nothing when empty). A CPU this process may not use is an error naming it.
pub fn pin_to_cpus(cpus: &[usize]) -> Result<()> {
    use nix::sched::{sched_setaffinity, CpuSet};
    use nix::unistd::Pid;
    if cpus.is_empty() {
        return Ok(());
    }
    let usable = allowed_cpus()?;
    let mut set = CpuSet::new();
    for &c in cpus {
        if !usable.contains(&c) {
            anyhow::bail!("CPU {c} is not available to this process (it may use {usable:?})");
        }
        set.set(c).with_context(|| format!("CPU {c}"))?;
    }
    sched_setaffinity(Pid::from_raw(0), &set).with_context(|| format!("cannot run on CPUs {cpus:?}"))?;
    Ok(())
}

/// One stage as its own process (launched by the supervisor of `pignav run`).
pub fn stage(args: &StageArgs) -> i32 {
    pignav_core::runfolder::mute_ignored_column_warnings();
    let go = || -> Result<i32> {
        let topo = topology(&args.pipeline)?;
        let ctx = context(&args.pipeline, &topo)?;
        let spec = topo
            .stage(&args.name)
            .ok_or_else(|| anyhow::anyhow!("topology: no stage '{}'", args.name))?;
        let mut logic = make_logic(spec, &ctx)?;
        let opts = RunOptions {
            latency_dir: Some(args.pipeline.out.join(names::LATENCY_DIR)),
            idle_tick: ctx.config.engine.idle_tick(ctx.paced_or_live()),
            ..RunOptions::default()
        };
        let r = run_stage_process(&topo, &args.name, &args.run_id, logic.as_mut(), &opts);
        match &r {
            Err(e) if e.is_shutdown() => {}
            // These name the stage themselves.
            Err(e @ (StageError::Logic { .. } | StageError::Contract { .. })) => eprintln!("error: {e}"),
            Err(e) => eprintln!("error: stage '{}': {e}", args.name),
            Ok(_) => {}
        }
        Ok(exit_code(&r))
    };
    match go() {
        Ok(code) => code,
        Err(e) => {
            eprintln!("error: stage '{}': {e:#}", args.name);
            1
        }
    }
}

pub fn demo(scenario: &str, seed: u64, keep: Option<&Path>, quiet: bool) -> Result<()> {
    let tmp = tempfile::tempdir()?;
    let base = keep.unwrap_or(tmp.path()).to_path_buf();
    let run_dir = base.join("run");
    let out_dir = base.join("out");
    let sc = pignav_sim::load_scenario(scenario)?;
    let summary = pignav_sim::simulate(&sc, seed, &run_dir)?;
    if !quiet {
        crate::say(format_args!("simulated {scenario} (seed {seed}): {summary}"))?;
    }
    let args = RunArgs {
        pipeline: PipelineArgs {
            input: run_dir.clone(),
            out: out_dir.clone(),
            config: None,
            topology: None,
            speed: Speed::Max,
            smoother: SmootherMode::Full,
            no_junctions: false,
            udp: None,
            live: None,
            progress: false,
        },
        mode: Mode::Processes,
    };
    run(&args, quiet)?;
    let score = pignav_score::score(&out_dir, &run_dir)?;
    score.write_json(&out_dir.join(names::SCORE))?;
    if !quiet {
        crate::say(score)?;
        if keep.is_some() {
            crate::say(format_args!(
                "run folder {}, results {}",
                run_dir.display(),
                out_dir.display()
            ))?;
        }
    }
    Ok(())
}

/// One line over every stage's loss and restart counters (`OUT/latency/counters.csv`).
fn loss_line(counters: &Path) -> String {
    let text = std::fs::read_to_string(counters).unwrap_or_default();
    let mut sums = [0u64; 3];
    for line in text.lines().skip(1) {
        let f: Vec<&str> = line.split(',').collect();
        let (Some(name), Some(v)) = (f.get(1), f.get(2).and_then(|v| v.parse::<u64>().ok())) else {
            continue;
        };
        match *name {
            "dropped" | "lost" => sums[0] += v,
            "gaps" => sums[1] += v,
            "restarts" => sums[2] += v,
            _ => {}
        }
    }
    format!(
        "messages dropped or lost: {}, sequence gaps: {}, stage restarts: {} ({})",
        sums[0],
        sums[1],
        sums[2],
        counters.display()
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    fn my_cpus() -> Vec<usize> {
        allowed_cpus().unwrap()
    }

    #[test]
    fn pinning_restricts_the_thread_and_what_it_starts_to_the_cpus_asked() {
        // On a thread of its own: the test harness's other threads keep their CPUs.
        std::thread::spawn(|| {
            let all = my_cpus();
            let last = *all.last().unwrap();
            pin_to_cpus(&[last]).unwrap();
            assert_eq!(my_cpus(), vec![last]);
            let child = std::thread::spawn(my_cpus).join().unwrap();
            assert_eq!(child, vec![last], "a thread started later inherits the set");
            pin_to_cpus(&[]).unwrap();
            assert_eq!(my_cpus(), vec![last], "empty leaves the set alone");
        })
        .join()
        .unwrap();
    }

    #[test]
    fn a_cpu_this_process_may_not_use_is_an_error_naming_it() {
        std::thread::spawn(|| {
            let before = my_cpus();
            let e = pin_to_cpus(&[1000]).unwrap_err().to_string();
            assert!(e.starts_with("CPU 1000 is not available to this process"), "{e}");
            assert_eq!(my_cpus(), before, "nothing changed");
        })
        .join()
        .unwrap();
    }
}
