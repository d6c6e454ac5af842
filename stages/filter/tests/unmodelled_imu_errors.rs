//! run.toml describes an IMU by its noise and bias instability only (FORMATS.md), so a
//! recorder's IMU with scale-factor errors, which real MEMS have unless calibrated, runs
//! with a filter that believes its attitude and biases more than it should. On a rolling
//! PIG a gyro scale error of 1000 ppm is ~200 °/h of roll-axis drift: the non-holonomic
//! constraint's innovations then grew past the χ² gate and every later one was refused
//! (5,926 in a row on pipeline-short), a lock-out the filter never left: smoothed
//! horizontal rms 8.4 km. The lock-out recovery (`lockout_updates`) inflates the
//! velocity and bias block of P after ten refusals in a row and applies the update.

use pignav_core::runfolder::{read_all, AgmRecord, JunctionTruth, RunFolder, TrajectoryRow, TruthRow};
use pignav_filter::{junctions_from_truth, run_offline, FilterConfig};
use std::path::Path;

/// Forward rows, NHC refusals and lock-out recoveries.
fn forward(run: &Path, cfg: &FilterConfig) -> (Vec<TrajectoryRow>, u64, u64) {
    let run = RunFolder::open(run).unwrap();
    let spans = junctions_from_truth(&read_all::<JunctionTruth>(&run.path("junctions_truth.csv")).unwrap());
    let r = run_offline(&run, cfg, Some(&spans)).unwrap();
    let s = &r.summary.filter;
    (r.rows, s.nhc.rejected, s.lockout_recoveries)
}

/// Worst horizontal error (m) of the rows from `t_from_s` on against truth.csv.
fn horizontal_max_m(rows: &[TrajectoryRow], truth: &[TruthRow], t_from_s: f64) -> f64 {
    const M_PER_DEG_LAT: f64 = 111_132.0;
    let m_per_deg_lon = M_PER_DEG_LAT * truth[0].lat.to_radians().cos();
    let mut worst: f64 = 0.0;
    let mut k = 0;
    for r in rows.iter().filter(|r| r.t >= t_from_s) {
        while k + 2 < truth.len() && truth[k + 1].t < r.t {
            k += 1;
        }
        let (a, b) = (&truth[k], &truth[k + 1]);
        let f = ((r.t - a.t) / (b.t - a.t)).clamp(0.0, 1.0);
        let dn = (r.lat - (a.lat + f * (b.lat - a.lat))) * M_PER_DEG_LAT;
        let de = (r.lon - (a.lon + f * (b.lon - a.lon))) * m_per_deg_lon;
        worst = worst.max(dn.hypot(de));
    }
    worst
}

#[test]
fn imu_scale_errors_the_specs_do_not_mention_do_not_lock_the_filter_out() {
    let dir = tempfile::tempdir().unwrap();
    let mut sc = pignav_sim::load_scenario("pipeline-short").unwrap();
    sc.imu.gyro_scale_ppm = 1000.0;
    sc.imu.accel_scale_ppm = 1000.0;
    pignav_sim::simulate(&sc, 2, dir.path()).unwrap();
    let truth = read_all::<TruthRow>(&dir.path().join("truth.csv")).unwrap();
    // From the first AGM on: before it the error is the launch heading's (0.5° σ).
    let t_agm1_s = read_all::<AgmRecord>(&dir.path().join("agm.csv")).unwrap()[0].t;

    let (rows, nhc_refused, recoveries) = forward(dir.path(), &FilterConfig::default());
    let worst_m = horizontal_max_m(&rows, &truth, t_agm1_s);
    let locked_cfg = FilterConfig {
        lockout_updates: 0,
        ..FilterConfig::default()
    };
    let (rows_locked, nhc_refused_locked, _) = forward(dir.path(), &locked_cfg);
    let worst_locked_m = horizontal_max_m(&rows_locked, &truth, t_agm1_s);
    eprintln!(
        "forward worst horizontal after AGM01: {worst_m:.3} m ({nhc_refused} NHC refused, {recoveries} recoveries); \
         without the recovery {worst_locked_m:.1} m ({nhc_refused_locked} refused)"
    );
    // With AGMs 300 m apart the industrial-MEMS target is 0.4 m per km between them; the
    // unmodelled scale errors may cost a few times that, not the kilometres of a lock-out.
    assert!(worst_m < 1.5, "worst {worst_m} m after AGM01");
    assert!(recoveries >= 1);
    assert!(
        worst_locked_m > 10.0 * worst_m,
        "the scenario must lock a filter out: {worst_locked_m} m"
    );
}

#[test]
fn a_turn_on_bias_the_specs_do_not_mention_is_taken_out_in_the_launcher() {
    // 100 °/h of gyro turn-on bias against run.toml's 3 °/h bias instability: the
    // launcher's zero-rate updates saw a 33 σ innovation and refused it every epoch (124 of
    // them in `pignav run`), so the bias stayed in and the smoothed track ended up 22 m
    // off (329 m before the lock-out recovery). The alignment now starts the gyro bias at
    // what the launcher shows; the 2000 µg accelerometer turn-on is left to the filter.
    let dir = tempfile::tempdir().unwrap();
    let mut sc = pignav_sim::load_scenario("pipeline-short").unwrap();
    sc.imu.gyro_turn_on = 100.0;
    sc.imu.accel_turn_on = 2000.0;
    pignav_sim::simulate(&sc, 2, dir.path()).unwrap();
    let truth = read_all::<TruthRow>(&dir.path().join("truth.csv")).unwrap();
    let t_agm1_s = read_all::<AgmRecord>(&dir.path().join("agm.csv")).unwrap()[0].t;
    let run = RunFolder::open(dir.path()).unwrap();
    let spans = junctions_from_truth(&read_all::<JunctionTruth>(&run.path("junctions_truth.csv")).unwrap());
    let r = run_offline(&run, &FilterConfig::default(), Some(&spans)).unwrap();
    let s = &r.summary.filter;
    let worst_m = horizontal_max_m(&r.rows, &truth, t_agm1_s);
    eprintln!(
        "forward worst horizontal after AGM01: {worst_m:.3} m; ZARU refused {} of {}, NHC refused {}, {} recoveries",
        s.zaru.rejected,
        s.zaru.rejected + s.zaru.accepted,
        s.nhc.rejected,
        s.lockout_recoveries
    );
    // Launcher: the residual bias is the static mean's noise, ARW/√T ≈ 1–3 °/h.
    assert!(
        s.zaru.rejected <= 2,
        "{} zero-rate updates refused",
        s.zaru.rejected
    );
    assert!(worst_m < 1.5, "worst {worst_m} m after AGM01");
}
