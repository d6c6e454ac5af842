//! Live ingest: UDP frames ([`crate::udp`]) as the same [`SensorEvent`] stream a
//! [`crate::RunReplay`] gives for a run folder.
//!
//! Consumes datagrams on a bound UDP socket until the end-of-run frame; emits
//! time-ordered events (equal times: IMU, odometer, AGM — as `RunReplay`). UDP has no flow
//! control, so a thread does nothing but receive (socket buffer enlarged with SO_RCVBUF
//! through `socket2`) into a bounded queue; a full queue drops the frame and counts it.
//!
//! Every loss is counted, never fatal: sequence gaps per stream (and, from the end-of-run
//! frame's counts, frames lost at the end), malformed datagrams with their reason, frames
//! the merge cannot place (time not increasing on its stream, older than what was already
//! emitted, an IMU form change, a repeated sequence number).

use crate::udp::{parse_frame, Frame, FrameBody, FrameError, Stream, MAX_FRAME_LEN};
use crate::{SampleLimits, SensorEvent};
use crossbeam_channel::{Receiver, RecvTimeoutError, Sender, TrySendError};
use pignav_core::imu::IncrementBuilder;
use pignav_core::runfolder::ImuForm;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::net::{SocketAddr, UdpSocket};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::Arc;
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

/// Problems kept verbatim in [`LiveStats::first_problems`] (and logged); later ones are counted only.
const PROBLEMS_KEPT: usize = 16;

/// Live-ingest tunings.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct LiveConfig {
    /// SO_RCVBUF requested (bytes); the kernel caps it at net.core.rmem_max. Default 8 MiB
    /// (≈ 90 000 frames, 20 s of a 400 Hz IMU plus odometer).
    pub recv_buffer_bytes: usize,
    /// Frames the receive thread may queue ahead of the pipeline. Default 65 536.
    pub queue_frames: usize,
    /// Acquisition-time window (s) in which frames of different streams are put back in
    /// time order before they are emitted. Default 0.05 s.
    pub reorder_window_s: f64,
    /// After the first frame, this long without any frame ends the run as if the
    /// end-of-run frame had been lost (s). Default 10 s.
    pub idle_timeout_s: f64,
    /// Rates-form samples beyond these are saturated: skipped and counted as rejected.
    pub limits: SampleLimits,
}

impl Default for LiveConfig {
    fn default() -> Self {
        Self {
            recv_buffer_bytes: 8 << 20,
            queue_frames: 65_536,
            reorder_window_s: 0.05,
            idle_timeout_s: 10.0,
            limits: SampleLimits::default(),
        }
    }
}

/// What the live ingest saw; `lost` is the figure a run summary reports.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct LiveStats {
    /// Frames received per stream with a new sequence number, rejected ones included
    /// ([`Stream`] order: imu, odometer, agm).
    pub frames: [u64; 3],
    /// Frames the sender sent that never reached the merge (sequence gaps + end-of-run tail).
    pub lost: u64,
    /// Sequence gaps (each a run of one or more lost frames).
    pub gaps: u64,
    /// Of the lost frames, those the receiver itself dropped because its queue was full.
    pub queue_dropped: u64,
    /// Datagrams that were not frames.
    pub malformed: u64,
    /// Valid frames the merge could not place and dropped.
    pub rejected: u64,
    pub end_of_run: bool,
    /// SO_RCVBUF the kernel granted (bytes).
    pub recv_buffer_bytes: usize,
    pub first_problems: Vec<String>,
}

impl LiveStats {
    /// One line for a run summary.
    pub fn summary(&self) -> String {
        format!(
            "live ingest: {} imu, {} odometer, {} agm frames; {} lost in {} gaps ({} dropped by a full queue), {} malformed, {} rejected{}",
            self.frames[0],
            self.frames[1],
            self.frames[2],
            self.lost,
            self.gaps,
            self.queue_dropped,
            self.malformed,
            self.rejected,
            if self.end_of_run { "" } else { "; no end-of-run frame" }
        )
    }

    fn problem(&mut self, what: String) {
        if self.first_problems.len() < PROBLEMS_KEPT {
            tracing::warn!("live ingest: {what}");
            self.first_problems.push(what);
        }
    }
}

/// Merge order: time, then the stream rank of `RunReplay`, then arrival.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
struct Key {
    t_bits: i64,
    rank: u8,
    arrival: u64,
}

/// Order-preserving integer image of an f64 (IEEE total order).
fn total_order_bits(t: f64) -> i64 {
    let b = t.to_bits() as i64;
    b ^ ((((b >> 63) as u64) >> 1) as i64)
}

/// Frames → events, with no I/O: sequence accounting, IMU increments, time-order merge.
#[derive(Debug)]
pub struct LiveMerge {
    window_s: f64,
    /// The sequence number expected next per stream; u128 because a frame may carry
    /// u64::MAX itself (fuzz finding: `seq + 1` overflowed).
    next_seq: [u128; 3],
    last_t: [Option<f64>; 3],
    imu: Option<(ImuForm, IncrementBuilder)>,
    wheels: Option<usize>,
    buffer: BTreeMap<Key, SensorEvent>,
    newest_t: f64,
    last_emitted: Option<(i64, u8)>,
    arrivals: u64,
    ended: bool,
    stats: LiveStats,
    limits: SampleLimits,
}

impl LiveMerge {
    pub fn new(config: &LiveConfig) -> Self {
        Self {
            limits: config.limits,
            window_s: config.reorder_window_s,
            next_seq: [0; 3],
            last_t: [None; 3],
            imu: None,
            wheels: None,
            buffer: BTreeMap::new(),
            newest_t: f64::NEG_INFINITY,
            last_emitted: None,
            arrivals: 0,
            ended: false,
            stats: LiveStats::default(),
        }
    }

    pub fn stats(&self) -> &LiveStats {
        &self.stats
    }

    /// True once the run has ended and every event has been handed out.
    pub fn is_finished(&self) -> bool {
        self.ended && self.buffer.is_empty()
    }

    pub fn on_malformed(&mut self, e: &FrameError) {
        self.stats.malformed += 1;
        self.stats.problem(format!("malformed frame: {e}"));
    }

    pub fn on_frame(&mut self, frame: Frame) {
        if self.ended {
            return;
        }
        let Some(stream) = frame.body.stream() else {
            if let FrameBody::EndOfRun(end) = frame.body {
                self.on_end(Some(end.sent));
            }
            return;
        };
        if !self.accept_seq(stream, frame.seq) {
            return;
        }
        self.stats.frames[stream as usize] += 1;
        if !self.accept_time(stream, &frame.body) {
            return;
        }
        let event = match frame.body {
            FrameBody::Imu(s) => match self.imu_increment(&s) {
                Some(inc) => SensorEvent::Imu(inc),
                None => return,
            },
            FrameBody::Odometer(o) => {
                let wheels = *self.wheels.get_or_insert(o.wheels);
                if o.wheels != wheels {
                    self.reject(format!(
                        "odometer: {} wheels at t={}, the run has {wheels}, dropped",
                        o.wheels, o.t
                    ));
                    return;
                }
                SensorEvent::Odometer(o)
            }
            FrameBody::Agm(a) => SensorEvent::Agm(a),
            FrameBody::EndOfRun(_) => return,
        };
        self.insert(event);
    }

    /// The end of the run: `sent` from the end-of-run frame, None when it never came.
    pub fn on_end(&mut self, sent: Option<[u64; 3]>) {
        if self.ended {
            return;
        }
        self.ended = true;
        self.stats.end_of_run = sent.is_some();
        let Some(sent) = sent else {
            self.stats
                .problem("no end-of-run frame: frames lost at the end are not counted".into());
            return;
        };
        for s in Stream::ALL {
            let next = self.next_seq[s as usize];
            let tail = u128::from(sent[s as usize]).saturating_sub(next);
            if tail > 0 {
                // Both fit: tail > 0 means next < sent ≤ u64::MAX.
                self.count_gap(s, next as u64, tail as u64);
            }
        }
    }

    /// The next event that no later frame can precede (all of them once the run ended).
    pub fn pop_ready(&mut self) -> Option<SensorEvent> {
        let (key, event) = self.buffer.first_key_value()?;
        if !self.ended && self.newest_t - event.t_s() <= self.window_s {
            return None;
        }
        let key = *key;
        self.last_emitted = Some((key.t_bits, key.rank));
        self.buffer.remove(&key)
    }

    fn count_gap(&mut self, s: Stream, from: u64, missing: u64) {
        self.stats.gaps += 1;
        // Three streams may each lose up to u64::MAX frames (fuzz finding: `+=` overflowed).
        self.stats.lost = self.stats.lost.saturating_add(missing);
        self.stats.problem(format!(
            "{}: {missing} frame(s) lost from sequence number {from}",
            s.name()
        ));
    }

    fn reject(&mut self, what: String) {
        self.stats.rejected += 1;
        self.stats.problem(what);
    }

    fn accept_seq(&mut self, s: Stream, seq: u64) -> bool {
        let next = self.next_seq[s as usize];
        let seq = u128::from(seq);
        if seq < next {
            self.reject(format!(
                "{}: sequence number {seq} again or late (expected {next}), dropped",
                s.name()
            ));
            return false;
        }
        if seq > next {
            // Both fit: next < seq ≤ u64::MAX.
            self.count_gap(s, next as u64, (seq - next) as u64);
        }
        self.next_seq[s as usize] = seq + 1;
        true
    }

    fn accept_time(&mut self, s: Stream, body: &FrameBody) -> bool {
        let t = match body {
            FrameBody::Imu(i) => i.rec.t,
            FrameBody::Odometer(o) => o.t,
            FrameBody::Agm(a) => a.t,
            FrameBody::EndOfRun(_) => return true,
        };
        if let Some(prev) = self.last_t[s as usize] {
            if t <= prev {
                self.reject(format!(
                    "{}: time {t} after {prev} does not increase, dropped",
                    s.name()
                ));
                return false;
            }
        }
        self.last_t[s as usize] = Some(t);
        true
    }

    fn imu_increment(&mut self, s: &crate::udp::ImuSample) -> Option<pignav_core::imu::ImuIncrement> {
        let (form, builder) = self
            .imu
            .get_or_insert_with(|| (s.form, IncrementBuilder::new(s.form)));
        if *form != s.form {
            let what = format!(
                "imu: form changed from {form:?} to {:?} at t={}, dropped",
                s.form, s.rec.t
            );
            self.reject(what);
            return None;
        }
        if s.form == ImuForm::Rates {
            if let Some((field, msg)) = self.limits.saturation(&s.rec) {
                // As in a file: skipped, and the next increment bridges it.
                self.reject(format!("imu: field '{field}' at t={}: {msg}", s.rec.t));
                return None;
            }
        }
        builder.push(&s.rec)
    }

    fn insert(&mut self, event: SensorEvent) {
        let key = Key {
            t_bits: total_order_bits(event.t_s()),
            rank: event.rank(),
            arrival: self.arrivals,
        };
        self.arrivals += 1;
        if self
            .last_emitted
            .is_some_and(|last| (key.t_bits, key.rank) < last)
        {
            let what = format!(
                "t={} arrived after later events were handed on (reorder window {} s), dropped",
                event.t_s(),
                self.window_s
            );
            self.reject(what);
            return;
        }
        self.newest_t = self.newest_t.max(event.t_s());
        self.buffer.insert(key, event);
    }
}

enum Packet {
    Frame(Frame),
    Malformed(FrameError),
    Fatal(std::io::Error),
}

/// The receive thread's side.
struct Receiving {
    socket: UdpSocket,
    tx: Sender<Packet>,
    stop: Arc<AtomicBool>,
    queue_dropped: Arc<AtomicU64>,
}

impl Receiving {
    fn run(self) {
        let mut buf = [0u8; 4 * MAX_FRAME_LEN];
        while !self.stop.load(Ordering::Relaxed) {
            let n = match self.socket.recv(&mut buf) {
                Ok(n) => n,
                Err(e) if is_transient(&e) => continue,
                Err(e) => {
                    let _ = self.tx.send(Packet::Fatal(e));
                    return;
                }
            };
            let packet = match parse_frame(&buf[..n]) {
                Ok(f) => Packet::Frame(f),
                Err(e) => Packet::Malformed(e),
            };
            if matches!(&packet, Packet::Frame(f) if matches!(f.body, FrameBody::EndOfRun(_))) {
                self.send_end(packet);
                return;
            }
            match self.tx.try_send(packet) {
                Ok(()) => {}
                Err(TrySendError::Full(_)) => {
                    self.queue_dropped.fetch_add(1, Ordering::Relaxed);
                }
                Err(TrySendError::Disconnected(_)) => return,
            }
        }
    }
}

impl Receiving {
    /// The end must not be dropped: wait for room, unless the consumer is gone.
    fn send_end(&self, mut packet: Packet) {
        while !self.stop.load(Ordering::Relaxed) {
            match self.tx.send_timeout(packet, Duration::from_millis(100)) {
                Err(crossbeam_channel::SendTimeoutError::Timeout(p)) => packet = p,
                _ => return,
            }
        }
    }
}

fn is_transient(e: &std::io::Error) -> bool {
    use std::io::ErrorKind::*;
    matches!(e.kind(), WouldBlock | TimedOut | Interrupted)
}

/// A bound UDP socket as a [`SensorEvent`] iterator; ends after the end-of-run frame
/// (or the idle timeout). Errors are socket failures only, and end the stream.
pub struct LiveReplay {
    rx: Receiver<Packet>,
    merge: LiveMerge,
    local_addr: SocketAddr,
    idle_timeout: Duration,
    last_frame: Option<Instant>,
    stop: Arc<AtomicBool>,
    queue_dropped: Arc<AtomicU64>,
    thread: Option<JoinHandle<()>>,
    failed: bool,
}

impl std::fmt::Debug for LiveReplay {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("LiveReplay")
            .field("local_addr", &self.local_addr)
            .field("stats", &self.merge.stats)
            .finish()
    }
}

/// A UDP socket bound to `addr` with SO_RCVBUF raised to `recv_buffer_bytes`.
fn bind_socket(addr: SocketAddr, recv_buffer_bytes: usize) -> std::io::Result<(UdpSocket, usize)> {
    use socket2::{Domain, Protocol, Socket, Type};
    let socket = Socket::new(Domain::for_address(addr), Type::DGRAM, Some(Protocol::UDP))?;
    socket.set_recv_buffer_size(recv_buffer_bytes)?;
    socket.bind(&addr.into())?;
    let granted = socket.recv_buffer_size()?;
    let socket: UdpSocket = socket.into();
    // A timeout so the thread notices when the consumer is gone.
    socket.set_read_timeout(Some(Duration::from_millis(100)))?;
    Ok((socket, granted))
}

impl LiveReplay {
    /// Binds `addr` (port 0: any free port, see [`Self::local_addr`]) and starts receiving.
    pub fn bind(addr: SocketAddr, config: &LiveConfig) -> std::io::Result<Self> {
        let (socket, granted) = bind_socket(addr, config.recv_buffer_bytes)?;
        let local_addr = socket.local_addr()?;
        let (tx, rx) = crossbeam_channel::bounded(config.queue_frames.max(1));
        let stop = Arc::new(AtomicBool::new(false));
        let queue_dropped = Arc::new(AtomicU64::new(0));
        let receiving = Receiving {
            socket,
            tx,
            stop: stop.clone(),
            queue_dropped: queue_dropped.clone(),
        };
        let thread = std::thread::Builder::new()
            .name("udp-receive".into())
            .spawn(move || receiving.run())?;
        let mut merge = LiveMerge::new(config);
        merge.stats.recv_buffer_bytes = granted;
        Ok(Self {
            rx,
            merge,
            local_addr,
            idle_timeout: Duration::from_secs_f64(config.idle_timeout_s.max(0.001)),
            last_frame: None,
            stop,
            queue_dropped,
            thread: Some(thread),
            failed: false,
        })
    }

    pub fn local_addr(&self) -> SocketAddr {
        self.local_addr
    }

    /// Counters so far (complete once the stream has ended).
    pub fn stats(&self) -> LiveStats {
        let mut s = self.merge.stats.clone();
        s.queue_dropped = self.queue_dropped.load(Ordering::Relaxed);
        s
    }

    /// Waits for the next packet and feeds it to the merge; Err on a socket failure.
    fn receive(&mut self) -> Result<(), std::io::Error> {
        match self.rx.recv_timeout(Duration::from_millis(200)) {
            Ok(Packet::Frame(f)) => {
                self.last_frame = Some(Instant::now());
                self.merge.on_frame(f);
            }
            Ok(Packet::Malformed(e)) => self.merge.on_malformed(&e),
            Ok(Packet::Fatal(e)) => return Err(e),
            Err(RecvTimeoutError::Timeout) => {
                if self.last_frame.is_some_and(|t| t.elapsed() > self.idle_timeout) {
                    self.merge.on_end(None);
                }
            }
            Err(RecvTimeoutError::Disconnected) => self.merge.on_end(None),
        }
        Ok(())
    }
}

impl Iterator for LiveReplay {
    type Item = Result<SensorEvent, std::io::Error>;

    fn next(&mut self) -> Option<Self::Item> {
        if self.failed {
            return None;
        }
        loop {
            if let Some(e) = self.merge.pop_ready() {
                return Some(Ok(e));
            }
            if self.merge.is_finished() {
                return None;
            }
            if let Err(e) = self.receive() {
                self.failed = true;
                return Some(Err(e));
            }
        }
    }
}

impl Drop for LiveReplay {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::udp::{encode_frame, EventFramer, ImuSample};
    use crate::RunReplay;
    use pignav_core::runfolder::{ImuRecord, OdometerRecord};
    use std::fmt::Write;

    /// A 2 s run: 400 Hz would be slow to type, 50 Hz IMU, 20 Hz two-wheel odometer, 2 AGMs.
    fn run_files() -> (String, String, String) {
        let mut imu = "t,dthx,dthy,dthz,dvx,dvy,dvz\n".to_owned();
        for k in 0..100 {
            let t = k as f64 * 0.02;
            writeln!(
                imu,
                "{t},{},0,{},0.001,0,-0.196",
                1e-5 * k as f64,
                -2e-6 * k as f64
            )
            .unwrap();
        }
        let mut odo = "t,d1,d2\n".to_owned();
        for k in 0..40 {
            let t = k as f64 * 0.05;
            writeln!(odo, "{t},{},{}", 0.1 * k as f64, 0.1 * k as f64 + 1e-3).unwrap();
        }
        let agm = "t,id,lat,lon,h\n0.5,AGM1,45.0,-75.0,80.0\n1.5,AGM2,45.001,-75.0,80.5\n".to_owned();
        (imu, odo, agm)
    }

    fn replay_events() -> Vec<SensorEvent> {
        let (imu, odo, agm) = run_files();
        let (_d, run) = crate::tests::folder(&imu, &odo, Some(&agm));
        RunReplay::open(&run).unwrap().map(Result::unwrap).collect()
    }

    /// The frames a feed sends for `events`, each through the byte layout and back.
    fn frames_of(events: &[SensorEvent]) -> Vec<Frame> {
        let mut framer = EventFramer::default();
        let mut frames: Vec<Frame> = events.iter().flat_map(|e| framer.frames(e)).collect();
        frames.push(framer.end_of_run());
        frames
            .iter()
            .map(|f| parse_frame(&encode_frame(f).unwrap()).unwrap())
            .collect()
    }

    fn merge_all(
        frames: impl IntoIterator<Item = Frame>,
        config: &LiveConfig,
    ) -> (Vec<SensorEvent>, LiveStats) {
        let mut m = LiveMerge::new(config);
        let mut out = Vec::new();
        for f in frames {
            m.on_frame(f);
            while let Some(e) = m.pop_ready() {
                out.push(e);
            }
        }
        assert!(m.is_finished());
        (out, m.stats().clone())
    }

    #[test]
    fn frames_of_a_replay_merge_back_into_the_identical_event_stream() {
        let events = replay_events();
        assert_eq!(events.len(), 99 + 40 + 2);
        let (live, stats) = merge_all(frames_of(&events), &LiveConfig::default());
        assert_eq!(live, events);
        assert_eq!(stats.frames, [100, 40, 2]);
        assert_eq!(
            (stats.lost, stats.gaps, stats.rejected, stats.malformed),
            (0, 0, 0, 0)
        );
        assert!(stats.end_of_run);
    }

    #[test]
    fn streams_interleaved_out_of_order_within_the_window_come_out_in_time_order() {
        let events = replay_events();
        let frames = frames_of(&events);
        // Hardware with separate links: all odometer frames of each 40 ms arrive late.
        let (mut imu_agm, mut odo): (Vec<Frame>, Vec<Frame>) = frames
            .into_iter()
            .partition(|f| !matches!(f.body, FrameBody::Odometer(_)));
        let end = imu_agm.pop().unwrap();
        let mut shuffled = Vec::new();
        for f in imu_agm {
            let t = match &f.body {
                FrameBody::Imu(s) => s.rec.t,
                FrameBody::Agm(a) => a.t,
                _ => unreachable!(),
            };
            shuffled.push(f);
            while odo
                .first()
                .is_some_and(|o| matches!(&o.body, FrameBody::Odometer(r) if r.t <= t - 0.04))
            {
                shuffled.push(odo.remove(0));
            }
        }
        shuffled.extend(odo);
        shuffled.push(end);
        let (live, stats) = merge_all(shuffled, &LiveConfig::default());
        assert_eq!(stats.rejected, 0);
        assert_eq!(live, events);
    }

    #[test]
    fn sequence_gaps_and_a_lost_tail_are_counted_as_lost_frames() {
        let events = replay_events();
        let frames = frames_of(&events);
        let n_odo = frames
            .iter()
            .filter(|f| matches!(f.body, FrameBody::Odometer(_)))
            .count() as u64;
        let kept: Vec<Frame> = frames
            .into_iter()
            .filter(|f| match &f.body {
                FrameBody::Imu(_) => !(10..13).contains(&f.seq) && f.seq != 50,
                FrameBody::Odometer(_) => f.seq < n_odo - 2,
                _ => true,
            })
            .collect();
        let (live, stats) = merge_all(kept, &LiveConfig::default());
        assert_eq!(stats.lost, 3 + 1 + 2);
        assert_eq!(stats.gaps, 3);
        assert_eq!(stats.frames, [96, 38, 2]);
        // The sample after a loss spans the gap, as after a gap in imu.csv.
        let imu_events = live.iter().filter(|e| matches!(e, SensorEvent::Imu(_))).count();
        assert_eq!(imu_events, 95);
        let spanning = live.iter().find_map(|e| match e {
            SensorEvent::Imu(i) if i.dt_s > 0.03 => Some(i.dt_s),
            _ => None,
        });
        assert!((spanning.unwrap() - 0.08).abs() < 1e-12);
        assert_eq!(
            stats.first_problems[0],
            "imu: 3 frame(s) lost from sequence number 10"
        );
        assert_eq!(
            stats.first_problems[2],
            "odometer: 2 frame(s) lost from sequence number 38"
        );
    }

    fn imu(seq: u64, t: f64, form: ImuForm) -> Frame {
        Frame {
            seq,
            body: FrameBody::Imu(ImuSample {
                form,
                rec: ImuRecord {
                    t,
                    gyro: [0.1, 0.0, 0.0],
                    accel: [0.0, 0.0, -9.8],
                },
            }),
        }
    }

    fn end(imu: u64, odo: u64) -> Frame {
        Frame {
            seq: 0,
            body: FrameBody::EndOfRun(crate::udp::EndOfRun { sent: [imu, odo, 0] }),
        }
    }

    fn odometer(seq: u64, t: f64) -> Frame {
        let mut d = [0.0; pignav_core::runfolder::MAX_WHEELS];
        d[0] = t;
        Frame {
            seq,
            body: FrameBody::Odometer(OdometerRecord { t, wheels: 1, d }),
        }
    }

    /// Fuzz finding (`fuzz/artifacts-regressions/udp_frame/`): sequence numbers near
    /// u64::MAX overflowed `seq + 1` and the lost-frame sum; both are counted exactly or
    /// saturate instead.
    #[test]
    fn sequence_numbers_up_to_u64_max_are_counted_without_overflow() {
        let max = u64::MAX;
        let frames = vec![
            imu(max - 1, 1.0, ImuForm::Rates),
            imu(max, 1.01, ImuForm::Rates),
            odometer(max - 1, 1.0),
            imu(max, 1.02, ImuForm::Rates),
        ];
        let mut m = LiveMerge::new(&LiveConfig::default());
        for f in frames {
            m.on_frame(f);
        }
        m.on_end(Some([max, max, 0]));
        let s = m.stats().clone();
        // imu and odometer: max−1 lost before their first frame each, so the sum
        // saturates; `sent` = max leaves no tail (the last number sent was max−1).
        assert_eq!((s.lost, s.gaps), (max, 2));
        assert_eq!(s.frames, [2, 1, 0]);
        // The third imu frame repeats u64::MAX: a repeat, not a new frame.
        assert_eq!(s.rejected, 1);
        assert_eq!(
            s.first_problems[1],
            format!("odometer: {} frame(s) lost from sequence number 0", max - 1)
        );
        assert_eq!(
            s.first_problems[2],
            format!("imu: sequence number {max} again or late (expected 18446744073709551616), dropped")
        );
        let mut n = 0;
        while m.pop_ready().is_some() {
            n += 1;
        }
        assert_eq!(n, 2, "one increment and one odometer reading");
    }

    #[test]
    fn a_saturated_rates_frame_is_rejected_and_the_next_increment_bridges_it() {
        let mut sat = imu(1, 1.01, ImuForm::Rates);
        if let FrameBody::Imu(s) = &mut sat.body {
            s.rec.accel = [0.0, 3000.0, -9.8];
        }
        let frames = vec![
            imu(0, 1.0, ImuForm::Rates),
            sat,
            imu(2, 1.02, ImuForm::Rates),
            end(3, 0),
        ];
        let (live, stats) = merge_all(frames, &LiveConfig::default());
        assert_eq!((stats.rejected, stats.lost), (1, 0));
        assert_eq!(
            stats.first_problems[0],
            "imu: field 'ay' at t=1.01: saturated sample: |f| = 3000.0 m/s² > 2000 m/s², skipped"
        );
        let [SensorEvent::Imu(i)] = &live[..] else {
            panic!("{live:?}")
        };
        assert_eq!(i.t_s, 1.02);
        assert!((i.dt_s - 0.02).abs() < 1e-15);
        assert!((i.dv_mps.z + 9.8 * i.dt_s).abs() < 1e-12);
    }

    #[test]
    fn rates_form_frames_become_trapezoid_increments() {
        let frames = vec![
            imu(0, 1.0, ImuForm::Rates),
            imu(1, 1.01, ImuForm::Rates),
            end(2, 0),
        ];
        let (live, _) = merge_all(frames, &LiveConfig::default());
        let [SensorEvent::Imu(i)] = &live[..] else {
            panic!("{live:?}")
        };
        assert_eq!(i.t_s, 1.01);
        assert!((i.dtheta_rad.x - 0.001).abs() < 1e-15);
        assert!((i.dv_mps.z + 0.098).abs() < 1e-15);
    }

    #[test]
    fn repeats_backward_times_form_changes_and_late_frames_are_rejected_and_counted() {
        let odo = |seq: u64, t: f64| Frame {
            seq,
            body: FrameBody::Odometer(OdometerRecord {
                t,
                wheels: 1,
                d: [0.0; 8],
            }),
        };
        let frames = vec![
            imu(0, 0.0, ImuForm::Rates),
            imu(1, 0.01, ImuForm::Rates),
            imu(1, 0.01, ImuForm::Rates),      // repeated sequence number
            imu(2, 0.005, ImuForm::Rates),     // time goes back
            imu(3, 0.02, ImuForm::Increments), // form change
            imu(4, 0.2, ImuForm::Rates),
            odo(0, 0.1), // older than the newest event, but not than anything emitted: placed
            imu(5, 0.3, ImuForm::Rates),
            odo(1, 0.15), // older than the emitted 0.2 event
            Frame {
                seq: 2,
                body: FrameBody::Odometer(OdometerRecord {
                    t: 0.35,
                    wheels: 2,
                    d: [0.0; 8],
                }),
            },
            end(6, 3),
        ];
        let (live, stats) = merge_all(frames, &LiveConfig::default());
        let times: Vec<f64> = live.iter().map(SensorEvent::t_s).collect();
        assert_eq!(times, vec![0.01, 0.1, 0.2, 0.3]);
        assert_eq!(stats.rejected, 5);
        assert_eq!(stats.lost, 0);
        assert_eq!(
            stats.first_problems,
            vec![
                "imu: sequence number 1 again or late (expected 2), dropped",
                "imu: time 0.005 after 0.01 does not increase, dropped",
                "imu: form changed from Rates to Increments at t=0.02, dropped",
                "t=0.15 arrived after later events were handed on (reorder window 0.05 s), dropped",
                "odometer: 2 wheels at t=0.35, the run has 1, dropped",
            ]
        );
    }

    #[test]
    fn malformed_datagrams_are_counted_with_their_reason() {
        let mut m = LiveMerge::new(&LiveConfig::default());
        m.on_malformed(&parse_frame(b"PGNV").unwrap_err());
        assert_eq!(m.stats().malformed, 1);
        assert_eq!(
            m.stats().first_problems,
            vec!["malformed frame: short frame: 4 bytes, the header alone is 16"]
        );
    }

    #[test]
    fn a_loopback_socket_delivers_the_replay_and_counts_garbage() {
        let events = replay_events();
        let mut live = LiveReplay::bind("127.0.0.1:0".parse().unwrap(), &LiveConfig::default()).unwrap();
        let tx = UdpSocket::bind("127.0.0.1:0").unwrap();
        tx.connect(live.local_addr()).unwrap();
        tx.send(b"not a frame at all").unwrap();
        for f in frames_of(&events) {
            tx.send(&encode_frame(&f).unwrap()).unwrap();
        }
        let got: Vec<SensorEvent> = live.by_ref().map(Result::unwrap).collect();
        assert_eq!(got, events);
        let s = live.stats();
        assert_eq!(
            (s.lost, s.malformed, s.queue_dropped, s.end_of_run),
            (0, 1, 0, true)
        );
        assert!(
            s.recv_buffer_bytes >= 212_992,
            "SO_RCVBUF {}",
            s.recv_buffer_bytes
        );
        assert_eq!(
            s.summary(),
            "live ingest: 100 imu, 40 odometer, 2 agm frames; 0 lost in 0 gaps (0 dropped by a full queue), 1 malformed, 0 rejected"
        );
    }

    #[test]
    fn without_an_end_of_run_frame_the_idle_timeout_ends_the_stream() {
        let config = LiveConfig {
            idle_timeout_s: 0.3,
            ..LiveConfig::default()
        };
        let mut live = LiveReplay::bind("127.0.0.1:0".parse().unwrap(), &config).unwrap();
        let tx = UdpSocket::bind("127.0.0.1:0").unwrap();
        for k in 0..3 {
            let f = imu(k, k as f64 * 0.01, ImuForm::Rates);
            tx.send_to(&encode_frame(&f).unwrap(), live.local_addr()).unwrap();
        }
        let started = Instant::now();
        let got: Vec<SensorEvent> = live.by_ref().map(Result::unwrap).collect();
        assert_eq!(got.len(), 2);
        assert!(started.elapsed() < Duration::from_secs(3));
        let s = live.stats();
        assert!(!s.end_of_run);
        assert!(s.summary().ends_with("; no end-of-run frame"));
    }
}
