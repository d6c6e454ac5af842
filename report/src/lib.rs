//! HTML report of a result folder.
//!
//! Consumes a result folder (FORMATS.md: `smoothed.csv`/`trajectory.csv`, `junctions.csv`,
//! `tally.csv`, `score.json`, `latency/summary.csv`, whichever exist) and optionally the
//! run folder with `truth.csv`. Emits `OUT/report.html`: one self-contained file (inline
//! SVG, no scripts, no external assets) with the track on a local north/east map with σ
//! ellipses, height, heading and pitch against distance with the junctions marked,
//! curvature and strain per joint, horizontal error against truth, and the latency
//! percentiles per stage. Big CSVs are streamed and thinned to at most
//! [`MAX_POINTS`] points per series.

mod decimate;
mod plot;

pub use decimate::Decimator;

use pignav_core::earth::LocalGrid;
use pignav_core::runfolder::{
    names, read_all, CsvRecord, CsvRowReader, JunctionRow, TallyRow, TrajectoryRow, TruthRow,
};
use pignav_core::InputError;
use plot::{render, Chart, Series};
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

/// Most points per plotted series.
pub const MAX_POINTS: usize = 5000;
/// About this many σ ellipses on the map.
const ELLIPSES: usize = 40;
/// Header of `latency/summary.csv`.
pub const LATENCY_HEADER: [&str; 8] = ["stage", "metric", "count", "p50", "p90", "p99", "p99.9", "max"];

#[derive(Debug, thiserror::Error)]
pub enum ReportError {
    #[error(transparent)]
    Input(#[from] InputError),
    #[error("plot: {0}")]
    Plot(String),
    #[error("{path}: {message}")]
    Io { path: PathBuf, message: String },
    #[error("{0}: neither smoothed.csv nor trajectory.csv: not a result folder")]
    NoTrack(PathBuf),
}

/// One thinned track epoch on the local grid.
#[derive(Debug, Clone, Copy)]
struct Sample {
    distance: f64,
    north: f64,
    east: f64,
    h: f64,
    heading: f64,
    pitch: f64,
    std_n: f64,
    std_e: f64,
}

/// A streamed, thinned track and its totals.
#[derive(Debug)]
struct TrackData {
    samples: Vec<Sample>,
    epochs: usize,
    stride: usize,
    duration_s: f64,
    length_m: f64,
}

fn track_rows(path: &Path) -> Result<CsvRowReader, InputError> {
    let mut rows = CsvRowReader::open(path)?;
    rows.map_columns(TrajectoryRow::HEADER, 0)?;
    Ok(rows)
}

fn read_track(path: &Path) -> Result<TrackData, InputError> {
    let mut rows = track_rows(path)?;
    let mut d = Decimator::new(MAX_POINTS);
    let mut grid: Option<LocalGrid> = None;
    let (mut first, mut last) = (None::<TrajectoryRow>, None::<TrajectoryRow>);
    while let Some(row) = rows.next_row() {
        let r = TrajectoryRow::parse(&row?)?;
        let g = *grid.get_or_insert_with(|| LocalGrid::new(r.lat.to_radians(), r.lon.to_radians(), r.h));
        let ned = g.to_ned(r.lat.to_radians(), r.lon.to_radians(), r.h);
        d.push(Sample {
            distance: r.distance,
            north: ned.x,
            east: ned.y,
            h: r.h,
            heading: r.heading,
            pitch: r.pitch,
            std_n: r.std_n,
            std_e: r.std_e,
        });
        first.get_or_insert(r);
        last = Some(r);
    }
    let (epochs, stride) = (d.seen(), d.stride());
    let span = |f: fn(&TrajectoryRow) -> f64| match (first, last) {
        (Some(a), Some(b)) => f(&b) - f(&a),
        _ => 0.0,
    };
    Ok(TrackData {
        samples: d.finish(),
        epochs,
        stride,
        duration_s: span(|r| r.t),
        length_m: span(|r| r.distance),
    })
}

/// The σ scale that makes the largest ellipse about 2 % of the map's extent, rounded to
/// 1, 2 or 5 × 10^n.
fn sigma_scale(samples: &[Sample]) -> f64 {
    let extent = |f: fn(&Sample) -> f64| {
        let (lo, hi) = samples
            .iter()
            .map(f)
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), v| {
                (a.min(v), b.max(v))
            });
        hi - lo
    };
    let span = extent(|s| s.north).max(extent(|s| s.east)).max(1.0);
    let max_std = samples
        .iter()
        .map(|s| s.std_n.max(s.std_e))
        .filter(|v| v.is_finite())
        .fold(0.0, f64::max);
    if max_std <= 0.0 {
        return 1.0;
    }
    let raw = (0.02 * span / max_std).max(1.0);
    let p = 10f64.powf(raw.log10().floor());
    [10.0, 5.0, 2.0, 1.0]
        .into_iter()
        .map(|m| m * p)
        .find(|v| *v <= raw)
        .unwrap_or(1.0)
}

fn ellipse(s: &Sample, k: f64) -> Vec<(f64, f64)> {
    (0..24)
        .map(|i| {
            let a = f64::from(i) * std::f64::consts::TAU / 24.0;
            // Axis-aligned: the result files carry only the north and east variances.
            (s.east + k * s.std_e * a.cos(), s.north + k * s.std_n * a.sin())
        })
        .collect()
}

fn map_chart(track: &TrackData, name: &str) -> (Chart, String) {
    let k = sigma_scale(&track.samples);
    let every = track.samples.len().div_ceil(ELLIPSES).max(1);
    let outlines: Vec<_> = track
        .samples
        .iter()
        .step_by(every)
        .filter(|s| s.std_n.is_finite() && s.std_e.is_finite())
        .map(|s| ellipse(s, k))
        .collect();
    let note = format!(
        "1σ position ellipses (north/east) every {} epochs, drawn ×{k}.",
        every * track.stride
    );
    let chart = Chart {
        caption: format!("Track ({name}), local grid from the start"),
        x_label: "east (m)".into(),
        y_label: "north (m)".into(),
        series: vec![Series::line(
            name,
            track.samples.iter().map(|s| (s.east, s.north)).collect(),
        )],
        outlines,
        equal_aspect: true,
        height_px: 700,
        ..Default::default()
    };
    (chart, note)
}

fn profile_chart(
    track: &TrackData,
    caption: &str,
    y_label: &str,
    f: fn(&Sample) -> f64,
    junctions: &[JunctionRow],
) -> Chart {
    Chart {
        caption: caption.into(),
        x_label: "distance (m)".into(),
        y_label: y_label.into(),
        series: vec![Series::line(
            y_label,
            track.samples.iter().map(|s| (s.distance, f(s))).collect(),
        )],
        markers: junctions
            .iter()
            .map(|j| 0.5 * (j.distance_start + j.distance_end))
            .collect(),
        marker_name: if junctions.is_empty() {
            String::new()
        } else {
            "junction".into()
        },
        ..Default::default()
    }
}

/// `truth.csv` interpolated at non-decreasing times on a grid anchored at its first row.
struct TruthCursor {
    rows: CsvRowReader,
    grid: LocalGrid,
    a: (f64, [f64; 3]),
    b: Option<(f64, [f64; 3])>,
}

impl TruthCursor {
    fn open(path: &Path) -> Result<Self, InputError> {
        let mut rows = CsvRowReader::open(path)?;
        rows.map_columns(TruthRow::HEADER, TruthRow::OPTIONAL_TRAILING)?;
        let first = match rows.next_row() {
            Some(r) => TruthRow::parse(&r?)?,
            None => return Err(InputError::file(path, "no data rows")),
        };
        let grid = LocalGrid::new(first.lat.to_radians(), first.lon.to_radians(), first.h);
        let mut c = Self {
            rows,
            grid,
            a: (first.t, [0.0; 3]),
            b: None,
        };
        c.a = c.knot(&first);
        c.b = c.next_knot()?;
        Ok(c)
    }

    fn knot(&self, r: &TruthRow) -> (f64, [f64; 3]) {
        let n = self.grid.to_ned(r.lat.to_radians(), r.lon.to_radians(), r.h);
        (r.t, [n.x, n.y, n.z])
    }

    fn next_knot(&mut self) -> Result<Option<(f64, [f64; 3])>, InputError> {
        match self.rows.next_row() {
            Some(r) => {
                let r = TruthRow::parse(&r?)?;
                Ok(Some(self.knot(&r)))
            }
            None => Ok(None),
        }
    }

    /// NED truth at `t` by linear interpolation (FORMATS.md scoring); `None` outside.
    fn at(&mut self, t: f64) -> Result<Option<[f64; 3]>, InputError> {
        while let Some(b) = self.b {
            if b.0 >= t {
                break;
            }
            self.a = b;
            self.b = self.next_knot()?;
        }
        let Some(b) = self.b else {
            return Ok((t == self.a.0).then_some(self.a.1));
        };
        if t < self.a.0 {
            return Ok(None);
        }
        let w = if b.0 > self.a.0 {
            (t - self.a.0) / (b.0 - self.a.0)
        } else {
            0.0
        };
        let l = |i: usize| self.a.1[i] + (b.1[i] - self.a.1[i]) * w;
        Ok(Some([l(0), l(1), l(2)]))
    }
}

/// Horizontal error (m) against time of one track file, thinned.
fn horizontal_errors(track: &Path, truth: &Path) -> Result<Vec<(f64, f64)>, InputError> {
    let mut cursor = TruthCursor::open(truth)?;
    let grid = cursor.grid;
    let mut rows = track_rows(track)?;
    let mut d = Decimator::new(MAX_POINTS);
    while let Some(row) = rows.next_row() {
        let r = TrajectoryRow::parse(&row?)?;
        if let Some(tn) = cursor.at(r.t)? {
            let n = grid.to_ned(r.lat.to_radians(), r.lon.to_radians(), r.h);
            d.push((r.t, (n.x - tn[0]).hypot(n.y - tn[1])));
        }
    }
    Ok(d.finish())
}

fn tally_charts(tally: &[TallyRow]) -> [Chart; 2] {
    let pts = |f: fn(&TallyRow) -> f64| {
        tally
            .iter()
            .map(|r| (r.distance + 0.5 * r.length, f(r)))
            .collect()
    };
    [
        Chart {
            caption: "Curvature per joint".into(),
            x_label: "distance (m)".into(),
            y_label: "curvature (1/km)".into(),
            series: vec![
                Series::dots("horizontal", pts(|r| r.curv_h)),
                Series::dots("vertical", pts(|r| r.curv_v)),
            ],
            markers: tally
                .iter()
                .filter(|r| r.bend)
                .map(|r| r.distance + 0.5 * r.length)
                .collect(),
            marker_name: "bend".into(),
            ..Default::default()
        },
        Chart {
            caption: "Bending strain per joint".into(),
            x_label: "distance (m)".into(),
            y_label: "strain (%)".into(),
            series: vec![Series::dots("strain", pts(|r| r.strain_pct))],
            ..Default::default()
        },
    ]
}

fn escape(s: &str) -> String {
    s.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
        .replace('"', "&quot;")
}

fn latency_table(path: &Path) -> Result<String, InputError> {
    let mut rows = CsvRowReader::open(path)?;
    rows.map_columns(&LATENCY_HEADER, 0)?;
    let mut html = String::from("<table><thead><tr>");
    for h in LATENCY_HEADER {
        let _ = write!(html, "<th>{}</th>", escape(h));
    }
    html.push_str("</tr></thead><tbody>");
    while let Some(row) = rows.next_row() {
        let row = row?;
        html.push_str("<tr>");
        for i in 0..LATENCY_HEADER.len() {
            let cell = row.text_or_empty(i);
            if i >= 2 {
                // Numeric columns are checked so that a broken summary is an error, not a page.
                row.f64(i)?;
            }
            let _ = write!(html, "<td>{}</td>", escape(&cell));
        }
        html.push_str("</tr>");
    }
    html.push_str("</tbody></table>");
    Ok(html)
}

/// The HTML page under construction.
struct Page {
    body: String,
    svgs: usize,
}

impl Page {
    fn section(&mut self, title: &str) {
        // An id per section, so that `report.html#pipe-tally` links (and screenshots) there.
        let id: String = title
            .chars()
            .map(|c| {
                if c.is_ascii_alphanumeric() {
                    c.to_ascii_lowercase()
                } else {
                    '-'
                }
            })
            .collect();
        let _ = writeln!(self.body, "<h2 id=\"{id}\">{}</h2>", escape(title));
    }

    fn para(&mut self, text: &str) {
        let _ = writeln!(self.body, "<p>{}</p>", escape(text));
    }

    fn chart(&mut self, chart: &Chart) -> Result<(), ReportError> {
        match render(chart)? {
            Some(svg) => {
                let _ = writeln!(self.body, "<figure>{svg}</figure>");
                self.svgs += 1;
            }
            None => self.para(&format!("{}: no data.", chart.caption)),
        }
        Ok(())
    }
}

fn fmt_num(v: f64) -> String {
    if v.is_finite() {
        format!("{v:.3}")
    } else {
        "–".into()
    }
}

/// Writes `out_dir/report.html` for the result folder `out_dir`; `truth_dir` is the run
/// folder whose `truth.csv` the errors are measured against. Returns the file's path.
pub fn write_report(out_dir: &Path, truth_dir: Option<&Path>) -> Result<PathBuf, ReportError> {
    let smoothed = out_dir.join(names::SMOOTHED);
    let forward = out_dir.join(names::TRAJECTORY);
    let (best, best_name) = if smoothed.is_file() {
        (smoothed.clone(), "smoothed")
    } else if forward.is_file() {
        (forward.clone(), "forward")
    } else {
        return Err(ReportError::NoTrack(out_dir.to_path_buf()));
    };
    let track = read_track(&best)?;
    let junctions_path = out_dir.join(names::JUNCTIONS);
    let junctions: Vec<JunctionRow> = if junctions_path.is_file() {
        read_all(&junctions_path)?
    } else {
        Vec::new()
    };
    let tally_path = out_dir.join(names::TALLY);
    let tally: Vec<TallyRow> = if tally_path.is_file() {
        read_all(&tally_path)?
    } else {
        Vec::new()
    };

    let mut page = Page {
        body: String::new(),
        svgs: 0,
    };
    page.section("Run");
    let _ = writeln!(
        page.body,
        "<table><tbody><tr><td>track</td><td>{best_name} ({} epochs)</td></tr>\
         <tr><td>duration</td><td>{} s</td></tr><tr><td>along-pipe length</td><td>{} m</td></tr>\
         <tr><td>junctions</td><td>{}</td></tr><tr><td>joints (tally)</td><td>{}</td></tr>\
         <tr><td>bends (tally)</td><td>{}</td></tr></tbody></table>",
        track.epochs,
        fmt_num(track.duration_s),
        fmt_num(track.length_m),
        junctions.len(),
        tally.len(),
        tally.iter().filter(|r| r.bend).count(),
    );
    let score_path = out_dir.join(names::SCORE);
    if let Ok(text) = std::fs::read_to_string(&score_path) {
        if let Ok(v) = serde_json::from_str::<serde_json::Value>(&text) {
            page.section("Score");
            let pretty = serde_json::to_string_pretty(&v).unwrap_or_default();
            let _ = writeln!(page.body, "<pre>{}</pre>", escape(&pretty));
        }
    }

    page.section("Track");
    let (map, note) = map_chart(&track, best_name);
    page.chart(&map)?;
    page.para(&note);

    page.section("Profiles");
    page.chart(&profile_chart(&track, "Height", "h (m)", |s| s.h, &[]))?;
    page.chart(&profile_chart(
        &track,
        "Heading, junctions marked",
        "heading (deg)",
        |s| s.heading,
        &junctions,
    ))?;
    page.chart(&profile_chart(
        &track,
        "Pitch, junctions marked",
        "pitch (deg)",
        |s| s.pitch,
        &junctions,
    ))?;

    if !tally.is_empty() {
        page.section("Pipe tally");
        for c in tally_charts(&tally) {
            page.chart(&c)?;
        }
    }

    if let Some(run) = truth_dir {
        page.section("Errors against truth");
        let truth = run.join(names::TRUTH);
        let mut series = Vec::new();
        for (path, name) in [(&forward, "forward"), (&smoothed, "smoothed")] {
            if path.is_file() {
                series.push(Series::line(name, horizontal_errors(path, &truth)?));
            }
        }
        page.chart(&Chart {
            caption: "Horizontal error against truth".into(),
            x_label: "t (s)".into(),
            y_label: "horizontal error (m)".into(),
            series,
            ..Default::default()
        })?;
    }

    let latency = out_dir.join(names::LATENCY_DIR).join("summary.csv");
    if latency.is_file() {
        page.section("Latency per stage");
        let table = latency_table(&latency)?;
        page.body.push_str(&table);
        page.body.push('\n');
    }

    let title = format!("pignav report: {}", out_dir.display());
    let html = format!(
        "<!DOCTYPE html>\n<html xmlns=\"http://www.w3.org/1999/xhtml\" lang=\"en\">\n<head>\n\
         <meta charset=\"utf-8\"/>\n<title>{}</title>\n<style>\n\
         body {{ font-family: sans-serif; margin: 2em; max-width: 1150px; }}\n\
         table {{ border-collapse: collapse; }} td, th {{ border: 1px solid #ccc; padding: 2px 8px; text-align: right; }}\n\
         figure {{ margin: 0 0 1em 0; }} pre {{ background: #f6f6f6; padding: 0.5em; }}\n\
         </style>\n</head>\n<body>\n<h1>{}</h1>\n{}</body>\n</html>\n",
        escape(&title),
        escape(&title),
        page.body
    );
    let out = out_dir.join("report.html");
    let tmp = pignav_core::runfolder::partial_path(&out);
    let io = |e: std::io::Error| ReportError::Io {
        path: out.clone(),
        message: e.to_string(),
    };
    std::fs::write(&tmp, html).map_err(io)?;
    std::fs::rename(&tmp, &out).map_err(io)?;
    tracing::info!("report: {} charts in {}", page.svgs, out.display());
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use pignav_core::runfolder::write_csv;

    #[test]
    fn horizontal_error_interpolates_truth_in_time() {
        let dir = tempfile::tempdir().unwrap();
        let truth: Vec<TruthRow> = (0..3)
            .map(|i| TruthRow {
                t: f64::from(i) * 10.0,
                lat: 45.0,
                lon: -75.0 + f64::from(i) * 1e-3,
                h: 80.0,
                vn: 0.0,
                ve: 0.0,
                vd: 0.0,
                roll: 0.0,
                pitch: 0.0,
                heading: 90.0,
            })
            .collect();
        write_csv(&dir.path().join("truth.csv"), &truth).unwrap();
        // The track sits on the truth's straight line but 1e-5° of latitude north of it,
        // sampled between the truth rows and once past its end.
        let track: Vec<TrajectoryRow> = [2.5, 10.0, 17.5, 25.0]
            .iter()
            .map(|&t| TrajectoryRow {
                t,
                lat: 45.0 + 1e-5,
                lon: -75.0 + t * 1e-4,
                h: 80.0,
                ..Default::default()
            })
            .collect();
        write_csv(&dir.path().join("smoothed.csv"), &track).unwrap();
        let e = horizontal_errors(&dir.path().join("smoothed.csv"), &dir.path().join("truth.csv")).unwrap();
        assert_eq!(e.len(), 3, "the epoch after the truth's end has no error");
        // 1e-5° of latitude on the meridian radius at 45° (Groves eq. 2.105).
        let expect = pignav_core::earth::meridian_radius_m(45f64.to_radians()) * 1e-5f64.to_radians();
        for (t, err) in e {
            // East offsets along a parallel add at most millimetres of grid curvature.
            assert!((err - expect).abs() < 2e-3, "t {t}: {err} vs {expect}");
        }
    }
}
