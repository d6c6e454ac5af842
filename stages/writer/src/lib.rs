//! Writer stage.
//!
//! Consumes the forward (`trajectory.csv`) and smoothed (`smoothed.csv`) navigation epochs
//! and the detected junctions as they arrive; at the end positions the inspection
//! findings on the best track and writes `features.csv` and `centreline.geojson`. Every
//! file is written under a temporary name and renamed when complete.

mod features;
mod geojson;

pub use features::{interpolate_track, position_features, LogDistanceClock};
pub use geojson::write_centreline;

use pignav_core::runfolder::{names, CsvRecord, CsvWriter, JunctionRow, TrajectoryRow};
use std::io;
use std::path::{Path, PathBuf};

/// Streams result rows into the files of a result folder.
#[derive(Debug)]
pub struct ResultWriter {
    dir: PathBuf,
    trajectory: CsvWriter,
    smoothed: Option<CsvWriter>,
    junctions: CsvWriter,
    counts: WriterCounts,
}

/// Rows written per file.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct WriterCounts {
    pub trajectory: u64,
    pub smoothed: u64,
    pub junctions: u64,
}

impl ResultWriter {
    /// Creates the result folder; `with_smoothed` opens `smoothed.csv` too.
    pub fn create(dir: &Path, with_smoothed: bool) -> io::Result<Self> {
        std::fs::create_dir_all(dir)?;
        let smoothed = if with_smoothed {
            Some(CsvWriter::create(
                &dir.join(names::SMOOTHED),
                TrajectoryRow::HEADER,
            )?)
        } else {
            None
        };
        Ok(Self {
            dir: dir.to_path_buf(),
            trajectory: CsvWriter::create(&dir.join(names::TRAJECTORY), TrajectoryRow::HEADER)?,
            smoothed,
            junctions: CsvWriter::create(&dir.join(names::JUNCTIONS), JunctionRow::HEADER)?,
            counts: WriterCounts::default(),
        })
    }

    pub fn dir(&self) -> &Path {
        &self.dir
    }

    pub fn on_forward(&mut self, row: &TrajectoryRow) -> io::Result<()> {
        self.counts.trajectory += 1;
        self.trajectory.write(row)
    }

    pub fn on_smoothed(&mut self, row: &TrajectoryRow) -> io::Result<()> {
        match &mut self.smoothed {
            Some(w) => {
                self.counts.smoothed += 1;
                w.write(row)
            }
            None => Err(io::Error::other("smoothed row but the run has no smoother")),
        }
    }

    pub fn on_junction(&mut self, row: &JunctionRow) -> io::Result<()> {
        self.counts.junctions += 1;
        self.junctions.write(row)
    }

    /// Closes the streamed files (renaming them into place) and returns the counts.
    pub fn finish(self) -> io::Result<WriterCounts> {
        self.trajectory.finish()?;
        if let Some(s) = self.smoothed {
            s.finish()?;
        }
        self.junctions.finish()?;
        Ok(self.counts)
    }
}

/// The best track of a result folder: `smoothed.csv` if present, else `trajectory.csv`.
pub fn best_track(dir: &Path) -> PathBuf {
    let s = dir.join(names::SMOOTHED);
    if s.is_file() {
        s
    } else {
        dir.join(names::TRAJECTORY)
    }
}
