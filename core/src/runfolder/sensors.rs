//! Streaming readers and writers of the two sensor files, `imu.csv` and `odometer.csv`.
//! Both check that `t` never goes back; the IMU reader also detects gaps in the sample
//! stream and reports each with its size. A row at the time of the row before
//! ([`SameTime`]) comes from a clock coarser than the sample rate (a 1024 Hz IMU stamped
//! in whole milliseconds has 24 a second) or from a record written twice: it is logged,
//! counted and folded in without losing what it measured (see [`ImuReader`]).

use super::csvio::{push_f64s, CsvRowReader, CsvWriter};
use crate::InputError;
use std::path::Path;

/// The most odometer wheels a run may have (fixed so messages have a fixed size).
pub const MAX_WHEELS: usize = 8;

/// The two forms of `imu.csv` (FORMATS.md).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ImuForm {
    /// `t,gx,gy,gz,ax,ay,az`: rates (rad/s) and specific force (m/s²) sampled at `t`.
    Rates,
    /// `t,dthx,dthy,dthz,dvx,dvy,dvz`: angle (rad) and velocity (m/s) increments over the
    /// interval that ends at `t`.
    Increments,
}

impl ImuForm {
    pub const RATES_HEADER: [&'static str; 7] = ["t", "gx", "gy", "gz", "ax", "ay", "az"];
    pub const INCREMENTS_HEADER: [&'static str; 7] = ["t", "dthx", "dthy", "dthz", "dvx", "dvy", "dvz"];

    pub fn header(self) -> &'static [&'static str] {
        match self {
            ImuForm::Rates => &Self::RATES_HEADER,
            ImuForm::Increments => &Self::INCREMENTS_HEADER,
        }
    }
}

/// One IMU row: `gyro`/`accel` are rates and specific force, or increments, by the form.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct ImuRecord {
    pub t: f64,
    pub gyro: [f64; 3],
    pub accel: [f64; 3],
}

/// A gap in the IMU stream: the interval ending on `line` is longer than 1.5 nominal
/// sample periods.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ImuGap {
    pub line: u64,
    pub t_before: f64,
    pub t_after: f64,
    /// Whole sample periods missing.
    pub missing_samples: u64,
}

impl ImuGap {
    pub fn duration_s(&self) -> f64 {
        self.t_after - self.t_before
    }
}

/// How many intervals establish the nominal sample period.
const NOMINAL_PERIOD_WINDOW: usize = 16;
/// An interval this many nominal periods long or more is a gap.
const GAP_FACTOR: f64 = 1.5;
/// Gaps kept for the report; more are counted only.
const MAX_GAPS_KEPT: usize = 1000;
/// Gaps logged one by one: a recorder that halves its rate mid-run makes every later
/// interval a "gap" (68,000 log lines on pipeline-short); the count still has them all.
const GAPS_LOGGED: u64 = 16;

/// Same-time rows logged one by one; the count has them all.
const SAME_TIME_LOGGED: u64 = 8;

/// The time check shared by both sensor readers: `t` must not go back; a row at the
/// time of the row before is reported as such.
#[derive(Debug, Default)]
struct TimeOrder {
    last: Option<(f64, u64)>,
}

/// Rows at the time of the row before, and how they were taken.
#[derive(Debug, Default)]
pub struct SameTime {
    /// Every such row (repeats included).
    pub rows: u64,
    /// Rows identical to the row before (a record written twice): dropped.
    pub repeats: u64,
}

impl SameTime {
    /// Counts a same-time row on `line` of `path` and logs the first few with `what`
    /// was done with it.
    fn note(&mut self, path: &Path, line: u64, prev_line: u64, repeat: bool, what: &str) {
        self.rows += 1;
        self.repeats += u64::from(repeat);
        if self.rows <= SAME_TIME_LOGGED {
            let cause = if repeat {
                "a repeat of it"
            } else {
                "a clock coarser than the sample rate?"
            };
            tracing::warn!(
                "{}:{line}: field 't': same time as line {prev_line} ({cause}): {what}{}",
                path.display(),
                if self.rows == SAME_TIME_LOGGED {
                    " (later ones are counted, not logged)"
                } else {
                    ""
                }
            );
        }
    }
}

impl TimeOrder {
    /// `Ok(Some(line))` when `t` is the time of the row before, on `line`.
    fn check(&mut self, rows: &CsvRowReader, t: f64) -> Result<Option<u64>, InputError> {
        if let Some((prev, prev_line)) = self.last {
            if t == prev {
                return Ok(Some(prev_line));
            }
            if t < prev {
                return Err(rows.field_error(
                    0,
                    format!("time goes backwards: {t} after {prev} (line {prev_line})"),
                ));
            }
        }
        self.last = Some((t, rows.line()));
        Ok(None)
    }
}

/// Streaming reader of `imu.csv`. A row at the time of the row before: identical to it,
/// dropped; otherwise, in the increments form, its increments are added to the next
/// row's (which then covers both intervals, so the integral is kept), and in the rates
/// form the sample is dropped (the trapezoid bridges it, as a saturated sample). Counted
/// in [`ImuReader::same_time`].
#[derive(Debug)]
pub struct ImuReader {
    rows: CsvRowReader,
    form: ImuForm,
    order: TimeOrder,
    same_time: SameTime,
    /// Increments of same-time rows, for the next row.
    carried: Option<[f64; 6]>,
    /// Values of the row last read (a repeat is identical to it).
    last_values: [f64; 6],
    /// (line, t_before, t_after) of the intervals before the nominal period is known.
    first_intervals: Vec<(u64, f64, f64)>,
    nominal_dt_s: Option<f64>,
    gaps: Vec<ImuGap>,
    gap_count: u64,
    rows_read: u64,
    reported_empty: bool,
}

impl ImuReader {
    pub fn open(path: &Path) -> Result<Self, InputError> {
        let mut rows = CsvRowReader::open(path)?;
        let rates = rows.has_columns(&ImuForm::RATES_HEADER);
        let increments = rows.has_columns(&ImuForm::INCREMENTS_HEADER);
        let form = match (rates, increments) {
            (true, false) => ImuForm::Rates,
            (false, true) => ImuForm::Increments,
            (both, _) => {
                return Err(rows.header_error(format!(
                    "header is '{}', expected '{}' or '{}'{}",
                    rows.header().join(","),
                    ImuForm::RATES_HEADER.join(","),
                    ImuForm::INCREMENTS_HEADER.join(","),
                    if both { ", not both" } else { "" }
                )))
            }
        };
        rows.map_columns(form.header(), 0)?;
        Ok(Self {
            rows,
            form,
            order: TimeOrder::default(),
            same_time: SameTime::default(),
            carried: None,
            last_values: [0.0; 6],
            first_intervals: Vec::with_capacity(NOMINAL_PERIOD_WINDOW),
            nominal_dt_s: None,
            gaps: Vec::new(),
            gap_count: 0,
            rows_read: 0,
            reported_empty: false,
        })
    }

    pub fn form(&self) -> ImuForm {
        self.form
    }

    /// Gaps found so far (the first [`MAX_GAPS_KEPT`]).
    pub fn gaps(&self) -> &[ImuGap] {
        &self.gaps
    }

    /// All gaps found so far.
    pub fn gap_count(&self) -> u64 {
        self.gap_count
    }

    /// Rows found at the time of the row before ([`ImuReader`]).
    pub fn same_time(&self) -> &SameTime {
        &self.same_time
    }

    /// The nominal sample period once established (median of the first intervals).
    pub fn nominal_dt_s(&self) -> Option<f64> {
        self.nominal_dt_s
    }

    pub fn rows_read(&self) -> u64 {
        self.rows_read
    }

    /// The file and 1-based line of the row last returned, for messages about its values.
    pub fn path_and_line(&self) -> (&Path, u64) {
        (self.rows.path(), self.rows.line())
    }

    fn track_interval(&mut self, line: u64, t_before: f64, t: f64) {
        match self.nominal_dt_s {
            Some(nominal) => self.record_gap_if_long(line, t_before, t, nominal),
            None => {
                self.first_intervals.push((line, t_before, t));
                if self.first_intervals.len() == NOMINAL_PERIOD_WINDOW {
                    self.settle_nominal_period();
                }
            }
        }
    }

    /// Fixes the nominal period as the median of the intervals seen so far and checks
    /// those intervals for gaps (each with its own line).
    fn settle_nominal_period(&mut self) {
        if self.first_intervals.is_empty() {
            return;
        }
        let mut dts: Vec<f64> = self.first_intervals.iter().map(|&(_, a, b)| b - a).collect();
        dts.sort_by(f64::total_cmp);
        let median = dts[dts.len() / 2];
        self.nominal_dt_s = Some(median);
        for (line, a, b) in std::mem::take(&mut self.first_intervals) {
            self.record_gap_if_long(line, a, b, median);
        }
    }

    fn record_gap_if_long(&mut self, line: u64, t_before: f64, t_after: f64, nominal: f64) {
        let dt = t_after - t_before;
        if dt < GAP_FACTOR * nominal {
            return;
        }
        let gap = ImuGap {
            line,
            t_before,
            t_after,
            missing_samples: ((dt / nominal).round() as u64).saturating_sub(1),
        };
        self.gap_count += 1;
        if self.gap_count <= GAPS_LOGGED {
            tracing::warn!(
                "{}:{}: field 't': gap of {:.6} s ({} samples missing) after t={}{}",
                self.rows.path().display(),
                line,
                dt,
                gap.missing_samples,
                t_before,
                if self.gap_count == GAPS_LOGGED {
                    " (later gaps are counted, not logged)"
                } else {
                    ""
                }
            );
        }
        if self.gaps.len() < MAX_GAPS_KEPT {
            self.gaps.push(gap);
        }
    }
}

impl ImuReader {
    /// At the end: a short file still gets its gap check; a file without data rows is an error.
    fn end_of_file(&mut self) -> Option<Result<ImuRecord, InputError>> {
        if self.nominal_dt_s.is_none() {
            self.settle_nominal_period();
        }
        if self.rows_read == 0 && !self.reported_empty {
            self.reported_empty = true;
            return Some(Err(InputError::file(self.rows.path(), "no data rows")));
        }
        None
    }

    /// The current line's time and six values: in one pass when the line is all floats
    /// (the writers' form), else field by field (which names the field of any error).
    fn row_values(&mut self) -> Result<(f64, [f64; 6]), InputError> {
        let mut f = [0.0; 7];
        if !self.rows.float_fields(&mut f) {
            let row = self.rows.row()?;
            for (i, x) in f.iter_mut().enumerate() {
                *x = row.f64(i)?;
            }
        }
        Ok((f[0], [f[1], f[2], f[3], f[4], f[5], f[6]]))
    }
}

impl Iterator for ImuReader {
    type Item = Result<ImuRecord, InputError>;

    fn next(&mut self) -> Option<Self::Item> {
        let prev = self.order.last;
        let (line, t, mut v) = loop {
            match self.rows.next_line() {
                Ok(true) => {}
                Ok(false) => return self.end_of_file(),
                Err(e) => return Some(Err(e)),
            }
            let parsed = self.row_values().and_then(|(t, v)| {
                let same = self.order.check(&self.rows, t)?;
                Ok((self.rows.line(), t, v, same))
            });
            let (line, t, v, same) = match parsed {
                Ok(p) => p,
                Err(e) => return Some(Err(e)),
            };
            let Some(prev_line) = same else { break (line, t, v) };
            let repeat = v == self.last_values;
            let what = match (repeat, self.form) {
                (true, _) => "dropped",
                (false, ImuForm::Increments) => "its increments added to the next row's",
                (false, ImuForm::Rates) => "sample dropped",
            };
            self.same_time
                .note(self.rows.path(), line, prev_line, repeat, what);
            if !repeat && self.form == ImuForm::Increments {
                let c = self.carried.get_or_insert([0.0; 6]);
                for (c, x) in c.iter_mut().zip(v) {
                    *c += x;
                }
            }
            self.last_values = v;
        };
        self.last_values = v;
        let merged = self.carried.take();
        if let Some(c) = merged {
            for (x, c) in v.iter_mut().zip(c) {
                *x += c;
            }
        }
        self.rows_read += 1;
        // A row holding a same-time row's increments spans its interval too, with nothing
        // missing: no gap. (A dropped rates sample is missing: its bridge is one.)
        if let (Some((t_prev, _)), None) = (prev, merged) {
            self.track_interval(line, t_prev, t);
        }
        Some(Ok(ImuRecord {
            t,
            gyro: [v[0], v[1], v[2]],
            accel: [v[3], v[4], v[5]],
        }))
    }
}

/// One odometer row: cumulative distance (m) of each wheel since launch.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct OdometerRecord {
    pub t: f64,
    pub wheels: usize,
    pub d: [f64; MAX_WHEELS],
}

impl OdometerRecord {
    pub fn distances(&self) -> &[f64] {
        &self.d[..self.wheels]
    }
}

/// `t,d1,…,dN` for a header whose wheel columns (`d` and a number) are d1 to dN, each
/// once, in any order and among other columns; `None` when they are not.
fn wheel_header(header: &[String]) -> Option<Vec<String>> {
    let is_wheel = |h: &&String| {
        h.strip_prefix('d')
            .is_some_and(|n| !n.is_empty() && n.bytes().all(|b| b.is_ascii_digit()))
    };
    let wheels = header.iter().filter(is_wheel).count();
    let expected: Vec<String> = std::iter::once("t".to_owned())
        .chain((1..=wheels).map(|i| format!("d{i}")))
        .collect();
    let each_once = expected
        .iter()
        .all(|e| header.iter().filter(|h| *h == e).count() == 1);
    (wheels > 0 && each_once).then_some(expected)
}

/// Streaming reader of `odometer.csv` (`t,d1[,d2,...]`).
#[derive(Debug)]
pub struct OdometerReader {
    rows: CsvRowReader,
    wheels: usize,
    /// −1 for a wheel read with its sign turned ([`OdometerReader::reversing`]), else 1.
    sign: [f64; MAX_WHEELS],
    order: TimeOrder,
    same_time: SameTime,
    last: Option<OdometerRecord>,
    rows_read: u64,
    reported_empty: bool,
}

impl OdometerReader {
    pub fn open(path: &Path) -> Result<Self, InputError> {
        let mut rows = CsvRowReader::open(path)?;
        let expected = wheel_header(rows.header()).ok_or_else(|| {
            rows.header_error(format!(
                "header is '{}', expected 't,d1[,d2,...]'",
                rows.header().join(",")
            ))
        })?;
        let wheels = expected.len() - 1;
        if wheels > MAX_WHEELS {
            return Err(rows.header_error(format!("{wheels} wheels, at most {MAX_WHEELS} are supported")));
        }
        let expected: Vec<&str> = expected.iter().map(String::as_str).collect();
        rows.map_columns(&expected, 0)?;
        Ok(Self {
            rows,
            wheels,
            sign: [1.0; MAX_WHEELS],
            order: TimeOrder::default(),
            same_time: SameTime::default(),
            last: None,
            rows_read: 0,
            reported_empty: false,
        })
    }

    pub fn wheels(&self) -> usize {
        self.wheels
    }

    /// Reads the `reversed` wheels (0-based; others ignored) with their sign turned.
    pub fn reversing(mut self, reversed: &[usize]) -> Self {
        for &w in reversed.iter().filter(|&&w| w < self.wheels) {
            self.sign[w] = -1.0;
        }
        self
    }

    /// Rows found at the time of the row before, dropped: a cumulative distance read
    /// twice at one time says nothing the first reading did not.
    pub fn same_time(&self) -> &SameTime {
        &self.same_time
    }

    /// The file and 1-based line of the row last returned, for messages about its values.
    pub fn path_and_line(&self) -> (&Path, u64) {
        (self.rows.path(), self.rows.line())
    }

    /// The current line as a record: in one pass when the line is all floats (the
    /// writers' form), else field by field (which names the field of any error).
    fn row_record(&mut self) -> Result<OdometerRecord, InputError> {
        let mut f = [0.0; MAX_WHEELS + 1];
        let f = &mut f[..=self.wheels];
        if !self.rows.float_fields(f) {
            let row = self.rows.row()?;
            for (i, x) in f.iter_mut().enumerate() {
                *x = row.f64(i)?;
            }
        }
        let mut rec = OdometerRecord {
            t: f[0],
            wheels: self.wheels,
            d: [0.0; MAX_WHEELS],
        };
        for (d, (x, sign)) in rec.d.iter_mut().zip(f[1..].iter().zip(&self.sign)) {
            *d = x * sign;
        }
        Ok(rec)
    }
}

impl Iterator for OdometerReader {
    type Item = Result<OdometerRecord, InputError>;

    fn next(&mut self) -> Option<Self::Item> {
        loop {
            match self.rows.next_line() {
                Ok(true) => {}
                Err(e) => return Some(Err(e)),
                Ok(false) if self.rows_read == 0 && !self.reported_empty => {
                    self.reported_empty = true;
                    return Some(Err(InputError::file(self.rows.path(), "no data rows")));
                }
                Ok(false) => return None,
            }
            let parsed = self.row_record().and_then(|rec| {
                let same = self.order.check(&self.rows, rec.t)?;
                Ok((self.rows.line(), rec, same))
            });
            let (line, rec, same) = match parsed {
                Ok(p) => p,
                Err(e) => return Some(Err(e)),
            };
            if let Some(prev_line) = same {
                let repeat = self.last == Some(rec);
                self.same_time
                    .note(self.rows.path(), line, prev_line, repeat, "dropped");
                continue;
            }
            self.rows_read += 1;
            self.last = Some(rec);
            return Some(Ok(rec));
        }
    }
}

/// Writes `imu.csv` in the given form.
pub fn write_imu<'a>(
    path: &Path,
    form: ImuForm,
    rows: impl IntoIterator<Item = &'a ImuRecord>,
) -> std::io::Result<()> {
    let mut w = CsvWriter::create(path, form.header())?;
    let mut line = String::new();
    for r in rows {
        line.clear();
        push_f64s(
            &mut line,
            &[
                r.t, r.gyro[0], r.gyro[1], r.gyro[2], r.accel[0], r.accel[1], r.accel[2],
            ],
        );
        w.write_raw(&line)?;
    }
    w.finish()
}

/// Writes `odometer.csv` with `wheels` columns.
pub fn write_odometer<'a>(
    path: &Path,
    wheels: usize,
    rows: impl IntoIterator<Item = &'a OdometerRecord>,
) -> std::io::Result<()> {
    let header: Vec<String> = std::iter::once("t".to_owned())
        .chain((1..=wheels).map(|i| format!("d{i}")))
        .collect();
    let header_refs: Vec<&str> = header.iter().map(String::as_str).collect();
    let mut w = CsvWriter::create(path, &header_refs)?;
    let mut line = String::new();
    for r in rows {
        line.clear();
        push_f64s(&mut line, &[r.t]);
        push_f64s(&mut line, &r.d[..wheels]);
        w.write_raw(&line)?;
    }
    w.finish()
}
