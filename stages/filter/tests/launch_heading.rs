//! The surveyed launch heading enters both junction models as a pure rotation of the
//! solution about the launcher (the corridor is a closed loop: nothing observes it). If
//! the launch heading leaked into the clone's hold innovations (a clone initialised
//! without its full correlation with ψ, or a hold against an absolute heading), the
//! clone model would respond to a launch offset by more than a rotation, which is what
//! docs/ACCURACY.md's corridor analysis rules out with this test.

use pignav_core::attitude::wrap_pi;
use pignav_core::runfolder::{read_all, JunctionTruth, RunFolder, TrajectoryRow};
use pignav_filter::{junctions_from_truth, run_offline, FilterConfig, JunctionModel};

/// A launch offset well above the built-in corridor's 0.1° σ.
const OFFSET_DEG: f64 = 0.2;

/// Forward rows of `model` with the launch heading of run.toml moved by `offset_deg`.
fn rows(dir: &std::path::Path, model: JunctionModel, offset_deg: f64) -> Vec<TrajectoryRow> {
    let mut run = RunFolder::open(dir).unwrap();
    run.config.start.heading += offset_deg;
    let spans = junctions_from_truth(&read_all::<JunctionTruth>(&run.path("junctions_truth.csv")).unwrap());
    let cfg = FilterConfig {
        junction_model: model,
        ..FilterConfig::default()
    };
    run_offline(&run, &cfg, Some(&spans)).unwrap().rows
}

/// Local north/east (m) of a row from the launcher (spherical, enough at 100 m).
fn north_east_m(r: &TrajectoryRow, lat0_deg: f64, lon0_deg: f64) -> (f64, f64) {
    let earth_radius_m = 6_378_137.0;
    (
        (r.lat - lat0_deg).to_radians() * earth_radius_m,
        (r.lon - lon0_deg).to_radians() * earth_radius_m * lat0_deg.to_radians().cos(),
    )
}

#[test]
fn a_launch_heading_offset_only_rotates_the_solution_for_both_models() {
    let dir = std::env::temp_dir().join(format!("pignav-filter-launch-{}", std::process::id()));
    let sc = pignav_sim::load_scenario("corridor").unwrap();
    pignav_sim::simulate(&sc, 3, &dir).unwrap();
    let d = OFFSET_DEG.to_radians();
    for model in [JunctionModel::Clone, JunctionModel::Chapter] {
        let (a, b) = (rows(&dir, model, 0.0), rows(&dir, model, OFFSET_DEG));
        assert_eq!(a.len(), b.len());
        assert!(a.len() > 2500, "{} epochs", a.len());
        let (lat0, lon0) = (a[0].lat, a[0].lon);
        let (mut worst_heading_deg, mut worst_pos_m) = (0.0f64, 0.0f64);
        for (ra, rb) in a.iter().zip(&b) {
            let dh = wrap_pi((rb.heading - ra.heading).to_radians()) - d;
            worst_heading_deg = worst_heading_deg.max(dh.abs().to_degrees());
            // Heading about down: (n, e) → (n − d·e, e + d·n) to first order.
            let (na, ea) = north_east_m(ra, lat0, lon0);
            let (nb, eb) = north_east_m(rb, lat0, lon0);
            let miss = ((nb - na) + d * ea).hypot((eb - ea) - d * na);
            worst_pos_m = worst_pos_m.max(miss);
        }
        eprintln!(
            "{model:?}: worst heading departure {worst_heading_deg:.2e} deg, position {worst_pos_m:.2e} m"
        );
        // A heading leak of 10 % of the offset would be 0.02° and ~3 cm at 80 m; the bound
        // leaves the linearisation (d²·r ≈ 1 mm) and rounding.
        assert!(worst_heading_deg < 2e-3, "{model:?}: {worst_heading_deg} deg");
        assert!(worst_pos_m < 5e-3, "{model:?}: {worst_pos_m} m");
    }
    std::fs::remove_dir_all(&dir).ok();
}
