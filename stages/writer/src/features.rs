//! Positioning of inspection findings.
//!
//! A finding carries its log distance: the reading of odometer wheel `d1` when the tool
//! recorded it, slip and all (FORMATS.md). So the log distance is first turned into the
//! time at which `d1` read that value (from `odometer.csv`), and the track is then
//! interpolated at that time. Going through time, not through an estimated distance,
//! keeps wheel slip from shifting the findings.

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
}

/// The track interpolated linearly at each time (`times` ascending). `None` outside it.
pub fn interpolate_track(track: &Path, times: &[f64]) -> Result<Vec<Option<TrajectoryRow>>, InputError> {
    let mut rows = CsvRowReader::open(track)?;
    rows.expect_header(TrajectoryRow::HEADER, 0)?;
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

/// Positions each finding on `track`. Findings the run never reached are reported and
/// left out; the count of those is returned with the rows.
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
    let mut out = Vec::with_capacity(idx.len());
    let mut missing = features.len() - idx.len();
    for (k, &i) in idx.iter().enumerate() {
        let Some(r) = rows[k] else {
            missing += 1;
            continue;
        };
        let f = &features[i];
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
            std_h: r.std_n.hypot(r.std_e),
        });
    }
    if missing > 0 {
        tracing::warn!(
            "{missing} findings lie beyond the run's odometer distance or track and were not positioned"
        );
    }
    out.sort_by(|a, b| a.distance.total_cmp(&b.distance));
    Ok((out, missing))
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
        let (out, missing) = position_features(&feats, &odo_p, &track_p).unwrap();
        assert_eq!(missing, 1);
        assert_eq!(out.len(), 2);
        assert_eq!(out[0].id, "F1");
        assert!((out[0].t - 2.5).abs() < 1e-12);
        assert!((out[0].lat - 45.000025).abs() < 1e-12);
        assert!((out[1].lat - 45.000075).abs() < 1e-12);
        assert!((out[0].std_h - 0.5).abs() < 1e-12);
        assert_eq!(out[1].clock, "3:00");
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
