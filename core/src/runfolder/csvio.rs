//! The CSV dialect of FORMATS.md: comma separated, one header line, `#` starts a comment
//! line, `.` decimal point, no quoting. Read line by line with exact line numbers so every
//! error names file, line and field; written with shortest round-trip floats.
//!
//! Reading is allocation-free per row: a line is used in place in the read buffer (copied
//! only when it straddles two buffer fills), its field boundaries go to a reused vector,
//! and floats are parsed straight from the field bytes.

use crate::InputError;
use std::fs::File;
use std::io::{BufRead, BufReader, BufWriter, ErrorKind, Write};
use std::path::{Path, PathBuf};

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

/// One data row: its fields (trimmed) and its 1-based line number.
#[derive(Debug)]
pub struct Row<'a> {
    pub path: &'a Path,
    pub line: u64,
    header: &'a [String],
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

/// `str::parse::<f64>` on the bytes of a `str`, bit for bit, faster. A plain decimal
/// (`[+-]digits[.digits]`, the writers' form) of at most 19 significant digits and 27
/// fraction digits is read once into an integer m and k fraction digits and rounded
/// exactly (Clinger's fast path, else an integer division). Anything else (exponents,
/// `inf`, `nan`, more digits, bad syntax) goes to a correctly rounded parser that takes
/// the syntax of `str::parse` (Eisel-Lemire with a big-decimal fallback).
fn parse_f64_bytes(b: &[u8]) -> Result<f64, ()> {
    let exact = scan_plain_decimal(b).and_then(|d| {
        let v = exact_quotient(d.m, d.frac_digits).or_else(|| rounded_quotient(d.m, d.frac_digits))?;
        Some(if d.negative { -v } else { v })
    });
    match exact {
        Some(v) => Ok(v),
        None => fast_float2::parse::<f64, _>(b).map_err(|_| ()),
    }
}

/// A plain decimal read into an integer: the value is ±m / 10^frac_digits.
#[derive(Debug, Clone, Copy)]
struct PlainDecimal {
    negative: bool,
    m: u64,
    frac_digits: usize,
}

/// 10^k for k <= 22: every one is exact in a double (5^22 < 2^53).
const EXACT_POWERS_OF_TEN: [f64; 23] = [
    1e0, 1e1, 1e2, 1e3, 1e4, 1e5, 1e6, 1e7, 1e8, 1e9, 1e10, 1e11, 1e12, 1e13, 1e14, 1e15, 1e16, 1e17, 1e18,
    1e19, 1e20, 1e21, 1e22,
];

/// The next decimal digit at `b[i]`, if any.
fn digit_at(b: &[u8], i: usize) -> Option<u64> {
    let d = b.get(i)?.wrapping_sub(b'0');
    (d < 10).then_some(u64::from(d))
}

/// The 8 bytes at `b[i..]` as a little-endian word, if there are 8.
fn word_at(b: &[u8], i: usize) -> Option<u64> {
    let w: [u8; 8] = b.get(i..i + 8)?.try_into().ok()?;
    Some(u64::from_le_bytes(w))
}

/// Whether all 8 bytes of `w` are ASCII digits (SWAR, as in Lemire's fast_float).
fn is_8_digits(w: u64) -> bool {
    let a = w.wrapping_add(0x4646_4646_4646_4646);
    let b = w.wrapping_sub(0x3030_3030_3030_3030);
    (a | b) & 0x8080_8080_8080_8080 == 0
}

/// The value of 8 ASCII digits, first digit most significant (SWAR: pairs, then
/// quadruples, then the two halves; Lemire's fast_float `parse_eight_digits_unrolled`).
fn value_of_8_digits(w: u64) -> u64 {
    const MASK: u64 = 0x0000_00ff_0000_00ff;
    const MUL1: u64 = 0x000f_4240_0000_0064; // 100 + (1_000_000 << 32)
    const MUL2: u64 = 0x0000_2710_0000_0001; // 1 + (10_000 << 32)
    let w = w.wrapping_sub(0x3030_3030_3030_3030);
    let w = w.wrapping_mul(10).wrapping_add(w >> 8);
    let w1 = (w & MASK).wrapping_mul(MUL1);
    let w2 = ((w >> 16) & MASK).wrapping_mul(MUL2);
    u64::from((w1.wrapping_add(w2) >> 32) as u32)
}

/// The largest integer below which every integer is an exact double.
const MAX_EXACT_INTEGER: u64 = 1 << 53;

/// Appends the digits at `b[*i..]` to `m` (m·10^n + digits), 8 at a time while they fit;
/// the number of digits, or None when m would pass 2^64 (more than 19 significant digits).
fn append_digits(b: &[u8], i: &mut usize, m: &mut u64) -> Option<usize> {
    // Below 10^11, m·10^8 + 10^8 stays under 2^64.
    const SWAR_SAFE: u64 = 100_000_000_000;
    // Below this, m·10 + 9 stays under 2^64.
    const DIGIT_SAFE: u64 = (u64::MAX - 9) / 10;
    let start = *i;
    while *m < SWAR_SAFE {
        match word_at(b, *i).filter(|w| is_8_digits(*w)) {
            Some(w) => {
                *m = *m * 100_000_000 + value_of_8_digits(w);
                *i += 8;
            }
            None => break,
        }
    }
    while let Some(d) = digit_at(b, *i) {
        if *m > DIGIT_SAFE {
            return None;
        }
        *m = *m * 10 + d;
        *i += 1;
    }
    Some(*i - start)
}

/// `[+-]digits[.digits]` with at least one digit and at most 19 significant ones; None
/// for anything else.
fn scan_plain_decimal(b: &[u8]) -> Option<PlainDecimal> {
    let (negative, mut i) = match b.first()? {
        b'-' => (true, 1),
        b'+' => (false, 1),
        _ => (false, 0),
    };
    let mut m: u64 = 0;
    let int_digits = append_digits(b, &mut i, &mut m)?;
    let mut frac_digits = 0;
    if b.get(i) == Some(&b'.') {
        i += 1;
        frac_digits = append_digits(b, &mut i, &mut m)?;
    }
    if i != b.len() || int_digits + frac_digits == 0 {
        return None;
    }
    Some(PlainDecimal {
        negative,
        m,
        frac_digits,
    })
}

/// m / 10^k when m <= 2^53 and k <= 22: m and 10^k are then exact doubles and one IEEE
/// division rounds the quotient correctly (Clinger 1990, the fast path of every correct
/// parser).
fn exact_quotient(m: u64, k: usize) -> Option<f64> {
    if m > MAX_EXACT_INTEGER {
        return None;
    }
    Some(m as f64 / *EXACT_POWERS_OF_TEN.get(k)?)
}

/// The most fraction digits [`rounded_quotient`] takes: 5^27 < 2^64.
const MAX_ROUNDED_FRACTION_DIGITS: usize = 27;

/// 5^k for k <= 27.
const POWERS_OF_FIVE: [u64; MAX_ROUNDED_FRACTION_DIGITS + 1] = {
    let mut p = [1u64; MAX_ROUNDED_FRACTION_DIGITS + 1];
    let mut k = 1;
    while k < p.len() {
        p[k] = p[k - 1] * 5;
        k += 1;
    }
    p
};

/// m / 10^k = (m / 5^k) · 2^-k rounded to nearest, ties to even, for 0 < m < 2^64 and
/// k <= 27, from the exact integer quotient and remainder: the 54 leading bits of
/// m·2^s / 5^k (a round bit past the 53 kept) and whether anything is left below them
/// decide the rounding (IEEE 754 round-half-even). The result is a normal double (it
/// lies in [2^-90, 2^64)), so scaling by a power of two is exact and rounds nothing again.
fn rounded_quotient(m: u64, k: usize) -> Option<f64> {
    if m == 0 {
        return None;
    }
    let divisor = u128::from(*POWERS_OF_FIVE.get(k)?);
    // m·2^s / 5^k in [2^62, 2^64): enough bits to round, and a quotient that fits one
    // hardware 128-by-64 division (the runtime's u128 division takes it when it can).
    let (m_bits, d_bits) = (64 - m.leading_zeros(), 128 - divisor.leading_zeros());
    let s = 63 + d_bits - m_bits;
    let n = u128::from(m) << s;
    let (q, r) = (n / divisor, n % divisor);
    let drop = (128 - q.leading_zeros()) - 54;
    let below = r != 0 || q & ((1u128 << drop) - 1) != 0;
    let q54 = (q >> drop) as u64;
    let round_bit = q54 & 1 == 1;
    let mut q53 = q54 >> 1;
    if round_bit && (below || q53 & 1 == 1) {
        q53 += 1;
    }
    // value = q53 · 2^(drop + 1 − s − k); q53 <= 2^53 is exact.
    let e = i64::from(drop) + 1 - i64::from(s) - k as i64;
    let scale = f64::from_bits(((1023 + e) as u64) << 52);
    Some(q53 as f64 * scale)
}

impl CsvRowReader {
    /// Opens `path` and reads its header line (after any comment lines).
    pub fn open(path: &Path) -> Result<Self, InputError> {
        let file = File::open(path).map_err(|e| InputError::file(path, format!("cannot open: {e}")))?;
        let mut r = Self {
            path: path.to_path_buf(),
            reader: BufReader::with_capacity(READ_BUFFER_BYTES, file),
            header: Vec::new(),
            carry: Vec::new(),
            line_at: LineAt::Carry,
            spans: Vec::new(),
            line_no: 0,
            header_line: 0,
            legacy_text: false,
            legacy_lines: 0,
            first_legacy_line: None,
        };
        if !r.advance()? {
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

    /// The current line's bytes, newline included.
    fn line_bytes(&self) -> &[u8] {
        match self.line_at {
            LineAt::Buffer(n) => &self.reader.buffer()[..n],
            LineAt::Carry => &self.carry,
        }
    }

    /// The current line as text, once [`Self::advance`] has checked it is UTF-8.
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

    /// Reads the next non-comment, non-blank line and splits it into `spans`; false at
    /// end of file.
    fn advance(&mut self) -> Result<bool, InputError> {
        let mut spans = std::mem::take(&mut self.spans);
        let found = self.advance_into(&mut spans);
        self.spans = spans;
        found
    }

    fn advance_into(&mut self, spans: &mut Vec<(usize, usize)>) -> Result<bool, InputError> {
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
            if !skip {
                split_fields(line, spans);
            }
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
        match self.advance() {
            Ok(false) => None,
            Err(e) => Some(Err(e)),
            Ok(true) => {
                if let Some(e) = self.field_count_error(self.spans.len()) {
                    return Some(Err(e));
                }
                Some(Ok(Row {
                    path: &self.path,
                    line: self.line_no,
                    header: &self.header,
                    text: self.line_bytes(),
                    spans: &self.spans,
                }))
            }
        }
    }
}

/// The trimmed byte ranges of `line`'s comma-separated fields, after its line end (any
/// run of CR/LF), as `line.trim_end_matches(['\n', '\r']).split(',').map(str::trim)`.
fn split_fields(line: &[u8], spans: &mut Vec<(usize, usize)>) {
    spans.clear();
    let mut body_len = line.len();
    while body_len > 0 && matches!(line[body_len - 1], b'\n' | b'\r') {
        body_len -= 1;
    }
    let mut start = 0;
    for comma in memchr::memchr_iter(b',', &line[..body_len]) {
        spans.push(trim_span(line, start, comma));
        start = comma + 1;
    }
    spans.push(trim_span(line, start, body_len));
}

impl<'a> Row<'a> {
    /// The trimmed bytes of column `col`.
    fn field_bytes(&self, col: usize) -> &'a [u8] {
        let (a, z) = self.spans[col];
        &self.text[a..z]
    }

    /// The trimmed text of column `col` (a UTF-8 line cut at ASCII commas and at the ends
    /// of white space is UTF-8).
    fn field(&self, col: usize) -> &'a str {
        std::str::from_utf8(self.field_bytes(col)).unwrap_or_default()
    }

    pub fn error(&self, col: usize, message: impl Into<String>) -> InputError {
        InputError::new(self.path, Some(self.line), Some(&self.header[col]), message)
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
    /// The exact header.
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
    let mut r = CsvRowReader::open(path)?;
    if T::LEGACY_TEXT {
        r = r.decode_legacy_text();
    }
    r.expect_header(T::HEADER, T::OPTIONAL_TRAILING)?;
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
