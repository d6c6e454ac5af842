//! Written run folders: read back through pignav-core, truth consistent with the
//! in-memory trajectory, junction truth consistent with the geometry, determinism.

use pignav_core::imu::IncrementBuilder;
use pignav_core::runfolder::{
    names, read_all, FeatureTruth, ImuForm, JunctionTruth, Landmark, RunFolder, TruthRow,
};
use pignav_core::{attitude, earth};
use pignav_sim::scenario::ImuFormKey;
use pignav_sim::{load_scenario, simulate, Scenario, Trajectory};
use std::path::Path;

fn short_pipeline(form: ImuFormKey) -> Scenario {
    let mut s = load_scenario("pipeline-short").unwrap();
    s.imu_form = form;
    s.start.static_s = 5.0;
    s.start.end_static_s = 2.0;
    s.motion.as_mut().unwrap().duration_s = 150.0;
    s.agm.as_mut().unwrap().spacing_m = 100.0;
    s.pipe.as_mut().unwrap().findings_per_km = 30.0;
    s
}

fn truth_matches_state(dir: &Path, tr: &Trajectory) {
    let rows: Vec<TruthRow> = read_all(&dir.join(names::TRUTH)).unwrap();
    assert!(rows.len() > 100);
    for r in rows.iter().step_by(37) {
        let st = tr.state_at(r.t);
        assert_eq!(r.lat, st.lat_rad.to_degrees(), "t={}", r.t);
        assert_eq!(r.lon, st.lon_rad.to_degrees());
        assert_eq!(
            (r.h, r.vn, r.ve, r.vd),
            (st.h_m, st.v_ned.x, st.v_ned.y, st.v_ned.z)
        );
        assert_eq!(r.pitch, st.pitch_rad.to_degrees());
        assert_eq!(r.heading, attitude::wrap_deg_360(st.heading_rad.to_degrees()));
        assert_eq!(r.roll, attitude::wrap_pi(st.roll_rad).to_degrees());
    }
}

#[test]
fn pipeline_folder_reads_back_in_both_forms() {
    for form in [ImuFormKey::Increments, ImuFormKey::Rates] {
        let sc = short_pipeline(form);
        let dir = tempfile::tempdir().unwrap();
        let summary = simulate(&sc, 3, dir.path()).unwrap();
        let run = RunFolder::open(dir.path()).unwrap();
        assert!(run.config.agm.is_some() && run.config.pipe.is_some() && run.config.end.is_some());
        let mut imu = run.imu().unwrap();
        let expected = match form {
            ImuFormKey::Increments => ImuForm::Increments,
            ImuFormKey::Rates => ImuForm::Rates,
        };
        assert_eq!(imu.form(), expected);
        let mut b = IncrementBuilder::new(imu.form());
        let mut n = 0u64;
        for rec in imu.by_ref() {
            b.push(&rec.unwrap());
            n += 1;
        }
        assert_eq!(n, summary.imu_samples);
        assert_eq!(imu.gap_count(), 0);
        let odo: Vec<_> = run.odometer().unwrap().map(Result::unwrap).collect();
        assert_eq!(odo.len() as u64, summary.odometer_samples);
        assert_eq!(odo[0].wheels, 3);
        // The wheels read the path length to within scale error, slip and noise.
        let last = odo.last().unwrap();
        for d in last.distances() {
            assert!(
                (d / summary.length_m - 1.0).abs() < 0.03,
                "{d} vs {}",
                summary.length_m
            );
        }
        let agms = run.agms().unwrap();
        assert_eq!(agms.len(), summary.agms);
        assert!(
            summary.agms >= 2 && summary.findings >= 3 && summary.welds > 10,
            "{summary}"
        );
        assert_eq!(run.features().unwrap().len(), summary.findings);
        let tr = Trajectory::new(&sc);
        truth_matches_state(dir.path(), &tr);
        // AGM survey noise is of the order of position_std (0.1 m), not more.
        for a in &agms {
            let st = tr.state_at(a.t);
            let grid = earth::LocalGrid::new(st.lat_rad, st.lon_rad, st.h_m);
            let e = grid.to_ned(a.lat.to_radians(), a.lon.to_radians(), a.h).norm();
            assert!(e < 0.6, "AGM {} off by {e} m", a.id);
        }
        let ft: Vec<FeatureTruth> = read_all(&dir.path().join(names::FEATURES_TRUTH)).unwrap();
        for f in &ft {
            let st = tr.state_at(f.t);
            assert_eq!(f.s_true, st.s_m);
            assert!((f.distance - f.s_true).abs() < 0.02 * f.s_true + 0.3, "{f:?}");
        }
    }
}

#[test]
fn corridor_turns_are_ninety_degrees_and_the_loop_closes() {
    let sc = load_scenario("corridor").unwrap();
    let dir = tempfile::tempdir().unwrap();
    let summary = simulate(&sc, 1, dir.path()).unwrap();
    assert!((summary.length_m - 220.0).abs() < 0.5, "{summary}");
    assert_eq!((summary.bends, summary.landmarks, summary.agms), (4, 8, 0));
    assert!(summary.bumps >= 20, "{summary}");
    let run = RunFolder::open(dir.path()).unwrap();
    assert!(!run.has(names::AGM) && run.config.agm.is_none());
    assert_eq!(run.config.start.heading_std, 0.1);
    let tr = Trajectory::new(&sc);
    let junctions: Vec<JunctionTruth> = read_all(&dir.path().join(names::JUNCTIONS_TRUTH)).unwrap();
    let bends: Vec<_> = junctions.iter().filter(|j| j.kind == "bend").collect();
    for j in &bends {
        assert!((j.heading_change - 90.0).abs() < 1e-9);
        let dh = tr.state_at(j.t_end).heading_rad - tr.state_at(j.t_start).heading_rad;
        assert!(
            (dh.to_degrees() - 90.0).abs() < 0.01,
            "{j:?}: {}",
            dh.to_degrees()
        );
        assert!((tr.state_at(j.t_start).s_m - j.distance_start).abs() < 1e-6);
    }
    let in_bend = |j: &JunctionTruth| bends.iter().any(|b| j.t_end >= b.t_start && j.t_start <= b.t_end);
    for j in junctions.iter().filter(|j| j.kind == "bump" && !in_bend(j)) {
        // A bump on a straight leaves the heading alone; the height goes up and back.
        let (a, b) = (tr.state_at(j.t_start), tr.state_at(j.t_end));
        assert!((b.heading_rad - a.heading_rad).abs() < 1e-3);
        assert!((b.h_m - a.h_m).abs() < 1e-6);
    }
    // Back at the start point: the loop closes to the few mm the bump dips cost.
    let end = run.config.end.clone().unwrap();
    let grid = earth::LocalGrid::new(sc.start.lat.to_radians(), sc.start.lon.to_radians(), sc.start.h);
    let off = grid.to_ned(end.lat.to_radians(), end.lon.to_radians(), end.h);
    assert!(off.norm() < 0.2, "end is {off:?} from the start");
    let lm: Vec<Landmark> = read_all(&dir.path().join(names::LANDMARKS)).unwrap();
    assert_eq!(lm.len(), 8);
    truth_matches_state(dir.path(), &tr);
}

#[test]
fn static_run_measures_gravity_and_earth_rate() {
    let mut sc = load_scenario("static").unwrap();
    sc.errors = false;
    sc.start.static_s = 20.0;
    let dir = tempfile::tempdir().unwrap();
    simulate(&sc, 1, dir.path()).unwrap();
    let run = RunFolder::open(dir.path()).unwrap();
    let mut imu = run.imu().unwrap();
    let mut b = IncrementBuilder::new(imu.form());
    let (mut f_sum, mut w_sum, mut n) = (0.0, 0.0, 0.0);
    for rec in imu.by_ref() {
        if let Some(inc) = b.push(&rec.unwrap()) {
            f_sum += inc.specific_force_mps2().norm();
            w_sum += inc.rate_rad_s().norm();
            n += 1.0;
        }
    }
    let lat = sc.start.lat.to_radians();
    let g = earth::normal_gravity(lat, sc.start.h);
    assert!((f_sum / n / g - 1.0).abs() < 1e-6, "{} vs {g}", f_sum / n);
    assert!((w_sum / n / earth::OMEGA_IE - 1.0).abs() < 1e-6);
    // At rest, level, heading 90°: f = (0, 0, −g) in body FRD.
    let odo: Vec<_> = run.odometer().unwrap().map(Result::unwrap).collect();
    assert!(odo.iter().all(|r| r.distances().iter().all(|&d| d == 0.0)));
}

fn files(dir: &Path) -> Vec<(String, Vec<u8>)> {
    let mut v: Vec<_> = std::fs::read_dir(dir)
        .unwrap()
        .map(|e| {
            let p = e.unwrap().path();
            (
                p.file_name().unwrap().to_string_lossy().into_owned(),
                std::fs::read(&p).unwrap(),
            )
        })
        .collect();
    v.sort();
    v
}

#[test]
fn same_seed_same_bytes_other_seed_other_noise() {
    let mut sc = short_pipeline(ImuFormKey::Increments);
    sc.motion.as_mut().unwrap().duration_s = 80.0;
    let (a, b, c) = (
        tempfile::tempdir().unwrap(),
        tempfile::tempdir().unwrap(),
        tempfile::tempdir().unwrap(),
    );
    simulate(&sc, 11, a.path()).unwrap();
    simulate(&sc, 11, b.path()).unwrap();
    simulate(&sc, 12, c.path()).unwrap();
    let (fa, fb, fc) = (files(a.path()), files(b.path()), files(c.path()));
    assert_eq!(fa, fb);
    let get = |f: &[(String, Vec<u8>)], n: &str| f.iter().find(|(k, _)| k == n).unwrap().1.clone();
    for noisy in [names::IMU, names::ODOMETER, names::AGM, names::RUN_TOML] {
        assert_ne!(get(&fa, noisy), get(&fc, noisy), "{noisy}");
    }
    // The geometry does not depend on the noise seed.
    for same in [names::TRUTH, names::JUNCTIONS_TRUTH] {
        assert_eq!(get(&fa, same), get(&fc, same), "{same}");
    }
}
