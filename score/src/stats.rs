//! Summary statistics of a set of error magnitudes.

/// rms, max, p95 and mean of error magnitudes (m).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct ErrorStats {
    pub n: u64,
    pub rms_m: f64,
    pub max_m: f64,
    /// Nearest-rank 95th percentile: the smallest error with at least 95 % of the
    /// errors at or below it.
    pub p95_m: f64,
    pub mean_m: f64,
}

impl ErrorStats {
    /// Statistics of `errors` (reordered in place); all zero when empty.
    pub fn of(errors: &mut [f64]) -> Self {
        let n = errors.len();
        if n == 0 {
            return Self::default();
        }
        let sum: f64 = errors.iter().sum();
        let sum_sq: f64 = errors.iter().map(|e| e * e).sum();
        let max = errors.iter().copied().fold(0.0, f64::max);
        // Nearest rank: ceil(0.95 n), 1-based; integer arithmetic avoids 0.95·n rounding.
        let rank = (95 * n).div_ceil(100);
        let (_, p95, _) = errors.select_nth_unstable_by(rank - 1, f64::total_cmp);
        Self {
            n: n as u64,
            rms_m: (sum_sq / n as f64).sqrt(),
            max_m: max,
            p95_m: *p95,
            mean_m: sum / n as f64,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn nearest_rank_p95_of_twenty_values_is_the_nineteenth() {
        let mut v: Vec<f64> = (1..=20).rev().map(f64::from).collect();
        let s = ErrorStats::of(&mut v);
        assert_eq!(s.p95_m, 19.0);
        assert_eq!(s.max_m, 20.0);
        assert_eq!(s.mean_m, 10.5);
        assert_eq!(s.rms_m, (2870.0f64 / 20.0).sqrt());
    }

    #[test]
    fn empty_is_all_zero() {
        assert_eq!(ErrorStats::of(&mut []), ErrorStats::default());
    }
}
