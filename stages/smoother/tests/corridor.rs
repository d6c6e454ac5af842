//! End to end on the simulator's corridor (the chapter's robot test): forward EKF with
//! junction holds from junctions_truth.csv, then the full RTS smoother; landmark errors
//! against the issue's targets (max ≤ 0.5 m, mean ≤ 0.25 m).

use pignav_core::earth::LocalGrid;
use pignav_core::runfolder::{read_all, JunctionTruth, Landmark, RunFolder, TrajectoryRow};
use pignav_filter::{junctions_from_truth, run_offline, FilterConfig, JunctionModel};
use pignav_smoother::{Smoother, SmootherConfig};

fn landmark_errors(rows: &[TrajectoryRow], landmarks: &[Landmark]) -> Vec<f64> {
    landmarks
        .iter()
        .filter_map(|l| {
            let i = rows.partition_point(|r| r.t < l.t);
            let (a, b) = (rows.get(i.checked_sub(1)?)?, rows.get(i)?);
            let f = (l.t - a.t) / (b.t - a.t);
            let g = LocalGrid::new(l.lat.to_radians(), l.lon.to_radians(), l.h);
            let v = g.to_ned(
                (a.lat + f * (b.lat - a.lat)).to_radians(),
                (a.lon + f * (b.lon - a.lon)).to_radians(),
                a.h + f * (b.h - a.h),
            );
            Some(v.x.hypot(v.y))
        })
        .collect()
}

#[test]
fn corridor_landmark_errors_meet_the_issue_targets() {
    let dir = std::env::temp_dir().join(format!("pignav-corridor-test-{}", std::process::id()));
    let sc = pignav_sim::load_scenario("corridor").unwrap();
    pignav_sim::simulate(&sc, 7, &dir).unwrap();
    let run = RunFolder::open(&dir).unwrap();
    let spans = junctions_from_truth(&read_all::<JunctionTruth>(&run.path("junctions_truth.csv")).unwrap());
    let landmarks: Vec<Landmark> = read_all(&run.path("landmarks.csv")).unwrap();
    assert_eq!(landmarks.len(), 8);
    let cfg = FilterConfig {
        junction_model: JunctionModel::Clone,
        // The corridor robot's wheels sit 0.2 m left and right of the axis.
        wheel_lever_arms_m: vec![[0.0, -0.2, 0.0], [0.0, 0.2, 0.0]],
        ..Default::default()
    };
    let res = run_offline(&run, &cfg, Some(&spans)).unwrap();
    let mut sm = Smoother::new(SmootherConfig::default()).unwrap();
    let mut smoothed = Vec::new();
    for r in &res.records {
        sm.push(r.clone(), &mut |row| smoothed.push(row)).unwrap();
    }
    sm.finish(&mut |row| smoothed.push(row)).unwrap();
    for (name, rows) in [("forward", &res.rows), ("smoothed", &smoothed)] {
        let e = landmark_errors(rows, &landmarks);
        let max = e.iter().cloned().fold(0.0, f64::max);
        let mean = e.iter().sum::<f64>() / e.len() as f64;
        eprintln!("{name}: landmark max {max:.3} m, mean {mean:.3} m");
        assert_eq!(e.len(), 8);
        assert!(max <= 0.5 && mean <= 0.25, "{name}: max {max} mean {mean}");
    }
    assert!(res.summary.filter.hold.accepted > 1000);
    assert!(res.summary.end_used);
    std::fs::remove_dir_all(&dir).unwrap();
}
