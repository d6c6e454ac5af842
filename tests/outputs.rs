//! Issue 6 acceptance, through the `pignav` binary: `centreline.geojson` is valid GeoJSON
//! (parsed by the independent `geojson` crate) whose vertices are rows of `smoothed.csv`,
//! and on a simulated pipeline `tally.csv` has every joint the simulator made and the mean
//! curvature of the joints holding factory bends.
//!
//! Curvature compared: the joint's mean, tangent turn between its two welds over its
//! length (κ_h = Δψ·cos θ̄ / L, κ_v = Δθ / L), the tally's definition (tally.rs module doc),
//! computed for the true joint from `truth.csv` at the true weld times. A 3D factory bend
//! (0.5 m of a 12 m joint) has 1/R ≈ 2000 /km, but a per-joint column cannot carry that and
//! 10 Hz output epochs cannot resolve it; angle / joint length can be checked.

use geojson::{FeatureCollection, GeoJson, Value};
use pignav_core::runfolder::{read_all, FeatureOut, JunctionTruth, TallyRow, TrajectoryRow, TruthRow};
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

const PIGNAV: &str = env!("CARGO_BIN_EXE_pignav");
/// The writer's default vertex spacing along `distance` (pignav.toml `[writer] centreline_spacing_m`).
const SPACING_M: f64 = 1.0;
const LIMIT: Duration = Duration::from_secs(30);

/// Runs `pignav ARGS` to completion (killed after `LIMIT`), panicking with its stderr on failure.
fn pignav(dir: &Path, tag: &str, args: &[&str]) {
    let err_path = dir.join(format!("{tag}.stderr"));
    let mut child = Command::new(PIGNAV)
        .arg("--quiet")
        .args(args)
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(std::fs::File::create(&err_path).unwrap())
        .spawn()
        .unwrap();
    let start = Instant::now();
    let status = loop {
        if let Some(s) = child.try_wait().unwrap() {
            break s;
        }
        if start.elapsed() > LIMIT {
            child.kill().unwrap();
            child.wait().unwrap();
            panic!("pignav {tag} still running after {LIMIT:?}");
        }
        std::thread::sleep(Duration::from_millis(20));
    };
    let stderr = std::fs::read_to_string(&err_path).unwrap_or_default();
    assert!(status.success(), "pignav {tag} failed ({status}): {stderr}");
}

/// Simulates `scenario` (a built-in name or a file) with `seed`, runs it in threads mode;
/// returns (run folder, result folder).
fn simulate_and_run(dir: &Path, scenario: &str, seed: u64) -> (PathBuf, PathBuf) {
    let run = dir.join("run");
    let out = dir.join("out");
    let seed = seed.to_string();
    let (run_s, out_s) = (run.to_str().unwrap(), out.to_str().unwrap());
    pignav(
        dir,
        "simulate",
        &[
            "simulate",
            "--scenario",
            scenario,
            "--seed",
            &seed,
            "--out",
            run_s,
        ],
    );
    pignav(
        dir,
        "run",
        &["run", "--mode", "threads", "--input", run_s, "--out", out_s],
    );
    (run, out)
}

fn positions(v: &Value) -> &[Vec<f64>] {
    match v {
        Value::LineString(p) => p,
        other => panic!("expected a LineString, got {other:?}"),
    }
}

#[test]
fn centreline_geojson_is_the_smoothed_track_thinned_plus_one_point_per_finding() {
    let dir = tempfile::tempdir().unwrap();
    let (_run, out) = simulate_and_run(dir.path(), "pipeline-short", 2);
    let text = std::fs::read_to_string(out.join("centreline.geojson")).unwrap();
    let fc: FeatureCollection = match text.parse::<GeoJson>().expect("valid GeoJSON") {
        GeoJson::FeatureCollection(fc) => fc,
        other => panic!("expected a FeatureCollection, got {other:?}"),
    };
    let track: Vec<TrajectoryRow> = read_all(&out.join("smoothed.csv")).unwrap();
    let findings: Vec<FeatureOut> = read_all(&out.join("features.csv")).unwrap();
    assert!(
        track.len() > 1000 && !findings.is_empty(),
        "{} rows, {} findings",
        track.len(),
        findings.len()
    );

    let (lines, points): (Vec<_>, Vec<_>) = fc
        .features
        .iter()
        .partition(|f| matches!(f.geometry.as_ref().map(|g| &g.value), Some(Value::LineString(_))));
    assert_eq!(lines.len(), 1, "one centreline LineString");
    let vertices = positions(&lines[0].geometry.as_ref().unwrap().value);

    // Every vertex is a smoothed row, in order, as RFC 7946 [lon, lat, alt]: lon -75 and
    // lat 45 here, so swapped axes cannot match.
    let mut kept = Vec::with_capacity(vertices.len());
    let mut next = 0;
    for (k, v) in vertices.iter().enumerate() {
        assert_eq!(v.len(), 3, "vertex {k}: [lon, lat, alt]");
        let i = (next..track.len())
            .find(|&i| [track[i].lon, track[i].lat, track[i].h] == v[..])
            .unwrap_or_else(|| panic!("vertex {k} {v:?} is no smoothed.csv row after row {next}"));
        kept.push(i);
        next = i + 1;
    }
    assert_eq!(kept.first(), Some(&0), "first smoothed row is the first vertex");
    assert_eq!(
        kept.last(),
        Some(&(track.len() - 1)),
        "last smoothed row is the last vertex"
    );

    // Spacing along `distance`: at least the writer's (the closing vertex may be nearer),
    // and no stretch dropped: at most the spacing plus the longest step between rows.
    let max_step = track
        .windows(2)
        .map(|w| (w[1].distance - w[0].distance).abs())
        .fold(0.0, f64::max);
    let gaps: Vec<f64> = kept
        .windows(2)
        .map(|w| (track[w[1]].distance - track[w[0]].distance).abs())
        .collect();
    for (k, g) in gaps[..gaps.len() - 1].iter().enumerate() {
        assert!(*g >= SPACING_M, "vertices {k}-{}: {g} m apart", k + 1);
        assert!(*g <= SPACING_M + max_step, "vertices {k}-{}: {g} m apart", k + 1);
    }
    let travelled = track.last().unwrap().distance - track[0].distance;
    assert!(
        vertices.len() as f64 >= 0.9 * travelled / (SPACING_M + max_step),
        "{} vertices over {travelled} m",
        vertices.len()
    );

    // One Point per features.csv row, at its coordinates.
    assert_eq!(points.len(), findings.len());
    for f in &findings {
        let p = points
            .iter()
            .find(|p| p.property("id").and_then(|v| v.as_str()) == Some(f.id.as_str()))
            .unwrap_or_else(|| panic!("no Point for finding {}", f.id));
        match &p.geometry.as_ref().unwrap().value {
            Value::Point(c) => assert_eq!(c[..], [f.lon, f.lat, f.h], "finding {}", f.id),
            other => panic!("finding {}: expected a Point, got {other:?}", f.id),
        }
        assert_eq!(p.property("distance").and_then(|v| v.as_f64()), Some(f.distance));
        assert_eq!(p.property("kind").and_then(|v| v.as_str()), Some(f.kind.as_str()));
    }
    eprintln!(
        "centreline: {} smoothed rows -> {} vertices over {travelled:.1} m; {} findings",
        track.len(),
        vertices.len(),
        findings.len()
    );
}

/// Heading (unwrapped, rad) and pitch (rad) of a time-ordered track, interpolated at `t`.
struct Attitude {
    t: Vec<f64>,
    psi_rad: Vec<f64>,
    theta_rad: Vec<f64>,
}

impl Attitude {
    fn new(rows: impl Iterator<Item = (f64, f64, f64)>) -> Self {
        let mut a = Attitude {
            t: Vec::new(),
            psi_rad: Vec::new(),
            theta_rad: Vec::new(),
        };
        for (t, heading_deg, pitch_deg) in rows {
            let h = heading_deg.to_radians();
            let psi = a.psi_rad.last().map_or(h, |&p: &f64| {
                let d = (h - p).rem_euclid(std::f64::consts::TAU);
                p + if d > std::f64::consts::PI {
                    d - std::f64::consts::TAU
                } else {
                    d
                }
            });
            a.t.push(t);
            a.psi_rad.push(psi);
            a.theta_rad.push(pitch_deg.to_radians());
        }
        a
    }

    fn at(&self, t: f64) -> (f64, f64) {
        let i = self.t.partition_point(|&x| x < t).clamp(1, self.t.len() - 1);
        let w = (t - self.t[i - 1]) / (self.t[i] - self.t[i - 1]);
        let l = |v: &[f64]| v[i - 1] + (v[i] - v[i - 1]) * w;
        (l(&self.psi_rad), l(&self.theta_rad))
    }

    /// Mean curvature (1/km) between `t0` and `t1` over `length_m` of pipe (Frenet–Serret in
    /// heading/pitch form integrated over the joint; θ̄ the mean pitch of the samples).
    fn mean_curvature(&self, t0: f64, t1: f64, length_m: f64) -> f64 {
        let (psi0, th0) = self.at(t0);
        let (psi1, th1) = self.at(t1);
        let inside: Vec<f64> = (0..self.t.len())
            .filter(|&i| self.t[i] >= t0 && self.t[i] <= t1)
            .map(|i| self.theta_rad[i])
            .collect();
        let th_bar = if inside.is_empty() {
            0.5 * (th0 + th1)
        } else {
            inside.iter().sum::<f64>() / inside.len() as f64
        };
        ((psi1 - psi0) * th_bar.cos()).hypot(th1 - th0) / length_m * 1000.0
    }
}

/// Time at which the track's `distance` first reaches `d` (linear between rows).
fn time_at_distance(track: &[TrajectoryRow], d: f64) -> f64 {
    let i = track
        .partition_point(|r| r.distance < d)
        .clamp(1, track.len() - 1);
    let (a, b) = (&track[i - 1], &track[i]);
    if b.distance > a.distance {
        a.t + (b.t - a.t) * (d - a.distance) / (b.distance - a.distance)
    } else {
        b.t
    }
}

#[test]
fn tally_has_every_true_joint_and_the_curvature_of_factory_bend_joints() {
    check_tally(1, 2, 7);
}

/// Another line, with a weld inside a 45° factory bend at 670 m.
#[test]
fn tally_on_another_line_with_a_weld_inside_a_factory_bend() {
    check_tally(5, 5, 12);
}

/// pipeline-short (600 s, ~1 km, ~85 joints) with ten factory bends per km, its line drawn
/// with `geometry_seed`, sensor noise with `seed`; at least `min_compared` factory-bend
/// joints compared.
fn check_tally(geometry_seed: u64, seed: u64, min_compared: usize) {
    let dir = tempfile::tempdir().unwrap();
    let scenario = dir.path().join("factory_bends.toml");
    std::fs::write(
        &scenario,
        format!("base = \"pipeline-short\"\ngeometry_seed = {geometry_seed}\n[pipe]\nfactory_bends_per_km = 10.0\n"),
    )
    .unwrap();
    let (run, out) = simulate_and_run(dir.path(), scenario.to_str().unwrap(), seed);

    let junctions: Vec<JunctionTruth> = read_all(&run.join("junctions_truth.csv")).unwrap();
    let truth: Vec<TruthRow> = read_all(&run.join("truth.csv")).unwrap();
    let track: Vec<TrajectoryRow> = read_all(&out.join("smoothed.csv")).unwrap();
    let tally: Vec<TallyRow> = read_all(&out.join("tally.csv")).unwrap();

    // True welds at the middle of their spans: (t, true path length).
    let welds: Vec<(f64, f64)> = junctions
        .iter()
        .filter(|j| j.kind == "weld")
        .map(|j| {
            (
                0.5 * (j.t_start + j.t_end),
                0.5 * (j.distance_start + j.distance_end),
            )
        })
        .collect();
    let true_joints = welds.len() + 1;
    assert!(true_joints >= 80, "scenario too short: {true_joints} joints");
    let miss = tally.len().abs_diff(true_joints);
    assert!(
        miss as f64 <= 0.01 * true_joints as f64,
        "tally has {} joints, the simulator made {true_joints}",
        tally.len()
    );

    // Tally joint k spans [start_k, start_{k+1}) in time, from its upstream weld's distance.
    let starts: Vec<f64> = tally
        .iter()
        .map(|r| time_at_distance(&track, r.distance))
        .collect();
    let true_att = Attitude::new(truth.iter().map(|r| (r.t, r.heading, r.pitch)));

    // Factory bends: 22.5°, 45° or 90° (field bends turn at most 5°).
    let factory: Vec<&JunctionTruth> = junctions
        .iter()
        .filter(|j| j.kind == "bend" && j.heading_change.abs().max(j.pitch_change.abs()) > 20.0)
        .collect();
    let mut compared = 0;
    let mut split = 0;
    let mut worst_rel = 0.0f64;
    for b in &factory {
        let t_b = 0.5 * (b.t_start + b.t_end);
        // A weld inside the bend shares its turn between two joints, and 10 Hz truth
        // cannot split a 0.3 s turn: such bends are only counted.
        if welds.iter().any(|w| w.0 >= b.t_start && w.0 <= b.t_end) {
            split += 1;
            continue;
        }
        // The true joint holding it, between two welds (the first and last joints end at
        // the run's ends, not at welds: left out).
        let i = welds.partition_point(|w| w.0 < t_b);
        if i == 0 || i == welds.len() {
            continue;
        }
        let ((t0, s0), (t1, s1)) = (welds[i - 1], welds[i]);
        let k_true = true_att.mean_curvature(t0, t1, s1 - s0);
        let k = starts
            .partition_point(|&s| s <= t_b)
            .checked_sub(1)
            .expect("bend before the track");
        let row = &tally[k];
        let end = starts.get(k + 1).copied().unwrap_or(f64::INFINITY);
        // The same joint: both ends within 0.2 s of the true welds (a joint is ~5 s long).
        assert!(
            (starts[k] - t0).abs() < 0.2 && (end - t1).abs() < 0.2,
            "bend at {t_b:.1} s: tally joint {} spans {:.2}-{end:.2} s, true joint {t0:.2}-{t1:.2} s",
            row.joint,
            starts[k]
        );
        let k_est = row.curv_h.hypot(row.curv_v);
        let rel = (k_est - k_true).abs() / k_true;
        eprintln!(
            "factory bend {:+5.1}° h {:+5.1}° v at {:6.1} m: joint {} ({:.2} m, true {:.2} m) κ {k_est:.2} /km, true {k_true:.2} /km ({:+.2} %), 1/R {:.0} /km",
            b.heading_change,
            b.pitch_change,
            b.distance_start,
            row.joint,
            row.length,
            s1 - s0,
            100.0 * (k_est / k_true - 1.0),
            1000.0 / (3.0 * 0.1683)
        );
        assert!(
            row.bend,
            "joint {} holds a factory bend but is not flagged: {row:?}",
            row.joint
        );
        assert!(
            rel < 0.10,
            "joint {}: κ {k_est} /km vs true {k_true} /km",
            row.joint
        );
        worst_rel = worst_rel.max(rel);
        compared += 1;
    }
    assert!(
        compared >= min_compared,
        "only {compared} of {} factory bends compared",
        factory.len()
    );
    eprintln!(
        "tally (geometry {geometry_seed}, seed {seed}): {} joints, true {true_joints}; {} factory bends, {compared} compared, {split} with a weld inside; worst curvature error {:.2} %",
        tally.len(),
        factory.len(),
        100.0 * worst_rel
    );
}
