//! Fixture driver for the dataflow tests (not part of pignav proper).
//!
//! ```text
//!   topo-fixture stage <NAME> --run-id ID --topology FILE [fixture flags]
//!   topo-fixture supervise --run-id ID --topology FILE [fixture flags]   (stages = this exe)
//!   topo-fixture threads --topology FILE [fixture flags]
//!
//! fixture flags: --n N --rate-hz R --jitter-us U --out-dir DIR --latency-dir DIR --seed S
//!                --per-batch K --timeout-s T
//! ```
//! `supervise` prints `SPAWN <stage> <pid> <restarts>` / `EXIT <stage> <pid> <code>` lines
//! and a final `END <Completed|Terminated|Failed:..> restarts=[..] stale=N` line.

use pignav_topology::fixtures::{make_logic, FixtureParams, FIXTURE_DT_S};
use pignav_topology::latency::{table, write_summary};
use pignav_topology::runner::{
    exit_code, run_stage_process, run_threads, RunOptions, EXIT_FAILED, EXIT_TERMINATED,
};
use pignav_topology::supervisor::{supervise, RunEnd, StageCommand, SupervisorConfig, SupervisorEvent};
use pignav_topology::Topology;
use std::collections::HashMap;
use std::io::Write;
use std::path::PathBuf;
use std::time::Duration;

fn flags(args: &[String]) -> anyhow::Result<HashMap<String, String>> {
    let mut m = HashMap::new();
    let mut it = args.iter();
    while let Some(a) = it.next() {
        let k = a
            .strip_prefix("--")
            .ok_or_else(|| anyhow::anyhow!("unexpected argument '{a}'"))?;
        let v = it
            .next()
            .ok_or_else(|| anyhow::anyhow!("flag --{k} needs a value"))?;
        m.insert(k.to_string(), v.clone());
    }
    Ok(m)
}

fn num<T: std::str::FromStr>(f: &HashMap<String, String>, k: &str, d: T) -> anyhow::Result<T>
where
    T::Err: std::fmt::Display,
{
    match f.get(k) {
        Some(v) => v.parse().map_err(|e| anyhow::anyhow!("flag --{k}: '{v}': {e}")),
        None => Ok(d),
    }
}

fn params(f: &HashMap<String, String>) -> anyhow::Result<FixtureParams> {
    Ok(FixtureParams {
        messages: num(f, "n", 1000)?,
        rate_hz: num(f, "rate-hz", 0.0)?,
        jitter_us: num(f, "jitter-us", 0)?,
        out_dir: f.get("out-dir").map(PathBuf::from),
        seed: num(f, "seed", 7)?,
        samples_per_batch: num(f, "per-batch", 4)?,
    })
}

fn opts(f: &HashMap<String, String>) -> RunOptions {
    RunOptions {
        latency_dir: f.get("latency-dir").map(PathBuf::from),
        ..RunOptions::default()
    }
}

fn topology(f: &HashMap<String, String>) -> anyhow::Result<Topology> {
    match f.get("topology") {
        Some(p) => Topology::load(p.as_ref()),
        None => Ok(Topology::default_pignav()),
    }
}

/// summary.csv + table when latency files were written.
fn summary(topo: &Topology, f: &HashMap<String, String>) -> anyhow::Result<()> {
    if let Some(d) = f.get("latency-dir") {
        let names: Vec<&str> = topo.stages.iter().map(|s| s.name.as_str()).collect();
        let rows = write_summary(d.as_ref(), &names, &topo.sinks()).map_err(anyhow::Error::msg)?;
        let period_us = num(f, "per-batch", 4usize)? as f64 * FIXTURE_DT_S * 1e6;
        print!("{}", table(&rows, period_us));
    }
    Ok(())
}

fn main() {
    let argv: Vec<String> = std::env::args().skip(1).collect();
    let code = match run(&argv) {
        Ok(c) => c,
        Err(e) => {
            eprintln!("topo-fixture pid {}: error: {e:#}", std::process::id());
            EXIT_FAILED
        }
    };
    std::process::exit(code);
}

fn run(argv: &[String]) -> anyhow::Result<i32> {
    match argv.first().map(String::as_str) {
        Some("stage") => {
            let name = argv.get(1).ok_or_else(|| anyhow::anyhow!("stage needs a name"))?;
            let f = flags(&argv[2..])?;
            let topo = topology(&f)?;
            let run_id = f
                .get("run-id")
                .ok_or_else(|| anyhow::anyhow!("--run-id missing"))?;
            let spec = topo
                .stage(name)
                .ok_or_else(|| anyhow::anyhow!("no stage '{name}'"))?;
            let mut logic = make_logic(&topo, spec, &params(&f)?)?;
            let r = run_stage_process(&topo, name, run_id, logic.as_mut(), &opts(&f));
            if let (Ok(rep), Some(d)) = (&r, f.get("out-dir")) {
                let text = format!("loss={} {rep:?}\n", rep.total_loss());
                std::fs::write(PathBuf::from(d).join(format!("{name}.report")), text)?;
            }
            match &r {
                Ok(rep) if rep.total_loss() > 0 => eprintln!("{name}: LOSS {rep:?}"),
                Ok(_) => {}
                Err(e) if e.is_shutdown() => {}
                Err(e) => eprintln!("{name}: error: {e}"),
            }
            Ok(exit_code(&r))
        }
        Some("supervise") => {
            let f = flags(&argv[1..])?;
            let topo = topology(&f)?;
            let run_id = f
                .get("run-id")
                .ok_or_else(|| anyhow::anyhow!("--run-id missing"))?
                .clone();
            let mut cmd = StageCommand::new(std::env::current_exe()?);
            for (k, v) in &f {
                if k != "run-id" {
                    cmd.args.push(format!("--{k}"));
                    cmd.args.push(v.clone());
                }
            }
            let mut cfg = SupervisorConfig::new(&run_id, cmd);
            cfg.timeout = Duration::from_secs(num(&f, "timeout-s", 60)?);
            let (tx, rx) = crossbeam_channel::unbounded();
            cfg.events = Some(tx);
            let printer = std::thread::spawn(move || {
                for e in rx {
                    let line = match e {
                        SupervisorEvent::Spawned { stage, pid, restarts } => {
                            format!("SPAWN {stage} {pid} {restarts}")
                        }
                        SupervisorEvent::Exited { stage, pid, code } => {
                            format!("EXIT {stage} {pid} {code:?}")
                        }
                    };
                    println!("{line}");
                    let _ = std::io::stdout().flush();
                }
            });
            let rep = supervise(&topo, &cfg)?;
            drop(cfg);
            let _ = printer.join();
            if rep.end == RunEnd::Completed {
                summary(&topo, &f)?;
            }
            println!(
                "END {:?} restarts={:?} stale={}",
                rep.end,
                rep.stages.iter().map(|s| s.restarts).collect::<Vec<_>>(),
                rep.stale_nodes_removed
            );
            Ok(match rep.end {
                RunEnd::Completed => 0,
                RunEnd::Terminated => EXIT_TERMINATED,
                RunEnd::Failed(_) => EXIT_FAILED,
            })
        }
        Some("threads") => {
            let f = flags(&argv[1..])?;
            let topo = topology(&f)?;
            let p = params(&f)?;
            let reps = run_threads(&topo, &|s| make_logic(&topo, s, &p), &opts(&f))?;
            for r in reps {
                println!("{r:?}");
            }
            summary(&topo, &f)?;
            Ok(0)
        }
        _ => anyhow::bail!("usage: topo-fixture stage|supervise|threads ..."),
    }
}
