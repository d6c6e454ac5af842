//! Filter consistency on simulated runs whose sensor specs match the generator
//! (`pipeline-short`: 10 minutes of motion, AGMs every 300 m, slip at surges; junction
//! spans from the truth, because the filter's model, not the detector, is under test).
//!
//! The test is the N-run Monte Carlo NEES of Bar-Shalom, Li & Kirubarajan (2001) §5.4.2:
//! at each epoch the position NEES averaged over N noise seeds, times N, is χ²(3N) for a
//! consistent filter, so it must lie inside the two-sided 95 % bounds on ≥ 90 % of the
//! epochs. A single run's NEES is no such test here: between two AGMs the error is a few
//! random numbers (the AGM noise, the heading and scale errors) carried for minutes, so a
//! consistent filter's single-run NEES sits below its 2.5 % bound for whole stretches on
//! some seeds (seed 9: 200 s of 640). Single-run figures are printed, not asserted.

use pignav_core::attitude::{dcm_from_euler, wrap_pi};
use pignav_core::runfolder::{read_all, JunctionTruth, RunFolder, TruthRow};
use pignav_filter::chi2::{chi2_quantile, fraction_inside_95, nav_nees};
use pignav_filter::{junctions_from_truth, run_offline_streaming, FilterConfig, JunctionModel};
use pignav_mechanization::NavState;
use std::collections::BTreeMap;

/// Truth interpolated linearly at `t` (FORMATS.md scoring rule).
fn truth_at(truth: &[TruthRow], t: f64) -> Option<NavState> {
    let i = truth.partition_point(|r| r.t < t);
    let (a, b) = (truth.get(i.checked_sub(1)?)?, truth.get(i)?);
    let f = (t - a.t) / (b.t - a.t);
    let l = |x: f64, y: f64| x + f * (y - x);
    let ang = |x: f64, y: f64| x.to_radians() + f * wrap_pi((y - x).to_radians());
    Some(NavState {
        t_s: t,
        lat_rad: l(a.lat, b.lat).to_radians(),
        lon_rad: l(a.lon, b.lon).to_radians(),
        h_m: l(a.h, b.h),
        v_ned_mps: nalgebra::Vector3::new(l(a.vn, b.vn), l(a.ve, b.ve), l(a.vd, b.vd)),
        c_bn: dcm_from_euler(
            ang(a.roll, b.roll),
            ang(a.pitch, b.pitch),
            ang(a.heading, b.heading),
        ),
    })
}

/// Forward position NEES of the epochs in motion, keyed by epoch time (0.1 s ticks; the
/// geometry seed is fixed, so every noise seed has the same epochs).
type NeesSeries = BTreeMap<i64, f64>;

/// Simulates `seed` once and runs the forward filter with each model.
fn position_nees(seed: u64, models: &[JunctionModel]) -> Vec<NeesSeries> {
    let dir = std::env::temp_dir().join(format!("pignav-filter-nees-{}-{seed}", std::process::id()));
    let sc = pignav_sim::load_scenario("pipeline-short").unwrap();
    pignav_sim::simulate(&sc, seed, &dir).unwrap();
    let run = RunFolder::open(&dir).unwrap();
    let spans = junctions_from_truth(&read_all::<JunctionTruth>(&run.path("junctions_truth.csv")).unwrap());
    let truth: Vec<TruthRow> = read_all(&run.path("truth.csv")).unwrap();
    let t_move = truth[0].t + run.config.start.static_s;
    let out = models
        .iter()
        .map(|&model| {
            let cfg = FilterConfig {
                junction_model: model,
                ..FilterConfig::default()
            };
            let mut nees = NeesSeries::new();
            run_offline_streaming(&run, &cfg, Some(&spans), &mut |e| {
                let t = e.record.t_s;
                if let Some(tr) = truth_at(&truth, t).filter(|_| t > t_move) {
                    if let Some((n3, _)) = nav_nees(&e.record.nav.to_nav(), &e.record.p_post, &tr) {
                        nees.insert((t * 10.0).round() as i64, n3);
                    }
                }
                Ok(())
            })
            .unwrap();
            assert!(nees.len() > 5000, "{} epochs", nees.len());
            let v: Vec<f64> = nees.values().copied().collect();
            eprintln!(
                "seed {seed} {model:?}: single-run position NEES mean {:.2} (3 expected), inside 95 % bounds {:.1} %",
                v.iter().sum::<f64>() / v.len() as f64,
                100.0 * fraction_inside_95(&v, 3)
            );
            nees
        })
        .collect();
    std::fs::remove_dir_all(&dir).unwrap();
    out
}

/// Share of epochs whose N-run average NEES is inside the 95 % bounds of χ²(3N)/N, and
/// the share above the upper bound.
fn monte_carlo_inside(runs: &[&NeesSeries]) -> (f64, f64) {
    let n = runs.len();
    let (lo, hi) = (
        chi2_quantile(0.025, 3 * n) / n as f64,
        chi2_quantile(0.975, 3 * n) / n as f64,
    );
    let avg: Vec<f64> = runs[0]
        .keys()
        .filter_map(|k| {
            let vals: Option<Vec<f64>> = runs.iter().map(|r| r.get(k).copied()).collect();
            vals.map(|v| v.iter().sum::<f64>() / n as f64)
        })
        .collect();
    assert!(avg.len() > 5000, "{} common epochs", avg.len());
    let inside = avg.iter().filter(|&&v| v >= lo && v <= hi).count() as f64 / avg.len() as f64;
    let above = avg.iter().filter(|&&v| v > hi).count() as f64 / avg.len() as f64;
    (inside, above)
}

#[test]
fn clone_model_is_consistent_over_three_seeds_and_the_chapter_model_is_overconfident() {
    let models = [JunctionModel::Clone, JunctionModel::Chapter];
    let per_seed: Vec<Vec<NeesSeries>> = (1..=3).map(|s| position_nees(s, &models)).collect();
    let of = |m: usize| per_seed.iter().map(|r| &r[m]).collect::<Vec<_>>();
    let (clone_in, clone_above) = monte_carlo_inside(&of(0));
    let (chapter_in, chapter_above) = monte_carlo_inside(&of(1));
    eprintln!(
        "3-run position NEES inside 95 % bounds: clone {:.1} % ({:.1} % above), chapter {:.1} % ({:.1} % above)",
        100.0 * clone_in,
        100.0 * clone_above,
        100.0 * chapter_in,
        100.0 * chapter_above
    );
    assert!(clone_in >= 0.9, "clone: {:.1} % inside", 100.0 * clone_in);
    // The chapter's hold treats the segment-start heading as exact: its covariance claims
    // far less error than there is (the reason the clone model exists).
    assert!(
        chapter_above > 0.5,
        "chapter: {:.1} % above",
        100.0 * chapter_above
    );
}
