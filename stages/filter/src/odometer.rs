//! The wheel distances an epoch's updates use, from the odometer samples around the
//! epoch time. One place for both drivers (offline and online), so they make the same
//! calls bit for bit.

use pignav_core::runfolder::{OdometerRecord, MAX_WHEELS};

/// Wheel distances at a time.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct WheelFix {
    /// When the distances hold (s): the epoch time, or an odometer sample's time.
    pub t_s: f64,
    pub d: [f64; MAX_WHEELS],
}

/// Linear interpolation of the cumulative distances of `a` and `b` (a.t <= t_s <= b.t).
pub fn interpolate(a: &OdometerRecord, b: &OdometerRecord, t_s: f64) -> [f64; MAX_WHEELS] {
    let f = if b.t > a.t { (t_s - a.t) / (b.t - a.t) } else { 1.0 };
    let mut d = [0.0; MAX_WHEELS];
    for (i, v) in d.iter_mut().enumerate().take(a.wheels) {
        *v = a.d[i] + f * (b.d[i] - a.d[i]);
    }
    d
}

/// The distances the odometer update of the epoch at `t_s` uses, between the samples
/// `a` and `b` that bracket it. A dense odometer (samples at most `epoch_s` apart) is
/// interpolated to the epoch time: its interpolation error a·T²/8 is below 0.4 mm at
/// 0.3 m/s² and T = 0.1 s, and the average of two samples is a little less noisy than one.
/// A sparser one gives its last real sample at or before `t_s`: a 1 Hz odometer
/// interpolated to 10 Hz epochs put ~4 cm of interpolation error into every interval end
/// (smoothed horizontal rms 2.3 m against 0.04 m on pipeline-short). `interpolated` is
/// [`interpolate`]`(a, b, t_s)`, which the caller has already computed.
pub fn wheel_fix(
    a: &OdometerRecord,
    b: &OdometerRecord,
    t_s: f64,
    epoch_s: f64,
    interpolated: [f64; MAX_WHEELS],
) -> WheelFix {
    if b.t - a.t <= epoch_s + GAP_SLACK_S {
        WheelFix { t_s, d: interpolated }
    } else if b.t <= t_s {
        WheelFix { t_s: b.t, d: b.d }
    } else {
        WheelFix { t_s: a.t, d: a.d }
    }
}

/// What an epoch at `t_s` knows of the wheels: the interpolated distances (for the
/// standstill test) when a sample follows within `epoch_s`, and the fix for the odometer
/// update.
pub type EpochWheels = (Option<[f64; MAX_WHEELS]>, WheelFix);

/// The epoch at `t_s` given `a`, the last sample at or before it, and `b`, the next one
/// (None: none follows). When the next sample is more than `epoch_s` away (a gap in the
/// odometer stream, a distance-triggered logger at a stall, or the stream has ended), the
/// epoch goes on with `a` alone and no standstill test: waiting for `b` could stall the
/// feedback loop for as long as the gap lasts. Both drivers decide this from the data
/// alone, so they agree whatever the message timing.
pub fn epoch_wheels(a: &OdometerRecord, b: Option<&OdometerRecord>, t_s: f64, epoch_s: f64) -> EpochWheels {
    match b {
        Some(b) if b.t - t_s <= epoch_s + GAP_SLACK_S => {
            let d = interpolate(a, b, t_s);
            (Some(d), wheel_fix(a, b, t_s, epoch_s, d))
        }
        _ => (None, WheelFix { t_s: a.t, d: a.d }),
    }
}

/// The wheel distances at `t_s` for the standstill test's look-ahead, from samples in time
/// order that hold every sample up to the first after `t_s`: a sample at `t_s`, or the
/// interpolation between the two that bracket it when they are at most `epoch_s` apart.
/// `None` across a gap or after the stream's last sample: the test then cannot see ahead.
pub fn distances_ahead<'a>(
    samples: impl IntoIterator<Item = &'a OdometerRecord>,
    t_s: f64,
    epoch_s: f64,
) -> Option<[f64; MAX_WHEELS]> {
    let mut before: Option<&OdometerRecord> = None;
    for s in samples {
        if s.t == t_s {
            // Whatever follows: the online driver may not have it yet.
            return Some(s.d);
        }
        if s.t > t_s {
            let a = before?;
            return (s.t - a.t <= epoch_s + GAP_SLACK_S).then(|| interpolate(a, s, t_s));
        }
        before = Some(s);
    }
    None
}

/// A standstill at an epoch: every wheel moved less than `threshold_m` from the epoch
/// before (`before`) to this one (`now`) and on to the look-ahead (`ahead`). A PIG that
/// starts to creep within the look-ahead is moving: at 2 mm/s the wheels move under a
/// 0.2 mm threshold per epoch, and zero-velocity updates there held the INS back by
/// 0.3 mm/s, which the filter then took for a wheel scale error of 1e-4 (docs/ACCURACY.md,
/// session 16). Both drivers decide here, so they agree.
pub fn stood_still(
    before: Option<[f64; MAX_WHEELS]>,
    now: Option<[f64; MAX_WHEELS]>,
    ahead: Option<[f64; MAX_WHEELS]>,
    wheels: usize,
    threshold_m: f64,
) -> bool {
    let (Some(b), Some(n), Some(a)) = (before, now, ahead) else {
        return false;
    };
    (0..wheels).all(|i| (n[i] - b[i]).abs() < threshold_m && (a[i] - b[i]).abs() < threshold_m)
}

/// Rounding slack of the spacing tests. The online driver proves a gap only when it knows
/// there is no sample before `t_s + epoch_s + GAP_SLACK_S`.
pub const GAP_SLACK_S: f64 = 1e-9;

#[cfg(test)]
mod tests {
    use super::*;

    fn rec(t: f64, d1: f64) -> OdometerRecord {
        let mut d = [0.0; MAX_WHEELS];
        d[0] = d1;
        d[1] = 2.0 * d1;
        OdometerRecord { t, wheels: 2, d }
    }

    #[test]
    fn a_gap_in_the_stream_goes_on_with_the_last_sample_and_no_standstill_test() {
        let (a, b) = (rec(10.0, 5.0), rec(40.0, 5.04));
        assert_eq!(
            epoch_wheels(&a, Some(&b), 10.05, 0.1),
            (None, WheelFix { t_s: 10.0, d: a.d })
        );
        assert_eq!(
            epoch_wheels(&a, None, 10.05, 0.1),
            (None, WheelFix { t_s: 10.0, d: a.d })
        );
        // Within an epoch of the next sample the epoch interpolates as usual.
        let (d, fix) = epoch_wheels(&a, Some(&b), 39.95, 0.1);
        assert!(d.is_some_and(|d| (d[0] - 5.03993).abs() < 1e-5));
        assert_eq!(fix, WheelFix { t_s: 10.0, d: a.d });
    }

    #[test]
    fn the_look_ahead_interpolates_a_dense_stream_and_sees_nothing_across_a_gap() {
        let s = [rec(10.0, 5.0), rec(10.02, 5.02), rec(10.5, 5.5)];
        let d = distances_ahead(&s, 10.01, 0.1).unwrap();
        assert!((d[0] - 5.01).abs() < 1e-12 && (d[1] - 10.02).abs() < 1e-12);
        assert_eq!(
            distances_ahead(&s, 10.02, 0.1),
            Some(s[1].d),
            "a sample at the time"
        );
        assert_eq!(distances_ahead(&s, 10.3, 0.1), None, "0.48 s between samples");
        assert_eq!(distances_ahead(&s, 10.6, 0.1), None, "after the last sample");
        assert_eq!(distances_ahead(&s, 9.9, 0.1), None, "before the first");
    }

    #[test]
    fn a_wheel_that_starts_to_turn_within_the_look_ahead_is_no_standstill() {
        let d = |x: f64| {
            let mut d = [0.0; MAX_WHEELS];
            d[0] = x;
            d[1] = x;
            d
        };
        let thr = 0.0002;
        // Still over the epoch and the look-ahead.
        assert!(stood_still(
            Some(d(1.0)),
            Some(d(1.0001)),
            Some(d(1.00015)),
            2,
            thr
        ));
        // Still over the epoch, 0.25 mm by the end of the look-ahead: creeping.
        assert!(!stood_still(
            Some(d(1.0)),
            Some(d(1.0001)),
            Some(d(1.00025)),
            2,
            thr
        ));
        // Nothing to look ahead to: no standstill is claimed.
        assert!(!stood_still(Some(d(1.0)), Some(d(1.0)), None, 2, thr));
        assert!(!stood_still(None, Some(d(1.0)), Some(d(1.0)), 2, thr));
        // One wheel of two turning is enough.
        let mut a = d(1.0);
        a[1] = 1.001;
        assert!(!stood_still(Some(d(1.0)), Some(d(1.0)), Some(a), 2, thr));
    }

    #[test]
    fn a_dense_odometer_is_interpolated_to_the_epoch_time() {
        let (a, b) = (rec(10.0, 5.0), rec(10.01, 5.01));
        let f = wheel_fix(&a, &b, 10.0025, 0.1, interpolate(&a, &b, 10.0025));
        assert_eq!(f.t_s, 10.0025);
        assert!((f.d[0] - 5.0025).abs() < 1e-12 && (f.d[1] - 10.005).abs() < 1e-12);
        assert_eq!(f.d[2], 0.0, "only the record's wheels");
    }

    #[test]
    fn a_sparse_odometer_gives_its_last_sample_at_or_before_the_epoch() {
        let (a, b) = (rec(10.0, 5.0), rec(11.0, 6.0));
        let at = |t: f64| wheel_fix(&a, &b, t, 0.1, interpolate(&a, &b, t));
        assert_eq!(at(10.7), WheelFix { t_s: 10.0, d: a.d });
        assert_eq!(at(11.0), WheelFix { t_s: 11.0, d: b.d });
    }
}
