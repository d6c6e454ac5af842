//! An acquisition box that drops 10 s of IMU samples mid-run (pipeline-short seed 2, the
//! samples of t ∈ [300, 310) removed; a −4° bend runs from 304.5 to 314.6 s and the PIG
//! rolls 12 °/s). The row after the hole is one interval's increment stretched over the
//! gap; integrated as data it let gravity act alone for 10 s (vd 98 m/s) and the forward
//! solution left for hundreds of kilometres with every odometer row and AGM gated out.
//! Coasted, with the covariance inflated by what the PIG could have done meanwhile, the
//! filter must stay consistent and the next references must pull it back.

use pignav_core::runfolder::{read_all, AgmRecord, JunctionTruth, RunFolder, TrajectoryRow, TruthRow};
use pignav_filter::{junctions_from_truth, run_offline, FilterConfig, OfflineResult};
use std::path::Path;

fn forward(run: &Path) -> OfflineResult {
    let run = RunFolder::open(run).unwrap();
    let spans = junctions_from_truth(&read_all::<JunctionTruth>(&run.path("junctions_truth.csv")).unwrap());
    run_offline(&run, &FilterConfig::default(), Some(&spans)).unwrap()
}

/// Removes the IMU rows with `from_s ≤ t < to_s`.
fn drop_imu(run: &Path, from_s: f64, to_s: f64) {
    let p = run.join("imu.csv");
    let text = std::fs::read_to_string(&p).unwrap();
    let mut out = String::new();
    for (i, l) in text.lines().enumerate() {
        let t: Option<f64> = l.split(',').next().and_then(|f| f.parse().ok());
        if i == 0 || !t.is_some_and(|t| (from_s..to_s).contains(&t)) {
            out.push_str(l);
            out.push('\n');
        }
    }
    std::fs::write(&p, out).unwrap();
}

/// (horizontal error, horizontal 1σ) of a row against truth.csv interpolated at its time.
fn horizontal(r: &TrajectoryRow, truth: &[TruthRow]) -> Option<(f64, f64)> {
    const M_PER_DEG_LAT: f64 = 111_132.0;
    let m_per_deg_lon = M_PER_DEG_LAT * truth[0].lat.to_radians().cos();
    let k = truth.partition_point(|x| x.t < r.t);
    let (a, b) = (truth.get(k.checked_sub(1)?)?, truth.get(k)?);
    let f = (r.t - a.t) / (b.t - a.t);
    let dn = (r.lat - (a.lat + f * (b.lat - a.lat))) * M_PER_DEG_LAT;
    let de = (r.lon - (a.lon + f * (b.lon - a.lon))) * m_per_deg_lon;
    Some((dn.hypot(de), r.std_n.hypot(r.std_e)))
}

#[test]
fn a_ten_second_imu_dropout_is_coasted_and_the_filter_stays_consistent() {
    let dir = tempfile::tempdir().unwrap();
    let whole = dir.path().join("whole");
    let sc = pignav_sim::load_scenario("pipeline-short").unwrap();
    pignav_sim::simulate(&sc, 2, &whole).unwrap();
    let gap = dir.path().join("gap");
    std::fs::create_dir(&gap).unwrap();
    for e in std::fs::read_dir(&whole).unwrap() {
        let e = e.unwrap();
        std::fs::copy(e.path(), gap.join(e.file_name())).unwrap();
    }
    drop_imu(&gap, 300.0, 310.0);
    let truth = read_all::<TruthRow>(&whole.join("truth.csv")).unwrap();
    let agms = read_all::<AgmRecord>(&whole.join("agm.csv")).unwrap();
    let reference = forward(&whole);
    let r = forward(&gap);

    let s = &r.summary;
    assert_eq!((s.imu_gaps, s.filter.imu_gaps), (1, 1));
    assert_eq!((s.strapdown.coasted_gaps, s.strapdown.relevelled_gaps), (1, 1));
    // Every AGM and the receiver fix accepted as they are: the covariance knew how far
    // off the coast could be (before: 3 references refused, 1974 wheel rows gated out).
    assert_eq!((s.filter.position.rejected, s.filter.position_inflated), (0, 0));
    assert_eq!(s.agms_used, 3);
    assert!(s.filter.odometer.rejected <= 10, "{:?}", s.filter.odometer);
    assert!(s.filter.nhc.rejected <= 10, "{:?}", s.filter.nhc);

    // What the smoother reads: P_{k|k} ≤ P_{k|k−1} at every epoch from the gap to AGM02
    // (the gap's inflation is in P_{k|k−1}, as process noise), to rounding.
    for rec in r.records.iter().filter(|x| (299.0..382.0).contains(&x.t_s)) {
        let d = rec.p_pred - rec.p_post;
        let min = d.symmetric_eigen().eigenvalues.min();
        let scale = rec.p_pred.diagonal().max();
        assert!(
            min >= -1e-9 * scale,
            "t {}: min eigenvalue {min:e} of P_pred − P_post",
            rec.t_s
        );
    }

    // Before the gap nothing changed, bit for bit.
    let before = reference.rows.iter().take_while(|x| x.t < 299.9).count();
    assert!(before > 2900);
    assert_eq!(r.rows[..before], reference.rows[..before]);

    // Consistent throughout: never more than 3σ off (the gap leaves the heading 10° 1σ,
    // metres across the 110 m to AGM02; measured at most 1.5σ).
    let mut worst_ratio: f64 = 0.0;
    for row in &r.rows {
        if let Some((e, s)) = horizontal(row, &truth) {
            worst_ratio = worst_ratio.max(e / s);
        }
    }
    assert!(worst_ratio < 3.0, "horizontal error reaches {worst_ratio:.2} σ");

    // Two references after the gap have observed what it left (heading, along-track):
    // after AGM03 the error is back at the AGM survey's level (0.1 m σ), as without a gap
    // (measured 0.095 m against 0.072 m).
    let t_agm3 = agms[2].t;
    let worst_after = r
        .rows
        .iter()
        .filter(|x| x.t > t_agm3)
        .filter_map(|x| horizontal(x, &truth))
        .map(|(e, _)| e)
        .fold(0.0, f64::max);
    assert!(worst_after < 0.2, "{worst_after} m after AGM03");
}
