//! Positioning of inspection findings.
//!
//! A finding carries its log distance: the reading of odometer wheel `d1` when the tool
//! recorded it, slip and all (FORMATS.md). So the log distance is first turned into the
//! time at which `d1` read that value (from `odometer.csv`), and the track is then
//! interpolated at that time. Going through time, not through an estimated distance,
//! keeps wheel slip from shifting the findings.

use pignav_core::earth::LocalGrid;
use pignav_core::runfolder::{
    CsvRecord, CsvRowReader, FeatureOut, FeatureRecord, OdometerReader, TrajectoryRow,
};
use pignav_core::InputError;
use std::path::Path;

/// Maps log distances (wheel d1) to acquisition times.
#[derive(Debug)]
pub struct LogDistanceClock;

impl LogDistanceClock {
    /// Times at which wheel d1 first reached each distance (`distances` in any order;
    /// the result is in the same order). `None` where the run never reached it.
    pub fn times(odometer: &Path, distances: &[f64]) -> Result<Vec<Option<f64>>, InputError> {
        let mut order: Vec<usize> = (0..distances.len()).collect();
        order.sort_by(|&a, &b| distances[a].total_cmp(&distances[b]));
        let mut out = vec![None; distances.len()];
        let mut next = 0;
        let mut prev: Option<(f64, f64)> = None;
        for rec in OdometerReader::open(odometer)? {
            let rec = rec?;
            let d = rec.d[0];
            while next < order.len() && distances[order[next]] <= d {
                let target = distances[order[next]];
                out[order[next]] = Some(match prev {
                    // Linear interpolation between the two readings that bracket it.
                    Some((t0, d0)) if d > d0 && target > d0 => t0 + (rec.t - t0) * (target - d0) / (d - d0),
                    _ => rec.t,
                });
                next += 1;
            }
            // A wheel that rolls back must not move the bracket backwards; a stalled one
            // moves it forward in time (the reading was reached again later).
            if prev.is_none_or(|(_, d0)| d >= d0) {
                prev = Some((rec.t, d));
            }
        }
        Ok(out)
    }

    /// Wheel d1's reading interpolated at each of `times` (ascending); the first or last
    /// reading outside the odometer's span.
    pub fn distances_at<const N: usize>(odometer: &Path, times: [f64; N]) -> Result<[f64; N], InputError> {
        let mut out = [f64::NAN; N];
        let mut next = 0;
        let mut prev: Option<(f64, f64)> = None;
        for rec in OdometerReader::open(odometer)? {
            let rec = rec?;
            let d = rec.d[0];
            while next < N && times[next] <= rec.t {
                out[next] = match prev {
                    // Linear interpolation between the two readings that bracket it.
                    Some((t0, d0)) => d0 + (d - d0) * (times[next] - t0) / (rec.t - t0),
                    None => d,
                };
                next += 1;
            }
            prev = Some((rec.t, d));
        }
        for o in &mut out[next..] {
            *o = prev.map_or(0.0, |(_, d)| d);
        }
        Ok(out)
    }
}

/// The track interpolated linearly at each time (`times` ascending). `None` outside it.
pub fn interpolate_track(track: &Path, times: &[f64]) -> Result<Vec<Option<TrajectoryRow>>, InputError> {
    let mut rows = CsvRowReader::open(track)?;
    rows.map_columns(TrajectoryRow::HEADER, 0)?;
    let mut out = vec![None; times.len()];
    let mut next = 0;
    let mut prev: Option<TrajectoryRow> = None;
    while let Some(row) = rows.next_row() {
        let cur = TrajectoryRow::parse(&row?)?;
        while next < times.len() && times[next] <= cur.t {
            let t = times[next];
            out[next] = match prev {
                Some(p) if t >= p.t => Some(lerp_row(&p, &cur, t)),
                _ if t == cur.t => Some(cur),
                _ => None,
            };
            next += 1;
        }
        prev = Some(cur);
    }
    Ok(out)
}

pub(crate) fn lerp_row(a: &TrajectoryRow, b: &TrajectoryRow, t: f64) -> TrajectoryRow {
    let w = if b.t > a.t { (t - a.t) / (b.t - a.t) } else { 0.0 };
    let l = |x: f64, y: f64| x + (y - x) * w;
    // Heading interpolates across north through the short way round.
    let dh = (b.heading - a.heading + 540.0).rem_euclid(360.0) - 180.0;
    TrajectoryRow {
        t,
        distance: l(a.distance, b.distance),
        lat: l(a.lat, b.lat),
        lon: l(a.lon, b.lon),
        h: l(a.h, b.h),
        vn: l(a.vn, b.vn),
        ve: l(a.ve, b.ve),
        vd: l(a.vd, b.vd),
        roll: l(a.roll, b.roll),
        pitch: l(a.pitch, b.pitch),
        heading: pignav_core::attitude::wrap_deg_360(a.heading + dh * w),
        std_n: l(a.std_n, b.std_n),
        std_e: l(a.std_e, b.std_e),
        std_d: l(a.std_d, b.std_d),
    }
}

/// Positions each finding on `track`. A finding whose log distance lies outside the
/// stretch the track covers (recorded in the launcher trap before the first epoch, or
/// after the track ends, e.g. an IMU that stopped before the odometer) is still written:
/// extrapolated from the track's nearer end along that end's heading and pitch by the
/// log distance it lies beyond, with that distance added to its σ as a 1-sigma term
/// (the pipe beyond is unsurveyed and may turn). The count of those is returned with the
/// rows, and each is logged.
pub fn position_features(
    features: &[FeatureRecord],
    odometer: &Path,
    track: &Path,
) -> Result<(Vec<FeatureOut>, usize), InputError> {
    let distances: Vec<f64> = features.iter().map(|f| f.distance).collect();
    let times = LogDistanceClock::times(odometer, &distances)?;
    let mut idx: Vec<usize> = (0..features.len()).filter(|&i| times[i].is_some()).collect();
    idx.sort_by(|&a, &b| times[a].unwrap_or(0.0).total_cmp(&times[b].unwrap_or(0.0)));
    let sorted_times: Vec<f64> = idx.iter().map(|&i| times[i].unwrap_or(0.0)).collect();
    let rows = interpolate_track(track, &sorted_times)?;
    let mut placed: Vec<Option<TrajectoryRow>> = vec![None; features.len()];
    for (k, &i) in idx.iter().enumerate() {
        placed[i] = rows[k];
    }
    let mut out = Vec::with_capacity(features.len());
    let mut outside = Vec::new();
    // Read the track and the odometer again only when a finding needs the ends.
    let ends = match placed.iter().any(Option::is_none) {
        true => TrackEnds::read(odometer, track)?,
        false => None,
    };
    for (f, row) in features.iter().zip(placed) {
        let (r, beyond_m) = match (row, &ends) {
            (Some(r), _) => (r, 0.0),
            (None, Some(e)) => {
                let r = e.extrapolate(f.distance);
                outside.push(f.id.as_str());
                (r, e.beyond_m(f.distance))
            }
            // No track at all: nothing to position against (the writer has no rows).
            (None, None) => continue,
        };
        out.push(FeatureOut {
            distance: f.distance,
            id: f.id.clone(),
            kind: f.kind.clone(),
            clock: f.clock.clone(),
            t: r.t,
            lat: r.lat,
            lon: r.lon,
            h: r.h,
            // Horizontal 1-sigma as the root of the summed north and east variances (DRMS).
            std_h: r.std_n.hypot(r.std_e).hypot(beyond_m),
        });
    }
    if !outside.is_empty() {
        let shown: Vec<&str> = outside.iter().take(8).copied().collect();
        tracing::warn!(
            "{} findings lie outside the distance the track covers and were extrapolated from its end (σ includes the distance beyond): {}{}",
            outside.len(),
            shown.join(", "),
            if outside.len() > shown.len() { ", …" } else { "" }
        );
    }
    out.sort_by(|a, b| a.distance.total_cmp(&b.distance));
    Ok((out, outside.len()))
}

/// The first and last rows of a track with wheel d1's log distance at their times.
#[derive(Debug)]
struct TrackEnds {
    first: TrajectoryRow,
    last: TrajectoryRow,
    first_log_m: f64,
    last_log_m: f64,
}

impl TrackEnds {
    fn read(odometer: &Path, track: &Path) -> Result<Option<Self>, InputError> {
        let mut rows = CsvRowReader::open(track)?;
        rows.map_columns(TrajectoryRow::HEADER, 0)?;
        let (mut first, mut last) = (None, None);
        while let Some(row) = rows.next_row() {
            let r = TrajectoryRow::parse(&row?)?;
            first.get_or_insert(r);
            last = Some(r);
        }
        let (Some(first), Some(last)) = (first, last) else {
            return Ok(None);
        };
        let [first_log_m, last_log_m] = LogDistanceClock::distances_at(odometer, [first.t, last.t])?;
        Ok(Some(Self {
            first,
            last,
            first_log_m,
            last_log_m,
        }))
    }

    /// Log distance (m) from the nearer end of the track to `log_m` (0 inside it).
    fn beyond_m(&self, log_m: f64) -> f64 {
        (log_m - self.last_log_m).max(self.first_log_m - log_m).max(0.0)
    }

    /// The point `log_m` along the straight continuation of the nearer end.
    fn extrapolate(&self, log_m: f64) -> TrajectoryRow {
        let (end, s) = if log_m >= self.last_log_m {
            (self.last, log_m - self.last_log_m)
        } else {
            (self.first, (log_m - self.first_log_m).min(0.0))
        };
        let (sp, cp) = end.pitch.to_radians().sin_cos();
        let (sh, ch) = end.heading.to_radians().sin_cos();
        // Along the pipe axis (FRD x) resolved in NED at the end's attitude.
        let ned = nalgebra::Vector3::new(cp * ch, cp * sh, -sp) * s;
        let grid = LocalGrid::new(end.lat.to_radians(), end.lon.to_radians(), end.h);
        let (lat, lon, h) = grid.to_geodetic(&ned);
        TrajectoryRow {
            distance: end.distance + s,
            lat: lat.to_degrees(),
            lon: lon.to_degrees(),
            h,
            ..end
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use pignav_core::runfolder::{write_csv, write_odometer, OdometerRecord, MAX_WHEELS};

    fn odo(t: f64, d1: f64) -> OdometerRecord {
        let mut d = [0.0; MAX_WHEELS];
        d[0] = d1;
        d[1] = d1 * 1.01;
        OdometerRecord { t, wheels: 2, d }
    }

    #[test]
    fn log_distance_maps_to_time_by_interpolation() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("odometer.csv");
        let rows = vec![odo(0.0, 0.0), odo(1.0, 2.0), odo(2.0, 2.0), odo(3.0, 5.0)];
        write_odometer(&p, 2, &rows).unwrap();
        let t = LogDistanceClock::times(&p, &[3.5, 1.0, 2.0, 9.0]).unwrap();
        assert_eq!(t, vec![Some(2.5), Some(0.5), Some(1.0), None]);
    }

    #[test]
    fn findings_are_placed_on_the_track_at_their_time() {
        let dir = tempfile::tempdir().unwrap();
        let odo_p = dir.path().join("odometer.csv");
        write_odometer(&odo_p, 2, &[odo(0.0, 0.0), odo(10.0, 10.0)]).unwrap();
        let track_p = dir.path().join("smoothed.csv");
        let r0 = TrajectoryRow {
            t: 0.0,
            lat: 45.0,
            lon: -75.0,
            heading: 350.0,
            std_n: 0.3,
            std_e: 0.4,
            ..Default::default()
        };
        let r1 = TrajectoryRow {
            t: 10.0,
            lat: 45.0001,
            lon: -75.0,
            heading: 10.0,
            std_n: 0.3,
            std_e: 0.4,
            ..Default::default()
        };
        write_csv(&track_p, &[r0, r1]).unwrap();
        let feats = vec![
            FeatureRecord {
                distance: 7.5,
                id: "F2".into(),
                kind: "dent".into(),
                clock: "3:00".into(),
            },
            FeatureRecord {
                distance: 2.5,
                id: "F1".into(),
                kind: "weld".into(),
                clock: String::new(),
            },
            FeatureRecord {
                distance: 50.0,
                id: "F3".into(),
                kind: "valve".into(),
                clock: String::new(),
            },
        ];
        let (out, extrapolated) = position_features(&feats, &odo_p, &track_p).unwrap();
        assert_eq!(extrapolated, 1);
        assert_eq!(out.len(), 3);
        assert_eq!(out[0].id, "F1");
        assert!((out[0].t - 2.5).abs() < 1e-12);
        assert!((out[0].lat - 45.000025).abs() < 1e-12);
        assert!((out[1].lat - 45.000075).abs() < 1e-12);
        assert!((out[0].std_h - 0.5).abs() < 1e-12);
        assert_eq!(out[1].clock, "3:00");
        // F3 lies 40 m of log distance past the track's end (d1 = 10 m at t = 10 s):
        // along the last heading (10°), level, with the 40 m in its σ.
        let f3 = &out[2];
        assert_eq!((f3.id.as_str(), f3.t), ("F3", 10.0));
        let grid = LocalGrid::new(45.0001f64.to_radians(), (-75.0f64).to_radians(), 0.0);
        let ned = grid.to_ned(f3.lat.to_radians(), f3.lon.to_radians(), f3.h);
        let (s, c) = 10f64.to_radians().sin_cos();
        assert!(
            (ned - nalgebra::Vector3::new(40.0 * c, 40.0 * s, 0.0)).norm() < 1e-6,
            "{ned}"
        );
        assert!((f3.std_h - 0.5f64.hypot(40.0)).abs() < 1e-12);
    }

    #[test]
    fn a_finding_logged_in_the_launcher_trap_goes_back_along_the_launch_heading() {
        let dir = tempfile::tempdir().unwrap();
        let odo_p = dir.path().join("odometer.csv");
        write_odometer(&odo_p, 2, &[odo(0.0, 0.0), odo(10.0, 10.0)]).unwrap();
        let track_p = dir.path().join("smoothed.csv");
        let row = |t: f64, lat: f64| TrajectoryRow {
            t,
            lat,
            lon: -75.0,
            heading: 90.0,
            pitch: 30.0,
            std_n: 0.1,
            ..Default::default()
        };
        // The track starts at t = 2 s, where d1 read 2 m.
        write_csv(&track_p, &[row(2.0, 45.0), row(10.0, 45.0)]).unwrap();
        let trap = FeatureRecord {
            distance: -1.0,
            id: "T".into(),
            kind: "weld".into(),
            clock: String::new(),
        };
        let (out, extrapolated) = position_features(&[trap], &odo_p, &track_p).unwrap();
        assert_eq!(extrapolated, 1);
        let grid = LocalGrid::new(45f64.to_radians(), (-75.0f64).to_radians(), 0.0);
        let ned = grid.to_ned(out[0].lat.to_radians(), out[0].lon.to_radians(), out[0].h);
        // 3 m back along east, climbing 30°: west by 3·cos 30°, down by 3·sin 30°.
        let want = nalgebra::Vector3::new(0.0, -3.0 * 30f64.to_radians().cos(), 1.5);
        assert!((ned - want).norm() < 1e-6, "{ned}");
        assert!((out[0].std_h - 0.1f64.hypot(3.0)).abs() < 1e-12);
    }

    #[test]
    fn heading_interpolates_across_north() {
        let a = TrajectoryRow {
            t: 0.0,
            heading: 350.0,
            ..Default::default()
        };
        let b = TrajectoryRow {
            t: 1.0,
            heading: 10.0,
            ..Default::default()
        };
        assert!((lerp_row(&a, &b, 0.75).heading - 5.0).abs() < 1e-12);
    }
}
