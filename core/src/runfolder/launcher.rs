//! run.toml's `[start] static_s` checked against the odometer.
//!
//! The static period is where the mechanization levels and the filter holds the velocity
//! at zero; a recorder's figure can be rounded up or plain wrong. Levelling over a moving
//! PIG and zero-velocity updates at 1 m/s made the filter diverge (a 2 s launcher declared
//! as 10 s: a 1.7 km/s velocity correction 20 s later), so the wheels have the last word:
//! [`RunFolder::early_launch`] finds when they turned within the declared period.

use super::{names, OdometerRecord, RunFolder, MAX_WHEELS};
use crate::InputError;

/// Least median wheel travel (m) that shows the PIG moving, whatever run.toml's odometer
/// noise: below a wheel's resolution a reading says nothing.
pub const LAUNCH_MIN_TRAVEL_M: f64 = 0.02;

/// The PIG left the launcher before run.toml's static period ended.
#[derive(Debug, Clone, PartialEq)]
pub struct EarlyLaunch {
    /// run.toml's `[start] static_s`.
    pub declared_static_s: f64,
    /// From the first IMU sample to the last odometer reading at rest (travel within half
    /// the threshold) before the wheels turned: the static period to use.
    pub static_s: f64,
    /// Odometer time when the median wheel had turned more than [`EarlyLaunch::threshold_m`].
    pub moving_t: f64,
    /// The median wheel's travel then (m).
    pub travel_m: f64,
    /// `odometer.csv` line of that reading.
    pub moving_line: u64,
    pub threshold_m: f64,
}

impl std::fmt::Display for EarlyLaunch {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "the wheels turned {:.3} m by t={} ({}:{}; {:.3} m shows motion), within run.toml's \
             [start] static_s = {} s: the launcher period is cut to {:.3} s",
            self.travel_m,
            self.moving_t,
            names::ODOMETER,
            self.moving_line,
            self.threshold_m,
            self.declared_static_s,
            self.static_s
        )
    }
}

impl EarlyLaunch {
    /// Wheel travel (m) that shows the PIG moving: five standard deviations of the
    /// difference of two readings (`noise_std_m` each, run.toml [odometer] noise_std), and
    /// at least [`LAUNCH_MIN_TRAVEL_M`].
    pub fn threshold_m(noise_std_m: f64) -> f64 {
        (5.0 * std::f64::consts::SQRT_2 * noise_std_m).max(LAUNCH_MIN_TRAVEL_M)
    }
}

impl RunFolder {
    /// When the odometer shows the PIG moving before `[start] static_s` has passed since
    /// the first IMU sample. `Ok(None)` when the wheels stand still all along. A file or a
    /// row that does not read ends the check (the ingest reports it, or recovers, when it
    /// gets there); so does the end of the period. Error: the wheels turn before any
    /// reading at rest follows the first IMU sample, so there is nothing to level on.
    pub fn early_launch(&self) -> Result<Option<EarlyLaunch>, InputError> {
        // What does not read is the ingest's to report (or to recover from) when it gets there.
        let Some(Ok(first_imu)) = self.imu().ok().and_then(|mut imu| imu.next()) else {
            return Ok(None);
        };
        let t_first = first_imu.t;
        let declared = self.config.start.static_s;
        let threshold_m = EarlyLaunch::threshold_m(self.config.odometer.noise_std);
        let Ok(mut odometer) = self.odometer() else {
            return Ok(None);
        };
        let mut travel_since_first = TravelSinceFirst::default();
        let mut last_still_t: Option<f64> = None;
        // The reading where the travel rose past the threshold and has stayed there since.
        let mut candidate: Option<Candidate> = None;
        while let Some(Ok(rec)) = odometer.next() {
            if rec.t > t_first + declared && candidate.is_none() {
                break;
            }
            let Some(travel) = travel_since_first.of(rec.distances()) else {
                continue;
            };
            let travel = travel.abs();
            if travel <= threshold_m {
                candidate = None;
                if travel <= 0.5 * threshold_m {
                    last_still_t = Some(rec.t);
                }
                continue;
            }
            let c = candidate.get_or_insert_with(|| Candidate {
                t: rec.t,
                line: odometer.path_and_line().1,
                travel_m: travel,
                readings: 0,
                last_still_t,
            });
            c.readings += 1;
            if !c.confirmed_by(rec.t, travel, threshold_m) {
                continue;
            }
            let static_s = c.last_still_t.map_or(0.0, |t| t - t_first);
            if static_s <= 0.0 {
                return Err(InputError::new(
                    odometer.path_and_line().0,
                    Some(c.line),
                    Some("d1"),
                    format!(
                        "the wheels turned {:.3} m by t={} ({threshold_m:.3} m shows motion) with no \
                         reading at rest after the first IMU sample (t={t_first}): run.toml's [start] \
                         static_s = {declared} s of launcher alignment did not happen",
                        c.travel_m, c.t
                    ),
                ));
            }
            return Ok(Some(EarlyLaunch {
                declared_static_s: declared,
                static_s,
                moving_t: c.t,
                travel_m: c.travel_m,
                moving_line: c.line,
                threshold_m,
            }));
        }
        Ok(None)
    }
}

/// Median wheel travel (m) past which the odometer's direction is settled.
pub const DIRECTION_CHECK_TRAVEL_M: f64 = 10.0;

/// Odometer time (s after the first reading) the direction check reads at most: a PIG
/// that has not gone 10 m either way in an hour (0.003 m/s) is at rest, and without the
/// bound a run at rest was read to its end by every stage process at start-up.
pub const DIRECTION_CHECK_HORIZON_S: f64 = 3600.0;

impl RunFolder {
    /// The wheels' direction, settled once one wheel has gone [`DIRECTION_CHECK_TRAVEL_M`]
    /// either way since the first reading (FORMATS.md's distances grow as the PIG
    /// travels). A wheel then half that far backwards while another is as far forwards
    /// has its encoder or sign reversed (a wheel cannot roll back under a PIG going on):
    /// it is read with its sign turned from then on ([`RunFolder::reversed_wheels`],
    /// returned; the caller logs it). Error when no wheel counts forwards: the median
    /// travel backwards (a reversed encoder or sign on every wheel made the filter refuse
    /// 336 odometer updates and put the track 1.2 km off, warnings only). A PIG pushed
    /// back by the flow for metres is not caught, nor is anything after
    /// [`DIRECTION_CHECK_HORIZON_S`]. Rows that do not read end the check, as in
    /// [`RunFolder::early_launch`].
    pub fn check_odometer_direction(&mut self) -> Result<Vec<usize>, InputError> {
        let Ok(mut odometer) = self.odometer() else {
            return Ok(Vec::new());
        };
        let mut first: Option<OdometerRecord> = None;
        while let Some(Ok(rec)) = odometer.next() {
            let d = rec.distances();
            if d.iter().any(|x| !x.is_finite()) {
                continue;
            }
            let first = first.get_or_insert(rec);
            if rec.t - first.t > DIRECTION_CHECK_HORIZON_S {
                return Ok(Vec::new());
            }
            let travel: Vec<f64> = d.iter().zip(first.distances()).map(|(x, x0)| x - x0).collect();
            if travel.iter().all(|x| x.abs() < DIRECTION_CHECK_TRAVEL_M) {
                continue;
            }
            let half = 0.5 * DIRECTION_CHECK_TRAVEL_M;
            let backwards: Vec<usize> = (0..travel.len()).filter(|&i| travel[i] <= -half).collect();
            if backwards.is_empty() {
                return Ok(Vec::new());
            }
            if travel.iter().any(|&x| x >= half) {
                self.reversed_wheels = backwards.clone();
                return Ok(backwards);
            }
            let median = median_travel(d, first.distances());
            let (path, line) = odometer.path_and_line();
            return Err(InputError::new(
                path,
                Some(line),
                Some("d1"),
                format!(
                    "the wheels count backwards: {median:.1} m since the first reading (t={}): the \
                     distances must grow as the PIG travels (a reversed encoder or sign?)",
                    rec.t
                ),
            ));
        }
        Ok(Vec::new())
    }
}

/// Readings past the threshold that confirm a launch: at least this many, over at least
/// [`LAUNCH_CONFIRM_S`], the travel grown by the threshold once more. Noise does not stay
/// past a threshold that long, nor grow (a run.toml that understates the odometer noise
/// five times put 16 % of the readings past it, and a launch 0.14 s into a 30 s launcher);
/// a PIG that moves does both.
const LAUNCH_CONFIRM_READINGS: u32 = 5;
/// See [`LAUNCH_CONFIRM_READINGS`].
pub const LAUNCH_CONFIRM_S: f64 = 1.0;

/// A reading past the threshold, and what followed it.
#[derive(Debug, Clone, Copy)]
struct Candidate {
    t: f64,
    line: u64,
    travel_m: f64,
    readings: u32,
    /// The last reading at rest before it.
    last_still_t: Option<f64>,
}

impl Candidate {
    fn confirmed_by(&self, t: f64, travel_m: f64, threshold_m: f64) -> bool {
        self.readings >= LAUNCH_CONFIRM_READINGS
            && t - self.t >= LAUNCH_CONFIRM_S
            && travel_m - self.travel_m >= threshold_m
    }
}

/// The median wheel's travel since the first finite reading (signed: a PIG can be pushed
/// back).
#[derive(Debug, Default)]
struct TravelSinceFirst {
    first: Option<([f64; MAX_WHEELS], usize)>,
}

impl TravelSinceFirst {
    /// `None` for a reading with a non-finite wheel (skipped).
    fn of(&mut self, d: &[f64]) -> Option<f64> {
        if d.iter().any(|x| !x.is_finite()) {
            return None;
        }
        let (f, n) = *self.first.get_or_insert_with(|| {
            let n = d.len().min(MAX_WHEELS);
            let mut f = [0.0; MAX_WHEELS];
            f[..n].copy_from_slice(&d[..n]);
            (f, n)
        });
        Some(median_travel(d, &f[..n]))
    }
}

/// Median over the wheels of the travel since `first` (signed: a PIG can be pushed back).
fn median_travel(d: &[f64], first: &[f64]) -> f64 {
    let n = d.len().min(first.len());
    let mut travel = [0.0; MAX_WHEELS];
    for i in 0..n {
        travel[i] = d[i] - first[i];
    }
    let t = &mut travel[..n];
    t.sort_by(f64::total_cmp);
    match n {
        0 => 0.0,
        _ if n % 2 == 1 => t[n / 2],
        _ => 0.5 * (t[n / 2 - 1] + t[n / 2]),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::path::Path;

    /// A run folder with the FORMATS.md run.toml (static_s 60 s, odometer noise 0.02 m:
    /// threshold 0.141 m), 1 s of IMU rows at rest and `odometer` as odometer.csv.
    fn folder(dir: &Path, odometer: &str) -> RunFolder {
        std::fs::write(dir.join(names::RUN_TOML), super::super::FORMATS_EXAMPLE).unwrap();
        std::fs::write(
            dir.join(names::IMU),
            "t,gx,gy,gz,ax,ay,az\n0,0,0,0,0,0,-9.8\n1,0,0,0,0,0,-9.8\n",
        )
        .unwrap();
        std::fs::write(dir.join(names::ODOMETER), odometer).unwrap();
        RunFolder::open(dir).unwrap()
    }

    /// 100 Hz rows over [0, 80 s]; wheel i reads `d(i, t)`.
    fn odometer(wheels: usize, d: impl Fn(usize, f64) -> f64) -> String {
        let header: Vec<String> = (1..=wheels).map(|i| format!("d{i}")).collect();
        let mut s = format!("t,{}\n", header.join(","));
        for k in 0..=8000 {
            let t = k as f64 / 100.0;
            let row: Vec<String> = (0..wheels).map(|i| d(i, t).to_string()).collect();
            s += &format!("{t},{}\n", row.join(","));
        }
        s
    }

    fn rolling_from(t0: f64) -> impl Fn(usize, f64) -> f64 {
        move |_, t| ((t * 100.0).round() / 100.0 - t0).max(0.0)
    }

    #[test]
    fn wheels_at_rest_for_the_whole_period_change_nothing() {
        let tmp = tempfile::tempdir().unwrap();
        let run = folder(tmp.path(), &odometer(2, rolling_from(60.0)));
        assert_eq!(run.early_launch().unwrap(), None);
    }

    #[test]
    fn the_period_ends_at_the_last_reading_at_rest_before_the_wheels_turned() {
        let tmp = tempfile::tempdir().unwrap();
        // 1 m/s from t = 20 s: 0.15 m at 20.15 s is the first reading past 0.141 m; 0.07 m
        // at 20.07 s the last within half of it.
        let run = folder(tmp.path(), &odometer(2, rolling_from(20.0)));
        let e = run.early_launch().unwrap().expect("an early launch");
        assert_eq!(e.declared_static_s, 60.0);
        assert!((e.static_s - 20.07).abs() < 1e-9, "{}", e.static_s);
        assert!((e.moving_t - 20.15).abs() < 1e-9, "{}", e.moving_t);
        assert!((e.travel_m - 0.15).abs() < 1e-9, "{}", e.travel_m);
        assert_eq!(e.moving_line, 2 + 2015, "header, then t = 0 on line 2");
        assert!((e.threshold_m - 0.1414).abs() < 1e-4);
    }

    #[test]
    fn noise_past_the_threshold_or_a_settling_pig_is_no_launch() {
        let tmp = tempfile::tempdir().unwrap();
        // Readings that jump ±0.2 m (a run.toml that understates the noise), and a PIG that
        // settles 0.5 m forward and stays: neither grows for a second.
        let run = folder(
            tmp.path(),
            &odometer(2, |_, t| {
                if ((t * 100.0) as u64).is_multiple_of(3) {
                    0.2
                } else {
                    -0.2
                }
            }),
        );
        assert_eq!(run.early_launch().unwrap(), None);
        let run = folder(tmp.path(), &odometer(2, |_, t| if t > 5.0 { 0.5 } else { 0.0 }));
        assert_eq!(run.early_launch().unwrap(), None);
    }

    #[test]
    fn a_launch_near_the_end_of_the_period_is_confirmed_past_it() {
        let tmp = tempfile::tempdir().unwrap();
        let run = folder(tmp.path(), &odometer(2, rolling_from(59.5)));
        let e = run.early_launch().unwrap().expect("an early launch");
        assert!((e.static_s - 59.57).abs() < 1e-9, "{}", e.static_s);
    }

    #[test]
    fn one_wheel_spinning_in_the_launcher_is_no_launch() {
        let tmp = tempfile::tempdir().unwrap();
        let run = folder(tmp.path(), &odometer(3, |i, t| if i == 0 { t } else { 0.0 }));
        assert_eq!(run.early_launch().unwrap(), None);
    }

    #[test]
    fn wheels_turning_from_the_first_reading_leave_nothing_to_level_on() {
        let tmp = tempfile::tempdir().unwrap();
        // 10 m/s from the first reading on: 0.1 m at the second, past half the threshold.
        let run = folder(tmp.path(), &odometer(1, |_, t| 10.0 * t));
        let e = run.early_launch().unwrap_err().to_string();
        let p = tmp.path().join(names::ODOMETER);
        assert_eq!(
            e,
            format!(
                "{}:4: field 'd1': the wheels turned 0.200 m by t=0.02 (0.141 m shows motion) with no \
                 reading at rest after the first IMU sample (t=0): run.toml's [start] static_s = 60 s \
                 of launcher alignment did not happen",
                p.display()
            )
        );
    }

    #[test]
    fn wheels_counting_backwards_are_an_error_and_forwards_or_pushed_back_are_not() {
        let tmp = tempfile::tempdir().unwrap();
        let mut run = folder(tmp.path(), &odometer(2, |_, t| -(t - 60.0).max(0.0)));
        let p = tmp.path().join(names::ODOMETER);
        assert_eq!(
            run.check_odometer_direction().unwrap_err().to_string(),
            format!(
                "{}:7002: field 'd1': the wheels count backwards: -10.0 m since the first reading \
                 (t=70): the distances must grow as the PIG travels (a reversed encoder or sign?)",
                p.display()
            )
        );
        let mut run = folder(tmp.path(), &odometer(2, rolling_from(60.0)));
        assert_eq!(run.check_odometer_direction().unwrap(), Vec::<usize>::new());
        // Pushed back 5 m by the flow, then on its way.
        let mut run = folder(
            tmp.path(),
            &odometer(2, |_, t| if t < 40.0 { -t / 8.0 } else { t - 45.0 }),
        );
        assert_eq!(run.check_odometer_direction().unwrap(), Vec::<usize>::new());
        // At rest for more than the horizon, then backwards: the check stopped reading.
        let rows = |horizon_s: f64| {
            let mut s = String::from("t,d1\n");
            for k in 0..=380 {
                let t = k as f64 * 10.0;
                s += &format!("{t},{}\n", -(t - horizon_s).max(0.0));
            }
            s
        };
        let mut run = folder(tmp.path(), &rows(DIRECTION_CHECK_HORIZON_S + 10.0));
        assert_eq!(run.check_odometer_direction().unwrap(), Vec::<usize>::new());
        let mut run = folder(tmp.path(), &rows(DIRECTION_CHECK_HORIZON_S - 20.0));
        assert!(run.check_odometer_direction().is_err());
    }

    #[test]
    fn a_wheel_counting_backwards_against_the_others_is_read_with_its_sign_turned() {
        let tmp = tempfile::tempdir().unwrap();
        // Wheel d2 of three reads minus the travel (a mirrored encoder), d3 is dead.
        let mut run = folder(
            tmp.path(),
            &odometer(3, |i, t| {
                let s = (t - 60.0).max(0.0);
                [s, -s, 0.0][i]
            }),
        );
        assert_eq!(run.check_odometer_direction().unwrap(), vec![1]);
        assert_eq!(run.reversed_wheels, vec![1]);
        let last = run.odometer().unwrap().last().unwrap().unwrap();
        assert_eq!(last.distances(), &[20.0, 20.0, 0.0]);
        // The launch is then seen from the median of the wheels as read.
        assert!(run.early_launch().unwrap().is_none());
        // Both wheels backwards: no wheel tells the sign, an error as above.
        let mut run = folder(tmp.path(), &odometer(2, |_, t| -(t - 60.0).max(0.0)));
        assert!(run.check_odometer_direction().is_err());
        assert!(run.reversed_wheels.is_empty());
    }

    #[test]
    fn the_threshold_is_five_sigma_of_a_reading_difference_with_a_floor() {
        assert!((EarlyLaunch::threshold_m(0.02) - 0.141_42).abs() < 1e-5);
        assert_eq!(EarlyLaunch::threshold_m(0.001), LAUNCH_MIN_TRAVEL_M);
    }
}
