//! Helpers of the `pignav` binary tests: simulated run folders, child processes with a
//! hard timeout, the process tree of a `pignav run` from /proc, and pignav's files in
//! /dev/shm.
#![allow(dead_code)]

use std::collections::BTreeMap;
use std::fs::File;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::sync::Mutex;
use std::time::{Duration, Instant};

pub const PIGNAV: &str = env!("CARGO_BIN_EXE_pignav");

/// The six stages of the shipped topology.
pub const STAGES: [&str; 6] = [
    "ingest",
    "mechanization",
    "detector",
    "filter",
    "smoother",
    "writer",
];

/// Result files of a completed run (FORMATS.md), compared byte for byte.
pub const RESULT_FILES: [&str; 7] = [
    "trajectory.csv",
    "smoothed.csv",
    "junctions.csv",
    "features.csv",
    "tally.csv",
    "centreline.geojson",
    "run.mcap",
];

/// Processes-mode tests compare /dev/shm listings, which are machine-wide: one at a time.
pub static SERIAL: Mutex<()> = Mutex::new(());

pub fn serial() -> std::sync::MutexGuard<'static, ()> {
    SERIAL.lock().unwrap_or_else(|e| e.into_inner())
}

/// 80 s of acquisition (30 s launcher, 40 s of motion, 10 s receiver) with 2 AGMs.
pub fn corpus(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/corpus")
        .join(name)
}

/// Simulates `scenario` (a file of tests/corpus) with `seed` into `dir/run`.
pub fn simulate(dir: &Path, scenario: &str, seed: u64) -> PathBuf {
    let run = dir.join("run");
    let mut cmd = Command::new(PIGNAV);
    cmd.arg("--quiet")
        .arg("simulate")
        .arg("--scenario")
        .arg(corpus(scenario))
        .arg("--out")
        .arg(&run)
        .args(["--seed", &seed.to_string()]);
    let r = run_to_end(cmd, dir, "simulate", Duration::from_secs(20));
    assert!(r.status.success(), "simulate failed: {}", r.stderr);
    run
}

/// What a finished child left.
#[derive(Debug)]
pub struct Finished {
    pub status: ExitStatus,
    pub stdout: String,
    pub stderr: String,
    pub wall: Duration,
}

/// A child whose stdout/stderr go to files (no pipe can fill and block it).
pub struct Proc {
    pub child: Child,
    out: PathBuf,
    err: PathBuf,
    started: Instant,
}

impl Proc {
    pub fn spawn(mut cmd: Command, dir: &Path, tag: &str) -> Proc {
        let out = dir.join(format!("{tag}.stdout"));
        let err = dir.join(format!("{tag}.stderr"));
        cmd.stdout(Stdio::from(File::create(&out).unwrap()))
            .stderr(Stdio::from(File::create(&err).unwrap()))
            .stdin(Stdio::null());
        let child = cmd.spawn().unwrap_or_else(|e| panic!("{PIGNAV}: {e}"));
        Proc {
            child,
            out,
            err,
            started: Instant::now(),
        }
    }
    pub fn pid(&self) -> u32 {
        self.child.id()
    }
    pub fn stderr(&self) -> String {
        std::fs::read_to_string(&self.err).unwrap_or_default()
    }
    /// Waits for the exit; past `limit` the child is killed and the test fails (a hang).
    pub fn wait(mut self, limit: Duration) -> Finished {
        loop {
            if let Some(status) = self.child.try_wait().unwrap() {
                return Finished {
                    status,
                    stdout: std::fs::read_to_string(&self.out).unwrap_or_default(),
                    stderr: std::fs::read_to_string(&self.err).unwrap_or_default(),
                    wall: self.started.elapsed(),
                };
            }
            if self.started.elapsed() > limit {
                let tree = descendants(self.pid());
                let _ = self.child.kill();
                let _ = self.child.wait();
                for p in tree {
                    signal(p, "-KILL");
                }
                panic!(
                    "hang: still running after {limit:?}; stderr: {}",
                    std::fs::read_to_string(&self.err).unwrap_or_default()
                );
            }
            std::thread::sleep(Duration::from_millis(10));
        }
    }
}

pub fn run_to_end(cmd: Command, dir: &Path, tag: &str, limit: Duration) -> Finished {
    Proc::spawn(cmd, dir, tag).wait(limit)
}

/// `pignav --quiet run --input RUN --out OUT --mode MODE [extra…]`.
pub fn run_cmd(input: &Path, out: &Path, mode: &str, extra: &[&str]) -> Command {
    let mut c = Command::new(PIGNAV);
    // plain log lines (tracing-subscriber colours them even into a file)
    c.env("NO_COLOR", "1")
        .arg("run")
        .arg("--input")
        .arg(input)
        .arg("--out")
        .arg(out)
        .args(["--mode", mode])
        .args(extra);
    c
}

/// Runs to completion and asserts success.
pub fn run_ok(input: &Path, out: &Path, mode: &str, extra: &[&str], limit: Duration) -> Finished {
    let dir = out.parent().unwrap();
    let tag = out.file_name().unwrap().to_string_lossy().into_owned();
    let r = run_to_end(run_cmd(input, out, mode, extra), dir, &tag, limit);
    assert!(
        r.status.success(),
        "pignav run {mode} failed: {:?}\n{}",
        r.status,
        r.stderr
    );
    r
}

/// The result files of a finished run, by name.
pub fn results(out: &Path) -> BTreeMap<&'static str, Vec<u8>> {
    RESULT_FILES
        .iter()
        .map(|n| {
            let p = out.join(n);
            (
                *n,
                std::fs::read(&p).unwrap_or_else(|e| panic!("{}: {e}", p.display())),
            )
        })
        .collect()
}

/// Asserts two result folders are byte-identical, naming the first differing file.
pub fn assert_same_results(a: &Path, b: &Path, what: &str) {
    let (ra, rb) = (results(a), results(b));
    for n in RESULT_FILES {
        if ra[n] != rb[n] {
            let at = ra[n].iter().zip(&rb[n]).position(|(x, y)| x != y).unwrap_or(0);
            let line = ra[n][..at].iter().filter(|c| **c == b'\n').count() + 1;
            let show = |v: &[u8]| {
                String::from_utf8_lossy(&v[at.saturating_sub(80)..(at + 80).min(v.len())]).into_owned()
            };
            panic!(
                "{what}: {n} differs ({} vs {} bytes), first at byte {at} (line {line}):\n{}\nvs\n{}",
                ra[n].len(),
                rb[n].len(),
                show(&ra[n]),
                show(&rb[n])
            );
        }
    }
    assert!(
        ra["trajectory.csv"].len() > 10_000,
        "trajectory too short to mean anything"
    );
}

/// `OUT/latency/counters.csv` as (stage, counter) → value.
pub fn counters(out: &Path) -> BTreeMap<(String, String), u64> {
    let p = out.join("latency/counters.csv");
    let text = std::fs::read_to_string(&p).unwrap_or_else(|e| panic!("{}: {e}", p.display()));
    let mut lines = text.lines();
    assert_eq!(lines.next(), Some("stage,counter,value"));
    lines
        .map(|l| {
            let f: Vec<&str> = l.split(',').collect();
            assert_eq!(f.len(), 3, "{l}");
            ((f[0].to_string(), f[1].to_string()), f[2].parse().unwrap())
        })
        .collect()
}

pub fn counter(c: &BTreeMap<(String, String), u64>, stage: &str, name: &str) -> u64 {
    *c.get(&(stage.to_string(), name.to_string()))
        .unwrap_or_else(|| panic!("no counter {stage}.{name} in {c:?}"))
}

// ---- /proc -------------------------------------------------------------------------

fn stat_fields(pid: u32) -> Option<(char, u32)> {
    let s = std::fs::read_to_string(format!("/proc/{pid}/stat")).ok()?;
    let rest = s.rsplit_once(')')?.1;
    let mut f = rest.split_whitespace();
    let state = f.next()?.chars().next()?;
    let ppid = f.next()?.parse().ok()?;
    Some((state, ppid))
}

/// Running (not zombie, not reaped).
pub fn alive(pid: u32) -> bool {
    stat_fields(pid).is_some_and(|(st, _)| st != 'Z' && st != 'X')
}

pub fn cmdline(pid: u32) -> Vec<String> {
    std::fs::read(format!("/proc/{pid}/cmdline"))
        .map(|b| {
            b.split(|c| *c == 0)
                .filter(|s| !s.is_empty())
                .map(|s| String::from_utf8_lossy(s).into_owned())
                .collect()
        })
        .unwrap_or_default()
}

fn all_pids() -> Vec<u32> {
    std::fs::read_dir("/proc")
        .map(|d| {
            d.filter_map(|e| e.ok()?.file_name().to_str()?.parse().ok())
                .collect()
        })
        .unwrap_or_default()
}

/// Live children of `parent`.
pub fn children(parent: u32) -> Vec<u32> {
    all_pids()
        .into_iter()
        .filter(|&p| stat_fields(p).is_some_and(|(st, pp)| pp == parent && st != 'Z'))
        .collect()
}

pub fn descendants(root: u32) -> Vec<u32> {
    let mut v = children(root);
    let mut i = 0;
    while i < v.len() {
        let more = children(v[i]);
        v.extend(more);
        i += 1;
    }
    v
}

/// Live stage processes of `pignav run` process `parent`: stage name → pid.
pub fn stage_children(parent: u32) -> BTreeMap<String, u32> {
    children(parent)
        .into_iter()
        .filter_map(|p| {
            let c = cmdline(p);
            let k = c.iter().position(|a| a == "stage")?;
            Some((c.get(k + 1)?.clone(), p))
        })
        .collect()
}

/// Every live process whose command line is `pignav stage …` with `out` as its --out.
pub fn stage_processes_for(out: &Path) -> Vec<u32> {
    let out = out.display().to_string();
    all_pids()
        .into_iter()
        .filter(|&p| {
            let c = cmdline(p);
            alive(p) && c.iter().any(|a| a == "stage") && c.windows(2).any(|w| w[0] == "--out" && w[1] == out)
        })
        .collect()
}

/// The `--run-id` a stage process was started with.
pub fn run_id_of(pid: u32) -> Option<String> {
    let c = cmdline(pid);
    c.windows(2).find(|w| w[0] == "--run-id").map(|w| w[1].clone())
}

/// Polls until all six stages run as children of `parent`; returns them (fails after `limit`).
pub fn wait_for_six_stages(parent: u32, limit: Duration) -> BTreeMap<String, u32> {
    let t0 = Instant::now();
    loop {
        let s = stage_children(parent);
        if s.len() == STAGES.len() {
            return s;
        }
        assert!(
            t0.elapsed() < limit,
            "only {:?} of the six stages appeared within {limit:?}",
            s.keys().collect::<Vec<_>>()
        );
        std::thread::sleep(Duration::from_millis(10));
    }
}

pub fn signal(pid: u32, sig: &str) {
    let _ = Command::new("kill")
        .args([sig, &pid.to_string()])
        .stderr(Stdio::null())
        .status();
}

// ---- shared memory -----------------------------------------------------------------

/// pignav's iceoryx2 files in /dev/shm, without the by-design global_mgmt node counter.
pub fn shm_files() -> Vec<String> {
    let mut v: Vec<String> = std::fs::read_dir("/dev/shm")
        .map(|d| {
            d.filter_map(|e| e.ok())
                .map(|e| e.file_name().to_string_lossy().into_owned())
                .collect()
        })
        .unwrap_or_default();
    v.retain(|n| n.starts_with(pignav_topology::transport::ipc::FILE_PREFIX) && !n.ends_with(".global_mgmt"));
    v.sort();
    v
}

/// Files in `after` that were not in `before`.
pub fn new_files(before: &[String], after: &[String]) -> Vec<String> {
    after.iter().filter(|f| !before.contains(f)).cloned().collect()
}

/// Waits (bounded) until every pid is gone.
pub fn wait_gone(pids: &[u32], limit: Duration) -> Vec<u32> {
    let t0 = Instant::now();
    loop {
        let left: Vec<u32> = pids.iter().copied().filter(|&p| alive(p)).collect();
        if left.is_empty() || t0.elapsed() > limit {
            return left;
        }
        std::thread::sleep(Duration::from_millis(10));
    }
}

/// The `pignav.run` metadata record of a run.mcap.
pub fn run_metadata(mcap_path: &Path) -> BTreeMap<String, String> {
    let buf = std::fs::read(mcap_path).unwrap();
    let summary = mcap::Summary::read(&buf).unwrap().unwrap();
    let index = summary
        .metadata_indexes
        .iter()
        .find(|m| m.name == "pignav.run")
        .expect("run metadata");
    mcap::read::metadata(&buf, index).unwrap().metadata
}

/// `pignav score`'s horizontal `stat` of solution `sol` (score.json).
pub fn scored_horizontal(out: &Path, truth: &Path, sol: &str, stat: &str) -> f64 {
    let score = std::process::Command::new(PIGNAV)
        .args(["--quiet", "score", "--out"])
        .arg(out)
        .arg("--truth")
        .arg(truth)
        .output()
        .unwrap();
    assert!(
        score.status.success(),
        "{}",
        String::from_utf8_lossy(&score.stderr)
    );
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("score.json")).unwrap()).unwrap();
    json[sol]["horizontal"][stat].as_f64().unwrap()
}
