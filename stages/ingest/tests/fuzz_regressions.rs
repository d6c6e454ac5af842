//! Findings of the `udp_frame` fuzz target (`fuzz/`), replayed through the public API.
//! Each input under `fuzz/artifacts-regressions/udp_frame/` is one or more datagrams,
//! cut before every `PGNV` as the target does, fed to `LiveMerge` as the receive thread
//! would. The finding: sequence numbers near u64::MAX overflowed `seq + 1` and the
//! lost-frame sum (`LiveMerge::accept_seq`, `count_gap`), a panic with overflow checks.

use pignav_ingest::live::{LiveConfig, LiveMerge};
use pignav_ingest::udp::{parse_frame, split_before_magic};
use std::path::Path;

/// Runs one input to the end; returns (frames per stream, lost, malformed, events out).
fn replay(data: &[u8]) -> ([u64; 3], u64, u64, usize) {
    let mut m = LiveMerge::new(&LiveConfig::default());
    let mut events = 0;
    for d in split_before_magic(data) {
        match parse_frame(d) {
            Ok(f) => m.on_frame(f),
            Err(e) => m.on_malformed(&e),
        }
        while m.pop_ready().is_some() {
            events += 1;
        }
    }
    m.on_end(None);
    while m.pop_ready().is_some() {
        events += 1;
    }
    assert!(m.is_finished());
    let s = m.stats();
    (s.frames, s.lost, s.malformed, events)
}

fn artifact(name: &str) -> Vec<u8> {
    let p = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../../fuzz/artifacts-regressions/udp_frame")
        .join(name);
    std::fs::read(&p).unwrap_or_else(|e| panic!("{}: {e}", p.display()))
}

#[test]
fn an_imu_frame_numbered_u64_max_is_taken_without_overflow() {
    // u64::MAX frames lost before it (0..MAX−1), the frame itself counted.
    assert_eq!(replay(&artifact("seq_u64_max")), ([1, 0, 0], u64::MAX, 0, 0));
}

#[test]
fn losses_on_two_streams_beyond_u64_saturate() {
    // (MAX−1) + (MAX−1) lost frames saturate at MAX; the odometer reading comes out
    // (the first IMU sample only opens an interval).
    assert_eq!(replay(&artifact("lost_overflow")), ([1, 1, 0], u64::MAX, 0, 1));
}

#[test]
fn the_input_as_found_replays_without_a_panic() {
    let (frames, lost, malformed, _) = replay(&artifact("lost_overflow_as_found"));
    assert!(frames.iter().sum::<u64>() >= 2, "{frames:?}");
    assert_eq!(lost, u64::MAX);
    assert!(malformed >= 1);
}

#[test]
fn every_committed_input_replays_without_a_panic() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../fuzz/artifacts-regressions/udp_frame");
    let mut n = 0;
    for e in std::fs::read_dir(&dir).unwrap() {
        replay(&std::fs::read(e.unwrap().path()).unwrap());
        n += 1;
    }
    assert!(n >= 3, "{n} inputs in {}", dir.display());
}
