//! `pignav feed`: plays a run folder's sensor streams as the acquisition hardware would,
//! as UDP frames (`pignav_ingest::udp`) to a `pignav run --udp` receiver, paced.

use crate::Speed;
use anyhow::{Context, Result};
use pignav_core::runfolder::RunFolder;
use pignav_ingest::udp::{encode_frame, EventFramer, Frame, FrameBody};
use pignav_ingest::RunReplay;
use std::net::{SocketAddr, UdpSocket};
use std::path::PathBuf;
use std::time::{Duration, Instant};

#[derive(clap::Args, Debug)]
pub struct FeedArgs {
    /// Run folder whose imu.csv, odometer.csv and agm.csv are played.
    #[arg(long)]
    pub input: PathBuf,
    /// Receiver address (`pignav run --udp ADDR`).
    #[arg(long)]
    pub udp: SocketAddr,
    /// Pace: realtime (as acquired), N × realtime, or max (no pacing; may overrun the receiver).
    #[arg(long, default_value = "realtime")]
    pub speed: Speed,
}

/// Copies of the end-of-run frame: it is the one frame whose loss a gap cannot show.
const END_COPIES: usize = 3;

/// Sleeps until acquisition time `t_s` is due on the wall clock.
struct Pacer {
    factor: Option<f64>,
    start: Option<(Instant, f64)>,
}

impl Pacer {
    fn wait(&mut self, t_s: f64) {
        let Some(f) = self.factor else { return };
        let (start, t_first) = *self.start.get_or_insert((Instant::now(), t_s));
        let due = Duration::from_secs_f64(((t_s - t_first) / f).max(0.0));
        if let Some(wait) = due.checked_sub(start.elapsed()) {
            std::thread::sleep(wait);
        }
    }
}

fn send(socket: &UdpSocket, frame: &Frame) -> Result<()> {
    let bytes = encode_frame(frame).with_context(|| format!("frame {:?}", frame.body))?;
    socket.send(&bytes)?;
    Ok(())
}

pub fn feed(args: &FeedArgs, quiet: bool) -> Result<()> {
    let run = RunFolder::open(&args.input)?;
    let replay = RunReplay::open(&run)?;
    let local: SocketAddr = if args.udp.is_ipv4() { "0.0.0.0:0" } else { "[::]:0" }.parse()?;
    let socket = UdpSocket::bind(local)?;
    socket.connect(args.udp)?;
    let mut pacer = Pacer {
        factor: match args.speed {
            Speed::Max => None,
            Speed::Factor(f) => Some(f),
        },
        start: None,
    };
    let mut framer = EventFramer::default();
    let started = Instant::now();
    let mut sent = 0u64;
    for event in replay {
        let event = event?;
        pacer.wait(event.t_s());
        for f in framer.frames(&event) {
            send(&socket, &f).with_context(|| format!("--udp {}: t={}", args.udp, event.t_s()))?;
            sent += 1;
        }
    }
    let end = framer.end_of_run();
    for k in 0..END_COPIES {
        if k > 0 {
            std::thread::sleep(Duration::from_millis(20));
        }
        // Only the first copy must arrive; the receiver may be gone for the others.
        let r = send(&socket, &end);
        if k == 0 {
            r.with_context(|| format!("--udp {}: end-of-run frame", args.udp))?;
        }
    }
    let wall_s = started.elapsed().as_secs_f64();
    if !quiet {
        let per_stream = match &end.body {
            FrameBody::EndOfRun(e) => e.sent,
            _ => [0; 3],
        };
        crate::say(format_args!(
            "{} → {}: {sent} frames ({} imu, {} odometer, {} agm) in {wall_s:.2} s, {:.0} frames/s",
            args.input.display(),
            args.udp,
            per_stream[0],
            per_stream[1],
            per_stream[2],
            sent as f64 / wall_s.max(1e-9)
        ))?;
    }
    Ok(())
}
