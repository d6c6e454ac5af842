//! Live-ingest UDP frames (`pignav_ingest::udp`, `live::LiveMerge`) over any bytes.
//!
//! 1. The whole input is one datagram: `parse_frame` never panics, a refusal displays as
//!    one line, and an accepted frame encodes back to the very same bytes (the layout
//!    has one encoding per frame, so parse ∘ encode is the identity).
//! 2. The input cut before every `PGNV` is a datagram sequence fed to `LiveMerge` as the
//!    receive thread would (frames to `on_frame`, refusals to `on_malformed`, `pop_ready`
//!    after each, then the end of the run): no panic, events leave in merge order
//!    (time, then imu < odometer < agm), and every IMU increment spans dt > 0.
#![no_main]

use libfuzzer_sys::fuzz_target;
use pignav_fuzz::udp::{datagrams, event_key};
use pignav_ingest::live::{LiveConfig, LiveMerge};
use pignav_ingest::udp::{encode_frame, parse_frame};
use pignav_ingest::SensorEvent;

fuzz_target!(|data: &[u8]| {
    match parse_frame(data) {
        Ok(frame) => {
            let bytes = encode_frame(&frame)
                .unwrap_or_else(|e| panic!("an accepted frame does not encode: {e}: {frame:?}"));
            assert_eq!(bytes, data, "parse → encode changed the bytes of {frame:?}");
        }
        Err(e) => {
            let shown = e.to_string();
            assert!(!shown.contains(['\n', '\r']), "error is not one line: {shown:?}");
        }
    }

    let mut merge = LiveMerge::new(&LiveConfig::default());
    let mut out = Vec::new();
    for d in datagrams(data) {
        match parse_frame(d) {
            Ok(f) => merge.on_frame(f),
            Err(e) => merge.on_malformed(&e),
        }
        while let Some(ev) = merge.pop_ready() {
            out.push(ev);
        }
    }
    merge.on_end(None);
    while let Some(ev) = merge.pop_ready() {
        out.push(ev);
    }
    assert!(merge.is_finished(), "events left after the end of the run");
    assert!(
        out.windows(2).all(|w| event_key(&w[0]) <= event_key(&w[1])),
        "events out of merge order"
    );
    for ev in &out {
        if let SensorEvent::Imu(inc) = ev {
            assert!(
                inc.dt_s > 0.0,
                "imu increment with dt {} at t={}",
                inc.dt_s,
                inc.t_s
            );
        }
    }
});
