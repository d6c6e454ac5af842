//! Live ingest end to end: `pignav feed` plays a simulated run folder as UDP frames at 4×
//! real time into `pignav run --udp`, and the results must be byte-identical to
//! `pignav run` reading the same folder's files — frames lose nothing, and the ingest
//! adapter rebuilds exactly the event stream the files give.

use std::io::{BufRead, BufReader};
use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

const PIGNAV: &str = env!("CARGO_BIN_EXE_pignav");

/// 30 s of motion between the launcher and end statics: 70 s of data, 35 002 frames.
const SCENARIO: &str = "base = \"pipeline-short\"\n[motion]\nduration_s = 30.0\n";

fn pignav(args: &[&str]) {
    let out = Command::new(PIGNAV).args(args).output().unwrap();
    assert!(
        out.status.success(),
        "pignav {args:?}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
}

/// The address a `pignav run --udp 127.0.0.1:0` bound, from its "listening on" line.
fn listening_addr(child: &mut Child) -> String {
    let stderr = child.stderr.take().unwrap();
    let (tx, rx) = std::sync::mpsc::channel();
    std::thread::spawn(move || {
        for line in BufReader::new(stderr).lines().map_while(Result::ok) {
            if let Some(rest) = line.split("listening on ").nth(1) {
                let _ = tx.send(rest.split_whitespace().next().unwrap_or("").to_owned());
            }
        }
    });
    rx.recv_timeout(Duration::from_secs(20))
        .expect("no 'listening on' line")
}

fn wait_with_timeout(child: &mut Child, limit: Duration) -> std::process::ExitStatus {
    let started = Instant::now();
    loop {
        if let Some(status) = child.try_wait().unwrap() {
            return status;
        }
        if started.elapsed() > limit {
            let _ = child.kill();
            panic!("pignav run --udp did not finish within {limit:?}");
        }
        std::thread::sleep(Duration::from_millis(50));
    }
}

fn read(dir: &Path, name: &str) -> Vec<u8> {
    std::fs::read(dir.join(name)).unwrap_or_else(|e| panic!("{}: {e}", dir.join(name).display()))
}

#[test]
fn udp_frames_at_4x_realtime_give_byte_identical_results_to_the_files() {
    let started = Instant::now();
    let tmp = tempfile::tempdir().unwrap();
    let scenario = tmp.path().join("short.toml");
    std::fs::write(&scenario, SCENARIO).unwrap();
    let run = tmp.path().join("run");
    let (reference, live) = (tmp.path().join("ref"), tmp.path().join("live"));
    let s = |p: &Path| p.display().to_string();
    pignav(&[
        "--quiet",
        "simulate",
        "--scenario",
        &s(&scenario),
        "--out",
        &s(&run),
        "--seed",
        "5",
    ]);
    pignav(&[
        "--quiet",
        "run",
        "--input",
        &s(&run),
        "--out",
        &s(&reference),
        "--mode",
        "threads",
    ]);

    let mut receiver = Command::new(PIGNAV)
        .args([
            "run",
            "--input",
            &s(&run),
            "--out",
            &s(&live),
            "--mode",
            "threads",
        ])
        .args(["--udp", "127.0.0.1:0"])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let addr = listening_addr(&mut receiver);
    pignav(&[
        "--quiet",
        "feed",
        "--input",
        &s(&run),
        "--udp",
        &addr,
        "--speed",
        "4",
    ]);
    let status = wait_with_timeout(&mut receiver, Duration::from_secs(30));
    let mut summary = String::new();
    std::io::Read::read_to_string(&mut receiver.stdout.take().unwrap(), &mut summary).unwrap();
    assert!(status.success(), "pignav run --udp: {status}\n{summary}");

    assert!(
        summary.contains(
            "live ingest: 0 frames lost (gaps 0, queue dropped 0, malformed 0, rejected 0, no end of run 0)"
        ),
        "{summary}"
    );
    for name in ["trajectory.csv", "smoothed.csv", "junctions.csv"] {
        let (a, b) = (read(&reference, name), read(&live, name));
        assert!(
            a.len() > 100 || name == "junctions.csv",
            "{name}: only {} bytes",
            a.len()
        );
        assert!(a == b, "{name} differs between files and live frames");
    }
    assert!(
        started.elapsed() < Duration::from_secs(60),
        "took {:?}",
        started.elapsed()
    );
}
