//! CPU time of replaying a run folder through [`RunReplay`] (read, parse, increments,
//! merge), per IMU row, from the kernel's on-CPU time of this thread (so a loaded
//! machine's waiting is not counted, unlike a wall-clock benchmark):
//!
//! `cargo run --release -p pignav-ingest --example replay_cpu -- RUN_FOLDER [reader]`
//!
//! With `reader`, only `ImuReader` (read and parse `imu.csv`) is timed.

use pignav_core::runfolder::RunFolder;
use pignav_ingest::{RunReplay, SensorEvent};
use std::path::Path;

/// Nanoseconds this thread has run on a CPU (`/proc/thread-self/schedstat`, field 1).
fn on_cpu_ns() -> anyhow::Result<u64> {
    let s = std::fs::read_to_string("/proc/thread-self/schedstat")?;
    let first = s.split_whitespace().next().unwrap_or_default();
    Ok(first.parse()?)
}

fn main() -> anyhow::Result<()> {
    let mut args = std::env::args().skip(1);
    let dir = args
        .next()
        .ok_or_else(|| anyhow::anyhow!("usage: replay_cpu RUN_FOLDER [reader]"))?;
    let reader_only = args.next().as_deref() == Some("reader");
    let run = RunFolder::open(Path::new(&dir))?;
    let start = on_cpu_ns()?;
    let (imu_rows, events) = if reader_only {
        let mut n = 0u64;
        for rec in run.imu()? {
            std::hint::black_box(rec?);
            n += 1;
        }
        (n, n)
    } else {
        let mut replay = RunReplay::open(&run)?;
        let mut events = 0u64;
        let mut checksum = 0.0;
        for e in replay.by_ref() {
            if let SensorEvent::Imu(i) = e? {
                checksum += i.dv_mps.z;
            }
            events += 1;
        }
        std::hint::black_box(checksum);
        (replay.stats().imu_rows, events)
    };
    let cpu_s = (on_cpu_ns()? - start) as f64 * 1e-9;
    println!(
        "{}: {imu_rows} IMU rows, {events} events, {cpu_s:.3} s CPU, {:.1} ns CPU per IMU row",
        if reader_only { "ImuReader" } else { "RunReplay" },
        cpu_s * 1e9 / imu_rows.max(1) as f64
    );
    Ok(())
}
