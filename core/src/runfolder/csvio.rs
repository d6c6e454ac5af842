//! The CSV dialect of FORMATS.md: comma separated, one header line, `#` starts a comment
//! line, `.` decimal point, no quoting. Read line by line with exact line numbers so every
//! error names file, line and field; written with shortest round-trip floats.

use crate::InputError;
use std::fs::File;
use std::io::{BufRead, BufReader, BufWriter, Write};
use std::path::{Path, PathBuf};

/// A streaming reader over the data rows of one CSV file.
pub struct CsvRowReader {
    path: PathBuf,
    reader: BufReader<File>,
    header: Vec<String>,
    buf: String,
    line_no: u64,
    header_line: u64,
}

impl std::fmt::Debug for CsvRowReader {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("CsvRowReader")
            .field("path", &self.path)
            .field("line", &self.line_no)
            .finish()
    }
}

/// One data row: its fields (trimmed) and its 1-based line number.
#[derive(Debug)]
pub struct Row<'a> {
    pub path: &'a Path,
    pub line: u64,
    header: &'a [String],
    fields: Vec<&'a str>,
}

impl CsvRowReader {
    /// Opens `path` and reads its header line (after any comment lines).
    pub fn open(path: &Path) -> Result<Self, InputError> {
        let file = File::open(path).map_err(|e| InputError::file(path, format!("cannot open: {e}")))?;
        let mut r = Self {
            path: path.to_path_buf(),
            reader: BufReader::with_capacity(1 << 16, file),
            header: Vec::new(),
            buf: String::new(),
            line_no: 0,
            header_line: 0,
        };
        if !r.advance()? {
            return Err(InputError::file(path, "empty file: no header line"));
        }
        r.header_line = r.line_no;
        r.header = r
            .buf
            .trim_start_matches('\u{feff}')
            .trim()
            .split(',')
            .map(|s| s.trim().to_owned())
            .collect();
        Ok(r)
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    /// The 1-based line of the row last read (0 before the header).
    pub fn line(&self) -> u64 {
        self.line_no
    }

    pub fn header(&self) -> &[String] {
        &self.header
    }

    /// An error about the header line (missing or misplaced columns).
    pub fn header_error(&self, message: impl Into<String>) -> InputError {
        InputError::new(&self.path, Some(self.header_line), None, message)
    }

    /// Requires the header to be exactly `expected`, of which the last `optional` columns
    /// may be absent (order matters: other tools write positionally).
    pub fn expect_header(&self, expected: &[&str], optional: usize) -> Result<(), InputError> {
        let n = self.header.len();
        let fits = n <= expected.len()
            && n + optional >= expected.len()
            && self
                .header
                .iter()
                .map(String::as_str)
                .eq(expected[..n].iter().copied());
        if fits {
            Ok(())
        } else {
            Err(self.header_error(format!(
                "header is '{}', expected '{}'",
                self.header.join(","),
                expected.join(",")
            )))
        }
    }

    /// Reads the next non-comment, non-blank line into the buffer; false at end of file.
    fn advance(&mut self) -> Result<bool, InputError> {
        loop {
            self.buf.clear();
            let n = self.reader.read_line(&mut self.buf).map_err(|e| {
                InputError::new(
                    &self.path,
                    Some(self.line_no + 1),
                    None,
                    format!("cannot read: {e}"),
                )
            })?;
            if n == 0 {
                return Ok(false);
            }
            self.line_no += 1;
            let t = self.buf.trim();
            if t.is_empty() || t.starts_with('#') {
                continue;
            }
            return Ok(true);
        }
    }

    /// A row of `n` fields under this header: too few names the first missing column
    /// (a truncated row is the common case), too many only the counts.
    fn field_count_error(&self, n: usize) -> Option<InputError> {
        let want = self.header.len();
        let line = Some(self.line_no);
        match n.cmp(&want) {
            std::cmp::Ordering::Equal => None,
            std::cmp::Ordering::Less => Some(InputError::new(
                &self.path,
                line,
                Some(&self.header[n]),
                format!("missing (row has {n} of {want} fields)"),
            )),
            std::cmp::Ordering::Greater => Some(InputError::new(
                &self.path,
                line,
                None,
                format!("{n} fields, the header has {want}"),
            )),
        }
    }

    /// The next data row, `None` at end of file. A row with the wrong number of fields is
    /// an error naming the line (and the first missing field).
    pub fn next_row(&mut self) -> Option<Result<Row<'_>, InputError>> {
        match self.advance() {
            Ok(false) => None,
            Err(e) => Some(Err(e)),
            Ok(true) => {
                let fields: Vec<&str> = self
                    .buf
                    .trim_end_matches(['\n', '\r'])
                    .split(',')
                    .map(str::trim)
                    .collect();
                if let Some(e) = self.field_count_error(fields.len()) {
                    return Some(Err(e));
                }
                Some(Ok(Row {
                    path: &self.path,
                    line: self.line_no,
                    header: &self.header,
                    fields,
                }))
            }
        }
    }
}

impl Row<'_> {
    pub fn error(&self, col: usize, message: impl Into<String>) -> InputError {
        InputError::new(self.path, Some(self.line), Some(&self.header[col]), message)
    }

    /// A finite float in column `col`.
    pub fn f64(&self, col: usize) -> Result<f64, InputError> {
        let s = self.fields[col];
        if s.is_empty() {
            return Err(self.error(col, "empty"));
        }
        match s.parse::<f64>() {
            Ok(v) if v.is_finite() => Ok(v),
            Ok(_) => Err(self.error(col, format!("not a finite number: '{s}'"))),
            Err(_) => Err(self.error(col, format!("not a number: '{s}'"))),
        }
    }

    /// A non-empty text field.
    pub fn text(&self, col: usize) -> Result<String, InputError> {
        let s = self.fields[col];
        if s.is_empty() {
            Err(self.error(col, "empty"))
        } else {
            Ok(s.to_owned())
        }
    }

    /// A text field that may be empty.
    pub fn text_or_empty(&self, col: usize) -> String {
        self.fields[col].to_owned()
    }

    pub fn len(&self) -> usize {
        self.fields.len()
    }

    pub fn is_empty(&self) -> bool {
        self.fields.is_empty()
    }
}

/// A record type of one CSV file of the contract.
pub trait CsvRecord: Sized {
    /// The exact header.
    const HEADER: &'static [&'static str];
    /// Parses one row; the header was already checked.
    fn parse(row: &Row<'_>) -> Result<Self, InputError>;
    /// Writes the fields (no newline).
    fn write_fields(&self, out: &mut String);
    /// How many trailing columns of `HEADER` may be absent (FORMATS.md's `[,clock]`).
    const OPTIONAL_TRAILING: usize = 0;
    /// Time or distance that must not decrease from row to row, if the file has one.
    fn order_key(&self) -> Option<(f64, usize)> {
        None
    }
}

/// Reads a whole (small) CSV file of records, checking header and row order.
pub fn read_all<T: CsvRecord>(path: &Path) -> Result<Vec<T>, InputError> {
    let mut r = CsvRowReader::open(path)?;
    r.expect_header(T::HEADER, T::OPTIONAL_TRAILING)?;
    let mut out = Vec::new();
    let mut last: Option<f64> = None;
    while let Some(row) = r.next_row() {
        let row = row?;
        let rec = T::parse(&row)?;
        if let Some((key, col)) = rec.order_key() {
            if let Some(prev) = last {
                if key < prev {
                    return Err(row.error(col, format!("goes backwards: {key} after {prev}")));
                }
            }
            last = Some(key);
        }
        out.push(rec);
    }
    Ok(out)
}

/// A buffered CSV writer with the contract's header line. It writes to `<name>.partial`
/// and renames on [`CsvWriter::finish`], so a reader never sees a half-written file.
pub struct CsvWriter {
    out: BufWriter<File>,
    line: String,
    partial: PathBuf,
    path: PathBuf,
}

impl std::fmt::Debug for CsvWriter {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("CsvWriter")
    }
}

impl CsvWriter {
    pub fn create(path: &Path, header: &[&str]) -> std::io::Result<Self> {
        let partial = partial_path(path);
        let mut out = BufWriter::with_capacity(1 << 16, File::create(&partial)?);
        writeln!(out, "{}", header.join(","))?;
        Ok(Self {
            out,
            line: String::new(),
            partial,
            path: path.to_path_buf(),
        })
    }

    pub fn write<T: CsvRecord>(&mut self, rec: &T) -> std::io::Result<()> {
        self.line.clear();
        rec.write_fields(&mut self.line);
        self.line.push('\n');
        self.out.write_all(self.line.as_bytes())
    }

    /// Writes a pre-formatted row (fields joined by commas, no newline).
    pub fn write_raw(&mut self, fields: &str) -> std::io::Result<()> {
        self.out.write_all(fields.as_bytes())?;
        self.out.write_all(b"\n")
    }

    /// Flushes, syncs and renames the file into place.
    pub fn finish(mut self) -> std::io::Result<()> {
        self.out.flush()?;
        self.out.get_ref().sync_data()?;
        std::fs::rename(&self.partial, &self.path)
    }
}

/// `<path>.partial`: where a file is written before it is renamed into place.
pub fn partial_path(path: &Path) -> PathBuf {
    let mut name = path.file_name().unwrap_or_default().to_os_string();
    name.push(".partial");
    path.with_file_name(name)
}

/// Writes records to `path` with the record type's header.
pub fn write_csv<'a, T: CsvRecord + 'a>(
    path: &Path,
    rows: impl IntoIterator<Item = &'a T>,
) -> std::io::Result<()> {
    let mut w = CsvWriter::create(path, T::HEADER)?;
    for r in rows {
        w.write(r)?;
    }
    w.finish()
}

/// Appends floats joined by commas, shortest round-trip form.
pub(crate) fn push_f64s(out: &mut String, vals: &[f64]) {
    use std::fmt::Write as _;
    for (i, v) in vals.iter().enumerate() {
        if i > 0 || !out.is_empty() {
            out.push(',');
        }
        let _ = write!(out, "{v}");
    }
}

/// Appends a text field; commas would break the no-quoting dialect, so they become ';'.
pub(crate) fn push_text(out: &mut String, s: &str) {
    if !out.is_empty() {
        out.push(',');
    }
    out.extend(s.chars().map(|c| if c == ',' || c == '\n' { ';' } else { c }));
}
