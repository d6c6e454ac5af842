//! The two renderings of a [`Score`]: `score.json` (FORMATS.md keys plus extras) and the
//! printed report.

use crate::{ErrorStats, FeatureScore, LandmarkScore, Score, ScoreError, SolutionScore};
use serde_json::{json, Map, Value};
use std::fmt;
use std::path::Path;

fn stats_json(s: &ErrorStats) -> Value {
    json!({"rms": s.rms_m, "max": s.max_m, "p95": s.p95_m, "mean": s.mean_m, "n": s.n})
}

fn landmarks_json(l: &LandmarkScore) -> Value {
    json!({
        "horizontal": {"max": l.horizontal_max_m, "mean": l.horizontal_mean_m},
        "n": l.n,
        "skipped": l.skipped,
    })
}

fn solution_json(s: &SolutionScore) -> Value {
    let mut m = Map::new();
    m.insert("horizontal".into(), stats_json(&s.horizontal));
    m.insert("3d".into(), stats_json(&s.three_d));
    if let Some(l) = &s.landmarks {
        m.insert("landmarks".into(), landmarks_json(l));
    }
    if let (Some(w), Some(ratio)) = (s.worst_stretch(), s.worst_between_refs()) {
        m.insert("worst_between_refs".into(), json!(ratio));
        m.insert("per_km".into(), json!(w.per_km()));
    }
    let stretches: Vec<Value> = s
        .stretches
        .iter()
        .map(|st| {
            json!({
                "from": st.from, "to": st.to,
                "t_start": st.t_start_s, "t_end": st.t_end_s,
                "length": st.length_m, "max_horizontal": st.max_horizontal_m,
                "n": st.n_epochs,
                "ratio": if st.n_epochs > 0 && st.length_m > 0.0 {
                    json!(format!("1:{}", st.one_in_n()))
                } else {
                    Value::Null
                },
            })
        })
        .collect();
    m.insert("stretches".into(), Value::Array(stretches));
    m.insert("n_epochs".into(), json!(s.horizontal.n));
    m.insert("skipped_outside_truth".into(), json!(s.skipped_outside_truth));
    Value::Object(m)
}

fn features_json(f: &FeatureScore) -> Value {
    json!({
        "horizontal": {"rms": f.horizontal_rms_m, "max": f.horizontal_max_m},
        "n": f.n_matched,
        "missing": f.missing,
        "unknown": f.unknown,
    })
}

impl Score {
    /// The `score.json` document.
    pub fn to_json(&self) -> Value {
        let mut m = Map::new();
        if let Some(s) = &self.trajectory {
            m.insert("trajectory".into(), solution_json(s));
        }
        if let Some(s) = &self.smoothed {
            m.insert("smoothed".into(), solution_json(s));
        }
        if let Some(f) = &self.features {
            m.insert("features".into(), features_json(f));
        }
        Value::Object(m)
    }

    /// Writes `score.json` (pretty-printed) to `path`.
    pub fn write_json(&self, path: &Path) -> Result<(), ScoreError> {
        let mut text = serde_json::to_string_pretty(&self.to_json()).map_err(|e| ScoreError::Io {
            file: path.to_path_buf(),
            source: e.into(),
        })?;
        text.push('\n');
        std::fs::write(path, text).map_err(|source| ScoreError::Io {
            file: path.to_path_buf(),
            source,
        })
    }
}

fn fmt_stats(f: &mut fmt::Formatter<'_>, label: &str, s: &ErrorStats) -> fmt::Result {
    writeln!(
        f,
        "  {label:<11} rms {:9.3} m   mean {:9.3} m   p95 {:9.3} m   max {:9.3} m",
        s.rms_m, s.mean_m, s.p95_m, s.max_m
    )
}

fn fmt_solution(f: &mut fmt::Formatter<'_>, name: &str, s: &SolutionScore) -> fmt::Result {
    writeln!(
        f,
        "{name} ({}): {} epochs scored, {} outside the truth's time span",
        s.file.display(),
        s.horizontal.n,
        s.skipped_outside_truth
    )?;
    fmt_stats(f, "horizontal", &s.horizontal)?;
    fmt_stats(f, "3d", &s.three_d)?;
    if let Some(l) = &s.landmarks {
        writeln!(
            f,
            "  landmarks   {} scored ({} skipped): horizontal mean {:.3} m, max {:.3} m",
            l.n, l.skipped, l.horizontal_mean_m, l.horizontal_max_m
        )?;
    }
    for st in s
        .stretches
        .iter()
        .filter(|st| st.n_epochs > 0 && st.length_m > 0.0)
    {
        writeln!(
            f,
            "  {} -> {}: {:.1} m, worst horizontal {:.3} m = 1:{} ({:.3} m/km)",
            st.from,
            st.to,
            st.length_m,
            st.max_horizontal_m,
            st.one_in_n(),
            st.per_km()
        )?;
    }
    if let (Some(w), Some(ratio)) = (s.worst_stretch(), s.worst_between_refs()) {
        writeln!(f, "  worst between references: {ratio} ({} -> {})", w.from, w.to)?;
    }
    Ok(())
}

impl fmt::Display for Score {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        if let Some(s) = &self.trajectory {
            fmt_solution(f, "trajectory", s)?;
        }
        if let Some(s) = &self.smoothed {
            fmt_solution(f, "smoothed", s)?;
        }
        if let Some(x) = &self.features {
            writeln!(
                f,
                "features: {} matched, {} missing from the output, {} unknown to the truth: \
                 horizontal rms {:.3} m, max {:.3} m",
                x.n_matched,
                x.missing.len(),
                x.unknown.len(),
                x.horizontal_rms_m,
                x.horizontal_max_m
            )?;
        }
        Ok(())
    }
}
