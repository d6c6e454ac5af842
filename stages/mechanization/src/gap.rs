//! Telling an IMU dropout from data.
//!
//! An acquisition box that drops samples leaves one increment spanning the hole: in the
//! rates form the trapezoid of the two samples around it, in the increments form the row
//! after the hole, which holds one sample period's Δθ and Δv stretched over the whole gap.
//! Neither is an integral of the motion over the gap, so an increment longer than
//! `periods` nominal intervals is a gap, not data. The nominal interval is the stream's
//! own: the median of its first [`NOMINAL_WINDOW`] intervals (the launcher's static
//! period, where an acquisition box is at its steadiest). The mechanization coasts across
//! a gap and the filter inflates its covariance; both use this rule on the same interval
//! sequence, so they agree on which steps are gaps.

use serde::{Deserialize, Serialize};

/// Intervals that fix the nominal interval; no gap is called before they are in.
pub const NOMINAL_WINDOW: usize = 16;

/// Default gap threshold in nominal intervals: 25 ms at 400 Hz, 10 ms at 1 kHz. Up to it
/// the body turns by at most 0.1 rad over the interval even in a 4 rad/s factory bend, so
/// an acquisition box that integrates across a short dropout gives an increment the
/// strapdown still integrates to second order (tests/analytic.rs: a 20 ms interval in a
/// 400 Hz stream), and a sample skipped as saturated (a 2-interval increment) or 20 %
/// timestamp jitter are far below it. Beyond it, coasting loses only the PIG's unknown
/// acceleration over the gap while integrating a non-integral loses up to g per second.
pub const DEFAULT_GAP_PERIODS: f64 = 10.0;

/// The stream's nominal interval and the gap test against it.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct GapDetector {
    /// Intervals seen before the nominal one is fixed.
    first_intervals_s: Vec<f64>,
    nominal_dt_s: Option<f64>,
}

impl GapDetector {
    pub fn new() -> Self {
        Self::default()
    }

    /// The nominal interval once fixed.
    pub fn nominal_dt_s(&self) -> Option<f64> {
        self.nominal_dt_s
    }

    /// Takes the next interval of the stream; true when it is a gap, i.e. longer than
    /// `periods` nominal intervals. A non-finite or non-positive `periods` calls no gap.
    pub fn observe(&mut self, dt_s: f64, periods: f64) -> bool {
        match self.nominal_dt_s {
            Some(nominal) => periods.is_finite() && periods > 0.0 && dt_s > periods * nominal,
            None => {
                self.first_intervals_s.push(dt_s);
                if self.first_intervals_s.len() >= NOMINAL_WINDOW {
                    let mut d = std::mem::take(&mut self.first_intervals_s);
                    d.sort_by(f64::total_cmp);
                    self.nominal_dt_s = Some(d[d.len() / 2]);
                }
                false
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn nominal_is_the_median_of_the_first_intervals_and_gaps_are_beyond_the_threshold() {
        let mut g = GapDetector::new();
        // A long interval among the first ones neither counts nor moves the median.
        for i in 0..NOMINAL_WINDOW {
            let dt = if i == 3 { 1.0 } else { 0.0025 };
            assert!(!g.observe(dt, 10.0));
        }
        assert_eq!(g.nominal_dt_s(), Some(0.0025));
        assert!(
            !g.observe(0.0025 * 10.0, 10.0),
            "exactly at the threshold is data"
        );
        assert!(g.observe(0.0025 * 10.0 + 1e-9, 10.0));
        assert!(g.observe(10.0025, 10.0));
        assert!(
            !g.observe(10.0025, f64::INFINITY),
            "an infinite threshold calls no gap"
        );
        assert!(!g.observe(10.0025, f64::NAN));
    }
}
