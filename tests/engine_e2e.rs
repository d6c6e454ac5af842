//! Issue 5 acceptance: the `pignav` binary runs the six stages as real processes over
//! real shared memory, with the same bytes out as threads mode and as a paced replay,
//! a latency summary, zero loss, and a clean shutdown on SIGTERM.

mod common;

use common::*;
use std::time::Duration;

const LIMIT: Duration = Duration::from_secs(25);

#[test]
fn six_stage_processes_give_the_bytes_of_threads_mode_and_of_a_paced_replay() {
    let _g = serial();
    let dir = tempfile::tempdir().unwrap();
    let run = simulate(dir.path(), "e2e_scenario.toml", 11);
    let threads = dir.path().join("threads");
    let fast = dir.path().join("processes_max");
    let paced = dir.path().join("processes_speed20");
    run_ok(&run, &threads, "threads", &["--quiet"], LIMIT);
    run_ok(&run, &fast, "processes", &["--quiet"], LIMIT);

    // 80 s of data at 20× wall clock: ~4 s, long enough to see every stage process.
    let p = Proc::spawn(
        run_cmd(&run, &paced, "processes", &["--quiet", "--speed", "20"]),
        dir.path(),
        "paced",
    );
    let stages = wait_for_six_stages(p.pid(), Duration::from_secs(5));
    assert_eq!(
        stages.keys().map(String::as_str).collect::<Vec<_>>(),
        {
            let mut s = STAGES.to_vec();
            s.sort();
            s
        },
        "one child process per stage of the topology"
    );
    let mut by_out = stage_processes_for(&paced);
    by_out.sort();
    let mut pids: Vec<u32> = stages.values().copied().collect();
    pids.sort();
    assert_eq!(by_out, pids, "the stage processes carry this run's --out");
    let run_id = run_id_of(pids[0]).unwrap();
    assert!(pids
        .iter()
        .all(|&p| run_id_of(p).as_deref() == Some(run_id.as_str())));
    let r = p.wait(LIMIT);
    assert!(r.status.success(), "{}", r.stderr);
    assert!(
        r.wall > Duration::from_secs(3),
        "80 s at speed 20 should take ≥ 4 s of wall time, took {:?}",
        r.wall
    );

    assert_same_results(&threads, &fast, "processes vs threads");
    assert_same_results(&threads, &paced, "paced processes vs threads");
}

#[test]
fn results_do_not_depend_on_how_the_imu_stream_is_cut_into_messages() {
    // Whole epochs (40 samples at 400 Hz) against 7-sample messages: the stages see other
    // message boundaries, other watermarks and other merge orders, and must not care.
    let _g = serial();
    let dir = tempfile::tempdir().unwrap();
    let run = simulate(dir.path(), "e2e_scenario.toml", 13);
    let config = dir.path().join("cut.toml");
    std::fs::write(&config, "[engine]\nimu_batch_samples = 7\n").unwrap();
    let whole = dir.path().join("whole");
    let cut = dir.path().join("cut7");
    run_ok(&run, &whole, "threads", &["--quiet"], LIMIT);
    run_ok(
        &run,
        &cut,
        "processes",
        &["--quiet", "--config", config.to_str().unwrap()],
        LIMIT,
    );
    assert_same_results(&whole, &cut, "7-sample IMU messages vs whole epochs");
}

#[test]
fn a_results_only_recording_changes_nothing_but_run_mcap() {
    // `[writer.mcap] raw_inputs = false`: the taps still run, the recording skips them.
    let _g = serial();
    let dir = tempfile::tempdir().unwrap();
    let run = simulate(dir.path(), "e2e_scenario.toml", 14);
    let config = dir.path().join("results-only.toml");
    std::fs::write(&config, "[writer.mcap]\nraw_inputs = false\n").unwrap();
    let (full, lean) = (dir.path().join("full"), dir.path().join("lean"));
    run_ok(&run, &full, "threads", &["--quiet"], LIMIT);
    run_ok(
        &run,
        &lean,
        "threads",
        &["--quiet", "--config", config.to_str().unwrap()],
        LIMIT,
    );
    for f in RESULT_FILES.iter().filter(|f| **f != "run.mcap") {
        let read = |d: &std::path::Path| std::fs::read(d.join(f)).unwrap();
        assert_eq!(read(&full), read(&lean), "{f}");
    }
    let (with, without) = (
        mcap_counts(&full.join("run.mcap")),
        mcap_counts(&lean.join("run.mcap")),
    );
    for raw in ["/imu", "/odometer", "/agm"] {
        assert!(with[raw] > 0, "{raw} in the default recording");
        assert!(!without.contains_key(raw), "{raw} in the results-only recording");
    }
    assert_eq!(with["/forward/fix"], without["/forward/fix"]);
    // Both say which run they record: its run.toml, as read.
    let meta = run_metadata(&lean.join("run.mcap"));
    assert_eq!(
        meta["run.toml"],
        std::fs::read_to_string(run.join("run.toml")).unwrap()
    );
    assert_eq!(meta["smoother"], "full");
    assert_eq!(meta["junction_holds"], "true");
    assert!(
        !meta.contains_key("launcher_period_cut"),
        "run.toml's static period stands"
    );
}

/// Messages per topic of a finished MCAP file (its summary's statistics).
fn mcap_counts(path: &std::path::Path) -> std::collections::BTreeMap<String, u64> {
    let buf = std::fs::read(path).unwrap();
    let summary = mcap::Summary::read(&buf).unwrap().expect("a summary section");
    let stats = summary.stats.expect("a statistics record");
    summary
        .channels
        .iter()
        .map(|(id, ch)| {
            (
                ch.topic.clone(),
                stats.channel_message_counts.get(id).copied().unwrap_or(0),
            )
        })
        .collect()
}

#[test]
fn a_run_writes_the_latency_summary_and_every_stage_reports_zero_loss() {
    let _g = serial();
    let dir = tempfile::tempdir().unwrap();
    let run = simulate(dir.path(), "e2e_scenario.toml", 12);
    let out = dir.path().join("out");
    let r = run_ok(&run, &out, "processes", &[], LIMIT);

    let summary = std::fs::read_to_string(out.join("latency/summary.csv")).unwrap();
    let mut lines = summary.lines();
    assert_eq!(lines.next(), Some("stage,metric,count,p50,p90,p99,p99.9,max"));
    let rows: Vec<Vec<&str>> = lines.map(|l| l.split(',').collect()).collect();
    for st in STAGES {
        // Every stage but the source (ingest) has an upstream hop.
        let hop: &[&str] = if st == "ingest" { &[] } else { &["hop"] };
        for metric in ["service", "age"].iter().chain(hop) {
            let row = rows
                .iter()
                .find(|f| f[0] == st && f[1] == *metric)
                .unwrap_or_else(|| panic!("no {st},{metric} row in\n{summary}"));
            assert_eq!(row.len(), 8);
            let count: u64 = row[2].parse().unwrap();
            assert!(count > 0, "{st},{metric}: no samples");
            let q: Vec<f64> = row[3..].iter().map(|v| v.parse().unwrap()).collect();
            assert!(
                q.windows(2).all(|w| w[0] <= w[1]),
                "{st},{metric}: quantiles not monotone: {q:?}"
            );
        }
    }
    let e2e = rows
        .iter()
        .find(|f| f[0] == "end_to_end" && f[1] == "age")
        .unwrap_or_else(|| panic!("no end_to_end,age row in\n{summary}"));
    let writer_age = rows.iter().find(|f| f[0] == "writer" && f[1] == "age").unwrap();
    assert_eq!(e2e[2..], writer_age[2..], "end-to-end age is the sink's age");
    // The disk thread writes every row message the writer hands it and ages the same
    // ones; each row message is a hop or the end-of-run flush (the raw-input taps are
    // neither: `latency = false`).
    let metric = |m: &str| rows.iter().find(|f| f[0] == "writer" && f[1] == m).unwrap();
    let count = |m: &str| metric(m)[2].parse::<u64>().unwrap();
    assert_eq!(
        count("disk_service"),
        count("hop") + count("final_age"),
        "a disk write per row message"
    );
    assert!(
        count("service") > count("disk_service"),
        "the taps are handled too"
    );
    assert_eq!(
        metric("disk_age")[2],
        writer_age[2],
        "the same messages are aged on disk"
    );
    // 80 s of data at 400 Hz = 32 000 samples; the ingest sends one IMU batch or more per 0.1 s epoch
    let ingest_service: u64 = rows
        .iter()
        .find(|f| f[0] == "ingest" && f[1] == "service")
        .unwrap()[2]
        .parse()
        .unwrap();
    assert!(
        (800..=820).contains(&ingest_service),
        "ingest produced {ingest_service} epochs, expected ~801"
    );
    assert!(
        r.stdout.contains("end_to_end"),
        "the table is printed: {}",
        r.stdout
    );

    let c = counters(&out);
    for st in STAGES {
        assert_eq!(counter(&c, st, "dropped"), 0, "{st} lost messages");
        assert_eq!(counter(&c, st, "gaps"), 0);
        assert_eq!(counter(&c, st, "resets"), 0);
        assert_eq!(counter(&c, st, "lost"), 0);
        assert_eq!(counter(&c, st, "restarts"), 0);
    }
    // run.mcap holds every raw sample: each IMU increment (the first row only opens the
    // first interval), odometer row and AGM passage of the run folder.
    let data_rows = |f: &str| {
        let text = std::fs::read_to_string(run.join(f)).unwrap();
        text.lines()
            .filter(|l| !l.trim().is_empty() && !l.starts_with('#'))
            .count() as u64
            - 1
    };
    let recorded = mcap_counts(&out.join("run.mcap"));
    assert_eq!(recorded["/imu"], data_rows("imu.csv") - 1);
    assert_eq!(recorded["/odometer"], data_rows("odometer.csv"));
    assert_eq!(recorded["/agm"], data_rows("agm.csv"));
    assert!(recorded["/agm"] > 0, "the scenario has AGMs");
    assert!(
        !r.stderr.contains("messages lost") && !r.stderr.contains("recovered"),
        "a clean run logs no loss or recovery: {}",
        r.stderr
    );
}

#[test]
fn sigterm_mid_run_stops_every_stage_and_leaves_no_shared_memory() {
    let _g = serial();
    let dir = tempfile::tempdir().unwrap();
    let run = simulate(dir.path(), "e2e_scenario.toml", 13);
    let out = dir.path().join("out");
    let shm_before = shm_files();
    let p = Proc::spawn(
        run_cmd(&run, &out, "processes", &["--speed", "20"]),
        dir.path(),
        "term",
    );
    let stages = wait_for_six_stages(p.pid(), Duration::from_secs(5));
    let run_id = run_id_of(*stages.values().next().unwrap()).unwrap();
    std::thread::sleep(Duration::from_millis(1000));
    assert!(alive(p.pid()), "the run ended before the signal: {}", p.stderr());
    assert!(
        !pignav_topology::supervisor::nodes_of_run(&run_id).is_empty(),
        "the run's iceoryx2 nodes exist mid-run"
    );
    signal(p.pid(), "-TERM");
    let r = p.wait(Duration::from_secs(10));
    let code = r.status.code();
    assert_eq!(
        code,
        Some(1),
        "terminated run: exit 1 (not a signal death, not a panic): {:?}",
        r.status
    );
    assert!(
        r.stderr.contains("error: run terminated by a signal"),
        "{}",
        r.stderr
    );
    assert!(!r.stderr.contains("panicked"), "{}", r.stderr);
    let pids: Vec<u32> = stages.values().copied().collect();
    assert_eq!(
        wait_gone(&pids, Duration::from_secs(2)),
        Vec::<u32>::new(),
        "stage processes left"
    );
    assert_eq!(stage_processes_for(&out), Vec::<u32>::new());
    assert_eq!(
        pignav_topology::supervisor::nodes_of_run(&run_id),
        Vec::<String>::new(),
        "iceoryx2 nodes of the run left"
    );
    assert_eq!(
        new_files(&shm_before, &shm_files()),
        Vec::<String>::new(),
        "/dev/shm leak"
    );
    assert!(
        !out.join("trajectory.csv").exists(),
        "an interrupted run publishes no result file"
    );
}
