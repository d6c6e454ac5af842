//! What `pignav run` shows its operator on the terminal while it works: a progress bar
//! over a file replay (drawn by the ingest stage) and over the smoother's end-of-run pass
//! (drawn by the smoother stage), and during a live or paced run a status line (drawn by
//! the `pignav run` process itself).
//!
//! All of it goes to stderr and only when stderr is a terminal and `--quiet` is not
//! given ([`OperatorOptions::progress`]); otherwise nothing is drawn and no status file is
//! written, so logs, tests and CI see the output they saw before. Nothing here touches a
//! result file.
//!
//! Where each piece lives, so it is right in `--mode threads` and `--mode processes`
//! alike: a stage process inherits the terminal as stderr, so a bar drawn inside a stage
//! is drawn the same way as a thread or as a child. The bars run one after the other (the
//! replay ends before the backward pass starts). The status line needs figures from
//! several stages and the restart count only the supervisor has, so the stages that see
//! the figures (writer: states and ages; live ingest: frame losses) publish them to small
//! JSON files in `OUT/latency/` at most twice a second, and the `pignav run` process reads
//! them, adds the restarts and draws the line. It deletes those files when the run ends.

use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};
use serde::{de::DeserializeOwned, Deserialize, Serialize};
use std::io::{IsTerminal, Read, Seek, SeekFrom};
use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

/// The Foxglove WebSocket address `--live` serves when given without a value.
pub const LIVE_DEFAULT: &str = "127.0.0.1:8765";
/// Status files in `OUT/latency/`.
pub const WRITER_STATUS: &str = "status.writer.json";
pub const INGEST_STATUS: &str = "status.ingest.json";
/// The status line is refreshed (and its files rewritten) this often.
const STATUS_PERIOD: Duration = Duration::from_millis(500);

/// How a run talks to its operator (decided by `pignav run`, handed to stage processes).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct OperatorOptions {
    /// Progress bars: stderr is a terminal and not `--quiet`.
    pub progress: bool,
    /// The status line (replacing the replay bar): progress and a live (`--udp`) or
    /// paced (`--speed realtime|N`) run.
    pub status: bool,
    /// `--live`: serve the recording's channels as a Foxglove WebSocket here.
    pub live: Option<SocketAddr>,
}

impl OperatorOptions {
    pub fn new(progress: bool, paced_or_live: bool, live: Option<SocketAddr>) -> Self {
        Self {
            progress,
            status: progress && paced_or_live,
            live,
        }
    }
}

/// Whether bars may be drawn: stderr is a terminal and the run is not `--quiet`.
pub fn terminal_wanted(quiet: bool) -> bool {
    !quiet && std::io::stderr().is_terminal()
}

/// `--live ADDR` is usable in this build on this address.
pub fn check_live(addr: Option<SocketAddr>) -> anyhow::Result<()> {
    let Some(addr) = addr else { return Ok(()) };
    if !cfg!(feature = "live") {
        anyhow::bail!(
            "--live {addr}: this pignav was built without the Foxglove WebSocket server; \
             rebuild it with `cargo build --release --features live`"
        );
    }
    if !addr.ip().is_loopback() {
        anyhow::bail!(
            "--live {addr}: only a loopback address (127.0.0.1 or ::1): the server has no \
             authentication; reach it from another machine through an SSH tunnel"
        );
    }
    Ok(())
}

fn bar(len: Option<u64>, template: &str) -> ProgressBar {
    // The stderr target draws nothing when stderr is not a terminal.
    let pb = ProgressBar::with_draw_target(len, ProgressDrawTarget::stderr());
    if let Ok(style) = ProgressStyle::with_template(template) {
        pb.set_style(style.progress_chars("=> "));
    }
    pb
}

/// Progress of a file replay, in seconds of run time: replayed / total, the replay's
/// pace against real time, and the ETA.
pub struct ReplayBar {
    bar: ProgressBar,
    started: Instant,
    t_first_s: Option<f64>,
    total_s: f64,
    next_draw_t_s: f64,
}

/// Run time between two draws of the replay bar (s): a few hundred draws a second at
/// most, none per sample.
const REPLAY_STEP_S: f64 = 0.5;

impl ReplayBar {
    /// For the run whose IMU file is `imu_csv`; its first and last sample times give the
    /// total (a spinner when they cannot be read: the replay then reports the error).
    pub fn new(imu_csv: &Path) -> Self {
        let total_s = imu_time_span_s(imu_csv).unwrap_or(0.0);
        let bar = bar(
            Some((total_s * 1e3) as u64),
            "replay   [{wide_bar}] {percent:>3}% {msg} ETA {eta}",
        );
        Self {
            bar,
            started: Instant::now(),
            t_first_s: None,
            total_s,
            next_draw_t_s: f64::NEG_INFINITY,
        }
    }

    /// The replay reached acquisition time `t_s`.
    pub fn on_event(&mut self, t_s: f64) {
        let t0 = *self.t_first_s.get_or_insert(t_s);
        if t_s < self.next_draw_t_s {
            return;
        }
        self.next_draw_t_s = t_s + REPLAY_STEP_S;
        let done_s = (t_s - t0).max(0.0);
        let pace = done_s / self.started.elapsed().as_secs_f64().max(1e-3);
        self.bar.set_position((done_s * 1e3) as u64);
        self.bar.set_message(format!(
            "{done_s:.0}/{:.0} s of run time, {pace:.0}× real time",
            self.total_s
        ));
    }

    pub fn finish(&self) {
        self.bar.finish_and_clear();
    }
}

/// First and last sample time of an IMU CSV, from its first data row and its last line
/// (read from the end: no pass over the file).
fn imu_time_span_s(path: &Path) -> Option<f64> {
    let mut f = std::fs::File::open(path).ok()?;
    let mut head = vec![0u8; 4096];
    let n = f.read(&mut head).ok()?;
    let head = String::from_utf8_lossy(&head[..n]).into_owned();
    let first = head.lines().nth(1).and_then(first_field)?;
    let len = f.seek(SeekFrom::End(0)).ok()?;
    f.seek(SeekFrom::Start(len.saturating_sub(4096))).ok()?;
    let mut tail = String::new();
    f.read_to_string(&mut tail).ok()?;
    let last = tail.lines().rev().find_map(first_field)?;
    Some((last - first).max(0.0))
}

fn first_field(line: &str) -> Option<f64> {
    line.split(',').next()?.trim().parse().ok()
}

/// The smoother's end-of-run pass: backward RTS steps, then publishing the rows.
pub struct SmoothingBar {
    bar: ProgressBar,
}

impl SmoothingBar {
    pub fn new() -> Self {
        Self {
            bar: bar(None, "smoothing [{wide_bar}] {percent:>3}% {msg} ETA {eta}"),
        }
    }

    pub fn update(&self, p: pignav_smoother::Progress) {
        use pignav_smoother::Phase;
        self.bar.set_length(p.total);
        self.bar.set_position(p.done);
        match p.phase {
            Phase::Backward => self
                .bar
                .set_message(format!("backward pass, {} epochs", p.total / 2)),
            Phase::Publish => self.bar.set_message(format!("publishing {} epochs", p.total / 2)),
            Phase::Done => self.bar.finish_and_clear(),
        }
    }
}

/// What the writer stage knows for the status line (`OUT/latency/status.writer.json`).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct WriterStatus {
    /// Acquisition time of the newest forward epoch (s) and of the first one.
    pub t_s: f64,
    pub t_first_s: f64,
    pub distance_m: f64,
    /// |v| of the forward solution (m/s).
    pub speed_mps: f64,
    /// Horizontal 1-sigma √(σ_n² + σ_e²) of the forward solution (m).
    pub sigma_h_m: f64,
    /// p99 over the last status period of the age of the forward rows reaching the
    /// writer (ms): from the ingest reading the sample to the writer receiving the row,
    /// the whole pipeline's latency. None when no row arrived in the period.
    pub age_p99_ms: Option<f64>,
}

/// What a live (`--udp`) ingest knows for the status line (`OUT/latency/status.ingest.json`).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct IngestStatus {
    /// Frames lost on the network, dropped from a full receive queue, malformed.
    pub lost: u64,
    pub queue_dropped: u64,
    pub malformed: u64,
}

/// Rewrites one status file at most once per status period (write then rename, so the
/// reader never sees half a file).
pub struct StatusPublisher {
    path: PathBuf,
    next: Instant,
}

impl StatusPublisher {
    pub fn new(latency_dir: &Path, name: &str) -> Self {
        Self {
            path: latency_dir.join(name),
            next: Instant::now(),
        }
    }

    pub fn due(&self) -> bool {
        Instant::now() >= self.next
    }

    /// Writes `status` if due; a failed write only costs the operator a stale line.
    pub fn publish<T: Serialize>(&mut self, status: &T) {
        self.next = Instant::now() + STATUS_PERIOD;
        let Ok(bytes) = serde_json::to_vec(status) else {
            return;
        };
        let tmp = self.path.with_extension("json.tmp");
        if std::fs::write(&tmp, bytes).is_ok() {
            let _ = std::fs::rename(&tmp, &self.path);
        }
    }
}

fn read_status<T: DeserializeOwned>(path: &Path) -> Option<T> {
    serde_json::from_slice(&std::fs::read(path).ok()?).ok()
}

/// p99 of `ages_ns` in ms (nearest rank); `None` when empty.
pub fn p99_ms(ages_ns: &mut [u64]) -> Option<f64> {
    if ages_ns.is_empty() {
        return None;
    }
    ages_ns.sort_unstable();
    let rank = (ages_ns.len() as f64 * 0.99).ceil() as usize;
    Some(ages_ns[rank.clamp(1, ages_ns.len()) - 1] as f64 * 1e-6)
}

/// The status line's text from the stage figures and the run's restart count; short
/// enough for an 80-column terminal (a wrapped line would not be redrawn in place).
pub fn status_text(
    w: Option<&WriterStatus>,
    ingest: Option<&IngestStatus>,
    live_ingest: bool,
    restarts: u32,
) -> String {
    let nav = match w {
        Some(w) => format!(
            "t {:.0} s  {:.0} m  {:.2} m/s  σh {:.2} m  age p99 {}",
            w.t_s - w.t_first_s,
            w.distance_m,
            w.speed_mps,
            w.sigma_h_m,
            w.age_p99_ms.map_or("-".to_owned(), ms)
        ),
        None => "waiting for the first epoch".to_owned(),
    };
    // A file replay blocks on full queues and loses nothing on the way in; transport
    // counters are summed when the stages end (the run summary). Live frames can be lost.
    let drops = match (live_ingest, ingest) {
        (true, Some(i)) => format!("drops {}", i.lost + i.queue_dropped + i.malformed),
        (true, None) => "drops -".to_owned(),
        (false, _) => "drops -".to_owned(),
    };
    format!("{nav}  {drops}  restarts {restarts}")
}

/// Milliseconds to two or three significant digits.
fn ms(a: f64) -> String {
    if a < 10.0 {
        format!("{a:.1} ms")
    } else {
        format!("{a:.0} ms")
    }
}

/// The status line of a run: a thread redrawing it from the status files.
pub struct StatusLine {
    stop: Arc<AtomicBool>,
    thread: Option<std::thread::JoinHandle<()>>,
    dir: PathBuf,
}

impl StatusLine {
    /// Starts drawing from `latency_dir`; `events` (processes mode) gives the restarts.
    pub fn start(
        latency_dir: &Path,
        live_ingest: bool,
        events: Option<crossbeam_channel::Receiver<pignav_topology::supervisor::SupervisorEvent>>,
    ) -> Self {
        for f in [WRITER_STATUS, INGEST_STATUS] {
            let _ = std::fs::remove_file(latency_dir.join(f));
        }
        let stop = Arc::new(AtomicBool::new(false));
        let (dir, flag) = (latency_dir.to_path_buf(), stop.clone());
        let thread = std::thread::spawn(move || {
            // wide_msg: cut at the terminal's width rather than wrapped.
            let line = bar(None, "{wide_msg}");
            let mut restarts = std::collections::BTreeMap::<String, u32>::new();
            let mut shown = String::new();
            while !flag.load(Ordering::Relaxed) {
                for e in events.iter().flat_map(|rx| rx.try_iter()) {
                    if let pignav_topology::supervisor::SupervisorEvent::Spawned {
                        stage, restarts: r, ..
                    } = e
                    {
                        restarts.insert(stage, r);
                    }
                }
                let w: Option<WriterStatus> = read_status(&dir.join(WRITER_STATUS));
                let i: Option<IngestStatus> = read_status(&dir.join(INGEST_STATUS));
                let text = status_text(w.as_ref(), i.as_ref(), live_ingest, restarts.values().sum());
                // Redraw only on news: a stage's own bar (the smoothing) is then not
                // overdrawn while the status stands still.
                if text != shown {
                    line.set_message(text.clone());
                    shown = text;
                }
                std::thread::sleep(STATUS_PERIOD / 5);
            }
            line.finish_and_clear();
        });
        Self {
            stop,
            thread: Some(thread),
            dir: latency_dir.to_path_buf(),
        }
    }
}

impl Drop for StatusLine {
    /// Clears the line and deletes the status files (an early error return too).
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
        for f in [WRITER_STATUS, INGEST_STATUS] {
            let _ = std::fs::remove_file(self.dir.join(f));
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn p99_is_the_nearest_rank() {
        assert_eq!(p99_ms(&mut []), None);
        assert_eq!(p99_ms(&mut [3_000_000]), Some(3.0));
        // 200 ages 1..=200 ms: rank ceil(198) = 198.
        let mut v: Vec<u64> = (1..=200).rev().map(|ms| ms * 1_000_000).collect();
        assert_eq!(p99_ms(&mut v), Some(198.0));
    }

    #[test]
    fn status_text_shows_every_figure_and_says_what_it_does_not_know() {
        let w = WriterStatus {
            t_s: 112.5,
            t_first_s: 10.0,
            distance_m: 1234.56,
            speed_mps: 2.004,
            sigma_h_m: 0.456,
            age_p99_ms: Some(3.25),
        };
        let i = IngestStatus {
            lost: 4,
            queue_dropped: 1,
            malformed: 0,
        };
        assert_eq!(
            status_text(Some(&w), Some(&i), true, 2),
            "t 102 s  1235 m  2.00 m/s  σh 0.46 m  age p99 3.2 ms  drops 5  restarts 2"
        );
        let none = WriterStatus {
            age_p99_ms: None,
            distance_m: 99_999.4,
            ..w
        };
        let s = status_text(Some(&none), None, false, 0);
        assert_eq!(
            s,
            "t 102 s  99999 m  2.00 m/s  σh 0.46 m  age p99 -  drops -  restarts 0"
        );
        // Ten hours, 100 km, a slow pipeline: still one line of an 80-column terminal.
        let long = WriterStatus {
            t_s: 36_010.0,
            age_p99_ms: Some(999.0),
            ..none
        };
        let s = status_text(Some(&long), Some(&i), true, 12);
        assert_eq!(
            s,
            "t 36000 s  99999 m  2.00 m/s  σh 0.46 m  age p99 999 ms  drops 5  restarts 12"
        );
        assert!(s.chars().count() <= 80, "{} chars", s.chars().count());
        assert!(status_text(None, None, true, 0).starts_with("waiting for the first epoch  drops -"));
    }

    #[test]
    fn the_publisher_replaces_the_file_whole_and_at_most_once_per_period() {
        let dir = tempfile::tempdir().unwrap();
        let mut p = StatusPublisher::new(dir.path(), WRITER_STATUS);
        assert!(p.due());
        let s = WriterStatus {
            t_s: 1.0,
            ..Default::default()
        };
        p.publish(&s);
        assert!(!p.due(), "the next write waits a status period");
        assert_eq!(
            read_status::<WriterStatus>(&dir.path().join(WRITER_STATUS)),
            Some(s)
        );
        let names: Vec<_> = std::fs::read_dir(dir.path())
            .unwrap()
            .map(|e| e.unwrap().file_name())
            .collect();
        assert_eq!(names, [WRITER_STATUS], "no temporary file left behind");
    }

    #[test]
    fn imu_span_reads_the_first_row_and_the_last_line() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("imu.csv");
        let mut text = String::from("t,gx,gy,gz,ax,ay,az\n");
        for k in 0..20_000 {
            text.push_str(&format!("{:.3},0,0,0,0,0,-9.8\n", 5.0 + k as f64 * 0.01));
        }
        std::fs::write(&path, text).unwrap();
        let span = imu_time_span_s(&path).unwrap();
        assert!((span - 199.99).abs() < 1e-9, "{span}");
        assert_eq!(imu_time_span_s(&dir.path().join("missing.csv")), None);
    }

    #[test]
    fn live_is_refused_off_loopback_and_without_the_feature() {
        let any: SocketAddr = "0.0.0.0:8765".parse().unwrap();
        let lo: SocketAddr = LIVE_DEFAULT.parse().unwrap();
        let e = check_live(Some(any)).unwrap_err().to_string();
        if cfg!(feature = "live") {
            assert!(e.contains("only a loopback address"), "{e}");
            assert!(check_live(Some(lo)).is_ok());
        } else {
            assert!(e.contains("--features live"), "{e}");
        }
        assert!(check_live(None).is_ok());
    }
}
