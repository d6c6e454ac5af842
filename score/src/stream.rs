//! Streaming access to the time-ordered CSVs: a typed record stream and a cursor that
//! interpolates the truth trajectory at non-decreasing query times.

use crate::ScoreError;
use nalgebra::Vector3;
use pignav_core::earth::LocalGrid;
use pignav_core::runfolder::{CsvRecord, CsvRowReader, TruthRow};
use pignav_core::InputError;
use std::marker::PhantomData;
use std::path::Path;

/// Records of one CSV file, read one at a time, with the order check of `read_all`.
pub(crate) struct Records<T> {
    rows: CsvRowReader,
    last_key: Option<f64>,
    _record: PhantomData<T>,
}

impl<T: CsvRecord> Records<T> {
    pub(crate) fn open(path: &Path) -> Result<Self, InputError> {
        let mut rows = CsvRowReader::open(path)?;
        rows.map_columns(T::HEADER, T::OPTIONAL_TRAILING)?;
        Ok(Self {
            rows,
            last_key: None,
            _record: PhantomData,
        })
    }
}

impl<T: CsvRecord> Iterator for Records<T> {
    type Item = Result<T, InputError>;

    fn next(&mut self) -> Option<Self::Item> {
        let row = match self.rows.next_row()? {
            Ok(r) => r,
            Err(e) => return Some(Err(e)),
        };
        let rec = match T::parse(&row) {
            Ok(r) => r,
            Err(e) => return Some(Err(e)),
        };
        if let Some((key, col)) = rec.order_key() {
            if let Some(prev) = self.last_key {
                if key < prev {
                    return Some(Err(row.error(col, format!("goes backwards: {key} after {prev}"))));
                }
            }
            self.last_key = Some(key);
        }
        Some(Ok(rec))
    }
}

/// NED position (m) of a geodetic record given in degrees.
pub(crate) fn ned_of(grid: &LocalGrid, lat_deg: f64, lon_deg: f64, h_m: f64) -> Vector3<f64> {
    grid.to_ned(lat_deg.to_radians(), lon_deg.to_radians(), h_m)
}

/// One truth row on the grid, with the true path length from the first row.
#[derive(Debug, Clone, Copy)]
struct Knot {
    t_s: f64,
    ned_m: Vector3<f64>,
    path_m: f64,
}

/// The truth at a time: position and path length, both linearly interpolated.
#[derive(Debug, Clone, Copy)]
pub(crate) struct TruthAt {
    pub ned_m: Vector3<f64>,
    pub path_m: f64,
}

/// Where a query time falls relative to the truth's span.
#[derive(Debug, Clone, Copy)]
pub(crate) enum Lookup {
    Before,
    Inside(TruthAt),
    After,
}

/// Walks `truth.csv` forward; queries must come in non-decreasing time.
pub(crate) struct TruthCursor {
    rows: Records<TruthRow>,
    grid: LocalGrid,
    a: Knot,
    b: Option<Knot>,
}

impl TruthCursor {
    /// Opens the truth; the grid is anchored at its first row (the run's start).
    pub(crate) fn open(path: &Path) -> Result<Self, ScoreError> {
        let mut rows = Records::<TruthRow>::open(path)?;
        let first = rows
            .next()
            .transpose()?
            .ok_or_else(|| InputError::file(path, "no data rows"))?;
        let grid = LocalGrid::new(first.lat.to_radians(), first.lon.to_radians(), first.h);
        let a = Knot {
            t_s: first.t,
            ned_m: ned_of(&grid, first.lat, first.lon, first.h),
            path_m: 0.0,
        };
        let mut cursor = Self {
            rows,
            grid,
            a,
            b: None,
        };
        cursor.b = cursor.next_knot(&a)?;
        Ok(cursor)
    }

    pub(crate) fn grid(&self) -> LocalGrid {
        self.grid
    }

    pub(crate) fn start_t_s(&self) -> f64 {
        self.a.t_s
    }

    fn next_knot(&mut self, prev: &Knot) -> Result<Option<Knot>, ScoreError> {
        let Some(row) = self.rows.next().transpose()? else {
            return Ok(None);
        };
        let ned_m = ned_of(&self.grid, row.lat, row.lon, row.h);
        Ok(Some(Knot {
            t_s: row.t,
            ned_m,
            path_m: prev.path_m + (ned_m - prev.ned_m).norm(),
        }))
    }

    /// The truth at `t_s`, linearly interpolated between the two rows around it.
    pub(crate) fn at(&mut self, t_s: f64) -> Result<Lookup, ScoreError> {
        if t_s < self.a.t_s {
            return Ok(Lookup::Before);
        }
        loop {
            let Some(b) = self.b else {
                // Past the last row: only its own instant is inside the span.
                return Ok(if t_s == self.a.t_s {
                    Lookup::Inside(TruthAt {
                        ned_m: self.a.ned_m,
                        path_m: self.a.path_m,
                    })
                } else {
                    Lookup::After
                });
            };
            if t_s == b.t_s {
                return Ok(Lookup::Inside(TruthAt {
                    ned_m: b.ned_m,
                    path_m: b.path_m,
                }));
            }
            if t_s < b.t_s {
                return Ok(Lookup::Inside(lerp(&self.a, &b, t_s)));
            }
            self.b = self.next_knot(&b)?;
            self.a = b;
        }
    }

    /// Reads to the end: the last row's time and the total true path length.
    pub(crate) fn finish(mut self) -> Result<(f64, f64), ScoreError> {
        while let Some(b) = self.b {
            self.b = self.next_knot(&b)?;
            self.a = b;
        }
        Ok((self.a.t_s, self.a.path_m))
    }
}

fn lerp(a: &Knot, b: &Knot, t_s: f64) -> TruthAt {
    let span = b.t_s - a.t_s;
    // A repeated timestamp is a zero-length segment: take its first row.
    let w = if span > 0.0 { (t_s - a.t_s) / span } else { 0.0 };
    TruthAt {
        ned_m: a.ned_m + (b.ned_m - a.ned_m) * w,
        path_m: a.path_m + (b.path_m - a.path_m) * w,
    }
}
