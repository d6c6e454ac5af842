//! The run-folder contract of `../shared/FORMATS.md`.
//!
//! Every file is read strictly (an error names the file, the line and the field) and
//! written with Rust's shortest round-trip float formatting, so write → read is exact.
//! Sensor files are read as streams: a 10-hour run never sits in memory.

mod config;
mod csvio;
mod launcher;
mod records;
mod sensors;

pub use config::{
    AgmSpec, EndConfig, ImuSpec, OdometerSpec, PipeSpec, RunConfig, StartConfig, FORMATS_EXAMPLE,
};
pub use csvio::{
    mute_ignored_column_warnings, partial_path, read_all, write_csv, CsvRecord, CsvRowReader, CsvWriter, Row,
};
pub use launcher::{EarlyLaunch, LAUNCH_MIN_TRAVEL_M};
pub use records::{
    AgmRecord, FeatureOut, FeatureRecord, FeatureTruth, JunctionRow, JunctionTruth, Landmark, TallyRow,
    TrajectoryRow, TruthRow,
};
pub use sensors::{
    write_imu, write_odometer, ImuForm, ImuGap, ImuReader, ImuRecord, OdometerReader, OdometerRecord,
    MAX_WHEELS,
};

use std::path::{Path, PathBuf};

/// File names of a run folder (FORMATS.md, "Input: a run folder").
pub mod names {
    pub const RUN_TOML: &str = "run.toml";
    pub const IMU: &str = "imu.csv";
    pub const ODOMETER: &str = "odometer.csv";
    pub const AGM: &str = "agm.csv";
    pub const FEATURES: &str = "features.csv";
    pub const TRUTH: &str = "truth.csv";
    pub const JUNCTIONS_TRUTH: &str = "junctions_truth.csv";
    pub const FEATURES_TRUTH: &str = "features_truth.csv";
    pub const LANDMARKS: &str = "landmarks.csv";
    // Result folder (FORMATS.md, "Output: a result folder").
    pub const TRAJECTORY: &str = "trajectory.csv";
    pub const SMOOTHED: &str = "smoothed.csv";
    pub const JUNCTIONS: &str = "junctions.csv";
    pub const FEATURES_OUT: &str = "features.csv";
    pub const TALLY: &str = "tally.csv";
    pub const CENTRELINE: &str = "centreline.geojson";
    pub const MCAP: &str = "run.mcap";
    pub const LATENCY_DIR: &str = "latency";
    pub const SCORE: &str = "score.json";
}

/// An input run folder: its path and its validated `run.toml`. Sensor files are opened
/// on demand as streams.
#[derive(Debug, Clone)]
pub struct RunFolder {
    pub dir: PathBuf,
    pub config: RunConfig,
    /// Keys of `run.toml` this format version does not know, ignored
    /// ([`RunConfig::parse_with_unknown_keys`]); `pignav run` logs them once.
    pub unknown_keys: Vec<crate::InputError>,
    /// Odometer wheels (0-based) found counting backwards while the others count forwards
    /// ([`RunFolder::check_odometer_direction`]): [`RunFolder::odometer`] reads them with
    /// their sign turned.
    pub reversed_wheels: Vec<usize>,
}

impl RunFolder {
    /// Opens a run folder: `run.toml` must parse and validate, `imu.csv` and
    /// `odometer.csv` must exist.
    pub fn open(dir: &Path) -> Result<Self, crate::InputError> {
        if !dir.is_dir() {
            return Err(crate::InputError::file(dir, "run folder does not exist"));
        }
        let (config, unknown_keys) = RunConfig::read_with_unknown_keys(&dir.join(names::RUN_TOML))?;
        for required in [names::IMU, names::ODOMETER] {
            let p = dir.join(required);
            if !p.is_file() {
                return Err(crate::InputError::file(&p, "required file is missing"));
            }
        }
        if dir.join(names::AGM).is_file() && config.agm.is_none() {
            return Err(crate::InputError::new(
                &dir.join(names::RUN_TOML),
                None,
                Some("agm.position_std"),
                "missing: agm.csv is present, so [agm] position_std is required",
            ));
        }
        Ok(Self {
            dir: dir.to_path_buf(),
            config,
            unknown_keys,
            reversed_wheels: Vec::new(),
        })
    }

    pub fn path(&self, name: &str) -> PathBuf {
        self.dir.join(name)
    }

    /// Whether an optional file is present.
    pub fn has(&self, name: &str) -> bool {
        self.dir.join(name).is_file()
    }

    pub fn imu(&self) -> Result<ImuReader, crate::InputError> {
        ImuReader::open(&self.path(names::IMU))
    }

    pub fn odometer(&self) -> Result<OdometerReader, crate::InputError> {
        Ok(OdometerReader::open(&self.path(names::ODOMETER))?.reversing(&self.reversed_wheels))
    }

    /// AGM passages, time-ordered; empty when `agm.csv` is absent. A file listed in
    /// another order (a survey crew's sheet in chainage order, and the PIG ran the other
    /// way) is sorted by `t`, with a warning: the rows are few and complete.
    pub fn agms(&self) -> Result<Vec<AgmRecord>, crate::InputError> {
        let p = self.path(names::AGM);
        if !p.is_file() {
            return Ok(Vec::new());
        }
        let mut agms: Vec<AgmRecord> = csvio::read_all_any_order(&p)?;
        if agms.windows(2).any(|w| w[1].t < w[0].t) {
            tracing::warn!(
                "{}: field 't': the {} passages are not in time order; sorted by t",
                p.display(),
                agms.len()
            );
            agms.sort_by(|a, b| a.t.total_cmp(&b.t));
        }
        Ok(agms)
    }

    /// Reads the header of every input file present, as their readers will: a header
    /// without a column the contract needs is an error before anything runs, and the
    /// columns each file has beyond the contract's are named once, here. `sensor_files`:
    /// imu.csv and odometer.csv too (not when the sensors stream in live).
    pub fn check_headers(&self, sensor_files: bool) -> Result<(), crate::InputError> {
        if sensor_files {
            ImuReader::open(&self.path(names::IMU))?;
            OdometerReader::open(&self.path(names::ODOMETER))?;
        }
        if self.has(names::AGM) {
            csvio::check_header::<AgmRecord>(&self.path(names::AGM))?;
        }
        if self.has(names::FEATURES) {
            csvio::check_header::<FeatureRecord>(&self.path(names::FEATURES))?;
        }
        Ok(())
    }

    /// Inspection findings; empty when `features.csv` is absent.
    pub fn features(&self) -> Result<Vec<FeatureRecord>, crate::InputError> {
        self.read_optional(names::FEATURES)
    }

    fn read_optional<T: CsvRecord>(&self, name: &str) -> Result<Vec<T>, crate::InputError> {
        let p = self.path(name);
        if p.is_file() {
            read_all(&p)
        } else {
            Ok(Vec::new())
        }
    }
}
