//! The CSV dialect of FORMATS.md: comma separated, one header line, `#` starts a comment
//! line, `.` decimal point, no quoting. Read line by line with exact line numbers so every
//! error names file, line and field; written with shortest round-trip floats.
//!
//! Columns are found by name: a file may order them as it likes and carry columns the
//! contract does not name (a vendor's finding list with its depth and comments, a
//! recorder's temperature), which are ignored with one warning naming them. A contract
//! column missing or named twice is an error naming the file's header line.
//!
//! Reading is allocation-free per row: a line is used in place in the read buffer (copied
//! only when it straddles two buffer fills), its field boundaries go to a reused vector,
//! and floats are parsed straight from the field bytes. A sensor line that is all floats
//! is parsed in one pass, without splitting ([`CsvRowReader::float_fields`]).

use crate::InputError;
use std::fs::File;
use std::io::{BufRead, BufReader, BufWriter, ErrorKind, Write};
use std::path::{Path, PathBuf};
use std::sync::atomic::AtomicBool;

/// Read buffer size: a sensor row is ~150 bytes, so few lines straddle two fills.
const READ_BUFFER_BYTES: usize = 1 << 16;

/// What `BufRead::read_line` says of a line that is not UTF-8 (kept so the message of a
/// binary file is the same as before this reader parsed bytes).
const NOT_UTF8: &str = "stream did not contain valid UTF-8";

/// Where the current line lives.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum LineAt {
    /// The first `n` bytes of the read buffer (not yet consumed).
    Buffer(usize),
    /// `carry`, because it straddled two fills.
    Carry,
}

/// A streaming reader over the data rows of one CSV file.
pub struct CsvRowReader {
    path: PathBuf,
    reader: BufReader<File>,
    header: Vec<String>,
    /// For each column the reader asks for (the contract's order), its index in the
    /// file's header, or [`ABSENT`] for an optional column the file does not have.
    columns: Vec<usize>,
    /// `columns` is 0, 1, …, header.len() − 1: rows can be parsed in one pass.
    in_file_order: bool,
    /// A line that straddled two buffer fills.
    carry: Vec<u8>,
    line_at: LineAt,
    /// Trimmed field byte ranges of the current row (reused, so no per-row allocation).
    spans: Vec<(usize, usize)>,
    line_no: u64,
    header_line: u64,
    /// Decode a line that is not UTF-8 from Windows-1252 instead of refusing it
    /// ([`CsvRecord::LEGACY_TEXT`]).
    legacy_text: bool,
    /// Lines so decoded, and the first of them.
    legacy_lines: u64,
    first_legacy_line: Option<u64>,
}

impl std::fmt::Debug for CsvRowReader {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("CsvRowReader")
            .field("path", &self.path)
            .field("line", &self.line_no)
            .finish()
    }
}

/// [`CsvRowReader::map_columns`]: an optional column the file does not have.
const ABSENT: usize = usize::MAX;

/// Where each asked-for column is in a file's header, and the file's other columns.
#[derive(Debug)]
struct ColumnMap {
    columns: Vec<usize>,
    ignored: Vec<String>,
}

/// Finds each of `expected` in `header` by name; the last `optional` may be absent.
/// `Err` says what is wrong: a required column missing, or one named twice.
fn map_by_name(header: &[String], expected: &[&str], optional: usize) -> Result<ColumnMap, String> {
    let required = expected.len().saturating_sub(optional);
    let mut columns = Vec::with_capacity(expected.len());
    for (k, name) in expected.iter().enumerate() {
        let mut at = header
            .iter()
            .enumerate()
            .filter(|(_, h)| h.as_str() == *name)
            .map(|(i, _)| i);
        match (at.next(), at.next()) {
            (Some(_), Some(_)) => return Err(format!("column '{name}' appears twice")),
            (Some(i), None) => columns.push(i),
            (None, _) if k >= required => columns.push(ABSENT),
            (None, _) => return Err(format!("no column '{name}'")),
        }
    }
    let ignored = header
        .iter()
        .filter(|h| !expected.contains(&h.as_str()))
        .cloned()
        .collect();
    Ok(ColumnMap { columns, ignored })
}

static IGNORED_COLUMN_WARNINGS: AtomicBool = AtomicBool::new(true);

/// For a stage process of `pignav run`: the run read every input header before starting
/// it and has said which columns it ignores ([`super::RunFolder::check_headers`]).
pub fn mute_ignored_column_warnings() {
    IGNORED_COLUMN_WARNINGS.store(false, std::sync::atomic::Ordering::Relaxed);
}

/// Reads the header of a file of `T` records, as [`read_all`] would (errors and warnings
/// alike), without its rows.
pub(crate) fn check_header<T: CsvRecord>(path: &Path) -> Result<(), InputError> {
    open_records::<T>(path).map(drop)
}

/// Opens a file of `T` records with its columns mapped, ready for its rows.
fn open_records<T: CsvRecord>(path: &Path) -> Result<CsvRowReader, InputError> {
    let mut r = CsvRowReader::open(path)?;
    if T::LEGACY_TEXT {
        r = r.decode_legacy_text();
    }
    r.map_columns(T::HEADER, T::OPTIONAL_TRAILING)?;
    Ok(r)
}

/// True the first time it is asked of `path` in this process: a file is opened by
/// several readers (the launcher's scan, the ingest, the writer), and its ignored columns
/// are news once.
fn first_warning_of(path: &Path) -> bool {
    if !IGNORED_COLUMN_WARNINGS.load(std::sync::atomic::Ordering::Relaxed) {
        return false;
    }
    static WARNED: std::sync::Mutex<Vec<PathBuf>> = std::sync::Mutex::new(Vec::new());
    let mut warned = WARNED.lock().unwrap_or_else(std::sync::PoisonError::into_inner);
    if warned.iter().any(|p| p == path) {
        return false;
    }
    warned.push(path.to_path_buf());
    true
}

/// One data row: its fields (trimmed) and its 1-based line number. Columns are addressed
/// by their place in the header the reader asked for ([`CsvRowReader::map_columns`]).
#[derive(Debug)]
pub struct Row<'a> {
    pub path: &'a Path,
    pub line: u64,
    header: &'a [String],
    columns: &'a [usize],
    /// The line, valid UTF-8 (checked when read).
    text: &'a [u8],
    spans: &'a [(usize, usize)],
}

/// `str::trim`'s White_Space in ASCII: TAB, LF, VT, FF, CR and space (VT is not in
/// `u8::is_ascii_whitespace`).
fn is_ascii_white_space(b: u8) -> bool {
    matches!(b, b'\t' | b'\n' | 0x0b | 0x0c | b'\r' | b' ')
}

/// The byte range of `line[start..end].trim()`, exactly as `str::trim` (Unicode
/// White_Space) but byte-wise on the ASCII common case. `line` is valid UTF-8 and `start`,
/// `end` are char boundaries.
fn trim_span(line: &[u8], start: usize, end: usize) -> (usize, usize) {
    let (mut a, mut z) = (start, end);
    while a < z && is_ascii_white_space(line[a]) {
        a += 1;
    }
    while z > a && is_ascii_white_space(line[z - 1]) {
        z -= 1;
    }
    // A non-ASCII end may be Unicode white space (NBSP, U+2003, ...): let `trim` decide.
    if a < z && (line[a] >= 0x80 || line[z - 1] >= 0x80) {
        let inner = std::str::from_utf8(&line[a..z]).unwrap_or_default();
        let t = inner.trim_start();
        a += inner.len() - t.len();
        z = a + t.trim_end().len();
    }
    (a, z)
}

/// `s.parse::<f64>()`, bit for bit (see [`parse_f64_bytes`]).
#[cfg(test)]
fn parse_f64(s: &str) -> Result<f64, ()> {
    parse_f64_bytes(s.as_bytes())
}

/// `str::parse::<f64>` on the bytes of a `str`, bit for bit: fast_float2 takes the syntax
/// of `str::parse` and rounds correctly (Eisel-Lemire, with a big-decimal fallback), at
/// about half the cost (the tests compare the two on ~1.2 M strings).
fn parse_f64_bytes(b: &[u8]) -> Result<f64, ()> {
    fast_float2::parse::<f64, _>(b).map_err(|_| ())
}

/// A line (its line end excluded) of `out.len()` comma-separated finite floats, in one
/// pass: the values `split_fields` and [`Row::f64`] give for it, bit for bit (the same
/// parser on the same bytes, as a field without white space is its own trim). False when
/// any field is anything else (white space, an empty field, a non-finite or malformed
/// number, more or fewer fields): the caller then splits the line and names the field.
fn float_row(body: &[u8], out: &mut [f64]) -> bool {
    let n = out.len();
    let mut at = 0;
    for (k, x) in out.iter_mut().enumerate() {
        let rest = body.get(at..).unwrap_or_default();
        let Ok((v, len)) = fast_float2::parse_partial::<f64, _>(rest) else {
            return false;
        };
        let last = k + 1 == n;
        let delimited = match rest.get(len) {
            None => last,
            Some(b',') => !last,
            Some(_) => false,
        };
        if !delimited || !v.is_finite() {
            return false;
        }
        *x = v;
        at += len + 1;
    }
    true
}

impl CsvRowReader {
    /// Opens `path` and reads its header line (after any comment lines).
    pub fn open(path: &Path) -> Result<Self, InputError> {
        let file = File::open(path).map_err(|e| InputError::file(path, format!("cannot open: {e}")))?;
        let mut r = Self {
            path: path.to_path_buf(),
            reader: BufReader::with_capacity(READ_BUFFER_BYTES, file),
            header: Vec::new(),
            columns: Vec::new(),
            in_file_order: true,
            carry: Vec::new(),
            line_at: LineAt::Carry,
            spans: Vec::new(),
            line_no: 0,
            header_line: 0,
            legacy_text: false,
            legacy_lines: 0,
            first_legacy_line: None,
        };
        if !r.next_line()? {
            return Err(InputError::file(path, "empty file: no header line"));
        }
        r.header_line = r.line_no;
        r.header = r
            .line_str()
            .trim_start_matches('\u{feff}')
            .trim()
            .split(',')
            .map(|s| s.trim().to_owned())
            .collect();
        r.columns = (0..r.header.len()).collect();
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

    /// Reads the columns `expected` (of which the last `optional` may be absent) by name,
    /// wherever the file has them: row column `k` is then `expected[k]`. Columns the file
    /// has beyond them are ignored with one warning naming them. A required column
    /// missing, or one named twice, is an error naming the header line.
    pub fn map_columns(&mut self, expected: &[&str], optional: usize) -> Result<(), InputError> {
        let map = map_by_name(&self.header, expected, optional).map_err(|why| {
            self.header_error(format!(
                "header is '{}', expected '{}': {why}",
                self.header.join(","),
                expected.join(",")
            ))
        })?;
        self.use_columns(map, expected);
        Ok(())
    }

    /// Whether the header has every one of `expected` (each once).
    pub fn has_columns(&self, expected: &[&str]) -> bool {
        map_by_name(&self.header, expected, 0).is_ok()
    }

    fn use_columns(&mut self, map: ColumnMap, expected: &[&str]) {
        if !map.ignored.is_empty() && first_warning_of(&self.path) {
            tracing::warn!(
                "{}:{}: column{} '{}' not in the header '{}' of FORMATS.md: ignored",
                self.path.display(),
                self.header_line,
                if map.ignored.len() == 1 { "" } else { "s" },
                crate::error::Printable(&map.ignored.join("', '")),
                expected.join(",")
            );
        }
        self.in_file_order = map.columns.iter().copied().eq(0..self.header.len());
        self.columns = map.columns;
    }

    /// The current line's bytes, newline included.
    fn line_bytes(&self) -> &[u8] {
        match self.line_at {
            LineAt::Buffer(n) => &self.reader.buffer()[..n],
            LineAt::Carry => &self.carry,
        }
    }

    /// The current line as text, once [`Self::next_line`] has checked it is UTF-8.
    fn line_str(&self) -> &str {
        std::str::from_utf8(self.line_bytes()).unwrap_or_default()
    }

    /// Releases the current line's bytes from the read buffer.
    fn release_line(&mut self) {
        if let LineAt::Buffer(n) = self.line_at {
            self.reader.consume(n);
        }
        self.line_at = LineAt::Carry;
        self.carry.clear();
    }

    /// Reads the next line (newline included, as `read_line`) in place; false at end of
    /// file.
    fn read_line_in_place(&mut self) -> std::io::Result<bool> {
        self.release_line();
        loop {
            let avail = match self.reader.fill_buf() {
                Ok(b) => b,
                Err(e) if e.kind() == ErrorKind::Interrupted => continue,
                Err(e) => return Err(e),
            };
            if avail.is_empty() {
                return Ok(!self.carry.is_empty());
            }
            match memchr::memchr(b'\n', avail) {
                Some(i) if self.carry.is_empty() => {
                    self.line_at = LineAt::Buffer(i + 1);
                    return Ok(true);
                }
                Some(i) => {
                    self.carry.extend_from_slice(&avail[..=i]);
                    self.reader.consume(i + 1);
                    return Ok(true);
                }
                None => {
                    let n = avail.len();
                    self.carry.extend_from_slice(avail);
                    self.reader.consume(n);
                }
            }
        }
    }

    /// Reads the next non-comment, non-blank line (the header, then data lines), not yet
    /// split into fields; false at end of file. Read a data line with
    /// [`Self::float_fields`] or [`Self::row`].
    pub fn next_line(&mut self) -> Result<bool, InputError> {
        loop {
            let more = self.read_line_in_place().map_err(|e| self.read_error(&e))?;
            if !more {
                return Ok(false);
            }
            let line = self.line_bytes();
            // ASCII is UTF-8; `is_ascii` is the cheaper check of the common case.
            if !line.is_ascii() && std::str::from_utf8(line).is_err() {
                if !self.legacy_text {
                    let e = std::io::Error::new(ErrorKind::InvalidData, NOT_UTF8);
                    return Err(self.read_error(&e));
                }
                self.decode_line_from_windows_1252();
            }
            let line = self.line_bytes();
            let (a, z) = trim_span(line, 0, line.len());
            let skip = a == z || line[a] == b'#';
            self.line_no += 1;
            if !skip {
                return Ok(true);
            }
        }
    }

    /// Replaces the current line by its UTF-8 reading as Windows-1252 (which maps every
    /// byte, Latin-1's included), the encoding of a spreadsheet's CSV export on Windows.
    fn decode_line_from_windows_1252(&mut self) {
        let (text, _, _) = encoding_rs::WINDOWS_1252.decode(self.line_bytes());
        let utf8 = text.into_owned().into_bytes();
        self.release_line();
        self.carry = utf8;
        self.legacy_lines += 1;
        self.first_legacy_line.get_or_insert(self.line_no + 1);
    }

    /// Text columns may be Windows-1252 ([`CsvRecord::LEGACY_TEXT`]).
    pub fn decode_legacy_text(mut self) -> Self {
        self.legacy_text = true;
        self
    }

    /// Lines read as Windows-1252 so far, and the first of them.
    pub fn legacy_lines(&self) -> (u64, Option<u64>) {
        (self.legacy_lines, self.first_legacy_line)
    }

    /// An I/O error on the line after the last one read.
    fn read_error(&self, e: &std::io::Error) -> InputError {
        InputError::new(
            &self.path,
            Some(self.line_no + 1),
            None,
            format!("cannot read: {e}"),
        )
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
        match self.next_line() {
            Ok(false) => None,
            Err(e) => Some(Err(e)),
            Ok(true) => Some(self.row()),
        }
    }

    /// The current data line split into its fields; an error if it has the wrong number.
    pub fn row(&mut self) -> Result<Row<'_>, InputError> {
        let mut spans = std::mem::take(&mut self.spans);
        split_fields(self.line_bytes(), &mut spans);
        self.spans = spans;
        if let Some(e) = self.field_count_error(self.spans.len()) {
            return Err(e);
        }
        Ok(Row {
            path: &self.path,
            line: self.line_no,
            header: &self.header,
            columns: &self.columns,
            text: self.line_bytes(),
            spans: &self.spans,
        })
    }

    /// Fills `out` with the current data line's fields, parsed in one pass, when the
    /// header is `out.len()` columns in the order asked for and every field is a finite
    /// float without white space around it (as every writer of the contract prints them):
    /// the values [`Self::row`] and [`Row::f64`] give, bit for bit, without splitting the
    /// line.
    /// False otherwise (`out` then holds nothing of use); the caller reads the line with
    /// [`Self::row`], which names the field of any error.
    pub fn float_fields(&self, out: &mut [f64]) -> bool {
        let line = self.line_bytes();
        self.in_file_order && self.header.len() == out.len() && float_row(&line[..line_body_len(line)], out)
    }

    /// An error about column `col` of the current line, as [`Row::error`].
    pub fn field_error(&self, col: usize, message: impl Into<String>) -> InputError {
        InputError::new(
            &self.path,
            Some(self.line_no),
            column_name(&self.header, &self.columns, col),
            message,
        )
    }
}

/// The length of `line` without its line end (any run of CR/LF).
fn line_body_len(line: &[u8]) -> usize {
    let mut body_len = line.len();
    while body_len > 0 && matches!(line[body_len - 1], b'\n' | b'\r') {
        body_len -= 1;
    }
    body_len
}

/// The trimmed byte ranges of `line`'s comma-separated fields, after its line end (any
/// run of CR/LF), as `line.trim_end_matches(['\n', '\r']).split(',').map(str::trim)`.
fn split_fields(line: &[u8], spans: &mut Vec<(usize, usize)>) {
    spans.clear();
    let body_len = line_body_len(line);
    let mut start = 0;
    for comma in memchr::memchr_iter(b',', &line[..body_len]) {
        spans.push(trim_span(line, start, comma));
        start = comma + 1;
    }
    spans.push(trim_span(line, start, body_len));
}

/// The file's name of asked-for column `col`.
fn column_name<'h>(header: &'h [String], columns: &[usize], col: usize) -> Option<&'h str> {
    columns.get(col).and_then(|&c| header.get(c)).map(String::as_str)
}

impl<'a> Row<'a> {
    /// The trimmed bytes of column `col` (empty for an absent optional column).
    fn field_bytes(&self, col: usize) -> &'a [u8] {
        match self.columns.get(col).and_then(|&c| self.spans.get(c)) {
            Some(&(a, z)) => &self.text[a..z],
            None => &[],
        }
    }

    /// Whether the file has column `col` (an optional column may be absent).
    pub fn has(&self, col: usize) -> bool {
        self.columns.get(col).is_some_and(|&c| c != ABSENT)
    }

    /// The trimmed text of column `col` (a UTF-8 line cut at ASCII commas and at the ends
    /// of white space is UTF-8).
    fn field(&self, col: usize) -> &'a str {
        std::str::from_utf8(self.field_bytes(col)).unwrap_or_default()
    }

    pub fn error(&self, col: usize, message: impl Into<String>) -> InputError {
        InputError::new(
            self.path,
            Some(self.line),
            column_name(self.header, self.columns, col),
            message,
        )
    }

    /// A finite float in column `col`.
    pub fn f64(&self, col: usize) -> Result<f64, InputError> {
        let b = self.field_bytes(col);
        if b.is_empty() {
            return Err(self.error(col, "empty"));
        }
        match parse_f64_bytes(b) {
            Ok(v) if v.is_finite() => Ok(v),
            Ok(_) => Err(self.error(col, format!("not a finite number: '{}'", self.field(col)))),
            Err(()) => Err(self.error(col, format!("not a number: '{}'", self.field(col)))),
        }
    }

    /// A non-empty text field.
    pub fn text(&self, col: usize) -> Result<String, InputError> {
        let s = self.field(col);
        if s.is_empty() {
            Err(self.error(col, "empty"))
        } else {
            Ok(s.to_owned())
        }
    }

    /// A text field that may be empty.
    pub fn text_or_empty(&self, col: usize) -> String {
        self.field(col).to_owned()
    }

    pub fn len(&self) -> usize {
        self.spans.len()
    }

    pub fn is_empty(&self) -> bool {
        self.spans.is_empty()
    }
}

/// A record type of one CSV file of the contract.
pub trait CsvRecord: Sized {
    /// The contract's header: the columns read (by name) and written (in this order).
    const HEADER: &'static [&'static str];
    /// Parses one row; the header was already checked.
    fn parse(row: &Row<'_>) -> Result<Self, InputError>;
    /// Writes the fields (no newline).
    fn write_fields(&self, out: &mut String);
    /// How many trailing columns of `HEADER` may be absent (FORMATS.md's `[,clock]`).
    const OPTIONAL_TRAILING: usize = 0;
    /// Whether the file has free-text columns a spreadsheet may have saved in its
    /// Windows code page: a line that is not UTF-8 is then read as Windows-1252 (logged
    /// with its line and count) instead of refused. Numeric files stay strict: there, a
    /// byte that is not UTF-8 is corruption.
    const LEGACY_TEXT: bool = false;
    /// Time or distance that must not decrease from row to row, if the file has one.
    fn order_key(&self) -> Option<(f64, usize)> {
        None
    }
}

/// Reads a whole (small) CSV file of records, checking header and row order.
pub fn read_all<T: CsvRecord>(path: &Path) -> Result<Vec<T>, InputError> {
    read_all_checked(path, true)
}

/// [`read_all`] without the row-order check, for files whose order a reader can restore.
pub fn read_all_any_order<T: CsvRecord>(path: &Path) -> Result<Vec<T>, InputError> {
    read_all_checked(path, false)
}

fn read_all_checked<T: CsvRecord>(path: &Path, check_order: bool) -> Result<Vec<T>, InputError> {
    let mut r = open_records::<T>(path)?;
    let mut out = Vec::new();
    let mut last: Option<f64> = None;
    while let Some(row) = r.next_row() {
        let row = row?;
        let rec = T::parse(&row)?;
        if let Some((key, col)) = rec.order_key().filter(|_| check_order) {
            if let Some(prev) = last {
                if key < prev {
                    return Err(row.error(col, format!("goes backwards: {key} after {prev}")));
                }
            }
            last = Some(key);
        }
        out.push(rec);
    }
    if let (n, Some(first)) = r.legacy_lines() {
        tracing::warn!(
            "{}:{first}: not UTF-8 on {n} of its lines (the first here): their text was read as Windows-1252 (Latin-1)",
            path.display()
        );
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

#[cfg(test)]
#[path = "csvio_tests.rs"]
mod tests;
