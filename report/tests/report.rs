//! The report of a small synthetic result folder.

use pignav_core::runfolder::{write_csv, JunctionRow, TallyRow, TrajectoryRow, TruthRow};
use std::path::Path;

const EPOCHS: usize = 12_000; // > 2 × MAX_POINTS, so thinning is exercised

/// A 1.2 km line north-east with a gentle heading swing; forward off truth by a ramp.
fn truth_row(i: usize) -> TruthRow {
    let t = i as f64 * 0.1;
    TruthRow {
        t,
        lat: 45.0 + t * 1e-6,
        lon: -75.0 + t * 1e-6,
        h: 80.0 + (t * 0.01).sin(),
        vn: 0.1,
        ve: 0.08,
        vd: 0.0,
        roll: 0.0,
        pitch: 0.5,
        heading: 38.0 + 5.0 * (t * 0.005).sin(),
    }
}

fn track_row(i: usize, off_deg: f64) -> TrajectoryRow {
    let tr = truth_row(i);
    TrajectoryRow {
        t: tr.t,
        distance: tr.t,
        lat: tr.lat + off_deg * tr.t / 1200.0,
        lon: tr.lon,
        h: tr.h,
        vn: tr.vn,
        ve: tr.ve,
        vd: 0.0,
        roll: 0.0,
        pitch: tr.pitch,
        heading: tr.heading,
        std_n: 0.1 + tr.t * 1e-3,
        std_e: 0.1 + tr.t * 2e-3,
        std_d: 0.2,
    }
}

fn make_folders(out: &Path, run: &Path, with_extras: bool) {
    let truth: Vec<TruthRow> = (0..EPOCHS).map(truth_row).collect();
    write_csv(&run.join("truth.csv"), &truth).unwrap();
    let fwd: Vec<TrajectoryRow> = (0..EPOCHS).map(|i| track_row(i, 2e-5)).collect();
    let smo: Vec<TrajectoryRow> = (0..EPOCHS).map(|i| track_row(i, 5e-6)).collect();
    write_csv(&out.join("trajectory.csv"), &fwd).unwrap();
    write_csv(&out.join("smoothed.csv"), &smo).unwrap();
    if !with_extras {
        return;
    }
    let junctions: Vec<JunctionRow> = (1..10)
        .map(|k| {
            let d = k as f64 * 120.0;
            JunctionRow {
                t_start: d,
                t_end: d + 0.2,
                distance_start: d,
                distance_end: d + 0.2,
                heading_change: 0.1,
                pitch_change: 0.0,
            }
        })
        .collect();
    write_csv(&out.join("junctions.csv"), &junctions).unwrap();
    let tally: Vec<TallyRow> = (0..10)
        .map(|k| TallyRow {
            joint: k + 1,
            distance: k as f64 * 120.0,
            length: 120.0,
            lat: 45.0,
            lon: -75.0,
            h: 80.0,
            heading: 38.0,
            pitch: 0.5,
            curv_h: k as f64 * 0.5,
            curv_v: -0.2,
            bend: k == 7,
            strain_pct: k as f64 * 0.004,
        })
        .collect();
    write_csv(&out.join("tally.csv"), &tally).unwrap();
    std::fs::create_dir_all(out.join("latency")).unwrap();
    std::fs::write(
        out.join("latency/summary.csv"),
        "stage,metric,count,p50,p90,p99,p99.9,max\nfilter,epoch_us,1200,40,55,90,120,300\nsmoother<rts>,row_us,1200,5,6,9,12,20\n",
    )
    .unwrap();
}

#[test]
fn full_report_has_every_chart_and_no_nan() {
    let (out, run) = (tempfile::tempdir().unwrap(), tempfile::tempdir().unwrap());
    // PIGNAV_REPORT_DIR=/some/dir keeps the folders (and report.html) there for a look.
    let keep = std::env::var_os("PIGNAV_REPORT_DIR").map(std::path::PathBuf::from);
    let (out_dir, run_dir) = match &keep {
        Some(k) => {
            std::fs::create_dir_all(k.join("out")).unwrap();
            std::fs::create_dir_all(k.join("run")).unwrap();
            (k.join("out"), k.join("run"))
        }
        None => (out.path().to_path_buf(), run.path().to_path_buf()),
    };
    make_folders(&out_dir, &run_dir, true);
    let path = pignav_report::write_report(&out_dir, Some(&run_dir)).unwrap();
    assert_eq!(path, out_dir.join("report.html"));
    let html = std::fs::read_to_string(&path).unwrap();
    // map, height, heading, pitch, curvature, strain, horizontal error
    assert_eq!(html.matches("<svg").count(), 7);
    assert_eq!(html.matches("</svg>").count(), 7);
    assert!(
        !html.contains("NaN") && !html.contains("inf"),
        "non-finite number in the page"
    );
    assert!(html.starts_with("<!DOCTYPE html>") && html.trim_end().ends_with("</html>"));
    // The latency table, with the stage name escaped.
    assert!(html.contains("<td>smoother&lt;rts&gt;</td>"));
    assert!(html.contains("<td>p99.9</td>") || html.contains("<th>p99.9</th>"));
    assert!(html.contains("12000 epochs"));
    // Every series is thinned: no polyline has more than MAX_POINTS vertices.
    for poly in html.split("<polyline").skip(1) {
        let pts = poly.split("points=\"").nth(1).unwrap().split('"').next().unwrap();
        assert!(pts.split_whitespace().count() <= pignav_report::MAX_POINTS);
    }
    // Nine junction markers on each of the heading and pitch charts, one bend marker.
    assert!(html.contains("junction") && html.contains("bend"));
}

#[test]
fn minimal_folder_gives_the_track_charts_only() {
    let (out, run) = (tempfile::tempdir().unwrap(), tempfile::tempdir().unwrap());
    make_folders(out.path(), run.path(), false);
    let html = std::fs::read_to_string(pignav_report::write_report(out.path(), None).unwrap()).unwrap();
    assert_eq!(html.matches("<svg").count(), 4);
    assert!(!html.contains("NaN"));
    assert!(!html.contains("Latency per stage"));
}

#[test]
fn not_a_result_folder_and_bad_latency_are_errors() {
    let dir = tempfile::tempdir().unwrap();
    let e = pignav_report::write_report(dir.path(), None)
        .unwrap_err()
        .to_string();
    assert!(e.contains("not a result folder"), "{e}");
    let run = tempfile::tempdir().unwrap();
    make_folders(dir.path(), run.path(), true);
    std::fs::write(
        dir.path().join("latency/summary.csv"),
        "stage,metric,count,p50,p90,p99,p99.9,max\nfilter,epoch_us,12,x,55,90,120,300\n",
    )
    .unwrap();
    let e = pignav_report::write_report(dir.path(), None)
        .unwrap_err()
        .to_string();
    assert!(e.contains("summary.csv") && e.contains(":2"), "{e}");
}
