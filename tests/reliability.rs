//! Issue 8: crashes. A stage killed with SIGKILL mid-run is restarted by the supervisor
//! (shipped policy: 3 restarts, scope "run" = deterministic replay) and the outputs are
//! those of an uninterrupted run; a run after a killed one cleans the stale shared memory;
//! a power cut (SIGKILL of the whole tree) leaves run.mcap readable up to its last
//! flushed chunk and never a half-written result CSV.

mod common;

use common::*;
use pignav_core::runfolder::{read_all, FeatureOut, JunctionRow, TallyRow, TrajectoryRow};
use pignav_topology::supervisor::nodes_of_run;
use std::path::Path;
use std::time::{Duration, Instant};

const LIMIT: Duration = Duration::from_secs(25);

/// Kills `victim` with SIGKILL about 0.7 s into an 80 s run paced at 40× (≈ 2 s) and
/// checks the restart and the output.
fn killed_stage_is_restarted_and_output_is_unchanged(victim: &str) {
    let _g = serial();
    let dir = tempfile::tempdir().unwrap();
    let run = simulate(dir.path(), "e2e_scenario.toml", 21);
    let reference = dir.path().join("uninterrupted");
    run_ok(&run, &reference, "threads", &["--quiet"], LIMIT);

    let out = dir.path().join("killed");
    let p = Proc::spawn(
        run_cmd(&run, &out, "processes", &["--speed", "40"]),
        dir.path(),
        "killed",
    );
    let stages = wait_for_six_stages(p.pid(), Duration::from_secs(5));
    std::thread::sleep(Duration::from_millis(700));
    let pid = stages[victim];
    assert!(
        alive(p.pid()) && alive(pid),
        "{victim} ended before the kill: {}",
        p.stderr()
    );
    signal(pid, "-KILL");

    // the supervisor relaunches the whole run: a new process for the victim
    let t0 = Instant::now();
    let new_pid = loop {
        match stage_children(p.pid()).get(victim) {
            Some(&q) if q != pid => break q,
            _ => {}
        }
        assert!(
            t0.elapsed() < Duration::from_secs(5),
            "{victim} was not restarted: {}",
            p.stderr()
        );
        std::thread::sleep(Duration::from_millis(5));
    };
    assert!(alive(new_pid) || !alive(p.pid()));
    let r = p.wait(LIMIT);
    assert!(
        r.status.success(),
        "run after a restart failed: {:?}\n{}",
        r.status,
        r.stderr
    );
    assert!(
        r.stderr.contains("stage died, restarting") && r.stderr.contains(&format!("stage={victim}")),
        "the restart is logged: {}",
        r.stderr
    );
    let c = counters(&out);
    for st in STAGES {
        let want = u64::from(st == victim);
        assert_eq!(counter(&c, st, "restarts"), want, "restarts of {st}");
        assert_eq!(counter(&c, st, "dropped"), 0, "the replay of {st} is lossless");
    }
    assert_same_results(&reference, &out, &format!("after kill -9 of {victim}"));
}

#[test]
fn kill_9_ingest_mid_run_restarts_and_output_is_unchanged() {
    killed_stage_is_restarted_and_output_is_unchanged("ingest");
}
#[test]
fn kill_9_mechanization_mid_run_restarts_and_output_is_unchanged() {
    killed_stage_is_restarted_and_output_is_unchanged("mechanization");
}
#[test]
fn kill_9_detector_mid_run_restarts_and_output_is_unchanged() {
    killed_stage_is_restarted_and_output_is_unchanged("detector");
}
#[test]
fn kill_9_filter_mid_run_restarts_and_output_is_unchanged() {
    killed_stage_is_restarted_and_output_is_unchanged("filter");
}
#[test]
fn kill_9_smoother_mid_run_restarts_and_output_is_unchanged() {
    killed_stage_is_restarted_and_output_is_unchanged("smoother");
}
#[test]
fn kill_9_writer_mid_run_restarts_and_output_is_unchanged() {
    killed_stage_is_restarted_and_output_is_unchanged("writer");
}

/// SIGKILL of `pignav run` and every stage `after` into a run paced at 20×; returns the
/// run id (its iceoryx2 resources are left behind).
fn power_cut(run: &Path, out: &Path, after: Duration) -> String {
    let dir = out.parent().unwrap();
    let p = Proc::spawn(run_cmd(run, out, "processes", &["--speed", "20"]), dir, "cut");
    let stages = wait_for_six_stages(p.pid(), Duration::from_secs(5));
    let run_id = run_id_of(*stages.values().next().unwrap()).unwrap();
    std::thread::sleep(after);
    assert!(alive(p.pid()), "the run ended before the cut: {}", p.stderr());
    // parent first, so nothing is restarted
    signal(p.pid(), "-KILL");
    let tree: Vec<u32> = stages.values().copied().collect();
    for &pid in &tree {
        signal(pid, "-KILL");
    }
    let r = p.wait(Duration::from_secs(5));
    assert_eq!(r.status.code(), None, "killed by a signal");
    assert_eq!(wait_gone(&tree, Duration::from_secs(2)), Vec::<u32>::new());
    run_id
}

#[test]
fn power_cut_leaves_mcap_readable_to_its_last_chunk_and_no_half_written_csv() {
    let _g = serial();
    let dir = tempfile::tempdir().unwrap();
    let run = simulate(dir.path(), "e2e_scenario.toml", 22);
    let out = dir.path().join("cut");
    // 2 s at 20× = 40 s of data: several 10 s MCAP flushes behind, far from the end (80 s)
    let _ = power_cut(&run, &out, Duration::from_millis(2000));

    let buf = std::fs::read(out.join("run.mcap")).unwrap();
    let finished = matches!(mcap::Summary::read(&buf), Ok(Some(_)));
    assert!(!finished, "the recording was cut, it has no summary");
    let opts = mcap::read::Options::IgnoreEndMagic;
    let mut messages = 0u64;
    let mut last_ns = 0u64;
    // Per channel: the raw samples of an epoch go in after its forward row, and the
    // smoothed rows are a lag late, so only each channel's own times are monotone.
    let mut last_of_topic = std::collections::BTreeMap::<String, u64>::new();
    for m in mcap::MessageStream::new_with_options(&buf, opts.into()).unwrap() {
        match m {
            Ok(m) => {
                let last = last_of_topic.entry(m.channel.topic.clone()).or_insert(0);
                assert!(
                    m.log_time >= *last,
                    "log times of {} go back in the recovered part",
                    m.channel.topic
                );
                *last = m.log_time;
                last_ns = last_ns.max(m.log_time);
                messages += 1;
            }
            Err(_) => break,
        }
    }
    assert!(
        last_of_topic.contains_key("/imu"),
        "the raw IMU is in the recovered part"
    );
    assert!(
        messages >= 1,
        "no message readable from the cut run.mcap ({} bytes)",
        buf.len()
    );
    // a chunk closes every 10 s of acquisition time; the first ones start at t = 0
    assert!(
        last_ns >= 5_000_000_000,
        "recovered up to t = {} s only",
        last_ns as f64 / 1e9
    );

    // result CSVs are written as <name>.partial and renamed when complete
    // (a published file must parse to its last row)
    let parses = |name: &str| -> Result<(), String> {
        let p = out.join(name);
        let e = |e: pignav_core::InputError| e.to_string();
        match name {
            "trajectory.csv" | "smoothed.csv" => read_all::<TrajectoryRow>(&p).map(drop).map_err(e),
            "junctions.csv" => read_all::<JunctionRow>(&p).map(drop).map_err(e),
            "features.csv" => read_all::<FeatureOut>(&p).map(drop).map_err(e),
            _ => read_all::<TallyRow>(&p).map(drop).map_err(e),
        }
    };
    for name in [
        "trajectory.csv",
        "smoothed.csv",
        "junctions.csv",
        "features.csv",
        "tally.csv",
    ] {
        if out.join(name).exists() {
            assert_eq!(parses(name), Ok(()), "{name} is published but not complete");
        }
    }
    assert!(
        !out.join("trajectory.csv").exists(),
        "trajectory.csv of an unfinished run must not be published"
    );
    // the rows went to the partial file (still in its write buffer, so maybe empty)
    let partial = std::fs::read_to_string(out.join("trajectory.csv.partial")).unwrap();
    assert!(
        partial.is_empty() || partial.starts_with("t,distance,"),
        "{partial:.200}"
    );
}

#[test]
fn run_after_a_killed_run_cleans_its_stale_shared_memory_and_succeeds() {
    let _g = serial();
    let dir = tempfile::tempdir().unwrap();
    let run = simulate(dir.path(), "e2e_scenario.toml", 23);
    let shm_before = shm_files();
    let run_id = power_cut(&run, &dir.path().join("cut"), Duration::from_millis(800));
    assert!(
        !nodes_of_run(&run_id).is_empty(),
        "SIGKILL leaves the run's dead nodes"
    );
    assert!(
        !new_files(&shm_before, &shm_files()).is_empty(),
        "SIGKILL leaves files in /dev/shm"
    );

    let out = dir.path().join("after");
    run_ok(&run, &out, "processes", &["--quiet"], LIMIT);
    assert_eq!(
        nodes_of_run(&run_id),
        Vec::<String>::new(),
        "stale nodes of the killed run"
    );
    assert_eq!(
        new_files(&shm_before, &shm_files()),
        Vec::<String>::new(),
        "stale /dev/shm files"
    );
    let reference = dir.path().join("threads");
    run_ok(&run, &reference, "threads", &["--quiet"], LIMIT);
    assert_same_results(&reference, &out, "run after a killed run");
}
