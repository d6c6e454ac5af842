//! Filter consistency on simulated runs whose sensor specs match the generator
//! (`pipeline-short`: 10 minutes of motion, AGMs every 300 m, slip at surges; junction
//! spans from the truth, because the filter's model, not the detector, is under test).
//!
//! The test is the N-run Monte Carlo NEES of Bar-Shalom, Li & Kirubarajan (2001) §5.4.2:
//! at each epoch the position NEES averaged over N noise seeds, times N, is χ²(3N) for a
//! consistent filter, so it must lie inside the two-sided 95 % bounds on ≥ 90 % of the
//! epochs. Asserted on seeds 1–3; the ignored long variant adds 4–6 and 7–9
//! (`cargo test -p pignav-filter --test consistency -- --include-ignored`).
//!
//! A single run's share of epochs inside the bounds is not asserted at 90 %: between two
//! AGMs the position error is a few random numbers held for minutes (the AGM's survey
//! noise, the scale and heading errors left after it), so a consistent filter's single-run
//! NEES sits below its 2.5 % bound for a whole stretch when those draws are small (seed 9:
//! NEES 0.06 right after AGM 1, errors 0.1σ, 0.2σ, 0.1σ; 74 % of epochs inside over the
//! run; seed 1: 78 %). What a single run must show is no overconfidence: each seed's
//! epochs above the upper bound are asserted ≤ 5 % (the 2.5 % a consistent filter gives,
//! with margin). docs/ACCURACY.md has the per-state diagnosis
//! (`cargo run -p pignav-filter --example nees_diagnosis`).

use pignav_core::runfolder::{read_all, JunctionTruth, RunFolder, TruthRow};
use pignav_filter::chi2::{chi2_quantile, fraction_inside_95, nav_nees};
use pignav_filter::{junctions_from_truth, run_offline_streaming, FilterConfig, JunctionModel};
use pignav_mechanization::NavState;
use std::collections::BTreeMap;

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
                if let Some(tr) = NavState::from_truth(&truth, t).filter(|_| t > t_move) {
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

/// Share of a single run's epochs above the upper 95 % bound of χ²(3).
fn single_run_above(run: &NeesSeries) -> f64 {
    let hi = chi2_quantile(0.975, 3);
    run.values().filter(|&&v| v > hi).count() as f64 / run.len() as f64
}

/// Asserts the 3-run Monte Carlo NEES of each triple of `seeds` and that no single run
/// of the clone model is overconfident.
fn assert_clone_consistent(seeds: std::ops::RangeInclusive<u64>) {
    let clone: Vec<NeesSeries> = seeds
        .clone()
        .map(|s| position_nees(s, &[JunctionModel::Clone]).remove(0))
        .collect();
    for (triple, first) in clone.chunks(3).zip(seeds.clone().step_by(3)) {
        let (inside, above) = monte_carlo_inside(&triple.iter().collect::<Vec<_>>());
        eprintln!(
            "seeds {first}-{}: 3-run position NEES inside 95 % bounds {:.1} % ({:.1} % above)",
            first + 2,
            100.0 * inside,
            100.0 * above
        );
        assert!(
            inside >= 0.9,
            "clone, seeds {first}-{}: {:.1} % inside",
            first + 2,
            100.0 * inside
        );
    }
    for (seed, run) in seeds.zip(&clone) {
        let above = single_run_above(run);
        assert!(
            above <= 0.05,
            "clone, seed {seed}: {:.1} % of epochs above the bound",
            100.0 * above
        );
    }
}

#[test]
fn clone_model_is_consistent_over_three_seeds_and_the_chapter_model_is_overconfident() {
    assert_clone_consistent(1..=3);
    // The chapter's hold treats the segment-start heading as exact: its covariance claims
    // far less error than there is (the reason the clone model exists), on every seed.
    let chapter: Vec<NeesSeries> = (1..=3)
        .map(|s| position_nees(s, &[JunctionModel::Chapter]).remove(0))
        .collect();
    let (chapter_in, chapter_above) = monte_carlo_inside(&chapter.iter().collect::<Vec<_>>());
    eprintln!(
        "chapter, seeds 1-3: {:.1} % inside ({:.1} % above)",
        100.0 * chapter_in,
        100.0 * chapter_above
    );
    assert!(
        chapter_above > 0.5,
        "chapter: {:.1} % above",
        100.0 * chapter_above
    );
    for (seed, run) in (1..).zip(&chapter) {
        let above = single_run_above(run);
        assert!(above > 0.5, "chapter, seed {seed}: {:.1} % above", 100.0 * above);
    }
}

/// Seeds 4–9 (two more triples); ~2 × the fast test's CPU time, so not in the default run.
#[test]
#[ignore]
fn clone_model_is_consistent_over_seeds_four_to_nine() {
    assert_clone_consistent(4..=9);
}
