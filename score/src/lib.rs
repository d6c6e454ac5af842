//! Accuracy scorer: a result folder against the truth files of its run folder
//! (FORMATS.md, "Scoring against truth").
//!
//! Consumes `OUT/trajectory.csv`, `OUT/smoothed.csv` (each when present) and
//! `OUT/features.csv`, and from the truth run `truth.csv`, `agm.csv`, `landmarks.csv`
//! and `features_truth.csv`. Emits a [`Score`]: printed by its `Display`, written as
//! `OUT/score.json` by [`Score::write_json`].
//!
//! Every error is measured on one local NED grid anchored at the first truth row (the
//! run's start). The trajectories and the truth are streamed together (both are
//! time-ordered), so a multi-million-row run is scored in one pass per solution; only
//! the per-epoch error magnitudes are kept, for the percentile.

mod error;
pub mod junctions;
mod report;
mod stats;
mod stream;

pub use error::ScoreError;
pub use junctions::{score_junctions, DetectedKind, Detection, JunctionScore, JunctionScoreOptions};
pub use stats::ErrorStats;

use nalgebra::Vector3;
use pignav_core::earth::LocalGrid;
use pignav_core::runfolder::{names, read_all, AgmRecord, FeatureOut, FeatureTruth, Landmark, TrajectoryRow};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use stream::{ned_of, Lookup, Records, TruthCursor};

/// `1:N` of an error-free stretch (N would be infinite).
pub const N_PERFECT: u64 = 1_000_000_000_000;

/// The whole report.
#[derive(Debug, Clone, PartialEq)]
pub struct Score {
    pub trajectory: Option<SolutionScore>,
    pub smoothed: Option<SolutionScore>,
    /// Present when both `features_truth.csv` and `OUT/features.csv` exist.
    pub features: Option<FeatureScore>,
}

/// The score of one solution file (`trajectory.csv` or `smoothed.csv`).
#[derive(Debug, Clone, PartialEq)]
pub struct SolutionScore {
    pub file: PathBuf,
    pub horizontal: ErrorStats,
    pub three_d: ErrorStats,
    /// Present when `landmarks.csv` exists.
    pub landmarks: Option<LandmarkScore>,
    /// One per pair of consecutive references (start, each AGM, end).
    pub stretches: Vec<Stretch>,
    /// Output epochs outside the truth's time span, not scored.
    pub skipped_outside_truth: u64,
}

/// Output interpolated at each landmark's `t` against its surveyed coordinates.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LandmarkScore {
    pub n: u64,
    pub horizontal_max_m: f64,
    pub horizontal_mean_m: f64,
    /// Landmarks outside the output's time span.
    pub skipped: u64,
}

/// The stretch between two consecutive references.
#[derive(Debug, Clone, PartialEq)]
pub struct Stretch {
    pub from: String,
    pub to: String,
    pub t_start_s: f64,
    pub t_end_s: f64,
    /// True path length (m), from the truth.
    pub length_m: f64,
    /// Worst horizontal error (m) of the output epochs in the stretch.
    pub max_horizontal_m: f64,
    pub n_epochs: u64,
}

impl Stretch {
    /// N of `1:N`: true length over worst error, rounded; [`N_PERFECT`] when error-free.
    pub fn one_in_n(&self) -> u64 {
        if self.max_horizontal_m <= 0.0 {
            return N_PERFECT;
        }
        let n = (self.length_m / self.max_horizontal_m).round();
        if n >= N_PERFECT as f64 {
            N_PERFECT
        } else {
            n as u64
        }
    }

    /// Worst horizontal error per km of true length (m/km).
    pub fn per_km(&self) -> f64 {
        self.max_horizontal_m / (self.length_m / 1000.0)
    }

    fn relative_error(&self) -> f64 {
        self.max_horizontal_m / self.length_m
    }
}

impl SolutionScore {
    /// The stretch with the largest error relative to its length (scored stretches only).
    pub fn worst_stretch(&self) -> Option<&Stretch> {
        self.stretches
            .iter()
            .filter(|s| s.n_epochs > 0 && s.length_m > 0.0)
            .fold(None, |worst: Option<&Stretch>, s| match worst {
                Some(w) if w.relative_error() >= s.relative_error() => Some(w),
                _ => Some(s),
            })
    }

    /// `"1:N"` of the worst stretch.
    pub fn worst_between_refs(&self) -> Option<String> {
        self.worst_stretch().map(|s| format!("1:{}", s.one_in_n()))
    }
}

/// `features_truth.csv` against `OUT/features.csv`, matched by `id`.
#[derive(Debug, Clone, PartialEq)]
pub struct FeatureScore {
    pub n_matched: u64,
    pub horizontal_rms_m: f64,
    pub horizontal_max_m: f64,
    /// Truth ids absent from the output.
    pub missing: Vec<String>,
    /// Output ids absent from the truth.
    pub unknown: Vec<String>,
}

/// A reference point of the between-references figure: its time and true path length.
#[derive(Debug, Clone)]
struct Reference {
    name: String,
    t_s: f64,
    path_m: f64,
}

/// Scores the result folder `out_dir` against the run folder `truth_dir`.
pub fn score(out_dir: &Path, truth_dir: &Path) -> Result<Score, ScoreError> {
    let truth_path = require(truth_dir, names::TRUTH, "the truth trajectory")?;
    let (grid, refs) = references(&truth_path, &truth_dir.join(names::AGM))?;
    let landmarks = optional::<Landmark>(&truth_dir.join(names::LANDMARKS))?;
    let solution = |name: &str| -> Result<Option<SolutionScore>, ScoreError> {
        let p = out_dir.join(name);
        if !p.is_file() {
            return Ok(None);
        }
        score_solution(&p, &truth_path, &grid, &refs, landmarks.as_deref()).map(Some)
    };
    let trajectory = solution(names::TRAJECTORY)?;
    let smoothed = solution(names::SMOOTHED)?;
    if trajectory.is_none() && smoothed.is_none() {
        return Err(ScoreError::Missing {
            file: out_dir.join(names::TRAJECTORY),
            why: format!(
                "neither {} nor {} is in the result folder",
                names::TRAJECTORY,
                names::SMOOTHED
            ),
        });
    }
    let features = score_features(
        &truth_dir.join(names::FEATURES_TRUTH),
        &out_dir.join(names::FEATURES_OUT),
        &grid,
    )?;
    Ok(Score {
        trajectory,
        smoothed,
        features,
    })
}

fn require(dir: &Path, name: &str, why: &str) -> Result<PathBuf, ScoreError> {
    let p = dir.join(name);
    if p.is_file() {
        Ok(p)
    } else {
        Err(ScoreError::Missing {
            file: p,
            why: why.to_owned(),
        })
    }
}

fn optional<T: pignav_core::runfolder::CsvRecord>(path: &Path) -> Result<Option<Vec<T>>, ScoreError> {
    if path.is_file() {
        Ok(Some(read_all(path)?))
    } else {
        Ok(None)
    }
}

/// The grid of the run and the references: start, every AGM inside the truth's span
/// (at its true crossing, the truth at the AGM's `t`), end.
fn references(truth_path: &Path, agm_path: &Path) -> Result<(LocalGrid, Vec<Reference>), ScoreError> {
    let mut cursor = TruthCursor::open(truth_path)?;
    let grid = cursor.grid();
    let mut refs = vec![Reference {
        name: "start".to_owned(),
        t_s: cursor.start_t_s(),
        path_m: 0.0,
    }];
    for agm in optional::<AgmRecord>(agm_path)?.unwrap_or_default() {
        if let Lookup::Inside(at) = cursor.at(agm.t)? {
            refs.push(Reference {
                name: agm.id,
                t_s: agm.t,
                path_m: at.path_m,
            });
        }
    }
    let (t_end_s, path_end_m) = cursor.finish()?;
    refs.push(Reference {
        name: "end".to_owned(),
        t_s: t_end_s,
        path_m: path_end_m,
    });
    Ok((grid, refs))
}

/// Running state of the landmark comparison: the output is interpolated at each
/// landmark's `t` from the two output epochs around it.
struct LandmarkTrack<'a> {
    marks: &'a [Landmark],
    ned_m: Vec<Vector3<f64>>,
    next: usize,
    errors_m: Vec<f64>,
    skipped: u64,
}

impl<'a> LandmarkTrack<'a> {
    fn new(marks: &'a [Landmark], grid: &LocalGrid) -> Self {
        Self {
            marks,
            ned_m: marks.iter().map(|m| ned_of(grid, m.lat, m.lon, m.h)).collect(),
            next: 0,
            errors_m: Vec::new(),
            skipped: 0,
        }
    }

    fn on_epoch(&mut self, prev: Option<(f64, Vector3<f64>)>, t_s: f64, ned_m: Vector3<f64>) {
        while let Some(mark) = self.marks.get(self.next) {
            if mark.t > t_s {
                break;
            }
            let out = if mark.t == t_s {
                Some(ned_m)
            } else {
                prev.map(|(t0, p0)| p0 + (ned_m - p0) * ((mark.t - t0) / (t_s - t0)))
            };
            match out {
                Some(p) => self.errors_m.push(horizontal(&(p - self.ned_m[self.next]))),
                None => self.skipped += 1,
            }
            self.next += 1;
        }
    }

    fn finish(self) -> LandmarkScore {
        let n = self.errors_m.len();
        let tail = (self.marks.len() - self.next) as u64;
        LandmarkScore {
            n: n as u64,
            horizontal_max_m: self.errors_m.iter().copied().fold(0.0, f64::max),
            horizontal_mean_m: if n == 0 {
                0.0
            } else {
                self.errors_m.iter().sum::<f64>() / n as f64
            },
            skipped: self.skipped + tail,
        }
    }
}

/// Horizontal error: north and east on the run's local NED grid (FORMATS.md). Over a
/// 10 km line the grid's vertical tilts by 1.6 mrad, so a 0.5 m height error leaks
/// under 1 mm into the horizontal: the contract's single grid is kept.
fn horizontal(e: &Vector3<f64>) -> f64 {
    e.x.hypot(e.y)
}

fn stretches_of(refs: &[Reference]) -> Vec<Stretch> {
    refs.windows(2)
        .map(|w| Stretch {
            from: w[0].name.clone(),
            to: w[1].name.clone(),
            t_start_s: w[0].t_s,
            t_end_s: w[1].t_s,
            length_m: w[1].path_m - w[0].path_m,
            max_horizontal_m: 0.0,
            n_epochs: 0,
        })
        .collect()
}

/// Adds an epoch's horizontal error to the stretch containing `t_s`; an epoch exactly on
/// a reference belongs to both stretches that meet there. `k` only moves forward.
fn add_to_stretches(stretches: &mut [Stretch], k: &mut usize, t_s: f64, err_m: f64) {
    while *k + 1 < stretches.len() && t_s > stretches[*k].t_end_s {
        *k += 1;
    }
    for s in stretches[*k..].iter_mut().take(2) {
        if t_s >= s.t_start_s && t_s <= s.t_end_s {
            s.max_horizontal_m = s.max_horizontal_m.max(err_m);
            s.n_epochs += 1;
        }
    }
}

fn score_solution(
    path: &Path,
    truth_path: &Path,
    grid: &LocalGrid,
    refs: &[Reference],
    landmarks: Option<&[Landmark]>,
) -> Result<SolutionScore, ScoreError> {
    let mut truth = TruthCursor::open(truth_path)?;
    let mut marks = landmarks.map(|m| LandmarkTrack::new(m, grid));
    let mut stretches = stretches_of(refs);
    let mut k = 0;
    let (mut err_h, mut err_3d) = (Vec::new(), Vec::new());
    let mut skipped = 0u64;
    let mut prev: Option<(f64, Vector3<f64>)> = None;
    for row in Records::<TrajectoryRow>::open(path)? {
        let row = row?;
        let ned_m = ned_of(grid, row.lat, row.lon, row.h);
        if let Some(m) = marks.as_mut() {
            m.on_epoch(prev, row.t, ned_m);
        }
        prev = Some((row.t, ned_m));
        let Lookup::Inside(at) = truth.at(row.t)? else {
            skipped += 1;
            continue;
        };
        let e = ned_m - at.ned_m;
        let h = horizontal(&e);
        err_h.push(h);
        err_3d.push(e.norm());
        add_to_stretches(&mut stretches, &mut k, row.t, h);
    }
    if err_h.is_empty() {
        return Err(ScoreError::Mismatch {
            file: path.to_path_buf(),
            message: format!(
                "none of its {skipped} epochs falls inside the time span of {}",
                truth_path.display()
            ),
        });
    }
    Ok(SolutionScore {
        file: path.to_path_buf(),
        horizontal: ErrorStats::of(&mut err_h),
        three_d: ErrorStats::of(&mut err_3d),
        landmarks: marks.map(LandmarkTrack::finish),
        stretches,
        skipped_outside_truth: skipped,
    })
}

fn score_features(
    truth_path: &Path,
    out_path: &Path,
    grid: &LocalGrid,
) -> Result<Option<FeatureScore>, ScoreError> {
    let (Some(truth), Some(out)) = (
        optional::<FeatureTruth>(truth_path)?,
        optional::<FeatureOut>(out_path)?,
    ) else {
        return Ok(None);
    };
    let mut by_id = BTreeMap::new();
    for f in &out {
        if by_id.insert(f.id.as_str(), f).is_some() {
            return Err(ScoreError::Mismatch {
                file: out_path.to_path_buf(),
                message: format!("feature id '{}' appears twice", f.id),
            });
        }
    }
    let mut errors_m = Vec::new();
    let mut missing = Vec::new();
    for t in &truth {
        match by_id.remove(t.id.as_str()) {
            Some(o) => {
                let e = ned_of(grid, o.lat, o.lon, o.h) - ned_of(grid, t.lat, t.lon, t.h);
                errors_m.push(horizontal(&e));
            }
            None => missing.push(t.id.clone()),
        }
    }
    if errors_m.is_empty() && !truth.is_empty() && !out.is_empty() {
        return Err(ScoreError::Mismatch {
            file: out_path.to_path_buf(),
            message: format!("no feature id in common with {}", truth_path.display()),
        });
    }
    let n = errors_m.len();
    let sum_sq: f64 = errors_m.iter().map(|e| e * e).sum();
    Ok(Some(FeatureScore {
        n_matched: n as u64,
        horizontal_rms_m: if n == 0 { 0.0 } else { (sum_sq / n as f64).sqrt() },
        horizontal_max_m: errors_m.iter().copied().fold(0.0, f64::max),
        missing,
        unknown: by_id.keys().map(|s| (*s).to_owned()).collect(),
    }))
}
