//! The one odometer distance the detector runs on, from however many wheels the tool has.
//!
//! Consumes each odometer row's wheel readings (m, cumulative); emits a distance (m). The
//! median of the wheels keeps one slipping wheel of three from moving it, but of two
//! wheels it is their mean, and a wheel that stopped turning (jammed, lifted off the wall,
//! a dead encoder) halved every distance after it: junction and joint lengths with it.
//! So each wheel is judged over windows of [`STALL_WINDOW_M`] of the wheels' median
//! travel: one that turned less than [`STALLED_FRACTION`] of that median is left out of
//! the distance until it turns again, and an offset keeps the distance continuous across
//! the change. The median, not the farthest-turning wheel, is the yardstick, so one wheel
//! jumping metres (a miscount) does not make the others look stalled. A tool whose wheels
//! all turn gets the plain median, to the bit.

/// Median wheel travel (m) over which each wheel is judged.
pub const STALL_WINDOW_M: f64 = 0.5;
/// A wheel that turned less than this share of the median travel over the window has
/// stalled (a slipping wheel that still turns reads a few per cent short, not 75 %).
pub const STALLED_FRACTION: f64 = 0.25;

/// Wheels handled on the stack; a gauge with more falls back to the heap.
const MAX_STACK_WHEELS: usize = 8;

/// The middle reading of `d`: one wheel of three or more cannot move it. NaN for none.
pub fn median_distance(d: &[f64]) -> f64 {
    let mut stack = [0.0; MAX_STACK_WHEELS];
    let mut heap = Vec::new();
    let v: &mut [f64] = if d.len() <= MAX_STACK_WHEELS {
        stack[..d.len()].copy_from_slice(d);
        &mut stack[..d.len()]
    } else {
        heap.extend_from_slice(d);
        &mut heap
    };
    v.sort_unstable_by(f64::total_cmp);
    let n = v.len();
    if n == 0 {
        // No wheel: not finite, so the detector rejects and counts the sample.
        f64::NAN
    } else if n % 2 == 1 {
        v[n / 2]
    } else {
        0.5 * (v[n / 2 - 1] + v[n / 2])
    }
}

/// The detector's distance from the wheels, leaving stalled wheels out (module doc).
#[derive(Debug, Clone, Default)]
pub struct WheelTravel {
    /// Readings at the start of the current judging window.
    window_start: Vec<f64>,
    /// Each wheel's travel over the window (scratch).
    travel: Vec<f64>,
    /// Wheels left out of the median.
    stalled: Vec<bool>,
    /// Added to the median of the turning wheels so the distance does not jump when the
    /// set of turning wheels changes.
    offset_m: f64,
    /// Times a wheel was found stalled.
    stalls: u64,
}

impl WheelTravel {
    /// The distance for one row of wheel readings. A row with a non-finite reading is
    /// passed to the median as it is (the detector rejects and counts it) and judged no
    /// wheel.
    pub fn distance_m(&mut self, d: &[f64]) -> f64 {
        if d.len() < 2 || d.iter().any(|x| !x.is_finite()) {
            return median_distance(d);
        }
        if self.window_start.len() != d.len() {
            self.window_start = d.to_vec();
            self.stalled = vec![false; d.len()];
        }
        // This row's distance by the wheels judged so far; a change of the set after it
        // moves the offset so the next rows continue from it.
        let median = self.median_of_turning(d);
        // (x + 0.0 is not x for x = −0.0.)
        let m = if self.offset_m == 0.0 {
            median
        } else {
            median + self.offset_m
        };
        if self.judge(d) {
            self.offset_m = m - self.median_of_turning(d);
        }
        m
    }

    /// Times a wheel was found stalled (a wheel that stalls, turns again and stalls once
    /// more counts twice).
    pub fn stalls(&self) -> u64 {
        self.stalls
    }

    /// Closes the judging window once the wheels' median travel has reached
    /// [`STALL_WINDOW_M`]; true when a wheel changed sides.
    fn judge(&mut self, d: &[f64]) -> bool {
        // A kept buffer: this runs for every odometer row.
        self.travel.clear();
        self.travel
            .extend(d.iter().zip(&self.window_start).map(|(x, x0)| (x - x0).abs()));
        let median = median_distance(&self.travel);
        if median < STALL_WINDOW_M {
            return false;
        }
        let mut changed = false;
        for (i, t) in self.travel.iter().enumerate() {
            let stalled = *t < STALLED_FRACTION * median;
            if stalled && !self.stalled[i] {
                self.stalls += 1;
            }
            changed |= stalled != self.stalled[i];
            self.stalled[i] = stalled;
        }
        self.window_start.copy_from_slice(d);
        changed
    }

    fn median_of_turning(&self, d: &[f64]) -> f64 {
        if !self.stalled.contains(&true) {
            return median_distance(d);
        }
        let turning: Vec<f64> = d
            .iter()
            .zip(&self.stalled)
            .filter(|(_, s)| !**s)
            .map(|(x, _)| *x)
            .collect();
        median_distance(&turning)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn median_distance_ignores_one_slipping_wheel_on_stack_and_heap() {
        assert_eq!(median_distance(&[10.0, 10.2, 3.0]), 10.0);
        assert_eq!(median_distance(&[10.0, 10.2, 3.0, 10.4]), 0.5 * (10.0 + 10.2));
        let many: Vec<f64> = (0..11).map(|i| f64::from(i) * 0.5).rev().collect();
        assert_eq!(median_distance(&many), 2.5);
        assert!(median_distance(&[]).is_nan());
    }

    /// Rows every 2 cm of travel `s`, wheel i reading `d(i, s)`; the distances returned.
    fn run(wheels: usize, d: impl Fn(usize, f64) -> f64) -> (Vec<(f64, f64)>, WheelTravel) {
        let mut w = WheelTravel::default();
        let out = (0..=5000)
            .map(|k| {
                let s = k as f64 / 50.0;
                let row: Vec<f64> = (0..wheels).map(|i| d(i, s)).collect();
                (s, w.distance_m(&row))
            })
            .collect();
        (out, w)
    }

    #[test]
    fn wheels_that_all_turn_give_the_plain_median_to_the_bit() {
        let reading = |i: usize, s: f64| s * (1.0 + 0.003 * i as f64) + 1e-3 * (s * 7.0 + i as f64).sin();
        for wheels in [2, 3, 4] {
            let mut w = WheelTravel::default();
            for k in 0..=5000 {
                let row: Vec<f64> = (0..wheels).map(|i| reading(i, k as f64 / 50.0)).collect();
                assert_eq!(w.distance_m(&row).to_bits(), median_distance(&row).to_bits());
            }
            assert_eq!(w.stalls(), 0);
        }
    }

    #[test]
    fn a_wheel_that_stops_turning_is_left_out_and_the_distance_goes_on_unbroken() {
        // Two wheels; d2 jams at 40 m and turns again from 70 m.
        let (out, w) = run(2, |i, s| match i {
            0 => s,
            _ if s < 40.0 => s,
            _ if s < 70.0 => 40.0,
            _ => s - 30.0,
        });
        assert_eq!(w.stalls(), 1);
        // Before the jam the distance is the travel; up to two windows of d1's travel
        // (the median of a turning and a stalled wheel is half the turning one's) at half
        // speed after it; then the full speed again, so the distance is never more than a
        // window short, and never jumps.
        for pair in out.windows(2) {
            let (a, b) = (pair[0].1, pair[1].1);
            assert!(
                b - a > 0.0099 && b - a < 0.0201,
                "step {} at s = {}",
                b - a,
                pair[1].0
            );
        }
        for (s, m) in &out {
            assert!(
                (s - m) >= -1e-9 && s - m <= STALL_WINDOW_M + 0.02,
                "{m} at s = {s}"
            );
        }
        // 100 m of travel, within a window; the median of both would give 85 m.
        let (s, m) = *out.last().unwrap();
        assert!((s - m) < STALL_WINDOW_M + 0.02 && s == 100.0, "{m} at {s}");
    }

    #[test]
    fn a_wheel_that_jumps_leaves_the_others_in() {
        // d1 miscounts 5 m at 30 m. Of three wheels the median does not move and no wheel
        // is left out. Of two, the window with the jump cannot tell it from d2 stalling:
        // d2 is left out for that one window (counted), and the distance goes on as the
        // plain median does.
        for wheels in [2, 3] {
            let (out, w) = run(wheels, |i, s| if i == 0 && s >= 30.0 { s + 5.0 } else { s });
            assert_eq!(w.stalls(), u64::from(wheels == 2), "{wheels} wheels");
            let last: Vec<f64> = (0..wheels).map(|i| if i == 0 { 105.0 } else { 100.0 }).collect();
            assert!((out.last().unwrap().1 - median_distance(&last)).abs() < 1e-9);
        }
    }

    #[test]
    fn a_slipping_wheel_that_still_turns_stays_in() {
        // 10 % short: slip, not a stall.
        let (out, w) = run(2, |i, s| if i == 0 { s } else { 0.9 * s });
        assert_eq!(w.stalls(), 0);
        assert_eq!(out.last().unwrap().1, median_distance(&[100.0, 90.0]));
    }

    #[test]
    fn at_rest_no_wheel_is_judged() {
        let mut w = WheelTravel::default();
        for k in 0..10_000 {
            let jitter = 1e-3 * ((k % 7) as f64 - 3.0);
            assert_eq!(w.distance_m(&[jitter, 0.0]), median_distance(&[jitter, 0.0]));
        }
        assert_eq!(w.stalls(), 0);
    }
}
