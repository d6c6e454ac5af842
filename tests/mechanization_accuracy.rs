//! Acceptance of the foundation: the simulator and the mechanization checked against each
//! other. On error-free data of a 10-minute pipeline at 400 Hz with bends, weld jolts and
//! continuous roll, unaided mechanization stays within 5 cm horizontally of the truth
//! after 10 minutes and within 1 mm after 60 s. A tilt error of 1 µrad alone would cost
//! metres over 10 minutes, so this bounds both the simulator's kinematics and every
//! approximation of the strapdown algorithms.

use pignav_core::earth::LocalGrid;
use pignav_mechanization::{StaticAlignment, Strapdown, StrapdownConfig};
use pignav_sim::{Scenario, Trajectory};

/// 10 minutes of motion after 30 s in the launcher; roll 10 deg/m (10–30 °/s at 1–3 m/s)
/// and more bends than the default so every bend kind occurs.
const SCENARIO: &str = r#"
base = "pipeline-short"
errors = false
[motion]
duration_s = 600.0
roll_deg_per_m = 10.0
[pipe]
field_bends_per_km = 6.0
factory_bends_per_km = 3.0
"#;

fn horizontal_error_m(grid: &LocalGrid, lat: f64, lon: f64, truth_lat: f64, truth_lon: f64) -> f64 {
    let e = grid.to_ned(lat, lon, 0.0) - grid.to_ned(truth_lat, truth_lon, 0.0);
    e.x.hypot(e.y)
}

#[test]
fn unaided_mechanization_tracks_error_free_simulation() {
    let sc = Scenario::from_toml_str(SCENARIO, "acceptance.toml").unwrap();
    let traj = Trajectory::new(&sc);
    let plan = traj.plan();
    let bends = plan.junctions.iter().filter(|j| j.kind == "bend").count();
    let welds = plan.junctions.iter().filter(|j| j.kind == "weld").count();
    assert!(
        bends >= 5 && welds >= 50,
        "scenario too tame: {bends} bends, {welds} welds"
    );
    assert!((traj.imu_dt_s() - 1.0 / 400.0).abs() < 1e-12);

    // Align in the launcher from the static increments, heading from the survey.
    let static_s = sc.start.static_s;
    let mut incs = traj.increments().peekable();
    let mut align = StaticAlignment::new();
    while let Some(inc) = incs.next_if(|i| i.t_s <= static_s - 1.0) {
        align.push(&inc);
    }
    let start = pignav_core::runfolder::StartConfig {
        lat: sc.start.lat,
        lon: sc.start.lon,
        h: sc.start.h,
        heading: sc.start.heading,
        heading_std: sc.start.heading_std,
        static_s,
    };
    let t_align = static_s - 1.0;
    let mut nav0 = align.finish(&start, t_align).unwrap();
    // The launcher's true position is the scenario start; alignment gives tilt + heading.
    let truth0 = traj.state_at(t_align);
    nav0.lat_rad = truth0.lat_rad;
    nav0.lon_rad = truth0.lon_rad;
    nav0.h_m = truth0.h_m;
    let tilt0 = (nav0.c_bn.transpose() * truth0.c_bn - nalgebra::Matrix3::identity()).norm();
    assert!(tilt0 < 1e-9, "alignment attitude error {tilt0}");

    let grid = LocalGrid::new(truth0.lat_rad, truth0.lon_rad, truth0.h_m);
    let mut sd = Strapdown::new(nav0, StrapdownConfig::default());
    let t_motion_end = static_s + 600.0;
    let (mut err_60, mut err_end, mut worst) = (None, None, 0.0f64);
    for inc in incs {
        let nav = *sd.step(&inc);
        if inc.t_s > t_motion_end + 1e-9 {
            break;
        }
        let on_second = (inc.t_s - inc.t_s.round()).abs() < 1e-9;
        if on_second || (inc.t_s - t_motion_end).abs() < 1e-9 {
            let truth = traj.state_at(inc.t_s);
            let e = horizontal_error_m(&grid, nav.lat_rad, nav.lon_rad, truth.lat_rad, truth.lon_rad);
            worst = worst.max(e);
            if (inc.t_s - 60.0).abs() < 1e-9 {
                err_60 = Some(e);
            }
            if (inc.t_s - t_motion_end).abs() < 1e-9 {
                err_end = Some(e);
            }
        }
    }
    let (err_60, err_end) = (err_60.unwrap(), err_end.unwrap());
    println!("horizontal error: {err_60:.3e} m at 60 s, {err_end:.3e} m after 10 min of motion, worst {worst:.3e} m");
    assert!(err_60 < 1e-3, "60 s: {err_60} m");
    assert!(err_end < 0.05, "10 min: {err_end} m");
    let s = sd.stats();
    assert_eq!(
        s.rejected_non_finite + s.rejected_dt + s.rejected_out_of_order + s.rejected_implausible,
        0
    );
    assert_eq!(s.discontinuities, 0);
}
