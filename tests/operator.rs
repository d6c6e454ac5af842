//! Issue 6 item 4, through the `pignav` binary: the operator's terminal (progress bars,
//! status line) draws only on a terminal and never changes a result byte; `[writer]`
//! settings of pignav.toml reach the tally and the centreline; `--live` serves a Foxglove
//! WebSocket for the duration of the run (feature `live`) or says how to get one.
//!
//! A terminal is made with util-linux `script`, which runs the command on a pseudo-terminal
//! and copies what it drew into a file.

mod common;

use common::*;
use pignav_core::runfolder::{read_all, TallyRow, TrajectoryRow};
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Duration;

const LIMIT: Duration = Duration::from_secs(40);

/// `pignav ARGS` started on a pseudo-terminal (80 columns); the typescript file receives
/// what it draws.
fn spawn_on_terminal(dir: &Path, tag: &str, args: &[&str]) -> (Proc, PathBuf) {
    let log = dir.join(format!("{tag}.typescript"));
    let command = std::iter::once(PIGNAV)
        .chain(args.iter().copied())
        .collect::<Vec<_>>()
        .join(" ");
    let mut c = Command::new("script");
    c.args(["-q", "-f", "-e", "-c", &command])
        .arg(&log)
        .env("COLUMNS", "80")
        .env("NO_COLOR", "1");
    (Proc::spawn(c, dir, tag), log)
}

/// Waits for the terminal run to succeed; returns what it drew.
fn wait_drawn(p: Proc, log: &Path, tag: &str) -> String {
    let r = p.wait(LIMIT);
    let text = std::fs::read_to_string(log).unwrap_or_default();
    assert!(r.status.success(), "{tag}: {:?}\n{}\n{text}", r.status, r.stderr);
    text
}

fn on_terminal(dir: &Path, tag: &str, args: &[&str]) -> String {
    let (p, log) = spawn_on_terminal(dir, tag, args);
    wait_drawn(p, &log, tag)
}

/// The pid of `pignav stage NAME` of the run writing `out` (fails after 10 s).
fn wait_for_stage(out: &Path, name: &str) -> u32 {
    let t0 = std::time::Instant::now();
    loop {
        let found = stage_processes_for(out)
            .into_iter()
            .find(|&p| cmdline(p).windows(2).any(|w| w[0] == "stage" && w[1] == name));
        if let Some(p) = found {
            return p;
        }
        assert!(
            t0.elapsed() < Duration::from_secs(10),
            "no stage {name} for {}",
            out.display()
        );
        std::thread::sleep(Duration::from_millis(20));
    }
}

fn status_files(out: &Path) -> Vec<String> {
    std::fs::read_dir(out.join("latency"))
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .filter(|n| n.starts_with("status."))
        .collect()
}

#[test]
fn bars_and_the_status_line_draw_on_a_terminal_only_and_change_no_output_byte() {
    let _g = serial();
    let dir = tempfile::tempdir().unwrap();
    let run = simulate(dir.path(), "e2e_scenario.toml", 5);
    let reference = dir.path().join("quiet");
    run_ok(&run, &reference, "threads", &["--quiet"], LIMIT);

    // Not a terminal, not --quiet: no bar, no status line, no status file.
    let piped = dir.path().join("piped");
    let r = run_ok(&run, &piped, "processes", &["--speed", "40"], LIMIT);
    for s in [&r.stderr, &r.stdout] {
        assert!(
            !s.contains('\r') && !s.contains("\x1b["),
            "drawing on a pipe:\n{s}"
        );
        assert!(
            !s.contains("replay") && !s.contains("smoothing") && !s.contains("age p99"),
            "{s}"
        );
    }
    assert_eq!(status_files(&piped), Vec::<String>::new());

    // A file replay at full speed: the replay bar, then the smoothing bar.
    let (run_s, tty_max) = (run.to_str().unwrap(), dir.path().join("tty_max"));
    let drawn = on_terminal(
        dir.path(),
        "tty_max",
        &[
            "run",
            "--mode",
            "threads",
            "--input",
            run_s,
            "--out",
            tty_max.to_str().unwrap(),
        ],
    );
    assert!(
        drawn.contains("replay   [") && drawn.contains("s of run time"),
        "{drawn}"
    );
    assert!(
        drawn.contains("smoothing [") && drawn.contains("backward pass"),
        "{drawn}"
    );
    assert!(
        !drawn.contains("age p99"),
        "no status line at --speed max:\n{drawn}"
    );

    // A paced replay as stage processes: the status line, drawn by `pignav run`, counts
    // the restart of a stage killed mid-run.
    let tty_paced = dir.path().join("tty_paced");
    let out_s = tty_paced.to_str().unwrap();
    let args = [
        "run",
        "--mode",
        "processes",
        "--speed",
        "20",
        "--input",
        run_s,
        "--out",
        out_s,
    ];
    let (p, log) = spawn_on_terminal(dir.path(), "tty_paced", &args);
    let filter = wait_for_stage(&tty_paced, "filter");
    // Once the line shows a forward epoch (the run is under way), kill the filter.
    let t0 = std::time::Instant::now();
    while !std::fs::read_to_string(&log)
        .unwrap_or_default()
        .contains("age p99")
    {
        assert!(
            t0.elapsed() < Duration::from_secs(10),
            "no status line within 10 s"
        );
        std::thread::sleep(Duration::from_millis(20));
    }
    signal(filter, "-KILL");
    let drawn = wait_drawn(p, &log, "tty_paced");
    let lines: Vec<&str> = drawn
        .split(['\r', '\n'])
        .filter(|l| l.contains("age p99"))
        .collect();
    let first = lines
        .first()
        .unwrap_or_else(|| panic!("no status line:\n{drawn}"));
    let last = lines.last().unwrap();
    assert!(
        first.contains(" m/s  σh ") && first.contains("drops -  restarts 0"),
        "{first}"
    );
    assert!(last.contains("drops -  restarts 1"), "{last}");
    assert!(
        !drawn.contains("replay   ["),
        "the status line replaces the replay bar"
    );
    assert_eq!(
        status_files(&tty_paced),
        Vec::<String>::new(),
        "status files are removed"
    );

    assert_same_results(&reference, &piped, "piped vs quiet");
    assert_same_results(&reference, &tty_max, "terminal vs quiet");
    assert_same_results(&reference, &tty_paced, "terminal, paced processes vs quiet");
}

/// The tally rows and the vertex count of the centreline LineString.
fn tally_and_vertices(out: &Path) -> (Vec<TallyRow>, usize) {
    let tally: Vec<TallyRow> = read_all(&out.join("tally.csv")).unwrap();
    let geo: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("centreline.geojson")).unwrap()).unwrap();
    let vertices = geo["features"]
        .as_array()
        .unwrap()
        .iter()
        .find(|f| f["geometry"]["type"] == "LineString")
        .map(|f| f["geometry"]["coordinates"].as_array().unwrap().len())
        .unwrap();
    (tally, vertices)
}

/// Asserts each joint is flagged exactly when its total curvature reaches `threshold`.
fn bends_follow(rows: &[TallyRow], threshold_per_km: f64) -> usize {
    for r in rows {
        let kappa = r.curv_h.hypot(r.curv_v);
        assert_eq!(
            r.bend,
            kappa >= threshold_per_km,
            "joint {}: |κ| {kappa} /km",
            r.joint
        );
    }
    rows.iter().filter(|r| r.bend).count()
}

#[test]
fn writer_settings_of_pignav_toml_change_the_tally_and_the_centreline_only() {
    let dir = tempfile::tempdir().unwrap();
    let run = dir.path().join("run");
    let mut sim = Command::new(PIGNAV);
    sim.args([
        "--quiet",
        "simulate",
        "--scenario",
        "pipeline-short",
        "--seed",
        "2",
        "--out",
    ])
    .arg(&run);
    assert!(run_to_end(sim, dir.path(), "simulate", LIMIT).status.success());
    let config = dir.path().join("pignav.toml");
    // The scenario's field bends turn their joints by 1–4 /km: under the default 5 /km.
    std::fs::write(
        &config,
        "[writer]\ncentreline_spacing_m = 10.0\n\n[writer.tally]\nbend_threshold_per_km = 1.0\n",
    )
    .unwrap();
    let (default, tuned) = (dir.path().join("default"), dir.path().join("tuned"));
    run_ok(&run, &default, "threads", &["--quiet"], LIMIT);
    run_ok(
        &run,
        &tuned,
        "threads",
        &["--quiet", "--config", config.to_str().unwrap()],
        LIMIT,
    );

    let (rows, vertices) = tally_and_vertices(&default);
    let (tuned_rows, tuned_vertices) = tally_and_vertices(&tuned);
    let bends = bends_follow(&rows, 5.0);
    let tuned_bends = bends_follow(&tuned_rows, 1.0);
    assert!(
        tuned_bends >= 4 && tuned_bends > bends,
        "{bends} → {tuned_bends} joints flagged"
    );
    // Only the flag moves: same joints, same geometry.
    let unflag = |v: &[TallyRow]| {
        v.iter()
            .map(|r| TallyRow {
                bend: false,
                ..r.clone()
            })
            .collect::<Vec<_>>()
    };
    assert_eq!(unflag(&rows), unflag(&tuned_rows));
    // A vertex once the log distance has moved the spacing on: at most length / spacing + 2
    // (both ends), at least length / (spacing + one epoch's travel, ≤ 0.3 m at 3 m/s).
    let track: Vec<TrajectoryRow> = read_all(&default.join("smoothed.csv")).unwrap();
    let length_m = track.last().unwrap().distance - track[0].distance;
    for (n, spacing_m) in [(vertices, 1.0), (tuned_vertices, 10.0)] {
        let (lo, hi) = (length_m / (spacing_m + 0.3), length_m / spacing_m + 2.0);
        assert!(
            (lo..=hi).contains(&(n as f64)),
            "{n} vertices at {spacing_m} m over {length_m} m"
        );
    }
    for same in ["trajectory.csv", "smoothed.csv", "junctions.csv", "features.csv"] {
        assert_eq!(
            std::fs::read(default.join(same)).unwrap(),
            std::fs::read(tuned.join(same)).unwrap(),
            "{same}: the writer settings do not touch the navigation"
        );
    }
}

#[cfg(not(feature = "live"))]
#[test]
fn live_without_the_feature_says_to_rebuild_with_it() {
    let dir = tempfile::tempdir().unwrap();
    let run = simulate(dir.path(), "e2e_scenario.toml", 5);
    let out = dir.path().join("out");
    let r = run_to_end(
        run_cmd(&run, &out, "threads", &["--live"]),
        dir.path(),
        "live",
        LIMIT,
    );
    assert_eq!(r.status.code(), Some(1), "{}", r.stderr);
    assert!(
        r.stderr
            .contains("--live 127.0.0.1:8765: this pignav was built without the Foxglove WebSocket server")
            && r.stderr.contains("--features live"),
        "{}",
        r.stderr
    );
    assert!(!out.exists(), "refused before any output");
}

#[cfg(feature = "live")]
#[test]
fn live_serves_a_foxglove_websocket_on_loopback_while_the_run_lasts() {
    use std::io::{Read, Write};
    use std::net::{SocketAddr, TcpListener, TcpStream};
    let _g = serial();
    let dir = tempfile::tempdir().unwrap();
    let run = simulate(dir.path(), "e2e_scenario.toml", 5);
    let reference = dir.path().join("reference");
    run_ok(&run, &reference, "threads", &["--quiet"], LIMIT);
    // A port free a moment ago.
    let addr: SocketAddr = TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap();
    let out = dir.path().join("live");
    let a = addr.to_string();
    // 80 s of data at 10× wall clock: ~8 s to connect in.
    let p = Proc::spawn(
        run_cmd(
            &run,
            &out,
            "processes",
            &["--quiet", "--speed", "10", "--live", &a],
        ),
        dir.path(),
        "live",
    );
    let start = std::time::Instant::now();
    let mut stream = loop {
        match TcpStream::connect_timeout(&addr, Duration::from_millis(200)) {
            Ok(s) => break s,
            Err(e) if start.elapsed() > Duration::from_secs(6) => panic!("nothing on {addr}: {e}"),
            Err(_) => std::thread::sleep(Duration::from_millis(50)),
        }
    };
    stream.set_read_timeout(Some(Duration::from_millis(500))).unwrap();
    // The WebSocket opening handshake (RFC 6455 §4.1) with the Foxglove SDK's subprotocol.
    write!(
        stream,
        "GET / HTTP/1.1\r\nHost: {addr}\r\nUpgrade: websocket\r\nConnection: Upgrade\r\n\
         Sec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==\r\nSec-WebSocket-Version: 13\r\n\
         Sec-WebSocket-Protocol: foxglove.sdk.v1\r\n\r\n"
    )
    .unwrap();
    // The reply, then the server's first (unmasked, text) frames: serverInfo, advertise.
    let mut got = Vec::new();
    let mut buf = vec![0u8; 1 << 16];
    let read_start = std::time::Instant::now();
    while read_start.elapsed() < Duration::from_secs(5)
        && !String::from_utf8_lossy(&got).contains("/smoothed/fix")
    {
        match stream.read(&mut buf) {
            Ok(0) => break,
            Ok(n) => got.extend_from_slice(&buf[..n]),
            Err(_) => {}
        }
    }
    let text = String::from_utf8_lossy(&got);
    let (reply, frames) = text.split_once("\r\n\r\n").unwrap_or((&text, ""));
    let reply = reply.to_lowercase();
    assert!(reply.starts_with("http/1.1 101"), "{reply}");
    // RFC 6455's example key has this accept value.
    assert!(reply.contains("s3pplmbitxaq9kygzzhzrbk+xoo="), "{reply}");
    assert!(
        frames.contains(r#""op":"serverInfo","name":"pignav""#),
        "{frames:.300}"
    );
    assert!(frames.contains(r#""op":"advertise""#), "{frames:.300}");
    for topic in ["/forward/fix", "/smoothed/fix", "/forward/state", "/centreline"] {
        assert!(
            frames.contains(&format!(r#""topic":"{topic}""#)),
            "{topic} not advertised"
        );
    }
    drop(stream);
    let r = p.wait(LIMIT);
    assert!(r.status.success(), "{}", r.stderr);
    assert!(start.elapsed() > Duration::from_secs(4), "the run was paced");
    assert!(
        TcpStream::connect_timeout(&addr, Duration::from_millis(200)).is_err(),
        "server stopped with the run"
    );
    assert_same_results(&reference, &out, "live vs plain");
}
