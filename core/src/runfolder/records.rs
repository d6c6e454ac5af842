//! Record types of the small CSV files of the contract (FORMATS.md), inputs and outputs.
//! Field names follow the file headers; units are those of FORMATS.md (degrees for
//! angles and geodetic coordinates, metres, seconds).

use super::csvio::{push_f64s, push_text, CsvRecord, Row};
use crate::InputError;

fn check_lat_lon(row: &Row<'_>, lat_col: usize, lat: f64, lon: f64) -> Result<(), InputError> {
    if !(-90.0..=90.0).contains(&lat) {
        return Err(row.error(lat_col, format!("latitude {lat} outside [-90, 90]")));
    }
    if !(-180.0..=180.0).contains(&lon) {
        return Err(row.error(lat_col + 1, format!("longitude {lon} outside [-180, 180]")));
    }
    Ok(())
}

/// `agm.csv`: the PIG passed above-ground marker `id` at time `t`.
#[derive(Debug, Clone, PartialEq)]
pub struct AgmRecord {
    pub t: f64,
    pub id: String,
    pub lat: f64,
    pub lon: f64,
    pub h: f64,
}

impl CsvRecord for AgmRecord {
    const HEADER: &'static [&'static str] = &["t", "id", "lat", "lon", "h"];
    const LEGACY_TEXT: bool = true;
    fn parse(row: &Row<'_>) -> Result<Self, InputError> {
        let r = Self {
            t: row.f64(0)?,
            id: row.text(1)?,
            lat: row.f64(2)?,
            lon: row.f64(3)?,
            h: row.f64(4)?,
        };
        check_lat_lon(row, 2, r.lat, r.lon)?;
        Ok(r)
    }
    fn write_fields(&self, out: &mut String) {
        push_f64s(out, &[self.t]);
        push_text(out, &self.id);
        push_f64s(out, &[self.lat, self.lon, self.h]);
    }
    fn order_key(&self) -> Option<(f64, usize)> {
        Some((self.t, 0))
    }
}

/// `landmarks.csv`: surveyed check points passed at `t` (scoring only). Same layout as AGMs.
#[derive(Debug, Clone, PartialEq)]
pub struct Landmark {
    pub t: f64,
    pub id: String,
    pub lat: f64,
    pub lon: f64,
    pub h: f64,
}

impl CsvRecord for Landmark {
    const HEADER: &'static [&'static str] = AgmRecord::HEADER;
    const LEGACY_TEXT: bool = true;
    fn parse(row: &Row<'_>) -> Result<Self, InputError> {
        let a = AgmRecord::parse(row)?;
        Ok(Self {
            t: a.t,
            id: a.id,
            lat: a.lat,
            lon: a.lon,
            h: a.h,
        })
    }
    fn write_fields(&self, out: &mut String) {
        push_f64s(out, &[self.t]);
        push_text(out, &self.id);
        push_f64s(out, &[self.lat, self.lon, self.h]);
    }
    fn order_key(&self) -> Option<(f64, usize)> {
        Some((self.t, 0))
    }
}

/// `features.csv` (input): a finding at log distance (odometer wheel `d1`).
#[derive(Debug, Clone, PartialEq)]
pub struct FeatureRecord {
    pub distance: f64,
    pub id: String,
    pub kind: String,
    /// o'clock position, free text; empty when the file has no `clock` column.
    pub clock: String,
}

impl CsvRecord for FeatureRecord {
    const HEADER: &'static [&'static str] = &["distance", "id", "kind", "clock"];
    const LEGACY_TEXT: bool = true;
    const OPTIONAL_TRAILING: usize = 1;
    fn parse(row: &Row<'_>) -> Result<Self, InputError> {
        Ok(Self {
            distance: row.f64(0)?,
            id: row.text(1)?,
            kind: row.text(2)?,
            clock: if row.has(3) {
                row.text_or_empty(3)
            } else {
                String::new()
            },
        })
    }
    fn write_fields(&self, out: &mut String) {
        push_f64s(out, &[self.distance]);
        push_text(out, &self.id);
        push_text(out, &self.kind);
        push_text(out, &self.clock);
    }
}

/// `truth.csv`: reference trajectory. Angles in degrees.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TruthRow {
    pub t: f64,
    pub lat: f64,
    pub lon: f64,
    pub h: f64,
    pub vn: f64,
    pub ve: f64,
    pub vd: f64,
    pub roll: f64,
    pub pitch: f64,
    pub heading: f64,
}

impl CsvRecord for TruthRow {
    const HEADER: &'static [&'static str] = &[
        "t", "lat", "lon", "h", "vn", "ve", "vd", "roll", "pitch", "heading",
    ];
    fn parse(row: &Row<'_>) -> Result<Self, InputError> {
        let mut v = [0.0; 10];
        for (i, x) in v.iter_mut().enumerate() {
            *x = row.f64(i)?;
        }
        check_lat_lon(row, 1, v[1], v[2])?;
        Ok(Self {
            t: v[0],
            lat: v[1],
            lon: v[2],
            h: v[3],
            vn: v[4],
            ve: v[5],
            vd: v[6],
            roll: v[7],
            pitch: v[8],
            heading: v[9],
        })
    }
    fn write_fields(&self, out: &mut String) {
        push_f64s(
            out,
            &[
                self.t,
                self.lat,
                self.lon,
                self.h,
                self.vn,
                self.ve,
                self.vd,
                self.roll,
                self.pitch,
                self.heading,
            ],
        );
    }
    fn order_key(&self) -> Option<(f64, usize)> {
        Some((self.t, 0))
    }
}

/// `junctions_truth.csv`: every true bend, weld or bump with its span (scoring only).
#[derive(Debug, Clone, PartialEq)]
pub struct JunctionTruth {
    pub t_start: f64,
    pub t_end: f64,
    pub distance_start: f64,
    pub distance_end: f64,
    /// `bend`, `weld` or `bump`.
    pub kind: String,
    /// degrees
    pub heading_change: f64,
    /// degrees
    pub pitch_change: f64,
}

impl CsvRecord for JunctionTruth {
    const HEADER: &'static [&'static str] = &[
        "t_start",
        "t_end",
        "distance_start",
        "distance_end",
        "kind",
        "heading_change",
        "pitch_change",
    ];
    fn parse(row: &Row<'_>) -> Result<Self, InputError> {
        let r = Self {
            t_start: row.f64(0)?,
            t_end: row.f64(1)?,
            distance_start: row.f64(2)?,
            distance_end: row.f64(3)?,
            kind: row.text(4)?,
            heading_change: row.f64(5)?,
            pitch_change: row.f64(6)?,
        };
        if r.t_end < r.t_start {
            return Err(row.error(1, format!("t_end {} before t_start {}", r.t_end, r.t_start)));
        }
        Ok(r)
    }
    fn write_fields(&self, out: &mut String) {
        push_f64s(
            out,
            &[self.t_start, self.t_end, self.distance_start, self.distance_end],
        );
        push_text(out, &self.kind);
        push_f64s(out, &[self.heading_change, self.pitch_change]);
    }
    fn order_key(&self) -> Option<(f64, usize)> {
        Some((self.t_start, 0))
    }
}

/// `features_truth.csv`: true position of each finding (scoring only).
#[derive(Debug, Clone, PartialEq)]
pub struct FeatureTruth {
    pub id: String,
    pub kind: String,
    pub clock: String,
    /// log distance (wheel d1, with slip) at which the tool recorded it
    pub distance: f64,
    /// true path length
    pub s_true: f64,
    pub t: f64,
    pub lat: f64,
    pub lon: f64,
    pub h: f64,
}

impl CsvRecord for FeatureTruth {
    const HEADER: &'static [&'static str] = &[
        "id", "kind", "clock", "distance", "s_true", "t", "lat", "lon", "h",
    ];
    const LEGACY_TEXT: bool = true;
    fn parse(row: &Row<'_>) -> Result<Self, InputError> {
        let r = Self {
            id: row.text(0)?,
            kind: row.text(1)?,
            clock: row.text_or_empty(2),
            distance: row.f64(3)?,
            s_true: row.f64(4)?,
            t: row.f64(5)?,
            lat: row.f64(6)?,
            lon: row.f64(7)?,
            h: row.f64(8)?,
        };
        check_lat_lon(row, 6, r.lat, r.lon)?;
        Ok(r)
    }
    fn write_fields(&self, out: &mut String) {
        push_text(out, &self.id);
        push_text(out, &self.kind);
        push_text(out, &self.clock);
        push_f64s(
            out,
            &[self.distance, self.s_true, self.t, self.lat, self.lon, self.h],
        );
    }
}

/// `trajectory.csv` / `smoothed.csv`: one navigation epoch. Angles in degrees, heading in
/// [0, 360); `std_*` 1-sigma position (m).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct TrajectoryRow {
    pub t: f64,
    pub distance: f64,
    pub lat: f64,
    pub lon: f64,
    pub h: f64,
    pub vn: f64,
    pub ve: f64,
    pub vd: f64,
    pub roll: f64,
    pub pitch: f64,
    pub heading: f64,
    pub std_n: f64,
    pub std_e: f64,
    pub std_d: f64,
}

impl TrajectoryRow {
    /// The 14 values in header order.
    pub fn to_array(&self) -> [f64; 14] {
        [
            self.t,
            self.distance,
            self.lat,
            self.lon,
            self.h,
            self.vn,
            self.ve,
            self.vd,
            self.roll,
            self.pitch,
            self.heading,
            self.std_n,
            self.std_e,
            self.std_d,
        ]
    }

    /// Inverse of [`TrajectoryRow::to_array`].
    pub fn from_array(v: &[f64; 14]) -> Self {
        Self {
            t: v[0],
            distance: v[1],
            lat: v[2],
            lon: v[3],
            h: v[4],
            vn: v[5],
            ve: v[6],
            vd: v[7],
            roll: v[8],
            pitch: v[9],
            heading: v[10],
            std_n: v[11],
            std_e: v[12],
            std_d: v[13],
        }
    }
}

impl CsvRecord for TrajectoryRow {
    const HEADER: &'static [&'static str] = &[
        "t", "distance", "lat", "lon", "h", "vn", "ve", "vd", "roll", "pitch", "heading", "std_n", "std_e",
        "std_d",
    ];
    fn parse(row: &Row<'_>) -> Result<Self, InputError> {
        let mut v = [0.0; 14];
        for (i, x) in v.iter_mut().enumerate() {
            *x = row.f64(i)?;
        }
        check_lat_lon(row, 2, v[2], v[3])?;
        Ok(Self::from_array(&v))
    }
    fn write_fields(&self, out: &mut String) {
        push_f64s(out, &self.to_array());
    }
    fn order_key(&self) -> Option<(f64, usize)> {
        Some((self.t, 0))
    }
}

/// `junctions.csv` (output): a detected pipeline junction. Angle changes in degrees.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct JunctionRow {
    pub t_start: f64,
    pub t_end: f64,
    pub distance_start: f64,
    pub distance_end: f64,
    pub heading_change: f64,
    pub pitch_change: f64,
}

impl CsvRecord for JunctionRow {
    const HEADER: &'static [&'static str] = &[
        "t_start",
        "t_end",
        "distance_start",
        "distance_end",
        "heading_change",
        "pitch_change",
    ];
    fn parse(row: &Row<'_>) -> Result<Self, InputError> {
        Ok(Self {
            t_start: row.f64(0)?,
            t_end: row.f64(1)?,
            distance_start: row.f64(2)?,
            distance_end: row.f64(3)?,
            heading_change: row.f64(4)?,
            pitch_change: row.f64(5)?,
        })
    }
    fn write_fields(&self, out: &mut String) {
        push_f64s(
            out,
            &[
                self.t_start,
                self.t_end,
                self.distance_start,
                self.distance_end,
                self.heading_change,
                self.pitch_change,
            ],
        );
    }
    fn order_key(&self) -> Option<(f64, usize)> {
        Some((self.t_start, 0))
    }
}

/// `features.csv` (output): a finding with its estimated position; `std_h` 1-sigma
/// horizontal (m).
#[derive(Debug, Clone, PartialEq)]
pub struct FeatureOut {
    pub distance: f64,
    pub id: String,
    pub kind: String,
    pub clock: String,
    pub t: f64,
    pub lat: f64,
    pub lon: f64,
    pub h: f64,
    pub std_h: f64,
}

impl CsvRecord for FeatureOut {
    const HEADER: &'static [&'static str] =
        &["distance", "id", "kind", "clock", "t", "lat", "lon", "h", "std_h"];
    fn parse(row: &Row<'_>) -> Result<Self, InputError> {
        let r = Self {
            distance: row.f64(0)?,
            id: row.text(1)?,
            kind: row.text(2)?,
            clock: row.text_or_empty(3),
            t: row.f64(4)?,
            lat: row.f64(5)?,
            lon: row.f64(6)?,
            h: row.f64(7)?,
            std_h: row.f64(8)?,
        };
        check_lat_lon(row, 5, r.lat, r.lon)?;
        Ok(r)
    }
    fn write_fields(&self, out: &mut String) {
        push_f64s(out, &[self.distance]);
        push_text(out, &self.id);
        push_text(out, &self.kind);
        push_text(out, &self.clock);
        push_f64s(out, &[self.t, self.lat, self.lon, self.h, self.std_h]);
    }
}

/// `tally.csv`: one pipe joint between detected girth welds.
#[derive(Debug, Clone, PartialEq)]
pub struct TallyRow {
    pub joint: u64,
    pub distance: f64,
    pub length: f64,
    pub lat: f64,
    pub lon: f64,
    pub h: f64,
    pub heading: f64,
    pub pitch: f64,
    /// 1/km
    pub curv_h: f64,
    /// 1/km
    pub curv_v: f64,
    pub bend: bool,
    pub strain_pct: f64,
}

impl CsvRecord for TallyRow {
    const HEADER: &'static [&'static str] = &[
        "joint",
        "distance",
        "length",
        "lat",
        "lon",
        "h",
        "heading",
        "pitch",
        "curv_h",
        "curv_v",
        "bend",
        "strain_pct",
    ];
    fn parse(row: &Row<'_>) -> Result<Self, InputError> {
        let joint = row
            .text(0)?
            .parse::<u64>()
            .map_err(|_| row.error(0, "not a joint number"))?;
        let bend = match row.text(10)?.as_str() {
            "0" => false,
            "1" => true,
            other => return Err(row.error(10, format!("expected 0 or 1, got '{other}'"))),
        };
        let r = Self {
            joint,
            distance: row.f64(1)?,
            length: row.f64(2)?,
            lat: row.f64(3)?,
            lon: row.f64(4)?,
            h: row.f64(5)?,
            heading: row.f64(6)?,
            pitch: row.f64(7)?,
            curv_h: row.f64(8)?,
            curv_v: row.f64(9)?,
            bend,
            strain_pct: row.f64(11)?,
        };
        check_lat_lon(row, 3, r.lat, r.lon)?;
        Ok(r)
    }
    fn write_fields(&self, out: &mut String) {
        use std::fmt::Write as _;
        let _ = write!(out, "{}", self.joint);
        push_f64s(
            out,
            &[
                self.distance,
                self.length,
                self.lat,
                self.lon,
                self.h,
                self.heading,
                self.pitch,
                self.curv_h,
                self.curv_v,
            ],
        );
        push_text(out, if self.bend { "1" } else { "0" });
        push_f64s(out, &[self.strain_pct]);
    }
}
