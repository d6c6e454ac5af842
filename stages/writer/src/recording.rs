//! `run.mcap`: the whole run as one MCAP recording for Foxglove.
//!
//! Consumes, as they arrive: the raw inputs (IMU increments, odometer readings, AGM
//! passages), the forward (EKF) and smoothed (RTS) states, detected junctions, positioned
//! findings, the tally and the centreline. Emits one MCAP file whose channels are listed
//! in [`topics`].
//!
//! Tracks and AGMs use Foxglove's built-in `foxglove.LocationFix` (protobuf), so the Map
//! panel draws them; the centreline is a `foxglove.GeoJSON`. The raw IMU and odometer
//! streams are protobuf with pignav's own schemas (`sensor_pb`: they are the channels at
//! the sensor rates). Everything else is JSON with a JSON-schema (`pignav.*`). Either way
//! the Plot panel addresses every field by name (`/imu.dtheta_rad[2]`).
//!
//! Determinism: a message's log time (and publish time) is its acquisition time `t` in ns;
//! no wall clock is read. Chunks are closed every `flush_every_s` of acquisition time (and
//! whenever `chunk_size_bytes` fills), so the byte stream depends on the data alone, and a
//! writer killed mid-run leaves a file that a linear reader reads up to its last closed
//! chunk (`mcap recover` rebuilds the index). The file is written in place (not renamed at
//! the end) precisely so that partial recordings survive.
//!
//! A write error inside the Foxglove sink is not returned by the logging call; it surfaces
//! at the next chunk flush or at [`McapRecorder::finish`].

use crate::raw_inputs::RawInput;
use crate::sensor_pb;
use foxglove::messages::{location_fix::PositionCovarianceType, GeoJson, LocationFix, Timestamp};
use foxglove::{
    Channel, ChannelBuilder, Context, McapCompression, McapWriteOptions, McapWriter, McapWriterHandle,
    PartialMetadata, RawChannel, Schema,
};
use pignav_core::imu::ImuIncrement;
use pignav_core::runfolder::{AgmRecord, FeatureOut, JunctionRow, OdometerRecord, TallyRow, TrajectoryRow};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};
use std::sync::Arc;

/// Channel topics of `run.mcap`.
pub mod topics {
    pub const IMU: &str = "/imu";
    pub const ODOMETER: &str = "/odometer";
    pub const AGM: &str = "/agm";
    pub const FORWARD_FIX: &str = "/forward/fix";
    pub const FORWARD_STATE: &str = "/forward/state";
    pub const SMOOTHED_FIX: &str = "/smoothed/fix";
    pub const SMOOTHED_STATE: &str = "/smoothed/state";
    pub const JUNCTIONS: &str = "/junctions";
    pub const FINDINGS: &str = "/findings";
    pub const FINDINGS_FIX: &str = "/findings/fix";
    pub const CENTRELINE: &str = "/centreline";
    pub const TALLY: &str = "/tally";
}

/// Which navigation solution a track row belongs to.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Track {
    /// Forward (real-time) EKF solution.
    Forward,
    /// RTS-smoothed solution.
    Smoothed,
}

/// MCAP recording options (pignav.toml `[writer.mcap]`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct McapConfig {
    /// "lz4" (default), "zstd" or "none". lz4 because most of a recording is raw IMU
    /// doubles, which zstd shrinks by 15 % more at 6 × the CPU: a 1 h replay at 1 kHz
    /// took 10.9 s with zstd, 7.0 s with lz4 and 6.7 s uncompressed (318 / 375 / 495 MB).
    pub compression: String,
    /// Compression level; 0 (default) is the compressor's own default (zstd 3).
    pub compression_level: u32,
    /// zstd worker threads; 0 compresses on the writer's own thread.
    pub compression_threads: u32,
    /// Uncompressed chunk size that closes a chunk (bytes). Default 1 MiB.
    pub chunk_size_bytes: u64,
    /// A chunk is also closed, and the file flushed, every this many seconds of
    /// acquisition time: the most a killed run can lose. Default 10 s.
    pub flush_every_s: f64,
    /// Record the raw sensor streams (`/imu`, `/odometer`, `/agm`), as FORMATS.md has it.
    /// Default true; false leaves the recording with the results only (a 1 h run at 1 kHz
    /// with lz4: 19 MB instead of 375 MB).
    pub raw_inputs: bool,
}

impl Default for McapConfig {
    fn default() -> Self {
        Self {
            compression: "lz4".into(),
            compression_level: 0,
            compression_threads: 0,
            chunk_size_bytes: 1 << 20,
            flush_every_s: 10.0,
            raw_inputs: true,
        }
    }
}

/// Errors of the MCAP recorder.
#[derive(Debug, thiserror::Error)]
pub enum McapError {
    #[error("{path}: {message}")]
    Io { path: PathBuf, message: String },
    #[error("mcap config: {0}")]
    Config(String),
    /// The live WebSocket server could not start (`serve_live`).
    #[error("live server on {addr}: {message}")]
    Live { addr: String, message: String },
}

const JSON: &str = "json";
const PROTOBUF: &str = "protobuf";
const JSONSCHEMA: &str = "jsonschema";

fn object_schema(title: &str, props: serde_json::Value) -> Vec<u8> {
    serde_json::json!({"title": title, "type": "object", "properties": props})
        .to_string()
        .into_bytes()
}

fn json_schemas() -> BTreeMap<&'static str, (&'static str, Vec<u8>)> {
    use serde_json::json;
    let num = json!({"type": "number"});
    let state = json!({
        "t": num, "distance": num, "lat": num, "lon": num, "h": num,
        "vn": num, "ve": num, "vd": num,
        "roll": num, "pitch": num, "heading": num,
        "std_n": num, "std_e": num, "std_d": num,
    });
    let mut m = BTreeMap::new();
    for topic in [topics::FORWARD_STATE, topics::SMOOTHED_STATE] {
        m.insert(
            topic,
            ("pignav.NavState", object_schema("pignav.NavState", state.clone())),
        );
    }
    m.insert(
        topics::JUNCTIONS,
        (
            "pignav.Junction",
            object_schema(
                "pignav.Junction",
                json!({"t_start": num, "t_end": num, "distance_start": num, "distance_end": num,
                       "heading_change": num, "pitch_change": num}),
            ),
        ),
    );
    let text = json!({"type": "string"});
    m.insert(
        topics::FINDINGS,
        (
            "pignav.Finding",
            object_schema(
                "pignav.Finding",
                json!({"distance": num, "id": text, "kind": text, "clock": text, "t": num,
                       "lat": num, "lon": num, "h": num, "std_h": num}),
            ),
        ),
    );
    m.insert(
        topics::TALLY,
        (
            "pignav.TallyJoint",
            object_schema(
                "pignav.TallyJoint",
                json!({"joint": num, "distance": num, "length": num, "lat": num, "lon": num,
                       "h": num, "heading": num, "pitch": num, "curv_h": num, "curv_v": num,
                       "bend": {"type": "boolean"}, "strain_pct": num}),
            ),
        ),
    );
    m
}

struct Channels {
    fixes: BTreeMap<&'static str, Channel<LocationFix>>,
    centreline: Channel<GeoJson>,
    imu: Arc<RawChannel>,
    odometer: Arc<RawChannel>,
    json: BTreeMap<&'static str, Arc<RawChannel>>,
}

fn raw_channel(
    ctx: &Arc<Context>,
    topic: &str,
    encoding: &str,
    schema: Schema,
) -> Result<Arc<RawChannel>, McapError> {
    ChannelBuilder::new(topic)
        .context(ctx)
        .message_encoding(encoding)
        .schema(schema)
        .build_raw()
        .map_err(|e| McapError::Config(format!("channel {topic}: {e}")))
}

impl Channels {
    fn new(ctx: &Arc<Context>) -> Result<Self, McapError> {
        let mut fixes = BTreeMap::new();
        for topic in [
            topics::AGM,
            topics::FORWARD_FIX,
            topics::SMOOTHED_FIX,
            topics::FINDINGS_FIX,
        ] {
            fixes.insert(
                topic,
                ChannelBuilder::new(topic).context(ctx).build::<LocationFix>(),
            );
        }
        let centreline = ChannelBuilder::new(topics::CENTRELINE)
            .context(ctx)
            .build::<GeoJson>();
        let protobuf =
            |topic, name, data| raw_channel(ctx, topic, PROTOBUF, Schema::new(name, PROTOBUF, data));
        let imu = protobuf(topics::IMU, sensor_pb::IMU_MESSAGE, sensor_pb::imu_schema())?;
        let odometer = protobuf(
            topics::ODOMETER,
            sensor_pb::ODOMETER_MESSAGE,
            sensor_pb::odometer_schema(),
        )?;
        let mut json = BTreeMap::new();
        for (topic, (name, data)) in json_schemas() {
            json.insert(
                topic,
                raw_channel(ctx, topic, JSON, Schema::new(name, JSONSCHEMA, data))?,
            );
        }
        Ok(Self {
            fixes,
            centreline,
            imu,
            odometer,
            json,
        })
    }
}

/// Acquisition time (s) as MCAP log time (ns); `None` if it cannot be one.
fn log_time_ns(t_s: f64) -> Option<u64> {
    let ns = (t_s * 1e9).round();
    (ns.is_finite() && ns >= 0.0 && ns < u64::MAX as f64).then_some(ns as u64)
}

fn timestamp(ns: u64) -> Timestamp {
    Timestamp::new((ns / 1_000_000_000) as u32, (ns % 1_000_000_000) as u32)
}

/// A `LocationFix` with a diagonal ENU covariance from NED 1-sigmas.
fn fix(ns: u64, frame: &str, lat: f64, lon: f64, h: f64, std_ned: Option<[f64; 3]>) -> LocationFix {
    let (cov, kind) = match std_ned {
        Some([n, e, d]) => (
            // LocationFix covariance is ENU row-major.
            vec![e * e, 0.0, 0.0, 0.0, n * n, 0.0, 0.0, 0.0, d * d],
            PositionCovarianceType::DiagonalKnown as i32,
        ),
        None => (vec![0.0; 9], PositionCovarianceType::Unknown as i32),
    };
    LocationFix {
        timestamp: Some(timestamp(ns)),
        frame_id: frame.to_string(),
        latitude: lat,
        longitude: lon,
        altitude: h,
        position_covariance: cov,
        position_covariance_type: kind,
        ..Default::default()
    }
}

/// Streams a run into `run.mcap`.
pub struct McapRecorder {
    path: PathBuf,
    // Channels and the sinks live in this context; it must outlive them.
    #[cfg_attr(not(feature = "live"), allow(dead_code))]
    ctx: Arc<Context>,
    #[cfg(feature = "live")]
    live: Option<foxglove::WebSocketServerHandle>,
    handle: Option<McapWriterHandle<BufWriter<File>>>,
    channels: Channels,
    flush_every_ns: u64,
    next_flush_ns: Option<u64>,
    first_ns: Option<u64>,
    counts: BTreeMap<&'static str, u64>,
    messages: u64,
    durable_messages: u64,
    skipped_bad_time: u64,
    /// Encoding buffer of the protobuf sensor messages, reused.
    scratch: Vec<u8>,
}

impl std::fmt::Debug for McapRecorder {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("McapRecorder")
            .field("path", &self.path)
            .field("messages", &self.messages)
            .finish_non_exhaustive()
    }
}

/// What a finished recording holds.
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub struct McapSummary {
    /// Messages per topic.
    pub counts: BTreeMap<String, u64>,
    pub messages: u64,
    /// Messages dropped because their time was negative or not finite.
    pub skipped_bad_time: u64,
}

impl McapRecorder {
    /// Creates (truncates) `path` with the default [`McapConfig`].
    pub fn create(path: &Path) -> Result<Self, McapError> {
        Self::create_with(path, &McapConfig::default())
    }

    pub fn create_with(path: &Path, config: &McapConfig) -> Result<Self, McapError> {
        let compression = match config.compression.as_str() {
            "zstd" => Some(McapCompression::Zstd),
            "lz4" => Some(McapCompression::Lz4),
            "none" => None,
            other => {
                return Err(McapError::Config(format!(
                    "compression '{other}': expected zstd, lz4 or none"
                )))
            }
        };
        if !(config.flush_every_s > 0.0 && config.flush_every_s.is_finite()) {
            return Err(McapError::Config(format!(
                "flush_every_s {} must be positive",
                config.flush_every_s
            )));
        }
        let io = |e: &dyn std::fmt::Display| McapError::Io {
            path: path.to_path_buf(),
            message: e.to_string(),
        };
        let file = File::create(path).map_err(|e| io(&e))?;
        // A private context: the recorder's channels reach this file only, and two
        // recorders in one process do not see each other's messages.
        let ctx = Context::new();
        let options = McapWriteOptions::new()
            .compression(compression)
            .compression_level(config.compression_level)
            .compression_threads(config.compression_threads)
            .chunk_size(Some(config.chunk_size_bytes.max(1024)));
        let handle = McapWriter::with_options(options)
            .context(&ctx)
            .create(BufWriter::with_capacity(1 << 16, file))
            .map_err(|e| io(&e))?;
        let channels = Channels::new(&ctx)?;
        Ok(Self {
            path: path.to_path_buf(),
            ctx,
            #[cfg(feature = "live")]
            live: None,
            handle: Some(handle),
            channels,
            flush_every_ns: (config.flush_every_s * 1e9) as u64,
            next_flush_ns: None,
            first_ns: None,
            counts: BTreeMap::new(),
            messages: 0,
            durable_messages: 0,
            skipped_bad_time: 0,
            scratch: Vec::with_capacity(128),
        })
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Serves every channel of this recording live to Foxglove over WebSocket at
    /// `host:port` (port 0: any free one); returns the bound port. Message times are
    /// acquisition times, as in the file. Stopped by [`McapRecorder::finish`].
    #[cfg(feature = "live")]
    pub fn serve_live(&mut self, host: &str, port: u16) -> Result<u16, McapError> {
        let server = foxglove::WebSocketServer::new()
            .name("pignav")
            .bind(host, port)
            .context(&self.ctx)
            .start_blocking()
            .map_err(|e| McapError::Live {
                addr: format!("{host}:{port}"),
                message: e.to_string(),
            })?;
        let bound = server.port();
        self.live = Some(server);
        Ok(bound)
    }

    /// Messages logged so far.
    pub fn messages(&self) -> u64 {
        self.messages
    }

    /// Messages known to be on disk in closed chunks (a killed writer keeps these).
    pub fn durable_messages(&self) -> u64 {
        self.durable_messages
    }

    /// Validates `t_s` and counts the message; `None` (counted) for a time MCAP cannot hold.
    fn admit(&mut self, topic: &'static str, t_s: f64) -> Option<u64> {
        let Some(ns) = log_time_ns(t_s) else {
            if self.skipped_bad_time == 0 {
                tracing::warn!(
                    "run.mcap: message on {topic} at t = {t_s} s dropped (negative or not finite)"
                );
            }
            self.skipped_bad_time += 1;
            return None;
        };
        self.first_ns.get_or_insert(ns);
        *self.counts.entry(topic).or_insert(0) += 1;
        self.messages += 1;
        Some(ns)
    }

    /// Closes the chunk once per `flush_every_s` of acquisition time.
    fn maybe_flush(&mut self, ns: u64) -> Result<(), McapError> {
        let next = *self
            .next_flush_ns
            .get_or_insert(ns.saturating_add(self.flush_every_ns));
        if ns >= next {
            self.flush()?;
            self.next_flush_ns = Some(ns.saturating_add(self.flush_every_ns));
        }
        Ok(())
    }

    /// Closes the current chunk and flushes the file.
    pub fn flush(&mut self) -> Result<(), McapError> {
        if let Some(h) = &self.handle {
            h.flush().map_err(|e| McapError::Io {
                path: self.path.clone(),
                message: e.to_string(),
            })?;
        }
        self.durable_messages = self.messages;
        Ok(())
    }

    fn log_json<T: Serialize>(&mut self, topic: &'static str, t_s: f64, msg: &T) -> Result<(), McapError> {
        let Some(ns) = self.admit(topic, t_s) else {
            return Ok(());
        };
        let bytes = serde_json::to_vec(msg).map_err(|e| McapError::Config(format!("{topic}: {e}")))?;
        if let Some(ch) = self.channels.json.get(topic) {
            ch.log_with_meta(&bytes, PartialMetadata::with_log_time(ns));
        }
        self.maybe_flush(ns)
    }

    fn log_fix(
        &mut self,
        topic: &'static str,
        t_s: f64,
        make: impl FnOnce(u64) -> LocationFix,
    ) -> Result<(), McapError> {
        let Some(ns) = self.admit(topic, t_s) else {
            return Ok(());
        };
        if let Some(ch) = self.channels.fixes.get(topic) {
            ch.log_with_meta(&make(ns), PartialMetadata::with_log_time(ns));
        }
        self.maybe_flush(ns)
    }

    /// One sample of a raw sensor stream on its channel.
    pub fn record_raw(&mut self, raw: &RawInput) -> Result<(), McapError> {
        match raw {
            RawInput::Imu(i) => self.record_imu(i),
            RawInput::Odometer(o) => self.record_odometer(o),
            RawInput::Agm(a) => self.record_agm(a),
        }
    }

    /// A raw IMU increment on `/imu` (`pignav.ImuIncrement`, protobuf).
    pub fn record_imu(&mut self, inc: &ImuIncrement) -> Result<(), McapError> {
        let Some(ns) = self.admit(topics::IMU, inc.t_s) else {
            return Ok(());
        };
        let (a, b) = (&inc.dtheta_rad, &inc.dv_mps);
        sensor_pb::encode_imu(
            inc.t_s,
            inc.dt_s,
            &[a.x, a.y, a.z],
            &[b.x, b.y, b.z],
            &mut self.scratch,
        );
        self.channels
            .imu
            .log_with_meta(&self.scratch, PartialMetadata::with_log_time(ns));
        self.maybe_flush(ns)
    }

    /// A raw odometer row on `/odometer` (`pignav.Odometer`, protobuf).
    pub fn record_odometer(&mut self, rec: &OdometerRecord) -> Result<(), McapError> {
        let Some(ns) = self.admit(topics::ODOMETER, rec.t) else {
            return Ok(());
        };
        sensor_pb::encode_odometer(rec.t, rec.distances(), &mut self.scratch);
        self.channels
            .odometer
            .log_with_meta(&self.scratch, PartialMetadata::with_log_time(ns));
        self.maybe_flush(ns)
    }

    /// An AGM passage as a `LocationFix` whose frame is the marker id.
    pub fn record_agm(&mut self, agm: &AgmRecord) -> Result<(), McapError> {
        self.log_fix(topics::AGM, agm.t, |ns| {
            fix(ns, &agm.id, agm.lat, agm.lon, agm.h, None)
        })
    }

    /// One epoch of a track: a `LocationFix` (with heading and ENU velocity) on
    /// `/<track>/fix` and the full state as JSON on `/<track>/state`.
    pub fn record_track(&mut self, track: Track, row: &TrajectoryRow) -> Result<(), McapError> {
        let (fix_topic, state_topic, frame) = match track {
            Track::Forward => (topics::FORWARD_FIX, topics::FORWARD_STATE, "forward"),
            Track::Smoothed => (topics::SMOOTHED_FIX, topics::SMOOTHED_STATE, "smoothed"),
        };
        self.log_fix(fix_topic, row.t, |ns| {
            let mut f = fix(
                ns,
                frame,
                row.lat,
                row.lon,
                row.h,
                Some([row.std_n, row.std_e, row.std_d]),
            );
            f.heading = Some(row.heading.to_radians());
            f.velocity = Some(foxglove::messages::Vector3 {
                x: row.ve,
                y: row.vn,
                z: -row.vd,
            });
            f
        })?;
        let msg = serde_json::json!({
            "t": row.t, "distance": row.distance, "lat": row.lat, "lon": row.lon, "h": row.h,
            "vn": row.vn, "ve": row.ve, "vd": row.vd,
            "roll": row.roll, "pitch": row.pitch, "heading": row.heading,
            "std_n": row.std_n, "std_e": row.std_e, "std_d": row.std_d,
        });
        self.log_json(state_topic, row.t, &msg)
    }

    /// A detected junction, logged at its start time.
    pub fn record_junction(&mut self, j: &JunctionRow) -> Result<(), McapError> {
        let msg = serde_json::json!({
            "t_start": j.t_start, "t_end": j.t_end,
            "distance_start": j.distance_start, "distance_end": j.distance_end,
            "heading_change": j.heading_change, "pitch_change": j.pitch_change,
        });
        self.log_json(topics::JUNCTIONS, j.t_start, &msg)
    }

    /// A positioned finding: JSON on `/findings`, a `LocationFix` on `/findings/fix`.
    pub fn record_feature(&mut self, f: &FeatureOut) -> Result<(), McapError> {
        let msg = serde_json::json!({
            "distance": f.distance, "id": f.id, "kind": f.kind, "clock": f.clock,
            "t": f.t, "lat": f.lat, "lon": f.lon, "h": f.h, "std_h": f.std_h,
        });
        self.log_json(topics::FINDINGS, f.t, &msg)?;
        let std_axis = f.std_h / std::f64::consts::SQRT_2;
        self.log_fix(topics::FINDINGS_FIX, f.t, |ns| {
            fix(ns, &f.id, f.lat, f.lon, f.h, Some([std_axis, std_axis, 0.0]))
        })
    }

    /// The centreline GeoJSON, logged at the recording's first time so that Foxglove's Map
    /// panel shows it over the whole run (0 if nothing was recorded yet).
    pub fn record_centreline(&mut self, geojson: &str) -> Result<(), McapError> {
        let t_s = self.first_ns.unwrap_or(0) as f64 * 1e-9;
        let Some(ns) = self.admit(topics::CENTRELINE, t_s) else {
            return Ok(());
        };
        let msg = GeoJson {
            geojson: geojson.to_string(),
        };
        self.channels
            .centreline
            .log_with_meta(&msg, PartialMetadata::with_log_time(ns));
        Ok(())
    }

    /// One joint of the pipe tally on `/tally`, logged like the centreline at the
    /// recording's first time: the tally describes the pipe, not a moment of the run.
    pub fn record_tally_joint(&mut self, j: &TallyRow) -> Result<(), McapError> {
        let t_s = self.first_ns.unwrap_or(0) as f64 * 1e-9;
        let msg = serde_json::json!({
            "joint": j.joint, "distance": j.distance, "length": j.length,
            "lat": j.lat, "lon": j.lon, "h": j.h, "heading": j.heading, "pitch": j.pitch,
            "curv_h": j.curv_h, "curv_v": j.curv_v, "bend": j.bend, "strain_pct": j.strain_pct,
        });
        self.log_json(topics::TALLY, t_s, &msg)
    }

    /// An MCAP metadata record (`name`, key-value strings), e.g. the run's `run.toml`.
    pub fn record_metadata(
        &mut self,
        name: &str,
        entries: BTreeMap<String, String>,
    ) -> Result<(), McapError> {
        if let Some(h) = &self.handle {
            h.write_metadata(name, entries).map_err(|e| McapError::Io {
                path: self.path.clone(),
                message: e.to_string(),
            })?;
        }
        Ok(())
    }

    /// Writes the summary section and footer, closes the file.
    pub fn finish(mut self) -> Result<McapSummary, McapError> {
        #[cfg(feature = "live")]
        if let Some(server) = self.live.take() {
            server.stop().wait_blocking();
        }
        if let Some(h) = self.handle.take() {
            h.close().map_err(|e| McapError::Io {
                path: self.path.clone(),
                message: e.to_string(),
            })?;
        }
        Ok(McapSummary {
            counts: self.counts.iter().map(|(k, v)| (k.to_string(), *v)).collect(),
            messages: self.messages,
            skipped_bad_time: self.skipped_bad_time,
        })
    }
}
