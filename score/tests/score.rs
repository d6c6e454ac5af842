//! The scorer on synthetic truth and outputs written with the core writers: every
//! expected figure follows from the construction (a known NED error, a known path).

use nalgebra::Vector3;
use pignav_core::earth::LocalGrid;
use pignav_core::runfolder::{
    names, write_csv, AgmRecord, FeatureOut, FeatureTruth, Landmark, TrajectoryRow, TruthRow,
};
use pignav_score::{score, ScoreError, N_PERFECT};
use std::path::Path;

const LAT0_DEG: f64 = 45.0;
const LON0_DEG: f64 = -75.0;
const H0_M: f64 = 80.0;
/// Sub-micrometre: the ECEF round trip of the grid, nothing else.
const TOL_M: f64 = 1e-6;

fn grid() -> LocalGrid {
    LocalGrid::new(LAT0_DEG.to_radians(), LON0_DEG.to_radians(), H0_M)
}

/// Geodetic (deg, deg, m) of a NED point of the grid; the origin is the literal start.
fn geo(ned: Vector3<f64>) -> (f64, f64, f64) {
    if ned == Vector3::zeros() {
        return (LAT0_DEG, LON0_DEG, H0_M);
    }
    let (lat, lon, h) = grid().to_geodetic(&ned);
    (lat.to_degrees(), lon.to_degrees(), h)
}

/// The straight truth path: 1 m/s on a bearing of atan2(0.8, 0.6) from north, level.
fn straight(t_s: f64) -> Vector3<f64> {
    Vector3::new(0.6, 0.8, 0.0) * t_s
}

fn write_truth(dir: &Path, pts: &[(f64, Vector3<f64>)]) {
    let rows: Vec<TruthRow> = pts
        .iter()
        .map(|&(t, p)| {
            let (lat, lon, h) = geo(p);
            TruthRow {
                t,
                lat,
                lon,
                h,
                vn: 0.6,
                ve: 0.8,
                vd: 0.0,
                roll: 0.0,
                pitch: 0.0,
                heading: 53.13,
            }
        })
        .collect();
    write_csv(&dir.join(names::TRUTH), &rows).unwrap();
}

fn write_solution(dir: &Path, name: &str, pts: &[(f64, Vector3<f64>)]) {
    let rows: Vec<TrajectoryRow> = pts
        .iter()
        .map(|&(t, p)| {
            let (lat, lon, h) = geo(p);
            TrajectoryRow {
                t,
                distance: t,
                lat,
                lon,
                h,
                ..TrajectoryRow::default()
            }
        })
        .collect();
    write_csv(&dir.join(name), &rows).unwrap();
}

/// Truth every second over [0, 200] s on the straight path.
fn straight_truth(dir: &Path) {
    let pts: Vec<_> = (0..=200)
        .map(|i| (f64::from(i), straight(f64::from(i))))
        .collect();
    write_truth(dir, &pts);
}

/// The output epochs t = 0..=200 s with an error `err(t)` added to the straight truth.
fn straight_output(dir: &Path, name: &str, err: impl Fn(f64) -> Vector3<f64>) {
    let pts: Vec<_> = (0..=200)
        .map(|i| {
            let t = f64::from(i);
            (t, straight(t) + err(t))
        })
        .collect();
    write_solution(dir, name, &pts);
}

fn dirs() -> (tempfile::TempDir, tempfile::TempDir) {
    (tempfile::tempdir().unwrap(), tempfile::tempdir().unwrap())
}

fn close(a: f64, b: f64, tol: f64) -> bool {
    (a - b).abs() <= tol
}

#[test]
fn constant_ned_offset_gives_exact_horizontal_and_3d() {
    let (truth, out) = dirs();
    straight_truth(truth.path());
    straight_output(out.path(), names::TRAJECTORY, |_| Vector3::new(3.0, 4.0, 12.0));
    let s = score(out.path(), truth.path()).unwrap();
    let t = s.trajectory.unwrap();
    assert_eq!(t.horizontal.n, 201);
    for v in [
        t.horizontal.rms_m,
        t.horizontal.max_m,
        t.horizontal.p95_m,
        t.horizontal.mean_m,
    ] {
        assert!(close(v, 5.0, TOL_M), "horizontal {v}");
    }
    for v in [
        t.three_d.rms_m,
        t.three_d.max_m,
        t.three_d.p95_m,
        t.three_d.mean_m,
    ] {
        assert!(close(v, 13.0, TOL_M), "3d {v}");
    }
    assert_eq!(t.skipped_outside_truth, 0);
    assert!(s.smoothed.is_none());
    assert!(s.features.is_none());
}

#[test]
fn linear_in_time_error_gives_the_discrete_rms_and_nearest_rank_p95() {
    let (truth, out) = dirs();
    straight_truth(truth.path());
    // Error 0.01·t m north at t = 0..=200: the errors are 0.01·i, i = 0..=200.
    straight_output(out.path(), names::SMOOTHED, |t| Vector3::new(0.01 * t, 0.0, 0.0));
    let s = score(out.path(), truth.path()).unwrap();
    let sm = s.smoothed.unwrap();
    // rms = 0.01·sqrt(Σi²/201) = 0.01·sqrt(200·401/6).
    let rms = 0.01 * (200.0f64 * 401.0 / 6.0).sqrt();
    assert!(close(sm.horizontal.rms_m, rms, TOL_M), "{}", sm.horizontal.rms_m);
    // Nearest rank ceil(0.95·201) = 191 → the 191st smallest, i = 190.
    assert!(close(sm.horizontal.p95_m, 1.90, TOL_M), "{}", sm.horizontal.p95_m);
    assert!(close(sm.horizontal.mean_m, 1.0, TOL_M));
    assert!(close(sm.horizontal.max_m, 2.0, TOL_M));
    assert!(close(sm.three_d.rms_m, rms, TOL_M));
    assert!(s.trajectory.is_none());
}

#[test]
fn truth_is_interpolated_linearly_between_its_rows() {
    let (truth, out) = dirs();
    // A curved truth sampled every 2 s: the chord between rows departs from the curve
    // by 0.05 m at mid-interval, so only row interpolation scores exactly 5 m.
    let curve = |t: f64| Vector3::new(t, 0.05 * t * t, 0.0);
    let pts: Vec<_> = (0..=50)
        .map(|i| (2.0 * f64::from(i), curve(2.0 * f64::from(i))))
        .collect();
    write_truth(truth.path(), &pts);
    let offset = Vector3::new(3.0, 4.0, 12.0);
    let out_pts: Vec<_> = (0..49)
        .flat_map(|i| {
            let t0 = 2.0 * f64::from(i);
            let (p0, p1) = (curve(t0), curve(t0 + 2.0));
            [0.5, 1.0, 1.5].map(|dt| (t0 + dt, p0 + (p1 - p0) * (dt / 2.0) + offset))
        })
        .collect();
    write_solution(out.path(), names::TRAJECTORY, &out_pts);
    let t = score(out.path(), truth.path()).unwrap().trajectory.unwrap();
    assert_eq!(t.horizontal.n, 147);
    assert!(close(t.horizontal.max_m, 5.0, TOL_M), "{}", t.horizontal.max_m);
    assert!(close(t.horizontal.rms_m, 5.0, TOL_M));
    assert!(close(t.three_d.max_m, 13.0, TOL_M));
    assert!(close(t.three_d.mean_m, 13.0, TOL_M));
}

#[test]
fn epochs_outside_the_truth_span_are_skipped_and_counted() {
    let (truth, out) = dirs();
    straight_truth(truth.path());
    let far = Vector3::new(1000.0, 0.0, 0.0);
    let mut pts = vec![(-2.0, far), (-0.5, far)];
    pts.extend((0..=200).map(|i| (f64::from(i), straight(f64::from(i)) + Vector3::new(0.0, 2.0, 0.0))));
    pts.push((200.5, far));
    write_solution(out.path(), names::TRAJECTORY, &pts);
    let t = score(out.path(), truth.path()).unwrap().trajectory.unwrap();
    assert_eq!(t.skipped_outside_truth, 3);
    assert_eq!(t.horizontal.n, 201);
    assert!(close(t.horizontal.max_m, 2.0, TOL_M), "{}", t.horizontal.max_m);
}

fn landmark(t: f64, id: &str, ned: Vector3<f64>) -> Landmark {
    let (lat, lon, h) = geo(ned);
    Landmark {
        t,
        id: id.to_owned(),
        lat,
        lon,
        h,
    }
}

#[test]
fn landmarks_compare_the_interpolated_output_with_the_survey() {
    let (truth, out) = dirs();
    straight_truth(truth.path());
    straight_output(out.path(), names::TRAJECTORY, |_| Vector3::zeros());
    // Surveyed 1 m and 3 m (horizontally, plus height) off the path, between epochs.
    let marks = [
        landmark(-5.0, "L0", straight(0.0)),
        landmark(10.5, "L1", straight(10.5) + Vector3::new(1.0, 0.0, 5.0)),
        landmark(20.25, "L2", straight(20.25) + Vector3::new(0.0, -3.0, 0.0)),
        landmark(300.0, "L3", straight(200.0)),
    ];
    write_csv(&truth.path().join(names::LANDMARKS), &marks).unwrap();
    let l = score(out.path(), truth.path())
        .unwrap()
        .trajectory
        .unwrap()
        .landmarks
        .unwrap();
    assert_eq!(l.n, 2);
    assert_eq!(l.skipped, 2);
    assert!(close(l.horizontal_max_m, 3.0, TOL_M), "{}", l.horizontal_max_m);
    assert!(close(l.horizontal_mean_m, 2.0, TOL_M), "{}", l.horizontal_mean_m);
}

fn agm(t: f64, id: &str) -> AgmRecord {
    // Deliberately surveyed 50 m off: the scorer must use the truth at the AGM's t.
    let (lat, lon, h) = geo(straight(t) + Vector3::new(50.0, 0.0, 0.0));
    AgmRecord {
        t,
        id: id.to_owned(),
        lat,
        lon,
        h,
    }
}

#[test]
fn worst_between_refs_is_the_worst_stretch_as_one_in_n() {
    let (truth, out) = dirs();
    straight_truth(truth.path());
    write_csv(
        &truth.path().join(names::AGM),
        &[agm(100.0, "AGM-1"), agm(500.0, "AGM-late")],
    )
    .unwrap();
    // 0.1 m at t = 50 (stretch start → AGM-1, 100 m: 1:1000), 0.5 m at t = 150
    // (AGM-1 → end, 100 m: 1:200), exact elsewhere including on the AGM.
    straight_output(out.path(), names::TRAJECTORY, |t| {
        let e = if t == 50.0 {
            0.1
        } else if t == 150.0 {
            0.5
        } else {
            0.0
        };
        Vector3::new(-0.8 * e, 0.6 * e, 0.0)
    });
    let t = score(out.path(), truth.path()).unwrap().trajectory.unwrap();
    assert_eq!(
        t.stretches.len(),
        2,
        "the AGM after the truth's end is no reference"
    );
    let (a, b) = (&t.stretches[0], &t.stretches[1]);
    assert_eq!((a.from.as_str(), a.to.as_str()), ("start", "AGM-1"));
    assert_eq!((b.from.as_str(), b.to.as_str()), ("AGM-1", "end"));
    assert!(close(a.length_m, 100.0, TOL_M) && close(b.length_m, 100.0, TOL_M));
    assert_eq!(
        (a.n_epochs, b.n_epochs),
        (101, 101),
        "the epoch on the AGM is in both"
    );
    assert_eq!((a.one_in_n(), b.one_in_n()), (1000, 200));
    assert_eq!(t.worst_between_refs().as_deref(), Some("1:200"));
    assert!(close(t.worst_stretch().unwrap().per_km(), 5.0, 1e-6));
}

#[test]
fn an_error_free_stretch_is_a_very_large_n() {
    let (truth, out) = dirs();
    straight_truth(truth.path());
    straight_output(out.path(), names::TRAJECTORY, |_| Vector3::zeros());
    let t = score(out.path(), truth.path()).unwrap().trajectory.unwrap();
    assert_eq!(t.stretches.len(), 1);
    // The geodetic round trip leaves < 1e-6 m, so N is at least 200 m / 1e-6 m.
    assert!(
        t.stretches[0].one_in_n() >= 200_000_000,
        "{}",
        t.stretches[0].one_in_n()
    );
    assert!(t.stretches[0].one_in_n() <= N_PERFECT);
}

fn feature_truth(id: &str, ned: Vector3<f64>) -> FeatureTruth {
    let (lat, lon, h) = geo(ned);
    FeatureTruth {
        id: id.to_owned(),
        kind: "weld".to_owned(),
        clock: String::new(),
        distance: 0.0,
        s_true: 0.0,
        t: 0.0,
        lat,
        lon,
        h,
    }
}

fn feature_out(id: &str, ned: Vector3<f64>) -> FeatureOut {
    let (lat, lon, h) = geo(ned);
    FeatureOut {
        distance: 0.0,
        id: id.to_owned(),
        kind: "weld".to_owned(),
        clock: "3:00".to_owned(),
        t: 0.0,
        lat,
        lon,
        h,
        std_h: 0.5,
    }
}

fn write_features(truth: &Path, out: &Path) {
    let p1 = straight(40.0);
    let p2 = straight(80.0);
    let truths = [
        feature_truth("W1", p1),
        feature_truth("W2", p2),
        feature_truth("W3", straight(120.0)),
    ];
    let outs = [
        feature_out("W2", p2 + Vector3::new(0.0, 1.0, 7.0)),
        feature_out("X9", p1),
        feature_out("W1", p1 + Vector3::new(3.0, 4.0, 0.0)),
    ];
    write_csv(&truth.join(names::FEATURES_TRUTH), &truths).unwrap();
    write_csv(&out.join(names::FEATURES_OUT), &outs).unwrap();
}

#[test]
fn features_are_matched_by_id() {
    let (truth, out) = dirs();
    straight_truth(truth.path());
    straight_output(out.path(), names::TRAJECTORY, |_| Vector3::zeros());
    write_features(truth.path(), out.path());
    let f = score(out.path(), truth.path()).unwrap().features.unwrap();
    assert_eq!(f.n_matched, 2);
    // W1 is 5 m off horizontally, W2 1 m (its 7 m of height do not count).
    assert!(close(f.horizontal_max_m, 5.0, TOL_M));
    assert!(
        close(f.horizontal_rms_m, 13.0f64.sqrt(), TOL_M),
        "{}",
        f.horizontal_rms_m
    );
    assert_eq!(f.missing, vec!["W3".to_owned()]);
    assert_eq!(f.unknown, vec!["X9".to_owned()]);
}

fn get<'a>(v: &'a serde_json::Value, path: &[&str]) -> &'a serde_json::Value {
    path.iter().fold(v, |v, k| {
        v.get(k)
            .unwrap_or_else(|| panic!("key {path:?} missing at '{k}' in {v}"))
    })
}

#[test]
fn score_json_parses_and_has_the_formats_keys() {
    let (truth, out) = dirs();
    straight_truth(truth.path());
    write_csv(&truth.path().join(names::AGM), &[agm(100.0, "AGM-1")]).unwrap();
    write_csv(
        &truth.path().join(names::LANDMARKS),
        &[landmark(10.5, "L1", straight(10.5) + Vector3::new(1.0, 0.0, 0.0))],
    )
    .unwrap();
    straight_output(out.path(), names::TRAJECTORY, |_| Vector3::new(3.0, 4.0, 12.0));
    straight_output(out.path(), names::SMOOTHED, |t| Vector3::new(0.0, 0.002 * t, 0.0));
    write_features(truth.path(), out.path());
    let s = score(out.path(), truth.path()).unwrap();
    let path = out.path().join(names::SCORE);
    s.write_json(&path).unwrap();
    let v: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap();
    for sol in ["trajectory", "smoothed"] {
        for group in ["horizontal", "3d"] {
            for stat in ["rms", "max", "p95", "mean"] {
                assert!(get(&v, &[sol, group, stat]).is_f64(), "{sol}.{group}.{stat}");
            }
        }
        for stat in ["max", "mean"] {
            assert!(get(&v, &[sol, "landmarks", "horizontal", stat]).is_f64());
        }
        assert!(get(&v, &[sol, "worst_between_refs"])
            .as_str()
            .unwrap()
            .starts_with("1:"));
    }
    assert!(get(&v, &["features", "horizontal", "rms"]).is_f64());
    assert!(get(&v, &["features", "horizontal", "max"]).is_f64());
    // The file carries the same figures as the struct.
    let traj = s.trajectory.as_ref().unwrap();
    assert_eq!(
        get(&v, &["trajectory", "3d", "rms"]).as_f64(),
        Some(traj.three_d.rms_m)
    );
    // Smoothed: 0.2 m at t = 100 over the first 100 m → 1:500; 0.4 m at the end over
    // the next 100 m → 1:250, the worst.
    assert_eq!(get(&v, &["smoothed", "worst_between_refs"]), "1:250");
    assert_eq!(get(&v, &["smoothed", "stretches"]).as_array().unwrap().len(), 2);
    let report = s.to_string();
    assert!(
        report.contains("worst between references: 1:250 (AGM-1 -> end)"),
        "{report}"
    );
    assert!(report.contains("features: 2 matched, 1 missing"), "{report}");
}

#[test]
fn missing_and_mismatched_files_are_errors_naming_the_file() {
    let (truth, out) = dirs();
    let e = score(out.path(), truth.path()).unwrap_err();
    assert_eq!(
        e.to_string(),
        format!(
            "{}: required file is missing (the truth trajectory)",
            truth.path().join("truth.csv").display()
        )
    );
    straight_truth(truth.path());
    let e = score(out.path(), truth.path()).unwrap_err();
    assert_eq!(
        e.to_string(),
        format!(
            "{}: required file is missing (neither trajectory.csv nor smoothed.csv is in the result folder)",
            out.path().join("trajectory.csv").display()
        )
    );
    // An output of another run: its clock never overlaps this truth.
    let pts: Vec<_> = (0..5).map(|i| (1000.0 + f64::from(i), straight(0.0))).collect();
    write_solution(out.path(), names::TRAJECTORY, &pts);
    let e = score(out.path(), truth.path()).unwrap_err();
    assert!(matches!(e, ScoreError::Mismatch { .. }));
    assert_eq!(
        e.to_string(),
        format!(
            "{}: does not match the truth run: none of its 5 epochs falls inside the time span of {}",
            out.path().join("trajectory.csv").display(),
            truth.path().join("truth.csv").display()
        )
    );
}

#[test]
fn malformed_truth_passes_the_input_error_through() {
    let (truth, out) = dirs();
    straight_truth(truth.path());
    straight_output(out.path(), names::TRAJECTORY, |_| Vector3::zeros());
    let p = truth.path().join(names::TRUTH);
    let text = std::fs::read_to_string(&p).unwrap();
    let mut lines: Vec<&str> = text.lines().collect();
    let bad = lines[5].replacen(',', ",x", 1);
    lines[5] = &bad;
    std::fs::write(&p, lines.join("\n")).unwrap();
    let e = score(out.path(), truth.path()).unwrap_err();
    assert!(matches!(e, ScoreError::Input(_)));
    let msg = e.to_string();
    assert!(
        msg.starts_with(&format!("{}:6: field 'lat': not a number: 'x", p.display())),
        "{msg}"
    );
}

#[test]
fn a_duplicate_output_feature_id_is_a_mismatch() {
    let (truth, out) = dirs();
    straight_truth(truth.path());
    straight_output(out.path(), names::TRAJECTORY, |_| Vector3::zeros());
    write_csv(
        &truth.path().join(names::FEATURES_TRUTH),
        &[feature_truth("W1", straight(1.0))],
    )
    .unwrap();
    let dup = [feature_out("W1", straight(1.0)), feature_out("W1", straight(2.0))];
    write_csv(&out.path().join(names::FEATURES_OUT), &dup).unwrap();
    let e = score(out.path(), truth.path()).unwrap_err();
    assert_eq!(
        e.to_string(),
        format!(
            "{}: does not match the truth run: feature id 'W1' appears twice",
            out.path().join("features.csv").display()
        )
    );
}
