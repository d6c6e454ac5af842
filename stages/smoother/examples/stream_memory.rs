//! Streams a run folder through the forward EKF into the smoother without keeping
//! records (the shape `pignav run --mode threads` needs), writing trajectory.csv and
//! smoothed.csv; run under `/usr/bin/time -v` to see the peak memory.
//!
//! `cargo run --release -p pignav-smoother --example stream_memory -- RUN OUT [full|fixed-lag|agm-segment]`

use pignav_core::runfolder::CsvRecord;
use pignav_core::runfolder::{CsvWriter, RunFolder, TrajectoryRow};
use pignav_filter::{run_offline_streaming, FilterConfig, FilterError};
use pignav_smoother::{Smoother, SmootherConfig, SmootherMode};
use std::path::PathBuf;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().collect();
    let run = RunFolder::open(&PathBuf::from(&args[1]))?;
    let out = PathBuf::from(&args[2]);
    std::fs::create_dir_all(&out)?;
    let mode = match args.get(3).map_or("full", String::as_str) {
        "fixed-lag" => SmootherMode::FixedLag,
        "agm-segment" => SmootherMode::AgmSegment,
        _ => SmootherMode::Full,
    };
    let mut fwd = CsvWriter::create(&out.join("trajectory.csv"), TrajectoryRow::HEADER)?;
    let mut smo = CsvWriter::create(&out.join("smoothed.csv"), TrajectoryRow::HEADER)?;
    let mut sm = Smoother::new(SmootherConfig {
        mode,
        ..Default::default()
    })?;
    let mut pending: Vec<TrajectoryRow> = Vec::new();
    let t0 = std::time::Instant::now();
    let summary = run_offline_streaming(&run, &FilterConfig::default(), None, &mut |e| {
        fwd.write(&e.row)?;
        let mut sink = |row: TrajectoryRow| pending.push(row);
        sm.push(e.record.clone(), &mut sink)
            .map_err(|x| FilterError::Config(x.to_string()))?;
        if e.reference {
            sm.mark_reference(&mut sink)
                .map_err(|x| FilterError::Config(x.to_string()))?;
        }
        for r in pending.drain(..) {
            smo.write(&r)?;
        }
        Ok(())
    })?;
    sm.finish(&mut |row| pending.push(row))?;
    for r in pending.drain(..) {
        smo.write(&r)?;
    }
    fwd.finish()?;
    smo.finish()?;
    println!(
        "{} epochs in {:.2} s, {} smoothed rows ({mode:?})",
        summary.epochs,
        t0.elapsed().as_secs_f64(),
        sm.published()
    );
    Ok(())
}
