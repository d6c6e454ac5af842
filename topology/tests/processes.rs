//! Real processes over real shared memory: the fixture binary `topo-fixture` is both the
//! supervisor (`supervise`) and every stage (`stage <NAME>`).

use pignav_topology::fixtures::{make_logic, FixtureParams};
use pignav_topology::runner::{run_threads, RunOptions, EXIT_TERMINATED};
use pignav_topology::supervisor::nodes_of_run;
use pignav_topology::transport::ipc::FILE_PREFIX;
use pignav_topology::Topology;
use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::mpsc;
use std::sync::Mutex;
use std::time::{Duration, Instant};

/// The /dev/shm checks compare listings, so the process tests run one at a time.
static SERIAL: Mutex<()> = Mutex::new(());

const EXE: &str = env!("CARGO_BIN_EXE_topo-fixture");

fn fixture(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/fixtures")
        .join(name)
}

fn run_id(tag: &str) -> String {
    format!("t{}-{tag}", std::process::id())
}

/// pignav iceoryx2 files in /dev/shm, without the by-design global_mgmt node counter.
fn shm_files() -> Vec<String> {
    let mut v: Vec<String> = std::fs::read_dir("/dev/shm")
        .map(|d| {
            d.filter_map(|e| e.ok())
                .map(|e| e.file_name().to_string_lossy().into_owned())
                .collect()
        })
        .unwrap_or_default();
    v.retain(|n| n.starts_with(FILE_PREFIX) && !n.ends_with(".global_mgmt"));
    v.sort();
    v
}

struct Sup {
    child: Child,
    lines: mpsc::Receiver<String>,
    log: Vec<String>,
}

impl Sup {
    fn start(topology: &Path, run_id: &str, extra: &[&str]) -> Sup {
        let mut child = Command::new(EXE)
            .args(["supervise", "--run-id", run_id, "--topology"])
            .arg(topology)
            .args(extra)
            .stdout(Stdio::piped())
            .spawn()
            .expect("start supervisor");
        let out = child.stdout.take().unwrap();
        let (tx, rx) = mpsc::channel();
        std::thread::spawn(move || {
            for l in BufReader::new(out).lines().map_while(Result::ok) {
                if tx.send(l).is_err() {
                    break;
                }
            }
        });
        Sup {
            child,
            lines: rx,
            log: vec![],
        }
    }
    /// Waits for a line starting with `prefix` (bounded).
    fn wait_line(&mut self, prefix: &str, limit: Duration) -> String {
        let deadline = Instant::now() + limit;
        while Instant::now() < deadline {
            if let Ok(l) = self.lines.recv_timeout(Duration::from_millis(50)) {
                self.log.push(l.clone());
                if l.starts_with(prefix) {
                    return l;
                }
            }
        }
        panic!("no '{prefix}' line within {limit:?}; log: {:?}", self.log);
    }
    /// PIDs of the first `n` SPAWN lines: (stage, pid).
    fn spawns(&mut self, n: usize) -> Vec<(String, u32)> {
        (0..n)
            .map(|_| {
                let l = self.wait_line("SPAWN", Duration::from_secs(10));
                let f: Vec<&str> = l.split_whitespace().collect();
                (f[1].to_string(), f[2].parse().unwrap())
            })
            .collect()
    }
    fn wait_exit(&mut self, limit: Duration) -> i32 {
        let deadline = Instant::now() + limit;
        loop {
            if let Some(st) = self.child.try_wait().unwrap() {
                while let Ok(l) = self.lines.recv_timeout(Duration::from_millis(100)) {
                    self.log.push(l);
                }
                return st.code().unwrap_or(-1);
            }
            if Instant::now() > deadline {
                let _ = self.child.kill();
                panic!("supervisor did not exit within {limit:?}; log: {:?}", self.log);
            }
            std::thread::sleep(Duration::from_millis(20));
        }
    }
}

fn alive(pid: u32) -> bool {
    // a reaped child has no /proc entry; a zombie still has one with state Z
    std::fs::read_to_string(format!("/proc/{pid}/stat"))
        .map(|s| !s.contains(") Z "))
        .unwrap_or(false)
}

fn ppid(pid: u32) -> Option<u32> {
    let s = std::fs::read_to_string(format!("/proc/{pid}/stat")).ok()?;
    s.rsplit_once(')')?.1.split_whitespace().nth(1)?.parse().ok()
}

fn signal(pid: u32, sig: &str) {
    let st = Command::new("kill")
        .args([sig, &pid.to_string()])
        .status()
        .unwrap();
    assert!(st.success(), "kill {sig} {pid}");
}

fn threads_output(topology: &Path, stage: &str, p: &FixtureParams) -> Vec<u8> {
    let topo = Topology::load(topology).unwrap();
    run_threads(&topo, &|s| make_logic(&topo, s, p), &RunOptions::default()).unwrap();
    std::fs::read(p.out_dir.as_ref().unwrap().join(format!("{stage}.txt"))).unwrap()
}

fn read(p: PathBuf) -> Vec<u8> {
    std::fs::read(&p).unwrap_or_else(|e| panic!("{}: {e}", p.display()))
}

#[test]
fn six_process_chain_100k_is_byte_identical_to_threads_with_zero_loss() {
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let dir = tempfile::tempdir().unwrap();
    let topo = fixture("chain6.toml");
    let n = 100_000u64;
    let thr = threads_output(
        &topo,
        "writer",
        &FixtureParams {
            messages: n,
            out_dir: Some(dir.path().join("thr")),
            ..Default::default()
        },
    );
    let proc_dir = dir.path().join("proc");
    let lat_dir = dir.path().join("lat");
    let id = run_id("chain6");
    let t0 = Instant::now();
    let mut sup = Sup::start(
        &topo,
        &id,
        &[
            "--n",
            &n.to_string(),
            "--out-dir",
            proc_dir.to_str().unwrap(),
            "--latency-dir",
            lat_dir.to_str().unwrap(),
        ],
    );
    let kids = sup.spawns(6);
    // every stage is its own live process, a child of the supervisor
    let sup_pid = sup.child.id();
    let mut pids: Vec<u32> = kids.iter().map(|k| k.1).collect();
    for (stage, pid) in &kids {
        assert!(alive(*pid), "{stage} (pid {pid}) is not running");
        assert_eq!(
            ppid(*pid),
            Some(sup_pid),
            "{stage} is not a child of the supervisor"
        );
    }
    pids.dedup();
    assert_eq!(pids.len(), 6);
    assert_eq!(sup.wait_exit(Duration::from_secs(18)), 0, "{:?}", sup.log);
    let secs = t0.elapsed().as_secs_f64();
    let out = read(proc_dir.join("writer.txt"));
    assert!(out == thr, "processes output differs from threads output");
    let nav_lines = out
        .split(|b| *b == b'\n')
        .filter(|l| l.starts_with(b"0 "))
        .count() as u64;
    assert_eq!(nav_lines, n);
    for (stage, _) in &kids {
        let rep = String::from_utf8(read(proc_dir.join(format!("{stage}.report")))).unwrap();
        assert!(rep.starts_with("loss=0 "), "{stage}: {rep}");
    }
    let summary = String::from_utf8(read(lat_dir.join("summary.csv"))).unwrap();
    assert!(summary.starts_with("stage,metric,count,p50,p90,p99,p99.9,max\n"));
    assert!(
        summary.lines().any(|l| l.starts_with("end_to_end,age,")),
        "{summary}"
    );
    eprintln!(
        "chain6 processes: {n} source batches in {secs:.2} s = {:.0} batches/s",
        n as f64 / secs
    );
    eprintln!("{summary}");
    assert_eq!(shm_files(), Vec::<String>::new());
}

/// Applied-correction count the integrator stamps in `kind`, per sink line.
fn check_gate(out: &[u8], d: u64) {
    let mut lines = 0;
    for l in String::from_utf8_lossy(out).lines() {
        let f: Vec<&str> = l.split_whitespace().collect();
        let epoch: u64 = f[2].parse().unwrap();
        let applied: u64 = f[4].parse().unwrap();
        // before epoch e the gate applied the corrections of epochs 0..=e−D
        assert_eq!(applied, (epoch + 1).saturating_sub(d), "line {l}");
        lines += 1;
    }
    assert!(lines > 0);
}

#[test]
fn feedback_loop_is_bit_identical_in_threads_processes_and_under_random_delays() {
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let dir = tempfile::tempdir().unwrap();
    let topo = fixture("loop3.toml");
    let n = 3000u64;
    let p = |sub: &str, jitter_us: u64| FixtureParams {
        messages: n,
        jitter_us,
        out_dir: Some(dir.path().join(sub)),
        ..Default::default()
    };
    let base = threads_output(&topo, "sink", &p("thr", 0));
    check_gate(&base, 2);
    let jittered = threads_output(&topo, "sink", &p("thr-jit", 150));
    assert!(jittered == base, "threads + random delays differ");
    for (tag, jitter) in [("proc", "0"), ("proc-jit", "150")] {
        let out_dir = dir.path().join(tag);
        let mut sup = Sup::start(
            &topo,
            &run_id(tag),
            &[
                "--n",
                &n.to_string(),
                "--jitter-us",
                jitter,
                "--out-dir",
                out_dir.to_str().unwrap(),
            ],
        );
        assert_eq!(sup.wait_exit(Duration::from_secs(15)), 0, "{:?}", sup.log);
        assert!(
            read(out_dir.join("sink.txt")) == base,
            "{tag} differs from threads"
        );
    }
    // the feedback matters: another delay gives another (equally reproducible) output
    let d3 = std::fs::read_to_string(&topo)
        .unwrap()
        .replace("feedback_delay_epochs = 2", "feedback_delay_epochs = 3");
    let t3 = dir.path().join("d3.toml");
    std::fs::write(&t3, d3).unwrap();
    let other = threads_output(&t3, "sink", &p("thr-d3", 0));
    check_gate(&other, 3);
    assert!(other != base);
}

#[test]
fn sigterm_mid_run_shuts_every_stage_down_cleanly() {
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let dir = tempfile::tempdir().unwrap();
    let id = run_id("term");
    let out = dir.path().join("out");
    let mut sup = Sup::start(
        &fixture("chain6.toml"),
        &id,
        &[
            "--n",
            "100000",
            "--rate-hz",
            "500",
            "--out-dir",
            out.to_str().unwrap(),
        ],
    );
    let kids = sup.spawns(6);
    std::thread::sleep(Duration::from_millis(600));
    assert!(
        kids.iter().all(|k| alive(k.1)),
        "a stage ended early: {:?}",
        sup.log
    );
    let t = Instant::now();
    signal(sup.child.id(), "-TERM");
    assert_eq!(
        sup.wait_exit(Duration::from_secs(8)),
        EXIT_TERMINATED,
        "{:?}",
        sup.log
    );
    assert!(
        t.elapsed() < Duration::from_secs(4),
        "shutdown took {:?}",
        t.elapsed()
    );
    for (stage, pid) in &kids {
        assert!(!alive(*pid), "{stage} still running");
    }
    assert_eq!(nodes_of_run(&id), Vec::<String>::new());
    assert_eq!(shm_files(), Vec::<String>::new());
}

#[test]
fn sigkilled_stage_is_restarted_and_the_output_stays_identical() {
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let dir = tempfile::tempdir().unwrap();
    let n = 1500u64;
    let base = fixture("chain6.toml");
    let thr = threads_output(
        &base,
        "writer",
        &FixtureParams {
            messages: n,
            out_dir: Some(dir.path().join("thr")),
            ..Default::default()
        },
    );
    let text = std::fs::read_to_string(&base).unwrap().replace(
        "kind = \"pass\"",
        "kind = \"pass\"\nrestart = { max_restarts = 2, backoff_ms = 50 }",
    );
    let topo = dir.path().join("restart.toml");
    std::fs::write(&topo, text).unwrap();
    let out = dir.path().join("proc");
    let mut sup = Sup::start(
        &topo,
        &run_id("kill"),
        &[
            "--n",
            &n.to_string(),
            "--rate-hz",
            "1500",
            "--out-dir",
            out.to_str().unwrap(),
        ],
    );
    let kids = sup.spawns(6);
    std::thread::sleep(Duration::from_millis(400));
    let victim = kids.iter().find(|k| k.0 == "smoother").unwrap().1;
    signal(victim, "-KILL");
    let respawn = sup.wait_line("SPAWN smoother", Duration::from_secs(5));
    assert!(respawn.ends_with(" 1"), "restart count: {respawn}");
    assert_eq!(sup.wait_exit(Duration::from_secs(15)), 0, "{:?}", sup.log);
    let end = sup.log.iter().find(|l| l.starts_with("END")).unwrap();
    assert!(end.contains("restarts=[0, 0, 0, 0, 1, 0]"), "{end}");
    assert!(
        read(out.join("writer.txt")) == thr,
        "output after a whole-run restart differs"
    );
    assert_eq!(shm_files(), Vec::<String>::new());
}

#[test]
fn run_after_a_killed_run_cleans_stale_resources_and_succeeds() {
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let dir = tempfile::tempdir().unwrap();
    let topo = fixture("chain6.toml");
    let id = run_id("stale");
    let out = dir.path().join("a");
    let mut a = Sup::start(
        &topo,
        &id,
        &[
            "--n",
            "100000",
            "--rate-hz",
            "500",
            "--out-dir",
            out.to_str().unwrap(),
        ],
    );
    let kids = a.spawns(6);
    std::thread::sleep(Duration::from_millis(500));
    signal(a.child.id(), "-KILL");
    for (_, pid) in &kids {
        signal(*pid, "-KILL");
    }
    let _ = a.wait_exit(Duration::from_secs(5));
    let deadline = Instant::now() + Duration::from_secs(3);
    while kids.iter().any(|k| alive(k.1)) && Instant::now() < deadline {
        std::thread::sleep(Duration::from_millis(20));
    }
    assert!(!shm_files().is_empty(), "SIGKILL should leave stale files");
    assert!(!nodes_of_run(&id).is_empty());
    // same run id: the new run opens the very services the dead one left behind
    let out_b = dir.path().join("b");
    let mut b = Sup::start(&topo, &id, &["--n", "2000", "--out-dir", out_b.to_str().unwrap()]);
    assert_eq!(b.wait_exit(Duration::from_secs(15)), 0, "{:?}", b.log);
    let end = b.log.iter().find(|l| l.starts_with("END")).unwrap().clone();
    let stale: usize = end.rsplit_once("stale=").unwrap().1.parse().unwrap();
    assert!(stale >= 6, "{end}");
    let thr = threads_output(
        &topo,
        "writer",
        &FixtureParams {
            messages: 2000,
            out_dir: Some(dir.path().join("thr")),
            ..Default::default()
        },
    );
    assert!(read(out_b.join("writer.txt")) == thr);
    assert_eq!(nodes_of_run(&id), Vec::<String>::new());
    assert_eq!(shm_files(), Vec::<String>::new());
}

#[test]
fn stage_scope_restart_keeps_the_run_going_and_counts_the_loss() {
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("out");
    let topo = fixture("chain3_stage_restart.toml");
    let mut sup = Sup::start(
        &topo,
        &run_id("stage"),
        &[
            "--n",
            "1500",
            "--rate-hz",
            "1000",
            "--out-dir",
            out.to_str().unwrap(),
        ],
    );
    let kids = sup.spawns(3);
    std::thread::sleep(Duration::from_millis(500));
    signal(kids.iter().find(|k| k.0 == "relay").unwrap().1, "-KILL");
    let respawn = sup.wait_line("SPAWN relay", Duration::from_secs(5));
    assert!(respawn.ends_with(" 1"), "{respawn}");
    assert_eq!(sup.wait_exit(Duration::from_secs(10)), 0, "{:?}", sup.log);
    let end = sup.log.iter().find(|l| l.starts_with("END")).unwrap();
    assert!(end.contains("restarts=[0, 1, 0]"), "{end}");
    // only the relay was relaunched: src and sink kept their first pid
    assert_eq!(sup.log.iter().filter(|l| l.starts_with("SPAWN")).count(), 4);
    let sink = String::from_utf8(read(out.join("sink.report"))).unwrap();
    assert!(
        sink.contains("resets: [1]"),
        "the sink must see the relay's numbering restart: {sink}"
    );
    let lines = String::from_utf8(read(out.join("sink.txt"))).unwrap();
    let epochs: Vec<u64> = lines
        .lines()
        .map(|l| l.split_whitespace().nth(2).unwrap().parse().unwrap())
        .collect();
    assert!(
        epochs.len() < 1500,
        "a stage restart loses the messages in flight"
    );
    assert!(epochs.windows(2).all(|w| w[0] < w[1]), "still in order");
    assert_eq!(*epochs.last().unwrap(), 1499, "the run went on to the end");
    assert_eq!(shm_files(), Vec::<String>::new());
}
