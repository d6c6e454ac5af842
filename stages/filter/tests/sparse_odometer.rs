//! An odometer logged at 1 Hz carries the same distance as one logged at 100 Hz, only
//! in fewer samples, so the filter must position the run about as well from it. Before
//! the odometer update used real sample times ([`pignav_filter::odometer::wheel_fix`]),
//! the 1 Hz distances were interpolated to 10 Hz epochs and every interval end carried
//! up to a·T²/8 ≈ 4 cm of interpolation error against 2 mm of modelled noise: half the
//! wheel updates were gated out and pipeline-short's smoothed error went from 0.04 to
//! 2.3 m.

use pignav_core::runfolder::{read_all, AgmRecord, JunctionTruth, RunFolder, TrajectoryRow, TruthRow};
use pignav_filter::{junctions_from_truth, run_offline, FilterConfig};
use std::path::Path;

/// Keeps every `keep_every`-th row of odometer.csv (the header and the first row stay).
fn thin_odometer(run: &Path, keep_every: usize) {
    let p = run.join("odometer.csv");
    let text = std::fs::read_to_string(&p).unwrap();
    let mut lines = text.lines();
    let mut out = format!("{}\n", lines.next().unwrap());
    for (i, l) in lines.enumerate() {
        if i % keep_every == 0 {
            out.push_str(l);
            out.push('\n');
        }
    }
    std::fs::write(&p, out).unwrap();
}

/// Forward rows and the number of odometer rows the gate refused.
fn forward(run: &Path) -> (Vec<TrajectoryRow>, u64) {
    let run = RunFolder::open(run).unwrap();
    let spans = junctions_from_truth(&read_all::<JunctionTruth>(&run.path("junctions_truth.csv")).unwrap());
    let r = run_offline(&run, &FilterConfig::default(), Some(&spans)).unwrap();
    (r.rows, r.summary.filter.odometer.rejected)
}

/// Horizontal rms (m) of the rows from `t_from_s` on against truth.csv interpolated at
/// each row's time.
fn horizontal_rms_m(rows: &[TrajectoryRow], truth: &[TruthRow], t_from_s: f64) -> f64 {
    const M_PER_DEG_LAT: f64 = 111_132.0;
    let m_per_deg_lon = M_PER_DEG_LAT * truth[0].lat.to_radians().cos();
    let mut sum = 0.0;
    let mut n = 0;
    for r in rows.iter().filter(|r| r.t >= t_from_s) {
        let Some(k) = truth.windows(2).position(|w| w[0].t <= r.t && r.t <= w[1].t) else {
            continue;
        };
        let (a, b) = (&truth[k], &truth[k + 1]);
        let f = (r.t - a.t) / (b.t - a.t);
        let dn = (r.lat - (a.lat + f * (b.lat - a.lat))) * M_PER_DEG_LAT;
        let de = (r.lon - (a.lon + f * (b.lon - a.lon))) * m_per_deg_lon;
        sum += dn * dn + de * de;
        n += 1;
    }
    assert!(n > 1000, "{n} rows inside the truth");
    (sum / n as f64).sqrt()
}

#[test]
fn a_one_hertz_odometer_positions_the_run_about_as_well_as_a_hundred_hertz_one() {
    let dir = tempfile::tempdir().unwrap();
    let dense = dir.path().join("dense");
    let sc = pignav_sim::load_scenario("pipeline-short").unwrap();
    pignav_sim::simulate(&sc, 2, &dense).unwrap();
    let sparse = dir.path().join("sparse");
    std::fs::create_dir(&sparse).unwrap();
    for e in std::fs::read_dir(&dense).unwrap() {
        let e = e.unwrap();
        std::fs::copy(e.path(), sparse.join(e.file_name())).unwrap();
    }
    thin_odometer(&sparse, 100); // 100 Hz → 1 Hz

    let truth = read_all::<TruthRow>(&dense.join("truth.csv")).unwrap();
    // From the first AGM on: before it the error is the launch heading's (0.5° σ, which
    // nothing observes before the marker), the same whatever the odometer rate.
    let t_agm1_s = read_all::<AgmRecord>(&dense.join("agm.csv")).unwrap()[0].t;
    let (rows_dense, rejected_dense) = forward(&dense);
    let (rows_sparse, rejected_sparse) = forward(&sparse);
    let (e_dense, e_sparse) = (
        horizontal_rms_m(&rows_dense, &truth, t_agm1_s),
        horizontal_rms_m(&rows_sparse, &truth, t_agm1_s),
    );
    eprintln!(
        "forward horizontal rms after AGM01: 100 Hz {e_dense:.3} m ({rejected_dense} odometer rows refused), \
         1 Hz {e_sparse:.3} m ({rejected_sparse} refused)"
    );
    // The 1 Hz odometer has 1/50 of the updates (one per 1 s instead of per 0.5 s per
    // wheel, and so fewer chances to learn the scale): allow a third more error, and the
    // gate may refuse no more than the dense run's few outliers plus one per wheel.
    assert!(
        e_sparse < 1.33 * e_dense + 0.02,
        "1 Hz {e_sparse} m against 100 Hz {e_dense} m"
    );
    assert!(
        rejected_sparse <= rejected_dense + 3,
        "{rejected_sparse} rows refused"
    );
}
