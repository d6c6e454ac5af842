//! Every message that crosses a stage boundary, in one place.
//!
//! Each wire type is `#[repr(C)]`, `Copy`, made only of `ZeroCopySend` leaves (no
//! pointers), carries a `#[type_name]` that is its cross-process identity, and has its
//! size pinned by a `const` assertion so every process agrees on the layout. Every one
//! starts with a [`Header`]. Batches are fixed-capacity arrays plus a count `n`.
//!
//! Ordering contract (used by [`crate::stage`]): on every stream `(epoch, origin_t_s)`
//! never decreases; on a feedback stream `epoch` strictly increases.
//!
//! Conversions to and from the domain types sit next to each wire type.

use iceoryx2::prelude::ZeroCopySend;
use nalgebra::{Matrix3, Vector3};
use pignav_core::imu::ImuIncrement;
use pignav_core::runfolder::{OdometerRecord, MAX_WHEELS};
use pignav_mechanization::{NavCorrection, NavState};

/// Header flag: end of stream; the producer sends nothing more on this output.
pub const FLAG_EOS: u32 = 1;
/// Header flag: progress only, no payload: "nothing with a smaller (epoch, origin_t_s)
/// follows on this stream". The stage loop consumes it and never hands it to the logic.
pub const FLAG_WATERMARK: u32 = 2;
/// Header flag: sent while a stage finishes the run (its `on_end`), or while handling
/// such a message: the end-of-run flush. Its age is shutdown latency, recorded apart
/// from the steady-state age (`final_age` in the latency summary).
pub const FLAG_FINAL: u32 = 4;
/// Header flag: the last message of its epoch on this stream, so it also closes that
/// epoch (as a separate [`Header::epoch_close`] would, without a message of its own).
/// Set by the stage loop ([`crate::stage::Outputs::close_epoch`]), never by a logic.
pub const FLAG_CLOSES_EPOCH: u32 = 8;

/// Common prefix of every message.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend)]
#[type_name("pignav::Header")]
pub struct Header {
    /// Per-output sequence number, 0, 1, 2, … (set by the stage loop on publish; a gap
    /// at the receiver is a lost message and is counted).
    pub seq: u64,
    /// Processing epoch (e.g. the IMU batch index). Primary ordering key, and the clock
    /// of the closed feedback loop (see [`crate::stage`]).
    pub epoch: u64,
    /// Acquisition time of the newest sample this message derives from (s).
    pub origin_t_s: f64,
    /// Monotonic clock (ns, [`mono_now_ns`]) when ingest read the newest sample this
    /// message derives from; `now - ingest_mono_ns` is the message's age.
    pub ingest_mono_ns: u64,
    /// Monotonic clock (ns) when the stage loop published this message (set on publish);
    /// the consumer's `hop` latency is from here to the start of its handling.
    pub sent_mono_ns: u64,
    /// Application-defined sub-kind (free for the producing stage).
    pub kind: u32,
    /// [`FLAG_EOS`] | [`FLAG_WATERMARK`] | [`FLAG_FINAL`] | [`FLAG_CLOSES_EPOCH`].
    pub flags: u32,
}
const _: () = assert!(size_of::<Header>() == 48);

impl Header {
    pub fn new(epoch: u64, origin_t_s: f64, ingest_mono_ns: u64) -> Self {
        Header {
            seq: 0,
            epoch,
            origin_t_s,
            ingest_mono_ns,
            sent_mono_ns: 0,
            kind: 0,
            flags: 0,
        }
    }
    pub fn is_eos(&self) -> bool {
        self.flags & FLAG_EOS != 0
    }
    pub fn is_watermark(&self) -> bool {
        self.flags & FLAG_WATERMARK != 0
    }
    /// The watermark that closes `epoch`: origin time +∞ sorts after every message of
    /// the epoch, so a consumer knows the stream's next message is of a later epoch
    /// and its merge need not wait for it.
    pub fn epoch_close(epoch: u64) -> Self {
        Header {
            flags: FLAG_WATERMARK,
            ..Header::new(epoch, f64::INFINITY, 0)
        }
    }
    pub fn is_epoch_close(&self) -> bool {
        self.is_watermark() && self.origin_t_s == f64::INFINITY
    }
    /// Whether this message closes its epoch: a close of its own, or the epoch's last
    /// message carrying [`FLAG_CLOSES_EPOCH`].
    pub fn closes_epoch(&self) -> bool {
        self.is_epoch_close() || self.flags & FLAG_CLOSES_EPOCH != 0
    }
}

/// CLOCK_MONOTONIC in ns, comparable between processes on one machine.
pub fn mono_now_ns() -> u64 {
    use iceoryx2_bb_posix::clock::{ClockType, Time};
    match Time::now_with_clock(ClockType::Monotonic) {
        Ok(t) => t.as_duration().as_nanos() as u64,
        Err(_) => 0,
    }
}

// ---------------------------------------------------------------------------------------
// IMU
// ---------------------------------------------------------------------------------------

/// Capacity of an [`ImuBatch`].
pub const IMU_BATCH: usize = 128;

/// One IMU increment over (t − dt, t], body FRD.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend)]
#[type_name("pignav::ImuSampleWire")]
pub struct ImuSampleWire {
    pub t_s: f64,
    pub dt_s: f64,
    pub dtheta_rad: [f64; 3],
    pub dv_mps: [f64; 3],
}
const _: () = assert!(size_of::<ImuSampleWire>() == 64);

impl From<&ImuIncrement> for ImuSampleWire {
    fn from(i: &ImuIncrement) -> Self {
        ImuSampleWire {
            t_s: i.t_s,
            dt_s: i.dt_s,
            dtheta_rad: i.dtheta_rad.into(),
            dv_mps: i.dv_mps.into(),
        }
    }
}
impl From<&ImuSampleWire> for ImuIncrement {
    fn from(w: &ImuSampleWire) -> Self {
        ImuIncrement {
            t_s: w.t_s,
            dt_s: w.dt_s,
            dtheta_rad: Vector3::from(w.dtheta_rad),
            dv_mps: Vector3::from(w.dv_mps),
        }
    }
}

/// Up to [`IMU_BATCH`] consecutive increments.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("pignav::ImuBatch")]
pub struct ImuBatch {
    pub header: Header,
    pub n: u32,
    pub _pad: u32,
    pub samples: [ImuSampleWire; IMU_BATCH],
}
const _: () = assert!(size_of::<ImuBatch>() == size_of::<Header>() + 8 + 64 * IMU_BATCH);

// ---------------------------------------------------------------------------------------
// Odometer
// ---------------------------------------------------------------------------------------

/// Capacity of an [`OdometerBatch`].
pub const ODOMETER_BATCH: usize = 16;

/// One odometer row: cumulative distance per wheel (m); unused wheels are 0.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend)]
#[type_name("pignav::OdometerSampleWire")]
pub struct OdometerSampleWire {
    pub t_s: f64,
    pub d_m: [f64; MAX_WHEELS],
}
const _: () = assert!(size_of::<OdometerSampleWire>() == 8 + 8 * MAX_WHEELS);

/// Up to [`ODOMETER_BATCH`] odometer rows, all with `wheels` valid wheels.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("pignav::OdometerBatch")]
pub struct OdometerBatch {
    pub header: Header,
    pub n: u32,
    pub wheels: u32,
    pub samples: [OdometerSampleWire; ODOMETER_BATCH],
}
const _: () = assert!(size_of::<OdometerBatch>() == size_of::<Header>() + 8 + 72 * ODOMETER_BATCH);

impl From<&OdometerRecord> for OdometerSampleWire {
    fn from(r: &OdometerRecord) -> Self {
        OdometerSampleWire { t_s: r.t, d_m: r.d }
    }
}
impl OdometerSampleWire {
    pub fn to_record(&self, wheels: u32) -> OdometerRecord {
        OdometerRecord {
            t: self.t_s,
            wheels: (wheels as usize).min(MAX_WHEELS),
            d: self.d_m,
        }
    }
}

// ---------------------------------------------------------------------------------------
// AGM
// ---------------------------------------------------------------------------------------

/// Longest AGM id carried; longer ids are an error at conversion.
pub const AGM_ID_LEN: usize = 32;

/// One above-ground-marker passage (agm.csv row). Coordinates as in the file (degrees, m).
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("pignav::AgmWire")]
pub struct AgmWire {
    pub header: Header,
    /// UTF-8 bytes of the id, zero padded.
    pub id: [u8; AGM_ID_LEN],
    pub id_len: u32,
    pub _pad: u32,
    pub t_s: f64,
    pub lat_deg: f64,
    pub lon_deg: f64,
    pub h_m: f64,
}
const _: () = assert!(size_of::<AgmWire>() == size_of::<Header>() + 32 + 8 + 32);

impl AgmWire {
    /// Fails when the id does not fit in [`AGM_ID_LEN`] bytes.
    pub fn from_record(header: Header, r: &pignav_core::runfolder::AgmRecord) -> Result<Self, String> {
        let bytes = r.id.as_bytes();
        if bytes.len() > AGM_ID_LEN {
            return Err(format!(
                "AGM id '{}' is {} bytes, at most {AGM_ID_LEN} fit",
                r.id,
                bytes.len()
            ));
        }
        let mut id = [0u8; AGM_ID_LEN];
        id[..bytes.len()].copy_from_slice(bytes);
        Ok(AgmWire {
            header,
            id,
            id_len: bytes.len() as u32,
            _pad: 0,
            t_s: r.t,
            lat_deg: r.lat,
            lon_deg: r.lon,
            h_m: r.h,
        })
    }
    pub fn to_record(&self) -> pignav_core::runfolder::AgmRecord {
        let n = (self.id_len as usize).min(AGM_ID_LEN);
        pignav_core::runfolder::AgmRecord {
            t: self.t_s,
            id: String::from_utf8_lossy(&self.id[..n]).into_owned(),
            lat: self.lat_deg,
            lon: self.lon_deg,
            h: self.h_m,
        }
    }
}

// ---------------------------------------------------------------------------------------
// Navigation states (mechanization output)
// ---------------------------------------------------------------------------------------

/// Capacity of a [`NavStateBatch`].
pub const NAV_BATCH: usize = 128;

/// One navigation state plus the bias-compensated specific force and rate over the
/// increment that produced it (what the filter's Φ and the detector need).
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend)]
#[type_name("pignav::NavStateWire")]
pub struct NavStateWire {
    pub t_s: f64,
    pub lat_rad: f64,
    pub lon_rad: f64,
    pub h_m: f64,
    pub v_ned_mps: [f64; 3],
    /// C_b^n, row-major.
    pub c_bn: [f64; 9],
    /// Compensated specific force, body (m/s²).
    pub f_b_mps2: [f64; 3],
    /// Compensated angular rate ω_ib^b (rad/s).
    pub w_b_rad_s: [f64; 3],
}
const _: () = assert!(size_of::<NavStateWire>() == 22 * 8);

impl NavStateWire {
    pub fn new(s: &NavState, f_b_mps2: &Vector3<f64>, w_b_rad_s: &Vector3<f64>) -> Self {
        let mut c_bn = [0.0; 9];
        for r in 0..3 {
            for c in 0..3 {
                c_bn[3 * r + c] = s.c_bn[(r, c)];
            }
        }
        NavStateWire {
            t_s: s.t_s,
            lat_rad: s.lat_rad,
            lon_rad: s.lon_rad,
            h_m: s.h_m,
            v_ned_mps: s.v_ned_mps.into(),
            c_bn,
            f_b_mps2: (*f_b_mps2).into(),
            w_b_rad_s: (*w_b_rad_s).into(),
        }
    }
    pub fn nav_state(&self) -> NavState {
        NavState {
            t_s: self.t_s,
            lat_rad: self.lat_rad,
            lon_rad: self.lon_rad,
            h_m: self.h_m,
            v_ned_mps: Vector3::from(self.v_ned_mps),
            c_bn: Matrix3::from_row_slice(&self.c_bn),
        }
    }
    pub fn f_b_mps2(&self) -> Vector3<f64> {
        Vector3::from(self.f_b_mps2)
    }
    pub fn w_b_rad_s(&self) -> Vector3<f64> {
        Vector3::from(self.w_b_rad_s)
    }
}

/// Up to [`NAV_BATCH`] consecutive navigation states.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("pignav::NavStateBatch")]
pub struct NavStateBatch {
    pub header: Header,
    pub n: u32,
    pub _pad: u32,
    pub states: [NavStateWire; NAV_BATCH],
}
const _: () = assert!(size_of::<NavStateBatch>() == size_of::<Header>() + 8 + 176 * NAV_BATCH);

// ---------------------------------------------------------------------------------------
// Junction detector output
// ---------------------------------------------------------------------------------------

/// One detected junction (a `junctions.csv` row plus a kind code), or — with
/// [`FLAG_WATERMARK`] in the header — only the detector's progress.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend)]
#[type_name("pignav::JunctionWire")]
pub struct JunctionWire {
    pub header: Header,
    pub t_start_s: f64,
    pub t_end_s: f64,
    pub distance_start_m: f64,
    pub distance_end_m: f64,
    pub heading_change_rad: f64,
    pub pitch_change_rad: f64,
    /// Detector-defined junction class (bend, weld, flange…).
    pub junction_kind: u32,
    pub _pad: u32,
}
const _: () = assert!(size_of::<JunctionWire>() == size_of::<Header>() + 56);

/// Progress-only message for a stream that needs no payload type of its own.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend)]
#[type_name("pignav::Watermark")]
pub struct Watermark {
    pub header: Header,
}
const _: () = assert!(size_of::<Watermark>() == size_of::<Header>());

// ---------------------------------------------------------------------------------------
// Feedback: filter → mechanization
// ---------------------------------------------------------------------------------------

/// Closed-loop correction. `header.epoch` = k, the epoch the filter computed it at; the
/// mechanization applies it right before processing epoch `apply_epoch` = k + D (D is the
/// feedback edge's `delay_epochs` in the topology). An all-zero correction is a valid
/// "no correction" decision and must still be sent.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend)]
#[type_name("pignav::CorrectionWire")]
pub struct CorrectionWire {
    pub header: Header,
    pub apply_epoch: u64,
    pub position_error_ned_m: [f64; 3],
    pub velocity_error_ned_mps: [f64; 3],
    pub attitude_error_rad: [f64; 3],
    pub gyro_bias_delta_rad_s: [f64; 3],
    pub gyro_scale_delta: [f64; 3],
    pub accel_bias_delta_mps2: [f64; 3],
}
const _: () = assert!(size_of::<CorrectionWire>() == size_of::<Header>() + 8 + 18 * 8);

impl CorrectionWire {
    pub fn new(header: Header, apply_epoch: u64, c: &NavCorrection) -> Self {
        CorrectionWire {
            header,
            apply_epoch,
            position_error_ned_m: c.position_error_ned_m.into(),
            velocity_error_ned_mps: c.velocity_error_ned_mps.into(),
            attitude_error_rad: c.attitude_error_rad.into(),
            gyro_bias_delta_rad_s: c.gyro_bias_delta_rad_s.into(),
            gyro_scale_delta: c.gyro_scale_delta.into(),
            accel_bias_delta_mps2: c.accel_bias_delta_mps2.into(),
        }
    }
    pub fn correction(&self) -> NavCorrection {
        NavCorrection {
            position_error_ned_m: Vector3::from(self.position_error_ned_m),
            velocity_error_ned_mps: Vector3::from(self.velocity_error_ned_mps),
            attitude_error_rad: Vector3::from(self.attitude_error_rad),
            gyro_bias_delta_rad_s: Vector3::from(self.gyro_bias_delta_rad_s),
            gyro_scale_delta: Vector3::from(self.gyro_scale_delta),
            accel_bias_delta_mps2: Vector3::from(self.accel_bias_delta_mps2),
        }
    }
}

// ---------------------------------------------------------------------------------------
// Latency report
// ---------------------------------------------------------------------------------------

/// Latency quantiles of one stage metric (µs), e.g. for a live monitor.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend)]
#[type_name("pignav::LatencyWire")]
pub struct LatencyWire {
    pub header: Header,
    /// 0 = service time, 1 = age.
    pub metric: u32,
    pub _pad: u32,
    pub count: u64,
    pub p50_us: f64,
    pub p90_us: f64,
    pub p99_us: f64,
    pub p999_us: f64,
    pub max_us: f64,
}
const _: () = assert!(size_of::<LatencyWire>() == size_of::<Header>() + 8 + 8 + 40);

// ---------------------------------------------------------------------------------------
// Filter → smoother: one filter epoch (its smoother record, binary) or a junction.
// ---------------------------------------------------------------------------------------

/// Capacity of [`RecordWire::bytes`]; a filter record (x, packed P, P⁻, Φ) must fit.
pub const RECORD_BYTES: usize = 12_288;

/// `header.kind` of a [`RecordWire`].
pub mod record_kind {
    /// `bytes` is one filter epoch record (the filter crate's `EpochRecord::encode`).
    pub const EPOCH: u32 = 1;
    /// `bytes` is one junction row: six little-endian f64 (t_start, t_end,
    /// distance_start, distance_end, heading_change_deg, pitch_change_deg).
    pub const JUNCTION: u32 = 2;
    /// As [`EPOCH`], and the filter used an absolute position reference (start, AGM,
    /// receiver) in it: the AGM-segment smoother re-smooths back to the previous one.
    pub const EPOCH_REFERENCE: u32 = 3;
}

/// An opaque, length-prefixed record between two stages of the same crate family.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("pignav::RecordWire")]
pub struct RecordWire {
    pub header: Header,
    pub len: u32,
    pub _pad: u32,
    pub bytes: [u8; RECORD_BYTES],
}
const _: () = assert!(size_of::<RecordWire>() == size_of::<Header>() + 8 + RECORD_BYTES);

impl RecordWire {
    /// A record of `kind` holding `bytes`; an error when they do not fit.
    pub fn new(mut header: Header, kind: u32, bytes: &[u8]) -> Result<Self, String> {
        if bytes.len() > RECORD_BYTES {
            return Err(format!(
                "record of {} bytes exceeds RECORD_BYTES = {RECORD_BYTES}",
                bytes.len()
            ));
        }
        header.kind = kind;
        let mut m = zeroed::RecordWire();
        m.header = header;
        m.len = bytes.len() as u32;
        m.bytes[..bytes.len()].copy_from_slice(bytes);
        Ok(m)
    }
    pub fn payload(&self) -> &[u8] {
        &self.bytes[..(self.len as usize).min(RECORD_BYTES)]
    }
}

// ---------------------------------------------------------------------------------------
// Smoother → writer: result rows in file order.
// ---------------------------------------------------------------------------------------

pub const ROW_BATCH: usize = 32;

/// `kind` of a [`RowWire`].
pub mod row_kind {
    /// A `trajectory.csv` row (forward filter).
    pub const FORWARD: u32 = 0;
    /// A `smoothed.csv` row.
    pub const SMOOTHED: u32 = 1;
    /// A `junctions.csv` row in the first six values.
    pub const JUNCTION: u32 = 2;
    /// Every kind a writer accepts.
    pub const ALL: [u32; 3] = [FORWARD, SMOOTHED, JUNCTION];
}

/// One result row: the 14 values of a `trajectory.csv` row in header order, or a
/// junction row in the first six.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend)]
#[type_name("pignav::RowWire")]
pub struct RowWire {
    pub kind: u32,
    pub _pad: u32,
    pub values: [f64; 14],
}

#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("pignav::RowBatch")]
pub struct RowBatch {
    pub header: Header,
    pub n: u32,
    pub _pad: u32,
    pub rows: [RowWire; ROW_BATCH],
}
const _: () = assert!(size_of::<RowBatch>() == size_of::<Header>() + 8 + 120 * ROW_BATCH);

impl RowBatch {
    pub fn empty(header: Header) -> Self {
        Self::marker(header)
    }
    /// Appends one row; false when full.
    pub fn push(&mut self, r: RowWire) -> bool {
        if self.n as usize >= ROW_BATCH {
            return false;
        }
        self.rows[self.n as usize] = r;
        self.n += 1;
        true
    }
    pub fn rows(&self) -> &[RowWire] {
        &self.rows[..(self.n as usize).min(ROW_BATCH)]
    }
}

/// Access to the common header of any wire type.
pub trait Wire: Copy + Send + std::fmt::Debug + 'static {
    fn header(&self) -> &Header;
    fn header_mut(&mut self) -> &mut Header;
    /// A payload-less message (EOS / watermark) of this type.
    fn marker(header: Header) -> Self;
}

/// The wire type inside a [`Message`], borrowed (publishing copies it once, into
/// shared memory).
pub trait WireOf: Sized {
    /// `Err` names the type the message has instead.
    fn of(m: &Message) -> Result<&Self, MsgType>;
    fn into_message(self: Box<Self>) -> Message;
}

/// Generic code over "the wire type named by a [`MsgType`]".
pub trait MsgTypeVisitor {
    type Out;
    fn visit<T: Wire + ZeroCopySend + Into<Message> + WireOf>(self) -> Self::Out;
}

macro_rules! wire_types {
    ($( $variant:ident ( $ty:ident ) = $name:literal, )*) => {
        /// Names of the wire types as used in the topology file (`type = "..."`).
        #[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
        pub enum MsgType { $( $variant, )* }

        impl MsgType {
            pub const ALL: &'static [MsgType] = &[$( MsgType::$variant, )*];
            pub fn name(self) -> &'static str {
                match self { $( MsgType::$variant => $name, )* }
            }
            pub fn from_name(s: &str) -> Option<MsgType> {
                match s { $( $name => Some(MsgType::$variant), )* _ => None }
            }
        }

        /// Any wire message; what the stage loop hands to stage logic. Boxed: moving a
        /// message is then a pointer copy, not the 12 KB of the largest wire type (that
        /// copy per move was 15 % of a max-speed replay's CPU, BENCHMARKS.md).
        #[derive(Debug, Clone, PartialEq)]
        pub enum Message { $( $variant(Box<$ty>), )* }

        impl Message {
            pub fn header(&self) -> &Header {
                match self { $( Message::$variant(m) => &m.header, )* }
            }
            pub fn header_mut(&mut self) -> &mut Header {
                match self { $( Message::$variant(m) => &mut m.header, )* }
            }
            pub fn msg_type(&self) -> MsgType {
                match self { $( Message::$variant(_) => MsgType::$variant, )* }
            }
            /// A payload-less message of type `t`.
            pub fn marker(t: MsgType, header: Header) -> Message {
                match t { $( MsgType::$variant => Message::$variant(Box::new(<$ty as Wire>::marker(header))), )* }
            }
        }

        $(
            impl Wire for $ty {
                fn header(&self) -> &Header { &self.header }
                fn header_mut(&mut self) -> &mut Header { &mut self.header }
                fn marker(header: Header) -> Self {
                    let mut m = zeroed::$ty();
                    m.header = header;
                    m
                }
            }
            impl From<$ty> for Message {
                fn from(m: $ty) -> Message { Message::$variant(Box::new(m)) }
            }
            impl From<Box<$ty>> for Message {
                fn from(m: Box<$ty>) -> Message { Message::$variant(m) }
            }
            impl WireOf for $ty {
                fn of(m: &Message) -> Result<&$ty, MsgType> {
                    match m { Message::$variant(v) => Ok(v), other => Err(other.msg_type()) }
                }
                fn into_message(self: Box<Self>) -> Message { Message::$variant(self) }
            }
        )*

        impl MsgType {
            /// Runs `v` with the concrete wire type of `self` (used to build typed
            /// iceoryx2 ports from the topology).
            pub fn visit<V: MsgTypeVisitor>(self, v: V) -> V::Out {
                match self { $( MsgType::$variant => v.visit::<$ty>(), )* }
            }
        }
    };
}

wire_types! {
    Imu(ImuBatch) = "imu_batch",
    Odometer(OdometerBatch) = "odometer_batch",
    Agm(AgmWire) = "agm",
    NavState(NavStateBatch) = "nav_state_batch",
    Junction(JunctionWire) = "junction",
    Watermark(Watermark) = "watermark",
    Correction(CorrectionWire) = "correction",
    Latency(LatencyWire) = "latency",
    Record(RecordWire) = "record",
    Rows(RowBatch) = "row_batch",
}

/// All-zero values (used for marker messages).
#[allow(non_snake_case)]
mod zeroed {
    use super::*;
    pub fn ImuBatch() -> ImuBatch {
        ImuBatch {
            header: Header::default(),
            n: 0,
            _pad: 0,
            samples: [ImuSampleWire::default(); IMU_BATCH],
        }
    }
    pub fn OdometerBatch() -> OdometerBatch {
        OdometerBatch {
            header: Header::default(),
            n: 0,
            wheels: 0,
            samples: [OdometerSampleWire::default(); ODOMETER_BATCH],
        }
    }
    pub fn AgmWire() -> AgmWire {
        AgmWire {
            header: Header::default(),
            id: [0; AGM_ID_LEN],
            id_len: 0,
            _pad: 0,
            t_s: 0.0,
            lat_deg: 0.0,
            lon_deg: 0.0,
            h_m: 0.0,
        }
    }
    pub fn NavStateBatch() -> NavStateBatch {
        NavStateBatch {
            header: Header::default(),
            n: 0,
            _pad: 0,
            states: [NavStateWire::default(); NAV_BATCH],
        }
    }
    pub fn JunctionWire() -> JunctionWire {
        JunctionWire::default()
    }
    pub fn Watermark() -> Watermark {
        Watermark::default()
    }
    pub fn CorrectionWire() -> CorrectionWire {
        CorrectionWire::default()
    }
    pub fn LatencyWire() -> LatencyWire {
        LatencyWire::default()
    }
    pub fn RecordWire() -> RecordWire {
        RecordWire {
            header: Header::default(),
            len: 0,
            _pad: 0,
            bytes: [0; RECORD_BYTES],
        }
    }
    pub fn RowBatch() -> RowBatch {
        RowBatch {
            header: Header::default(),
            n: 0,
            _pad: 0,
            rows: [RowWire::default(); ROW_BATCH],
        }
    }
}

impl ImuBatch {
    pub fn empty(header: Header) -> Self {
        Self::marker(header)
    }
    /// Appends one increment; false when full.
    pub fn push(&mut self, i: &ImuIncrement) -> bool {
        if self.n as usize >= IMU_BATCH {
            return false;
        }
        self.samples[self.n as usize] = i.into();
        self.n += 1;
        true
    }
    pub fn increments(&self) -> impl Iterator<Item = ImuIncrement> + '_ {
        self.samples[..(self.n as usize).min(IMU_BATCH)]
            .iter()
            .map(ImuIncrement::from)
    }
}

impl NavStateBatch {
    pub fn empty(header: Header) -> Self {
        Self::marker(header)
    }
    /// Appends one state; false when full.
    pub fn push(&mut self, s: NavStateWire) -> bool {
        if self.n as usize >= NAV_BATCH {
            return false;
        }
        self.states[self.n as usize] = s;
        self.n += 1;
        true
    }
    pub fn states(&self) -> &[NavStateWire] {
        &self.states[..(self.n as usize).min(NAV_BATCH)]
    }
}

impl OdometerBatch {
    pub fn empty(header: Header, wheels: u32) -> Self {
        let mut b = Self::marker(header);
        b.wheels = wheels;
        b
    }
    /// Appends one row; false when full.
    pub fn push(&mut self, r: &OdometerRecord) -> bool {
        if self.n as usize >= ODOMETER_BATCH {
            return false;
        }
        self.samples[self.n as usize] = r.into();
        self.n += 1;
        true
    }
    pub fn records(&self) -> impl Iterator<Item = OdometerRecord> + '_ {
        let w = self.wheels;
        self.samples[..(self.n as usize).min(ODOMETER_BATCH)]
            .iter()
            .map(move |s| s.to_record(w))
    }
}

/// Service names, one table. Every name is prefixed with `pignav/<run_id>/` so
/// concurrent runs never share a service.
pub mod services {
    /// Root of every pignav iceoryx2 name.
    pub const ROOT: &str = "pignav";
    /// Pub/sub service of an output: `pignav/<run>/<stage>/<output>`.
    pub fn data(run_id: &str, stage: &str, output: &str) -> String {
        format!("{ROOT}/{run_id}/{stage}/{output}")
    }
    /// Paired event service: the producer notifies after every send.
    pub fn data_event(run_id: &str, stage: &str, output: &str) -> String {
        format!("{}/ev", data(run_id, stage, output))
    }
    /// Start-up handshake: consumers notify their consumer index once connected.
    pub fn ready_event(run_id: &str, stage: &str, output: &str) -> String {
        format!("{}/ready", data(run_id, stage, output))
    }
    /// Node name of a stage process.
    pub fn node(run_id: &str, stage: &str) -> String {
        format!("{ROOT}/{run_id}/{stage}")
    }
    /// Node name of the supervisor.
    pub fn supervisor_node(run_id: &str) -> String {
        format!("{ROOT}/{run_id}/supervisor")
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn imu_round_trip_is_exact() {
        let i = ImuIncrement {
            t_s: 12.345,
            dt_s: 0.01,
            dtheta_rad: Vector3::new(1e-5, -2e-5, 3.5e-4),
            dv_mps: Vector3::new(0.1, -0.2, 9.81e-2),
        };
        let mut b = ImuBatch::empty(Header::new(3, 12.345, 7));
        assert!(b.push(&i));
        let back: Vec<ImuIncrement> = b.increments().collect();
        assert_eq!(back, vec![i]);
        for _ in 1..IMU_BATCH {
            assert!(b.push(&i));
        }
        assert!(!b.push(&i), "65th sample must be refused");
    }

    #[test]
    fn nav_state_and_correction_round_trip_is_exact() {
        let s = NavState {
            t_s: 1.5,
            lat_rad: 0.9,
            lon_rad: 0.1,
            h_m: 120.0,
            v_ned_mps: Vector3::new(1.0, 2.0, 3.0),
            c_bn: Matrix3::new(1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0, 9.0),
        };
        let f = Vector3::new(0.1, 0.2, -9.8);
        let w = Vector3::new(1e-3, 2e-3, 3e-3);
        let wire = NavStateWire::new(&s, &f, &w);
        assert_eq!(wire.c_bn[1], 2.0, "row-major");
        assert_eq!(wire.nav_state(), s);
        assert_eq!(wire.f_b_mps2(), f);
        assert_eq!(wire.w_b_rad_s(), w);
        let c = NavCorrection {
            position_error_ned_m: Vector3::new(1.0, 2.0, 3.0),
            velocity_error_ned_mps: Vector3::new(4.0, 5.0, 6.0),
            attitude_error_rad: Vector3::new(7.0, 8.0, 9.0),
            gyro_bias_delta_rad_s: Vector3::new(10.0, 11.0, 12.0),
            gyro_scale_delta: Vector3::new(16.0, 17.0, 18.0),
            accel_bias_delta_mps2: Vector3::new(13.0, 14.0, 15.0),
        };
        let cw = CorrectionWire::new(Header::new(4, 0.0, 0), 6, &c);
        assert_eq!(cw.correction(), c);
        assert_eq!(cw.apply_epoch, 6);
    }

    #[test]
    fn agm_and_odometer_round_trip_and_long_id_is_an_error() {
        let r = pignav_core::runfolder::AgmRecord {
            t: 3.0,
            id: "AGM-17".into(),
            lat: 52.1,
            lon: 4.3,
            h: -1.0,
        };
        let w = AgmWire::from_record(Header::default(), &r).unwrap();
        assert_eq!(w.to_record(), r);
        let long = pignav_core::runfolder::AgmRecord {
            id: "x".repeat(33),
            ..r
        };
        let e = AgmWire::from_record(Header::default(), &long).unwrap_err();
        assert!(e.contains("33 bytes"), "{e}");
        let mut d = [0.0; MAX_WHEELS];
        d[..3].copy_from_slice(&[1.0, 2.0, 3.0]);
        let o = OdometerRecord { t: 2.0, wheels: 3, d };
        let mut b = OdometerBatch::empty(Header::default(), 3);
        assert!(b.push(&o));
        assert_eq!(b.records().collect::<Vec<_>>(), vec![o]);
    }

    #[test]
    fn type_names_round_trip_and_markers_carry_header() {
        for t in MsgType::ALL {
            assert_eq!(MsgType::from_name(t.name()), Some(*t));
            let mut h = Header::new(9, 1.0, 2);
            h.flags = FLAG_EOS;
            let m = Message::marker(*t, h);
            assert_eq!(m.msg_type(), *t);
            assert!(m.header().is_eos());
        }
        assert_eq!(MsgType::from_name("nope"), None);
    }
}
