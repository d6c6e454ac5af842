//! Junction-detection score: detected junctions against `junctions_truth.csv`.
//!
//! Consumes detections (`t_start`, `t_end`, and the detector's label when it has one:
//! `junctions.csv` rows carry none) and the true junctions of a run folder; emits a
//! [`JunctionScore`] with, per class of truth (bends of at least
//! [`JunctionScoreOptions::large_bend_deg`], smaller bends, welds and floor bumps),
//! recall, precision and the start / end timing errors of the matched pairs.
//!
//! Matching is one to one. A detection and a truth are *compatible* when their spans,
//! each widened by `tolerance_s`, overlap and their labels agree (a bend label matches a
//! bend of either size, a weld label a weld or bump, an unlabelled detection anything).
//! Compatible pairs are taken greedily by increasing distance between the span centres,
//! so a detection that covers two true junctions is credited with the nearer one and the
//! other is a miss; a second detection of an already-matched junction is a false one
//! (counted also as `duplicates`).

use pignav_core::runfolder::{JunctionRow, JunctionTruth};

/// The detector's label of a detection.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum DetectedKind {
    Bend,
    Weld,
    /// No label (`junctions.csv`) or a label that is neither (a fitting): it may match
    /// a true junction of any class and counts in no class's precision but its match's.
    Unlabelled,
}

/// One detected junction.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Detection {
    pub t_start_s: f64,
    pub t_end_s: f64,
    pub kind: DetectedKind,
}

impl From<&JunctionRow> for Detection {
    fn from(r: &JunctionRow) -> Self {
        Self {
            t_start_s: r.t_start,
            t_end_s: r.t_end,
            kind: DetectedKind::Unlabelled,
        }
    }
}

/// Class of a true junction.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TruthClass {
    /// max(|heading_change|, |pitch_change|) ≥ `large_bend_deg`.
    LargeBend,
    SmallBend,
    /// `weld` or `bump`.
    Weld,
}

impl TruthClass {
    pub const ALL: [TruthClass; 3] = [TruthClass::LargeBend, TruthClass::SmallBend, TruthClass::Weld];

    pub fn name(self) -> &'static str {
        match self {
            TruthClass::LargeBend => "bends >= 5 deg",
            TruthClass::SmallBend => "bends < 5 deg",
            TruthClass::Weld => "welds/bumps",
        }
    }

    fn index(self) -> usize {
        match self {
            TruthClass::LargeBend => 0,
            TruthClass::SmallBend => 1,
            TruthClass::Weld => 2,
        }
    }

    fn accepts(self, kind: DetectedKind) -> bool {
        match kind {
            DetectedKind::Unlabelled => true,
            DetectedKind::Bend => self != TruthClass::Weld,
            DetectedKind::Weld => self == TruthClass::Weld,
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct JunctionScoreOptions {
    /// Widening of both spans before the overlap test (s).
    pub tolerance_s: f64,
    /// Bends at or above this |heading or pitch change| form the large-bend class (deg).
    pub large_bend_deg: f64,
}

impl Default for JunctionScoreOptions {
    /// 0.1 s: the acceptance bound on timing error; 5°: the bend class.
    fn default() -> Self {
        Self {
            tolerance_s: 0.1,
            large_bend_deg: 5.0,
        }
    }
}

/// Magnitudes of timing errors (s): nearest-rank percentiles.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct TimingStats {
    pub n: u64,
    pub p50_s: f64,
    pub p95_s: f64,
    pub max_s: f64,
}

impl TimingStats {
    /// Statistics of |errors| (reordered in place); all zero when empty.
    pub fn of(errors_s: &mut [f64]) -> Self {
        let n = errors_s.len();
        if n == 0 {
            return Self::default();
        }
        errors_s.iter_mut().for_each(|e| *e = e.abs());
        errors_s.sort_by(f64::total_cmp);
        // Nearest rank ceil(p·n), 1-based, in integers so 0.95·n does not round.
        let rank = |pct: usize| errors_s[(pct * n).div_ceil(100).max(1) - 1];
        Self {
            n: n as u64,
            p50_s: rank(50),
            p95_s: rank(95),
            max_s: errors_s[n - 1],
        }
    }
}

/// The score of one truth class.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct ClassScore {
    pub n_truth: u64,
    /// Truths of the class matched by a detection.
    pub n_matched: u64,
    /// Detections charged to the class: those matched to one of its truths, plus the
    /// unmatched ones with its label (an unmatched bend goes to the small-bend class when
    /// it overlaps a small true bend, else to the large one; unlabelled: to none).
    pub n_detected: u64,
    /// Of those, matched to a truth of this class.
    pub n_detected_correct: u64,
    /// detected − true, of the matched pairs.
    pub start_error: TimingStats,
    pub end_error: TimingStats,
}

impl ClassScore {
    /// Matched / true; 1 when there is no truth of the class.
    pub fn recall(&self) -> f64 {
        ratio(self.n_matched, self.n_truth)
    }
    /// Correct / labelled for the class; 1 when nothing was labelled so.
    pub fn precision(&self) -> f64 {
        ratio(self.n_detected_correct, self.n_detected)
    }
    /// The worse of the start and end p95 (s).
    pub fn timing_p95_s(&self) -> f64 {
        self.start_error.p95_s.max(self.end_error.p95_s)
    }
}

fn ratio(a: u64, b: u64) -> f64 {
    if b == 0 {
        1.0
    } else {
        a as f64 / b as f64
    }
}

#[derive(Debug, Clone, PartialEq)]
pub struct JunctionScore {
    pub large_bends: ClassScore,
    pub small_bends: ClassScore,
    pub welds: ClassScore,
    pub n_detected: u64,
    /// Detections matched to no truth.
    pub n_false: u64,
    /// Of the false ones: compatible with a truth that another detection took.
    pub duplicates: u64,
    /// False detections labelled bend (the bend precision counts them once for both
    /// bend classes; see [`JunctionScore::bend_precision`]).
    pub false_bends: u64,
    pub false_welds: u64,
    pub false_unlabelled: u64,
}

impl JunctionScore {
    pub fn class(&self, c: TruthClass) -> &ClassScore {
        match c {
            TruthClass::LargeBend => &self.large_bends,
            TruthClass::SmallBend => &self.small_bends,
            TruthClass::Weld => &self.welds,
        }
    }

    /// Bend-labelled detections matched to a bend of either size, over all bend-labelled.
    pub fn bend_precision(&self) -> f64 {
        let ok = self.large_bends.n_detected_correct + self.small_bends.n_detected_correct;
        ratio(ok, ok + self.false_bends)
    }
}

/// Classifies a true junction; `None` for a kind that is none of bend/weld/bump.
pub fn truth_class(t: &JunctionTruth, large_bend_deg: f64) -> Option<TruthClass> {
    match t.kind.as_str() {
        "bend" if t.heading_change.abs().max(t.pitch_change.abs()) >= large_bend_deg => {
            Some(TruthClass::LargeBend)
        }
        "bend" => Some(TruthClass::SmallBend),
        "weld" | "bump" => Some(TruthClass::Weld),
        _ => None,
    }
}

fn overlaps(d: &Detection, t: &JunctionTruth, tol_s: f64) -> bool {
    d.t_start_s <= t.t_end + tol_s && d.t_end_s >= t.t_start - tol_s
}

fn centre_gap_s(d: &Detection, t: &JunctionTruth) -> f64 {
    (0.5 * (d.t_start_s + d.t_end_s) - 0.5 * (t.t_start + t.t_end)).abs()
}

/// Every compatible (detection, truth) pair with its centre gap; truths of an unknown
/// kind are left out.
fn compatible_pairs(
    detected: &[Detection],
    truth: &[JunctionTruth],
    classes: &[Option<TruthClass>],
    tol_s: f64,
) -> Vec<(f64, usize, usize)> {
    let mut by_start: Vec<usize> = (0..truth.len()).collect();
    by_start.sort_by(|&a, &b| truth[a].t_start.total_cmp(&truth[b].t_start));
    let starts: Vec<f64> = by_start.iter().map(|&i| truth[i].t_start).collect();
    let longest_s = truth.iter().map(|t| t.t_end - t.t_start).fold(0.0, f64::max);
    let mut pairs = Vec::new();
    for (di, d) in detected.iter().enumerate() {
        // Truths that can overlap start in [d.start − tol − longest, d.end + tol].
        let lo = starts.partition_point(|&s| s < d.t_start_s - tol_s - longest_s);
        for &ti in &by_start[lo..] {
            let t = &truth[ti];
            if t.t_start > d.t_end_s + tol_s {
                break;
            }
            let compatible = classes[ti].is_some_and(|c| c.accepts(d.kind));
            if compatible && overlaps(d, t, tol_s) {
                pairs.push((centre_gap_s(d, t), di, ti));
            }
        }
    }
    pairs.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)).then(a.2.cmp(&b.2)));
    pairs
}

/// Scores `detected` against `truth` (any order; see the module doc for the matching).
pub fn score_junctions(
    detected: &[Detection],
    truth: &[JunctionTruth],
    opts: &JunctionScoreOptions,
) -> JunctionScore {
    let classes: Vec<Option<TruthClass>> = truth
        .iter()
        .map(|t| truth_class(t, opts.large_bend_deg))
        .collect();
    let mut match_of_det: Vec<Option<usize>> = vec![None; detected.len()];
    let mut taken = vec![false; truth.len()];
    let mut compatible_any = vec![false; detected.len()];
    for (_, di, ti) in compatible_pairs(detected, truth, &classes, opts.tolerance_s) {
        compatible_any[di] = true;
        if match_of_det[di].is_none() && !taken[ti] {
            match_of_det[di] = Some(ti);
            taken[ti] = true;
        }
    }
    let mut per: [ClassScore; 3] = Default::default();
    let mut start_err: [Vec<f64>; 3] = Default::default();
    let mut end_err: [Vec<f64>; 3] = Default::default();
    for c in classes.iter().flatten() {
        per[c.index()].n_truth += 1;
    }
    let mut score = JunctionScore {
        large_bends: ClassScore::default(),
        small_bends: ClassScore::default(),
        welds: ClassScore::default(),
        n_detected: detected.len() as u64,
        n_false: 0,
        duplicates: 0,
        false_bends: 0,
        false_welds: 0,
        false_unlabelled: 0,
    };
    for (di, d) in detected.iter().enumerate() {
        match match_of_det[di] {
            Some(ti) => {
                let c = classes[ti].expect("only classified truths are matched").index();
                per[c].n_matched += 1;
                per[c].n_detected += 1;
                per[c].n_detected_correct += 1;
                start_err[c].push(d.t_start_s - truth[ti].t_start);
                end_err[c].push(d.t_end_s - truth[ti].t_end);
            }
            None => {
                score.n_false += 1;
                score.duplicates += u64::from(compatible_any[di]);
                match d.kind {
                    DetectedKind::Bend => {
                        score.false_bends += 1;
                        // A false bend is a false large bend unless it sits on a small one.
                        let near_small = truth.iter().zip(&classes).any(|(t, c)| {
                            *c == Some(TruthClass::SmallBend) && overlaps(d, t, opts.tolerance_s)
                        });
                        let c = if near_small {
                            TruthClass::SmallBend
                        } else {
                            TruthClass::LargeBend
                        };
                        per[c.index()].n_detected += 1;
                    }
                    DetectedKind::Weld => {
                        score.false_welds += 1;
                        per[TruthClass::Weld.index()].n_detected += 1;
                    }
                    DetectedKind::Unlabelled => score.false_unlabelled += 1,
                }
            }
        }
    }
    for c in TruthClass::ALL {
        let i = c.index();
        per[i].start_error = TimingStats::of(&mut start_err[i]);
        per[i].end_error = TimingStats::of(&mut end_err[i]);
    }
    let [large, small, welds] = per;
    score.large_bends = large;
    score.small_bends = small;
    score.welds = welds;
    score
}

#[cfg(test)]
mod tests {
    use super::*;

    fn truth(t0: f64, t1: f64, kind: &str, dh: f64, dp: f64) -> JunctionTruth {
        JunctionTruth {
            t_start: t0,
            t_end: t1,
            distance_start: 0.0,
            distance_end: 0.0,
            kind: kind.to_owned(),
            heading_change: dh,
            pitch_change: dp,
        }
    }

    fn det(t0: f64, t1: f64, kind: DetectedKind) -> Detection {
        Detection {
            t_start_s: t0,
            t_end_s: t1,
            kind,
        }
    }

    use DetectedKind::{Bend, Unlabelled, Weld};

    #[test]
    fn classes_split_at_five_degrees_of_heading_or_pitch() {
        let c = |dh, dp| truth_class(&truth(0.0, 1.0, "bend", dh, dp), 5.0);
        assert_eq!(c(-5.0, 0.0), Some(TruthClass::LargeBend));
        assert_eq!(c(0.0, 22.5), Some(TruthClass::LargeBend));
        assert_eq!(c(4.99, -4.99), Some(TruthClass::SmallBend));
        assert_eq!(
            truth_class(&truth(0.0, 1.0, "bump", 0.0, 0.0), 5.0),
            Some(TruthClass::Weld)
        );
        assert_eq!(truth_class(&truth(0.0, 1.0, "valve", 0.0, 0.0), 5.0), None);
    }

    /// Truth: two welds, a 45° bend, a 2° bend. Detections: both welds (one 0.02 s early,
    /// one 0.05 s late at the end), the large bend twice (the second a duplicate), a weld
    /// label on the small bend (wrong class: false weld, small bend missed), a false weld.
    #[test]
    fn hand_made_lists_give_exact_counts_and_timing() {
        let t = vec![
            truth(10.0, 10.05, "weld", 0.0, 0.0),
            truth(20.0, 20.04, "weld", 0.0, 0.0),
            truth(30.0, 30.5, "bend", 45.0, 0.0),
            truth(40.0, 45.0, "bend", 0.0, -2.0),
        ];
        let d = vec![
            det(9.98, 10.05, Weld),
            det(20.0, 20.09, Weld),
            det(30.03, 30.45, Bend),
            det(30.5, 30.55, Bend),
            det(42.0, 42.1, Weld),
            det(60.0, 60.02, Weld),
        ];
        let s = score_junctions(&d, &t, &JunctionScoreOptions::default());
        assert_eq!((s.welds.n_truth, s.welds.n_matched), (2, 2));
        assert_eq!((s.welds.n_detected, s.welds.n_detected_correct), (4, 2));
        assert_eq!(s.welds.recall(), 1.0);
        assert_eq!(s.welds.precision(), 0.5);
        assert_eq!((s.large_bends.n_matched, s.large_bends.n_detected), (1, 2));
        assert_eq!(s.large_bends.precision(), 0.5);
        assert_eq!((s.small_bends.n_truth, s.small_bends.n_matched), (1, 0));
        assert_eq!(s.small_bends.recall(), 0.0);
        assert_eq!((s.n_false, s.duplicates), (3, 1));
        assert_eq!((s.false_bends, s.false_welds, s.false_unlabelled), (1, 2, 0));
        // Weld start errors |−0.02|, 0; end errors 0, 0.05.
        assert_eq!(s.welds.start_error.n, 2);
        assert!((s.welds.start_error.max_s - 0.02).abs() < 1e-12);
        assert_eq!(s.welds.start_error.p50_s, 0.0);
        assert!((s.welds.end_error.p95_s - 0.05).abs() < 1e-12);
        assert!((s.large_bends.start_error.max_s - 0.03).abs() < 1e-12);
        assert!((s.large_bends.end_error.max_s - 0.05).abs() < 1e-12);
        assert!((s.large_bends.timing_p95_s() - 0.05).abs() < 1e-12);
    }

    /// One detection over a bend with a weld inside is credited to the nearer centre
    /// (the bend); the weld is a miss. Without a label it could match either.
    #[test]
    fn a_merged_detection_takes_the_nearer_truth_only() {
        let t = vec![
            truth(5.0, 6.0, "bend", 90.0, 0.0),
            truth(5.9, 5.95, "weld", 0.0, 0.0),
        ];
        let s = score_junctions(&[det(5.0, 6.0, Unlabelled)], &t, &JunctionScoreOptions::default());
        assert_eq!(s.large_bends.n_matched, 1);
        assert_eq!(s.welds.n_matched, 0);
        assert_eq!(s.n_false, 0);
        let s = score_junctions(&[det(5.0, 6.0, Weld)], &t, &JunctionScoreOptions::default());
        assert_eq!((s.large_bends.n_matched, s.welds.n_matched), (0, 1));
        assert!((s.welds.start_error.max_s - 0.9).abs() < 1e-12);
    }

    #[test]
    fn tolerance_bounds_the_match_and_a_false_bend_near_a_small_one_is_not_large() {
        let t = vec![
            truth(10.0, 10.05, "weld", 0.0, 0.0),
            truth(20.0, 30.0, "bend", 1.0, 0.0),
        ];
        let opts = JunctionScoreOptions::default();
        // 0.11 s after the weld's end: outside 0.1 s.
        let s = score_junctions(&[det(10.16, 10.2, Weld)], &t, &opts);
        assert_eq!((s.welds.n_matched, s.welds.n_detected, s.n_false), (0, 1, 1));
        assert_eq!(s.duplicates, 0);
        let s = score_junctions(&[det(10.14, 10.2, Weld)], &t, &opts);
        assert_eq!(s.welds.n_matched, 1);
        let s = score_junctions(&[det(21.0, 22.0, Bend), det(25.0, 26.0, Bend)], &t, &opts);
        assert_eq!((s.small_bends.n_matched, s.small_bends.n_detected), (1, 2));
        assert_eq!(s.large_bends.n_detected, 0);
        assert_eq!(s.large_bends.precision(), 1.0);
        assert_eq!(s.bend_precision(), 0.5);
        assert_eq!(s.duplicates, 1);
    }

    #[test]
    fn nearest_rank_percentiles_of_twenty_errors() {
        let mut e: Vec<f64> = (1..=20).map(|i| -f64::from(i) / 100.0).collect();
        let s = TimingStats::of(&mut e);
        assert_eq!(s.n, 20);
        assert_eq!(s.p50_s, 0.10);
        assert_eq!(s.p95_s, 0.19);
        assert_eq!(s.max_s, 0.20);
        assert_eq!(TimingStats::of(&mut []), TimingStats::default());
    }

    #[test]
    fn empty_inputs_score_perfect_and_false_everything() {
        let s = score_junctions(&[], &[], &JunctionScoreOptions::default());
        assert_eq!(s.welds.recall(), 1.0);
        assert_eq!(s.welds.precision(), 1.0);
        let s = score_junctions(
            &[det(1.0, 1.1, Unlabelled)],
            &[],
            &JunctionScoreOptions::default(),
        );
        assert_eq!((s.n_false, s.false_unlabelled), (1, 1));
        let row = JunctionRow {
            t_start: 1.0,
            t_end: 2.0,
            distance_start: 0.0,
            distance_end: 1.0,
            heading_change: 0.0,
            pitch_change: 0.0,
        };
        assert_eq!(Detection::from(&row), det(1.0, 2.0, Unlabelled));
    }
}
