//! Live sensor frames: the binary layout acquisition hardware sends over UDP, one frame
//! per datagram, and its parser [`parse_frame`] and encoder [`encode_frame`].
//!
//! Consumes/emits: bytes ↔ [`Frame`]. Turning frames into the [`SensorEvent`] stream is
//! [`crate::live`]'s job.
//!
//! # Layout (version 1, all integers and floats little-endian, no padding)
//!
//! Header, 16 bytes:
//!
//! | offset | size | field |
//! |---|---|---|
//! | 0 | 4 | magic `b"PGNV"` (`50 47 4E 56`) |
//! | 4 | 1 | version, `1` |
//! | 5 | 1 | frame type: `1` IMU, `2` odometer, `3` AGM, `4` end of run |
//! | 6 | 2 | payload length `L` (u16): bytes after the header; the datagram is exactly `16 + L` |
//! | 8 | 8 | sequence number (u64), per stream: the IMU, odometer and AGM streams each count 0, 1, 2, … |
//!
//! Payloads (offsets from the start of the payload; f64 = IEEE 754 binary64; every f64 must be finite):
//!
//! - IMU (type 1), L = 57: `t` f64 (s) @0; three gyro values f64 @8 (rad/s in rates form,
//!   rad in increments form); three accelerometer values f64 @32 (m/s² rates, m/s
//!   increments); form u8 @56: `0` rates sampled at `t`, `1` increments over (t_prev, t].
//!   As in `imu.csv`, the first IMU frame of a run only opens the first interval.
//! - Odometer (type 2), L = 9 + 8·n: `t` f64 @0; wheel count n u8 @8 (1..=8); n cumulative
//!   wheel distances f64 (m) @9.
//! - AGM (type 3), L = 33 + k: `t` f64 @0; `lat` f64 (deg) @8; `lon` f64 (deg) @16; `h` f64
//!   (m) @24; id length k u8 @32 (1..=32); k bytes of UTF-8 id (no control characters) @33.
//! - End of run (type 4), L = 24: frames sent on the IMU, odometer and AGM streams, three
//!   u64 @0, @8, @16 — so frames lost at the very end are counted too. Its own sequence
//!   number is 0 (it may be repeated; receivers use the first).
//!
//! A frame that breaks any rule is a [`FrameError`] naming the rule; nothing here panics.

use crate::SensorEvent;
use pignav_core::imu::ImuIncrement;
use pignav_core::runfolder::{AgmRecord, ImuForm, ImuRecord, OdometerRecord, MAX_WHEELS};

/// First four bytes of every frame.
pub const MAGIC: [u8; 4] = *b"PGNV";

/// A byte stream of concatenated frames (a capture, a fuzz input) cut before every
/// [`MAGIC`]: the first piece is whatever precedes the first magic (skipped when empty),
/// each later piece starts with it. A frame whose payload holds the magic is cut too, and
/// the pieces then read as malformed datagrams, as they would on the wire.
pub fn split_before_magic(data: &[u8]) -> Vec<&[u8]> {
    let mut starts: Vec<usize> = (0..data.len().saturating_sub(3))
        .filter(|&i| data[i..i + 4] == MAGIC)
        .collect();
    if starts.first() != Some(&0) {
        starts.insert(0, 0);
    }
    starts.push(data.len());
    starts
        .windows(2)
        .map(|w| &data[w[0]..w[1]])
        .filter(|d| !d.is_empty())
        .collect()
}
/// The layout version this module reads and writes.
pub const VERSION: u8 = 1;
/// Bytes before the payload.
pub const HEADER_LEN: usize = 16;
/// Longest AGM id (bytes), the same bound as the engine's wire message.
pub const MAX_AGM_ID_LEN: usize = 32;
const IMU_LEN: usize = 57;
const ODOMETER_FIXED_LEN: usize = 9;
const AGM_FIXED_LEN: usize = 33;
const END_LEN: usize = 24;
/// Longest valid frame (an odometer frame with 8 wheels).
pub const MAX_FRAME_LEN: usize = HEADER_LEN + ODOMETER_FIXED_LEN + 8 * MAX_WHEELS;

const WHEEL_FIELDS: [&str; MAX_WHEELS] = ["d1", "d2", "d3", "d4", "d5", "d6", "d7", "d8"];

/// The three sensor streams, each with its own sequence numbers.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Stream {
    Imu = 0,
    Odometer = 1,
    Agm = 2,
}

impl Stream {
    pub const ALL: [Stream; 3] = [Stream::Imu, Stream::Odometer, Stream::Agm];

    pub fn name(self) -> &'static str {
        match self {
            Stream::Imu => "imu",
            Stream::Odometer => "odometer",
            Stream::Agm => "agm",
        }
    }
}

/// One IMU sample as the hardware sends it (either `imu.csv` form).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ImuSample {
    pub form: ImuForm,
    pub rec: ImuRecord,
}

impl ImuSample {
    /// The increments-form sample that carries `inc` (its interval starts at the previous sample).
    pub fn from_increment(inc: &ImuIncrement) -> Self {
        let (g, a) = (inc.dtheta_rad, inc.dv_mps);
        Self {
            form: ImuForm::Increments,
            rec: ImuRecord {
                t: inc.t_s,
                gyro: [g.x, g.y, g.z],
                accel: [a.x, a.y, a.z],
            },
        }
    }

    /// The all-zero sample that opens the interval of the first increment, at
    /// `t0 = t − dt`. When `dt` itself was `t − t_prev` (as `RunReplay` computes it), the
    /// receiver's `t − t0` gives back `dt` bit for bit (checked on random pairs in the tests).
    pub fn opening(first: &ImuIncrement) -> Self {
        let t0 = first.t_s - first.dt_s;
        Self {
            form: ImuForm::Increments,
            rec: ImuRecord {
                t: t0,
                ..Default::default()
            },
        }
    }
}

/// End-of-run frame: how many frames the sender sent on each stream.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct EndOfRun {
    /// Indexed by [`Stream`] (`Stream::Imu as usize`, …).
    pub sent: [u64; 3],
}

/// A frame's content.
#[derive(Debug, Clone, PartialEq)]
pub enum FrameBody {
    Imu(ImuSample),
    Odometer(OdometerRecord),
    Agm(AgmRecord),
    EndOfRun(EndOfRun),
}

impl FrameBody {
    fn type_code(&self) -> u8 {
        match self {
            FrameBody::Imu(_) => 1,
            FrameBody::Odometer(_) => 2,
            FrameBody::Agm(_) => 3,
            FrameBody::EndOfRun(_) => 4,
        }
    }

    /// The sensor stream this frame belongs to (None for end of run).
    pub fn stream(&self) -> Option<Stream> {
        match self {
            FrameBody::Imu(_) => Some(Stream::Imu),
            FrameBody::Odometer(_) => Some(Stream::Odometer),
            FrameBody::Agm(_) => Some(Stream::Agm),
            FrameBody::EndOfRun(_) => None,
        }
    }
}

/// One datagram.
#[derive(Debug, Clone, PartialEq)]
pub struct Frame {
    /// Sequence number within the frame's stream.
    pub seq: u64,
    pub body: FrameBody,
}

/// Why bytes are not a frame (or a frame cannot be encoded).
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum FrameError {
    #[error("short frame: {len} bytes, the header alone is 16")]
    Short { len: usize },
    #[error("bad magic {found:02x?}, expected \"PGNV\"")]
    BadMagic { found: [u8; 4] },
    #[error("unsupported version {found}, expected 1")]
    BadVersion { found: u8 },
    #[error("unknown frame type {found}")]
    UnknownType { found: u8 },
    #[error("header declares a {declared}-byte payload, the datagram carries {actual}")]
    LengthMismatch { declared: usize, actual: usize },
    #[error("{kind} payload is {len} bytes, expected {expected}")]
    BadPayloadLength {
        kind: &'static str,
        len: usize,
        expected: usize,
    },
    #[error("{kind}: field '{field}' is not a finite number")]
    NotFinite { kind: &'static str, field: &'static str },
    #[error("imu: unknown form {found} (0 = rates, 1 = increments)")]
    BadImuForm { found: u8 },
    #[error("odometer: {found} wheels, expected 1..=8")]
    BadWheelCount { found: u8 },
    #[error("agm: id of {len} bytes, expected 1..=32")]
    BadAgmIdLength { len: usize },
    #[error("agm: id is not UTF-8 text without control characters")]
    BadAgmId,
}

/// Reads one frame from a whole datagram.
pub fn parse_frame(bytes: &[u8]) -> Result<Frame, FrameError> {
    if bytes.len() < HEADER_LEN {
        return Err(FrameError::Short { len: bytes.len() });
    }
    let magic = [bytes[0], bytes[1], bytes[2], bytes[3]];
    if magic != MAGIC {
        return Err(FrameError::BadMagic { found: magic });
    }
    if bytes[4] != VERSION {
        return Err(FrameError::BadVersion { found: bytes[4] });
    }
    let kind = bytes[5];
    if !(1..=4).contains(&kind) {
        return Err(FrameError::UnknownType { found: kind });
    }
    let declared = u16::from_le_bytes([bytes[6], bytes[7]]) as usize;
    let payload = &bytes[HEADER_LEN..];
    if declared != payload.len() {
        return Err(FrameError::LengthMismatch {
            declared,
            actual: payload.len(),
        });
    }
    let seq = u64_at(bytes, 8);
    let body = match kind {
        1 => FrameBody::Imu(parse_imu(payload)?),
        2 => FrameBody::Odometer(parse_odometer(payload)?),
        3 => FrameBody::Agm(parse_agm(payload)?),
        _ => FrameBody::EndOfRun(parse_end(payload)?),
    };
    Ok(Frame { seq, body })
}

/// Writes one frame; refuses what [`parse_frame`] would refuse.
pub fn encode_frame(frame: &Frame) -> Result<Vec<u8>, FrameError> {
    let mut out = Vec::with_capacity(MAX_FRAME_LEN);
    out.extend_from_slice(&MAGIC);
    out.push(VERSION);
    out.push(frame.body.type_code());
    out.extend_from_slice(&[0, 0]);
    out.extend_from_slice(&frame.seq.to_le_bytes());
    match &frame.body {
        FrameBody::Imu(s) => encode_imu(&mut out, s)?,
        FrameBody::Odometer(o) => encode_odometer(&mut out, o)?,
        FrameBody::Agm(a) => encode_agm(&mut out, a)?,
        FrameBody::EndOfRun(e) => e
            .sent
            .iter()
            .for_each(|n| out.extend_from_slice(&n.to_le_bytes())),
    }
    let len = (out.len() - HEADER_LEN) as u16;
    out[6..8].copy_from_slice(&len.to_le_bytes());
    Ok(out)
}

/// Hands out per-stream sequence numbers and remembers how many frames each stream sent.
#[derive(Debug, Clone, Default)]
pub struct Sequencer {
    next: [u64; 3],
}

impl Sequencer {
    /// The body as the next frame of its stream.
    pub fn frame(&mut self, body: FrameBody) -> Frame {
        let seq = match body.stream() {
            Some(s) => {
                let n = self.next[s as usize];
                self.next[s as usize] += 1;
                n
            }
            None => 0,
        };
        Frame { seq, body }
    }

    /// The end-of-run frame with the counts so far.
    pub fn end_of_run(&self) -> Frame {
        Frame {
            seq: 0,
            body: FrameBody::EndOfRun(EndOfRun { sent: self.next }),
        }
    }
}

/// Turns a [`SensorEvent`] stream (e.g. a [`crate::RunReplay`]) into the frames hardware
/// would have sent: IMU increments in increments form, preceded by the sample that opens
/// the first interval.
#[derive(Debug, Clone, Default)]
pub struct EventFramer {
    seq: Sequencer,
    imu_opened: bool,
}

impl EventFramer {
    /// The frames (one, or two for the first IMU event) that carry `event`.
    pub fn frames(&mut self, event: &SensorEvent) -> Vec<Frame> {
        let mut out = Vec::with_capacity(2);
        match event {
            SensorEvent::Imu(inc) => {
                if !self.imu_opened {
                    self.imu_opened = true;
                    out.push(self.seq.frame(FrameBody::Imu(ImuSample::opening(inc))));
                }
                out.push(self.seq.frame(FrameBody::Imu(ImuSample::from_increment(inc))));
            }
            SensorEvent::Odometer(o) => out.push(self.seq.frame(FrameBody::Odometer(*o))),
            SensorEvent::Agm(a) => out.push(self.seq.frame(FrameBody::Agm(a.clone()))),
        }
        out
    }

    pub fn end_of_run(&self) -> Frame {
        self.seq.end_of_run()
    }
}

fn u64_at(b: &[u8], at: usize) -> u64 {
    let mut a = [0u8; 8];
    a.copy_from_slice(&b[at..at + 8]);
    u64::from_le_bytes(a)
}

fn finite_at(b: &[u8], at: usize, kind: &'static str, field: &'static str) -> Result<f64, FrameError> {
    let v = f64::from_bits(u64_at(b, at));
    if v.is_finite() {
        Ok(v)
    } else {
        Err(FrameError::NotFinite { kind, field })
    }
}

fn check_finite(v: f64, kind: &'static str, field: &'static str) -> Result<f64, FrameError> {
    if v.is_finite() {
        Ok(v)
    } else {
        Err(FrameError::NotFinite { kind, field })
    }
}

fn payload_len(kind: &'static str, len: usize, expected: usize) -> Result<(), FrameError> {
    if len == expected {
        Ok(())
    } else {
        Err(FrameError::BadPayloadLength { kind, len, expected })
    }
}

fn form_code(form: ImuForm) -> u8 {
    match form {
        ImuForm::Rates => 0,
        ImuForm::Increments => 1,
    }
}

fn parse_imu(p: &[u8]) -> Result<ImuSample, FrameError> {
    payload_len("imu", p.len(), IMU_LEN)?;
    let form = match p[56] {
        0 => ImuForm::Rates,
        1 => ImuForm::Increments,
        found => return Err(FrameError::BadImuForm { found }),
    };
    let names = form.header();
    let mut v = [0.0; 7];
    for (i, x) in v.iter_mut().enumerate() {
        *x = finite_at(p, 8 * i, "imu", names[i])?;
    }
    Ok(ImuSample {
        form,
        rec: ImuRecord {
            t: v[0],
            gyro: [v[1], v[2], v[3]],
            accel: [v[4], v[5], v[6]],
        },
    })
}

fn encode_imu(out: &mut Vec<u8>, s: &ImuSample) -> Result<(), FrameError> {
    let names = s.form.header();
    let r = &s.rec;
    let values = [
        r.t, r.gyro[0], r.gyro[1], r.gyro[2], r.accel[0], r.accel[1], r.accel[2],
    ];
    for (v, name) in values.iter().zip(names) {
        out.extend_from_slice(&check_finite(*v, "imu", name)?.to_le_bytes());
    }
    out.push(form_code(s.form));
    Ok(())
}

fn parse_odometer(p: &[u8]) -> Result<OdometerRecord, FrameError> {
    if p.len() < ODOMETER_FIXED_LEN {
        // The smallest valid payload: one wheel.
        return Err(FrameError::BadPayloadLength {
            kind: "odometer",
            len: p.len(),
            expected: ODOMETER_FIXED_LEN + 8,
        });
    }
    let wheels = p[8];
    if wheels == 0 || wheels as usize > MAX_WHEELS {
        return Err(FrameError::BadWheelCount { found: wheels });
    }
    let n = wheels as usize;
    payload_len("odometer", p.len(), ODOMETER_FIXED_LEN + 8 * n)?;
    let mut rec = OdometerRecord {
        t: finite_at(p, 0, "odometer", "t")?,
        wheels: n,
        d: [0.0; MAX_WHEELS],
    };
    for (i, (d, name)) in rec.d.iter_mut().zip(WHEEL_FIELDS).take(n).enumerate() {
        *d = finite_at(p, ODOMETER_FIXED_LEN + 8 * i, "odometer", name)?;
    }
    Ok(rec)
}

fn encode_odometer(out: &mut Vec<u8>, o: &OdometerRecord) -> Result<(), FrameError> {
    if o.wheels == 0 || o.wheels > MAX_WHEELS {
        return Err(FrameError::BadWheelCount {
            found: o.wheels.min(255) as u8,
        });
    }
    out.extend_from_slice(&check_finite(o.t, "odometer", "t")?.to_le_bytes());
    out.push(o.wheels as u8);
    for (d, name) in o.distances().iter().zip(WHEEL_FIELDS) {
        out.extend_from_slice(&check_finite(*d, "odometer", name)?.to_le_bytes());
    }
    Ok(())
}

fn valid_id(id: &str) -> Result<(), FrameError> {
    if id.is_empty() || id.len() > MAX_AGM_ID_LEN {
        return Err(FrameError::BadAgmIdLength { len: id.len() });
    }
    if id.chars().any(char::is_control) {
        return Err(FrameError::BadAgmId);
    }
    Ok(())
}

fn parse_agm(p: &[u8]) -> Result<AgmRecord, FrameError> {
    if p.len() < AGM_FIXED_LEN {
        // The smallest valid payload: a one-byte id.
        return Err(FrameError::BadPayloadLength {
            kind: "agm",
            len: p.len(),
            expected: AGM_FIXED_LEN + 1,
        });
    }
    let k = p[32] as usize;
    if k == 0 || k > MAX_AGM_ID_LEN {
        return Err(FrameError::BadAgmIdLength { len: k });
    }
    payload_len("agm", p.len(), AGM_FIXED_LEN + k)?;
    let id = std::str::from_utf8(&p[AGM_FIXED_LEN..]).map_err(|_| FrameError::BadAgmId)?;
    valid_id(id)?;
    Ok(AgmRecord {
        t: finite_at(p, 0, "agm", "t")?,
        id: id.to_owned(),
        lat: finite_at(p, 8, "agm", "lat")?,
        lon: finite_at(p, 16, "agm", "lon")?,
        h: finite_at(p, 24, "agm", "h")?,
    })
}

fn encode_agm(out: &mut Vec<u8>, a: &AgmRecord) -> Result<(), FrameError> {
    valid_id(&a.id)?;
    for (v, name) in [(a.t, "t"), (a.lat, "lat"), (a.lon, "lon"), (a.h, "h")] {
        out.extend_from_slice(&check_finite(v, "agm", name)?.to_le_bytes());
    }
    out.push(a.id.len() as u8);
    out.extend_from_slice(a.id.as_bytes());
    Ok(())
}

fn parse_end(p: &[u8]) -> Result<EndOfRun, FrameError> {
    payload_len("end-of-run", p.len(), END_LEN)?;
    Ok(EndOfRun {
        sent: [u64_at(p, 0), u64_at(p, 8), u64_at(p, 16)],
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn imu_frame(form: ImuForm) -> Frame {
        Frame {
            seq: 7,
            body: FrameBody::Imu(ImuSample {
                form,
                rec: ImuRecord {
                    t: 12.0025,
                    gyro: [1e-4, -0.0, f64::MIN_POSITIVE / 4.0],
                    accel: [f64::MAX, -9.80665, 0.1 + 0.2],
                },
            }),
        }
    }

    fn odometer_frame(wheels: usize) -> Frame {
        let mut d = [0.0; MAX_WHEELS];
        for (i, x) in d.iter_mut().enumerate().take(wheels) {
            *x = 100.0 / 3.0 + i as f64;
        }
        Frame {
            seq: u64::MAX,
            body: FrameBody::Odometer(OdometerRecord { t: 3.25, wheels, d }),
        }
    }

    fn agm_frame(id: &str) -> Frame {
        Frame {
            seq: 2,
            body: FrameBody::Agm(AgmRecord {
                t: 600.5,
                id: id.to_owned(),
                lat: 45.123456789012345,
                lon: -75.987654321,
                h: 80.25,
            }),
        }
    }

    fn end_frame() -> Frame {
        Frame {
            seq: 0,
            body: FrameBody::EndOfRun(EndOfRun {
                sent: [240_001, 60_000, 3],
            }),
        }
    }

    fn all_frames() -> Vec<Frame> {
        vec![
            imu_frame(ImuForm::Rates),
            imu_frame(ImuForm::Increments),
            odometer_frame(1),
            odometer_frame(2),
            odometer_frame(8),
            agm_frame("A"),
            agm_frame("AGM-17 Ω north bank 0123456789"),
            end_frame(),
        ]
    }

    /// Bit-level comparison (PartialEq would accept 0.0 for -0.0).
    fn debug_bits(f: &Frame) -> String {
        let bytes = encode_frame(f).unwrap();
        bytes.iter().map(|b| format!("{b:02x}")).collect()
    }

    #[test]
    fn every_frame_kind_round_trips_exactly() {
        for f in all_frames() {
            let bytes = encode_frame(&f).unwrap();
            let back = parse_frame(&bytes).unwrap();
            assert_eq!(back, f);
            assert_eq!(debug_bits(&back), debug_bits(&f));
            assert_eq!(encode_frame(&back).unwrap(), bytes);
        }
    }

    #[test]
    fn header_and_payload_sit_where_the_layout_says() {
        let b = encode_frame(&imu_frame(ImuForm::Increments)).unwrap();
        assert_eq!(b.len(), HEADER_LEN + 57);
        assert_eq!(&b[0..8], &[b'P', b'G', b'N', b'V', 1, 1, 57, 0]);
        assert_eq!(&b[8..16], &7u64.to_le_bytes());
        assert_eq!(&b[16..24], &12.0025f64.to_le_bytes());
        assert_eq!(&b[16 + 48..16 + 56], &(0.1f64 + 0.2).to_le_bytes());
        assert_eq!(b[16 + 56], 1);
        let o = encode_frame(&odometer_frame(2)).unwrap();
        assert_eq!((o[5], o[6], o.len()), (2, 25, 16 + 25));
        assert_eq!(o[16 + 8], 2);
        assert_eq!(&o[16 + 17..16 + 25], &(100.0f64 / 3.0 + 1.0).to_le_bytes());
        let a = encode_frame(&agm_frame("AB")).unwrap();
        assert_eq!((a[5], a[6], a.len()), (3, 35, 16 + 35));
        assert_eq!(&a[16 + 8..16 + 16], &45.123456789012345f64.to_le_bytes());
        assert_eq!((a[16 + 32], &a[16 + 33..]), (2, &b"AB"[..]));
        let e = encode_frame(&end_frame()).unwrap();
        assert_eq!((e[5], e[6], e.len()), (4, 24, 40));
        assert_eq!(&e[16 + 8..16 + 16], &60_000u64.to_le_bytes());
    }

    fn imu_bytes() -> Vec<u8> {
        encode_frame(&imu_frame(ImuForm::Rates)).unwrap()
    }

    /// Rewrites the payload length field to match a changed payload.
    fn with_payload(mut b: Vec<u8>, payload: &[u8]) -> Vec<u8> {
        b.truncate(HEADER_LEN);
        b.extend_from_slice(payload);
        let n = payload.len() as u16;
        b[6..8].copy_from_slice(&n.to_le_bytes());
        b
    }

    #[test]
    fn a_short_datagram_is_short() {
        assert_eq!(
            parse_frame(&imu_bytes()[..15]),
            Err(FrameError::Short { len: 15 })
        );
        assert_eq!(parse_frame(&[]), Err(FrameError::Short { len: 0 }));
    }

    #[test]
    fn bad_magic_is_reported_with_the_bytes_found() {
        let mut b = imu_bytes();
        b[0] = b'X';
        let e = parse_frame(&b).unwrap_err();
        assert_eq!(e, FrameError::BadMagic { found: *b"XGNV" });
        assert_eq!(e.to_string(), "bad magic [58, 47, 4e, 56], expected \"PGNV\"");
    }

    #[test]
    fn another_version_is_refused() {
        let mut b = imu_bytes();
        b[4] = 2;
        assert_eq!(parse_frame(&b), Err(FrameError::BadVersion { found: 2 }));
    }

    #[test]
    fn unknown_frame_types_are_refused() {
        for t in [0u8, 5, 255] {
            let mut b = imu_bytes();
            b[5] = t;
            assert_eq!(parse_frame(&b), Err(FrameError::UnknownType { found: t }));
        }
    }

    #[test]
    fn declared_length_must_match_the_datagram() {
        let b = imu_bytes();
        assert_eq!(
            parse_frame(&b[..b.len() - 1]),
            Err(FrameError::LengthMismatch {
                declared: 57,
                actual: 56
            })
        );
        let mut longer = b.clone();
        longer.push(0);
        assert_eq!(
            parse_frame(&longer),
            Err(FrameError::LengthMismatch {
                declared: 57,
                actual: 58
            })
        );
    }

    #[test]
    fn a_consistent_header_with_a_wrong_payload_size_is_refused_per_kind() {
        let b = imu_bytes();
        let short = with_payload(b.clone(), &b[HEADER_LEN..b.len() - 8]);
        let e = parse_frame(&short).unwrap_err();
        assert_eq!(
            e,
            FrameError::BadPayloadLength {
                kind: "imu",
                len: 49,
                expected: 57
            }
        );
        assert_eq!(e.to_string(), "imu payload is 49 bytes, expected 57");
        let o = encode_frame(&odometer_frame(2)).unwrap();
        let cut = with_payload(o.clone(), &o[HEADER_LEN..HEADER_LEN + 17]);
        assert_eq!(
            parse_frame(&cut),
            Err(FrameError::BadPayloadLength {
                kind: "odometer",
                len: 17,
                expected: 25
            })
        );
        let tiny = with_payload(o, &[0; 8]);
        assert_eq!(
            parse_frame(&tiny),
            Err(FrameError::BadPayloadLength {
                kind: "odometer",
                len: 8,
                expected: 17
            })
        );
        let a = encode_frame(&agm_frame("AB")).unwrap();
        let cut = with_payload(a.clone(), &a[HEADER_LEN..HEADER_LEN + 34]);
        assert_eq!(
            parse_frame(&cut),
            Err(FrameError::BadPayloadLength {
                kind: "agm",
                len: 34,
                expected: 35
            })
        );
        let tiny = with_payload(a, &[0; 20]);
        assert_eq!(
            parse_frame(&tiny),
            Err(FrameError::BadPayloadLength {
                kind: "agm",
                len: 20,
                expected: 34
            })
        );
        let e = encode_frame(&end_frame()).unwrap();
        let cut = with_payload(e.clone(), &e[HEADER_LEN..HEADER_LEN + 16]);
        assert_eq!(
            parse_frame(&cut),
            Err(FrameError::BadPayloadLength {
                kind: "end-of-run",
                len: 16,
                expected: 24
            })
        );
    }

    #[test]
    fn nan_and_infinity_are_refused_naming_the_field() {
        let mut b = imu_bytes();
        b[HEADER_LEN + 24..HEADER_LEN + 32].copy_from_slice(&f64::NAN.to_le_bytes());
        let e = parse_frame(&b).unwrap_err();
        assert_eq!(
            e,
            FrameError::NotFinite {
                kind: "imu",
                field: "gz"
            }
        );
        assert_eq!(e.to_string(), "imu: field 'gz' is not a finite number");
        let mut inc = encode_frame(&imu_frame(ImuForm::Increments)).unwrap();
        inc[HEADER_LEN..HEADER_LEN + 8].copy_from_slice(&f64::INFINITY.to_le_bytes());
        assert_eq!(
            parse_frame(&inc),
            Err(FrameError::NotFinite {
                kind: "imu",
                field: "t"
            })
        );
        let mut o = encode_frame(&odometer_frame(3)).unwrap();
        o[HEADER_LEN + 17..HEADER_LEN + 25].copy_from_slice(&f64::NEG_INFINITY.to_le_bytes());
        assert_eq!(
            parse_frame(&o),
            Err(FrameError::NotFinite {
                kind: "odometer",
                field: "d2"
            })
        );
        let mut a = encode_frame(&agm_frame("A")).unwrap();
        a[HEADER_LEN + 16..HEADER_LEN + 24].copy_from_slice(&f64::NAN.to_le_bytes());
        assert_eq!(
            parse_frame(&a),
            Err(FrameError::NotFinite {
                kind: "agm",
                field: "lon"
            })
        );
    }

    #[test]
    fn an_unknown_imu_form_is_refused() {
        let mut b = imu_bytes();
        b[HEADER_LEN + 56] = 2;
        assert_eq!(parse_frame(&b), Err(FrameError::BadImuForm { found: 2 }));
    }

    #[test]
    fn wheel_counts_outside_1_to_8_are_refused() {
        for n in [0u8, 9] {
            let mut o = encode_frame(&odometer_frame(1)).unwrap();
            o[HEADER_LEN + 8] = n;
            assert_eq!(parse_frame(&o), Err(FrameError::BadWheelCount { found: n }));
        }
    }

    #[test]
    fn agm_ids_must_be_1_to_32_bytes_of_printable_utf8() {
        let a = encode_frame(&agm_frame("A")).unwrap();
        let mut empty = with_payload(a.clone(), &a[HEADER_LEN..HEADER_LEN + 33]);
        empty[HEADER_LEN + 32] = 0;
        assert_eq!(parse_frame(&empty), Err(FrameError::BadAgmIdLength { len: 0 }));
        let mut long = a[HEADER_LEN..HEADER_LEN + 33].to_vec();
        long[32] = 33;
        long.extend_from_slice(&[b'x'; 33]);
        assert_eq!(
            parse_frame(&with_payload(a.clone(), &long)),
            Err(FrameError::BadAgmIdLength { len: 33 })
        );
        let mut bad = a.clone();
        *bad.last_mut().unwrap() = 0xff;
        assert_eq!(parse_frame(&bad), Err(FrameError::BadAgmId));
        let mut ctrl = a;
        *ctrl.last_mut().unwrap() = b'\n';
        assert_eq!(parse_frame(&ctrl), Err(FrameError::BadAgmId));
    }

    #[test]
    fn the_encoder_refuses_what_the_parser_would() {
        let mut f = agm_frame(&"x".repeat(33));
        assert_eq!(encode_frame(&f), Err(FrameError::BadAgmIdLength { len: 33 }));
        f = imu_frame(ImuForm::Increments);
        if let FrameBody::Imu(s) = &mut f.body {
            s.rec.accel[1] = f64::NAN;
        }
        assert_eq!(
            encode_frame(&f),
            Err(FrameError::NotFinite {
                kind: "imu",
                field: "dvy"
            })
        );
        f = odometer_frame(1);
        if let FrameBody::Odometer(o) = &mut f.body {
            o.wheels = 9;
        }
        assert_eq!(encode_frame(&f), Err(FrameError::BadWheelCount { found: 9 }));
    }

    #[test]
    fn sequence_numbers_count_per_stream_and_end_of_run_reports_them() {
        let mut s = Sequencer::default();
        let imu = FrameBody::Imu(ImuSample {
            form: ImuForm::Rates,
            rec: ImuRecord::default(),
        });
        let odo = odometer_frame(1).body;
        let seqs: Vec<u64> = [imu.clone(), odo.clone(), imu.clone(), imu, odo]
            .into_iter()
            .map(|b| s.frame(b).seq)
            .collect();
        assert_eq!(seqs, vec![0, 0, 1, 2, 1]);
        assert_eq!(
            s.end_of_run().body,
            FrameBody::EndOfRun(EndOfRun { sent: [3, 2, 0] })
        );
    }

    #[test]
    fn the_opening_sample_reproduces_the_first_interval_bit_for_bit() {
        // A xorshift stream of (t_prev, t) pairs over many magnitudes.
        let mut x = 0x9e37_79b9_7f4a_7c15u64;
        let mut uniform = || {
            x ^= x << 13;
            x ^= x >> 7;
            x ^= x << 17;
            (x >> 11) as f64 / (1u64 << 53) as f64
        };
        for _ in 0..200_000 {
            let t_prev = uniform() * 10f64.powf(uniform() * 12.0 - 6.0);
            let t = t_prev + uniform() * 10f64.powf(uniform() * 8.0 - 6.0);
            let dt = t - t_prev;
            if dt <= 0.0 {
                continue;
            }
            let inc = ImuIncrement {
                t_s: t,
                dt_s: dt,
                ..Default::default()
            };
            let open = ImuSample::opening(&inc);
            assert_eq!(t - open.rec.t, dt, "t_prev {t_prev} t {t}");
            assert_eq!(open.rec.gyro, [0.0; 3]);
        }
    }
}
