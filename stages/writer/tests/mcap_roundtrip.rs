//! `run.mcap` read back with the `mcap` crate's reader: channels, schemas, exact counts,
//! log times, payloads, determinism and the state a killed writer leaves.

use foxglove::messages::LocationFix;
use nalgebra::Vector3;
use pignav_core::imu::ImuIncrement;
use pignav_core::runfolder::{
    AgmRecord, FeatureOut, JunctionRow, OdometerRecord, TallyRow, TrajectoryRow, MAX_WHEELS,
};
use pignav_writer::{topics, ImuIncrementMsg, McapConfig, McapRecorder, OdometerMsg, Track};
use prost::Message as _;
use std::collections::BTreeMap;
use std::path::Path;

const IMU_N: usize = 500; // 5 s at 100 Hz

fn row(t: f64) -> TrajectoryRow {
    TrajectoryRow {
        t,
        distance: t * 2.0,
        lat: 45.0 + t * 1e-5,
        lon: -75.0,
        h: 80.0,
        vn: 2.0,
        heading: 0.5,
        std_n: 0.3,
        std_e: 0.4,
        std_d: 0.5,
        ..Default::default()
    }
}

/// Records a small run; leaves the recorder open.
fn record(path: &Path, config: &McapConfig) -> McapRecorder {
    let mut r = McapRecorder::create_with(path, config).unwrap();
    for i in 1..=IMU_N {
        let t = i as f64 * 0.01;
        r.record_imu(&ImuIncrement {
            t_s: t,
            dt_s: 0.01,
            dtheta_rad: Vector3::new(1e-5, 0.0, t * 1e-6),
            dv_mps: Vector3::new(0.0, 0.0, -0.098),
        })
        .unwrap();
        if i % 10 == 0 {
            let mut d = [0.0; MAX_WHEELS];
            d[0] = t * 2.0;
            d[1] = t * 2.01;
            r.record_odometer(&OdometerRecord { t, wheels: 2, d }).unwrap();
            for track in [Track::Forward, Track::Smoothed] {
                r.record_track(track, &row(t)).unwrap();
            }
        }
    }
    r.record_agm(&AgmRecord {
        t: 2.5,
        id: "AGM1".into(),
        lat: 45.0,
        lon: -75.0,
        h: 80.0,
    })
    .unwrap();
    r.record_junction(&JunctionRow {
        t_start: 3.1,
        t_end: 3.3,
        distance_start: 6.2,
        distance_end: 6.6,
        heading_change: 0.1,
        pitch_change: 0.0,
    })
    .unwrap();
    r.record_feature(&FeatureOut {
        distance: 5.0,
        id: "F1".into(),
        kind: "dent".into(),
        clock: "3:00".into(),
        t: 2.5,
        lat: 45.000025,
        lon: -75.0,
        h: 80.0,
        std_h: 0.5,
    })
    .unwrap();
    r.record_tally_joint(&TallyRow {
        joint: 1,
        distance: 0.4,
        length: 12.2,
        lat: 45.0,
        lon: -75.0,
        h: 80.0,
        heading: 0.5,
        pitch: -0.1,
        curv_h: 0.2,
        curv_v: 0.0,
        bend: false,
        strain_pct: 0.0017,
    })
    .unwrap();
    // A time MCAP cannot hold is dropped and counted, not written.
    r.record_imu(&ImuIncrement {
        t_s: f64::NAN,
        ..Default::default()
    })
    .unwrap();
    r
}

fn expected_counts() -> BTreeMap<&'static str, u64> {
    let epochs = (IMU_N / 10) as u64;
    BTreeMap::from([
        (topics::IMU, IMU_N as u64),
        (topics::ODOMETER, epochs),
        (topics::AGM, 1),
        (topics::FORWARD_FIX, epochs),
        (topics::FORWARD_STATE, epochs),
        (topics::SMOOTHED_FIX, epochs),
        (topics::SMOOTHED_STATE, epochs),
        (topics::JUNCTIONS, 1),
        (topics::FINDINGS, 1),
        (topics::FINDINGS_FIX, 1),
        (topics::CENTRELINE, 1),
        (topics::TALLY, 1),
    ])
}

fn write_full(path: &Path) -> pignav_writer::McapSummary {
    let mut r = record(path, &McapConfig::default());
    r.record_centreline(r#"{"type":"FeatureCollection","features":[]}"#)
        .unwrap();
    r.finish().unwrap()
}

#[test]
fn channels_schemas_and_counts_read_back_exactly() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("run.mcap");
    let summary = write_full(&path);
    assert_eq!(summary.skipped_bad_time, 1);
    let expected = expected_counts();
    let total: u64 = expected.values().sum();
    assert_eq!(summary.messages, total);

    let buf = std::fs::read(&path).unwrap();
    let s = mcap::Summary::read(&buf).unwrap().expect("summary section");
    let stats = s.stats.as_ref().expect("statistics record");
    assert_eq!(stats.message_count, total);
    assert_eq!(stats.channel_count as usize, expected.len());
    let mut by_topic = BTreeMap::new();
    for (id, ch) in &s.channels {
        let n = stats.channel_message_counts.get(id).copied().unwrap_or(0);
        let schema = ch.schema.as_ref().expect("every channel has a schema");
        by_topic.insert(
            ch.topic.clone(),
            (
                n,
                schema.name.clone(),
                schema.encoding.clone(),
                ch.message_encoding.clone(),
            ),
        );
    }
    for (topic, n) in &expected {
        let (got, ..) = by_topic
            .get(*topic)
            .unwrap_or_else(|| panic!("channel {topic} missing"));
        assert_eq!(got, n, "message count of {topic}");
    }
    let fix = (
        "foxglove.LocationFix".to_string(),
        "protobuf".to_string(),
        "protobuf".to_string(),
    );
    for topic in [
        topics::FORWARD_FIX,
        topics::SMOOTHED_FIX,
        topics::AGM,
        topics::FINDINGS_FIX,
    ] {
        let (_, n, e, m) = &by_topic[topic];
        assert_eq!((n, e, m), (&fix.0, &fix.1, &fix.2), "{topic}");
    }
    assert_eq!(by_topic[topics::CENTRELINE].1, "foxglove.GeoJSON");
    const PB: (&str, &str) = ("protobuf", "protobuf");
    const JSON: (&str, &str) = ("jsonschema", "json");
    for (topic, name, (schema_encoding, message_encoding)) in [
        (topics::IMU, "pignav.ImuIncrement", PB),
        (topics::ODOMETER, "pignav.Odometer", PB),
        (topics::SMOOTHED_STATE, "pignav.NavState", JSON),
        (topics::TALLY, "pignav.TallyJoint", JSON),
    ] {
        let (_, n, e, m) = &by_topic[topic];
        assert_eq!(
            (n.as_str(), e.as_str(), m.as_str()),
            (name, schema_encoding, message_encoding),
            "{topic}"
        );
    }
    // The protobuf schemas are FileDescriptorSets declaring the message; the JSON schemas
    // valid JSON objects naming their fields.
    let schema = |name: &str| &s.schemas.values().find(|x| x.name == name).unwrap().data;
    let set = prost_types::FileDescriptorSet::decode(&schema("pignav.ImuIncrement")[..]).unwrap();
    assert_eq!(set.file[0].message_type[0].field[2].name(), "dtheta_rad");
    let v: serde_json::Value = serde_json::from_slice(schema("pignav.NavState")).unwrap();
    assert!(v["properties"]["heading"].is_object());
    assert_eq!(stats.message_start_time, 10_000_000);
    assert_eq!(stats.message_end_time, 5_000_000_000);
}

#[test]
fn messages_carry_acquisition_time_and_payloads() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("run.mcap");
    write_full(&path);
    let buf = std::fs::read(&path).unwrap();
    let mut imu_seen = 0;
    let mut fix_checked = false;
    for m in mcap::MessageStream::new(&buf).unwrap() {
        let m = m.unwrap();
        assert_eq!(m.publish_time, m.log_time);
        match m.channel.topic.as_str() {
            topics::IMU => {
                let v = ImuIncrementMsg::decode(&m.data[..]).unwrap();
                assert_eq!(m.log_time, (v.t * 1e9).round() as u64);
                assert_eq!((v.dt, v.dv_mps[2]), (0.01, -0.098));
                assert_eq!(v.dtheta_rad, vec![1e-5, 0.0, v.t * 1e-6]);
                imu_seen += 1;
            }
            topics::ODOMETER => {
                let v = OdometerMsg::decode(&m.data[..]).unwrap();
                assert_eq!(v.d, vec![v.t * 2.0, v.t * 2.01], "the two wheels, no padding");
            }
            topics::TALLY => assert_eq!(m.log_time, 10_000_000, "tally at the first time"),
            topics::SMOOTHED_FIX if m.log_time == 2_000_000_000 => {
                let f = LocationFix::decode(&m.data[..]).unwrap();
                let r = row(2.0);
                assert_eq!((f.latitude, f.longitude, f.altitude), (r.lat, r.lon, r.h));
                // ENU covariance diagonal: east, north, up variances.
                assert_eq!(f.position_covariance[0], 0.4 * 0.4);
                assert_eq!(f.position_covariance[4], 0.3 * 0.3);
                assert_eq!(f.position_covariance[8], 0.5 * 0.5);
                assert_eq!(f.heading, Some(0.5f64.to_radians()));
                assert_eq!(f.frame_id, "smoothed");
                fix_checked = true;
            }
            topics::CENTRELINE => assert_eq!(m.log_time, 10_000_000, "centreline at the first time"),
            topics::JUNCTIONS => assert_eq!(m.log_time, 3_100_000_000),
            _ => {}
        }
    }
    assert_eq!(imu_seen, IMU_N);
    assert!(fix_checked);
}

#[test]
fn same_input_gives_identical_bytes() {
    let dir = tempfile::tempdir().unwrap();
    let (a, b) = (dir.path().join("a.mcap"), dir.path().join("b.mcap"));
    write_full(&a);
    write_full(&b);
    assert_eq!(std::fs::read(&a).unwrap(), std::fs::read(&b).unwrap());
}

#[test]
fn killed_writer_leaves_every_flushed_chunk_readable() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("run.mcap");
    let config = McapConfig {
        flush_every_s: 1.0,
        ..Default::default()
    };
    // The recorder stays open (never finished): the file is what a killed process leaves.
    let r = record(&path, &config);
    let durable = r.durable_messages();
    assert!(
        durable > 0 && durable < r.messages(),
        "durable {durable} of {}",
        r.messages()
    );
    let buf = std::fs::read(&path).unwrap();
    assert!(mcap::Summary::read(&buf).is_err() || mcap::Summary::read(&buf).unwrap().is_none());
    let mut read = 0u64;
    for m in mcap::MessageStream::new_with_options(&buf, mcap::read::Options::IgnoreEndMagic.into()).unwrap()
    {
        match m {
            Ok(_) => read += 1,
            Err(_) => break,
        }
    }
    assert_eq!(read, durable);
    drop(r);
}

#[test]
fn bad_config_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("x.mcap");
    let bad = McapConfig {
        compression: "gzip".into(),
        ..Default::default()
    };
    let e = McapRecorder::create_with(&p, &bad).unwrap_err().to_string();
    assert!(e.contains("'gzip'"), "{e}");
    let bad = McapConfig {
        flush_every_s: 0.0,
        ..Default::default()
    };
    assert!(McapRecorder::create_with(&p, &bad).is_err());
}

#[test]
fn result_writer_mirrors_its_rows_into_the_recording() {
    let dir = tempfile::tempdir().unwrap();
    let rec = McapRecorder::create(&dir.path().join("run.mcap")).unwrap();
    let mut w = pignav_writer::ResultWriter::create(dir.path(), true)
        .unwrap()
        .with_recording(rec);
    for i in 0..3 {
        w.on_forward(&row(i as f64)).unwrap();
        w.on_smoothed(&row(i as f64)).unwrap();
    }
    w.recording()
        .unwrap()
        .record_agm(&AgmRecord {
            t: 0.5,
            id: "AGM1".into(),
            lat: 45.0,
            lon: -75.0,
            h: 80.0,
        })
        .unwrap();
    w.on_junction(&JunctionRow {
        t_start: 1.0,
        t_end: 1.1,
        distance_start: 2.0,
        distance_end: 2.2,
        heading_change: 0.0,
        pitch_change: 0.0,
    })
    .unwrap();
    let counts = w.finish().unwrap();
    // 3 forward + 3 smoothed epochs (fix + state each), 1 AGM, 1 junction.
    assert_eq!(counts.mcap_messages, 6 * 2 + 1 + 1);
    let buf = std::fs::read(dir.path().join("run.mcap")).unwrap();
    let s = mcap::Summary::read(&buf).unwrap().unwrap();
    let stats = s.stats.unwrap();
    let count = |topic: &str| {
        let id = s
            .channels
            .iter()
            .find(|(_, c)| c.topic == topic)
            .map(|(id, _)| *id)
            .unwrap();
        stats.channel_message_counts[&id]
    };
    assert_eq!(count(topics::FORWARD_FIX), 3);
    assert_eq!(count(topics::SMOOTHED_STATE), 3);
    assert_eq!(count(topics::AGM), 1);
    assert_eq!(count(topics::JUNCTIONS), 1);
    assert!(dir.path().join("trajectory.csv").is_file());
}

/// `cargo test -p pignav-writer --features live`: the live server binds on loopback and
/// the file is still complete.
#[cfg(feature = "live")]
#[test]
fn live_server_binds_and_the_file_is_still_written() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("run.mcap");
    let mut r = McapRecorder::create(&path).unwrap();
    let port = r.serve_live("127.0.0.1", 0).unwrap();
    assert_ne!(port, 0);
    r.record_track(Track::Forward, &row(1.0)).unwrap();
    let s = r.finish().unwrap();
    assert_eq!(s.messages, 2);
    let buf = std::fs::read(&path).unwrap();
    assert_eq!(
        mcap::Summary::read(&buf)
            .unwrap()
            .unwrap()
            .stats
            .unwrap()
            .message_count,
        2
    );
}
