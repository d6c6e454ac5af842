//! The in-place reader against the `String` + `split` + `str::parse` one it replaced:
//! same floats bit for bit, same fields, same lines, same errors.

use super::*;
use std::io::Cursor;

/// splitmix64: a fixed, dependency-free stream of test cases.
struct Mix(u64);

impl Mix {
    fn next(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9e37_79b9_7f4a_7c15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
        z ^ (z >> 31)
    }
    fn below(&mut self, n: u64) -> u64 {
        self.next() % n
    }
    fn digits(&mut self, n: u64) -> String {
        (0..n).map(|_| char::from(b'0' + self.below(10) as u8)).collect()
    }
}

/// Both parse or both refuse; parsed values have the same bits (any NaN matches NaN, as
/// the readers refuse every NaN alike).
fn assert_same_parse(s: &str) {
    let want = s.parse::<f64>();
    let got = parse_f64(s);
    match (want, got) {
        (Ok(a), Ok(b)) => assert!(
            a.to_bits() == b.to_bits() || (a.is_nan() && b.is_nan()),
            "'{s}': std {a:e} ({:#x}), ours {b:e} ({:#x})",
            a.to_bits(),
            b.to_bits()
        ),
        (Err(_), Err(())) => {}
        (a, b) => panic!("'{s}': std {a:?}, ours {b:?}"),
    }
}

/// `a + b` for non-negative fixed-point decimals with the same number of fraction digits.
fn add_decimals(a: &str, b: &str) -> String {
    let (ai, af) = a.split_once('.').unwrap();
    let (bi, bf) = b.split_once('.').unwrap();
    assert_eq!(af.len(), bf.len());
    let width = ai.len().max(bi.len());
    let a_digits = format!("{ai:0>width$}{af}");
    let b_digits = format!("{bi:0>width$}{bf}");
    let mut out = Vec::with_capacity(a_digits.len() + 1);
    let mut carry = 0;
    for (x, y) in a_digits.bytes().rev().zip(b_digits.bytes().rev()) {
        let d = (x - b'0') + (y - b'0') + carry;
        out.push(b'0' + d % 10);
        carry = d / 10;
    }
    if carry > 0 {
        out.push(b'1');
    }
    out.reverse();
    let digits = String::from_utf8(out).unwrap();
    let int_len = digits.len() - af.len();
    format!("{}.{}", &digits[..int_len], &digits[int_len..])
}

#[test]
fn parse_f64_is_bit_identical_to_str_parse_on_edge_cases() {
    let cases = [
        "0",
        "-0",
        "+0",
        "0.0",
        "-0.0",
        "00000",
        "0e0",
        "0e-999999",
        "1",
        "-1",
        "+1",
        "1.",
        ".5",
        "-.5",
        "+.5e-3",
        "5.e2",
        "1e5",
        "1E5",
        "1e+5",
        "1e-5",
        "1e05",
        "1e+0309",
        "1e308",
        "1e309",
        "-1e309",
        "1e-400",
        "1e400",
        "2.2250738585072011e-308",
        "2.2250738585072012e-308",
        "4.9406564584124654e-324",
        "2.4703282292062327e-324",
        "2.4703282292062328e-324",
        "1.7976931348623157e308",
        "1.7976931348623158e308",
        "1.7976931348623159e308",
        "9007199254740993",
        "9007199254740992.5",
        "1.00000000000000011102230246251565404236316680908203125",
        "1.00000000000000011102230246251565404236316680908203124",
        "1.00000000000000011102230246251565404236316680908203126",
        "0.1",
        "0.30000000000000004",
        "123456789012345678901234567890",
        "-0.000000000000000000000000000001",
        "0.0000006827276378032316",
        "-0.009791901906415159",
        "inf",
        "-inf",
        "+inf",
        "Inf",
        "INF",
        "infinity",
        "INFINITY",
        "-Infinity",
        "+infinity",
        "nan",
        "NaN",
        "NAN",
        "-nan",
        "+nan",
        "infinit",
        "infx",
        "nanx",
        "in",
        "na",
        "",
        ".",
        "+",
        "-",
        "e",
        "e5",
        ".e5",
        "1e",
        "1e+",
        "1e-",
        "1..2",
        "1.2.3",
        "--1",
        "+-1",
        "-+1",
        "0x1p3",
        "0x10",
        "1_000",
        " 1",
        "1 ",
        "1,0",
        "1d5",
        "1f",
        "1e5.5",
        "\u{661}",
        "\u{a0}1",
        "1\u{a0}",
        "١.٥",
        "9007199254740992",
        "9007199254740993",
        "-0.9007199254740992",
        "0.9007199254740993",
        "0.0000000000000000000001",
        "0.00000000000000000000001",
        "-9007199254740992e0",
        "00000000000000000000000000001.5",
        "1.0000000000000000000000",
        "1.00000000000000000000000",
    ];
    for s in cases {
        assert_same_parse(s);
    }
}

#[test]
fn parse_f64_is_bit_identical_to_str_parse_on_generated_strings() {
    let mut mix = Mix(7);
    for _ in 0..200_000 {
        // Every finite and non-finite bit pattern as the writers print it, and in other
        // notations with shorter or longer (over-precise) mantissas.
        let x = f64::from_bits(mix.next());
        let precision = mix.below(40) as usize;
        for s in [
            format!("{x}"),
            format!("{x:e}"),
            format!("{x:E}"),
            format!("{x:?}"),
            format!("{x:.precision$e}"),
        ] {
            assert_same_parse(&s);
        }
    }
    for _ in 0..200_000 {
        // Random syntax: sign, leading zeros, long integer and fraction parts, exponents
        // near and past the range limits.
        let sign = ["", "+", "-"][mix.below(3) as usize];
        let int_len = mix.below(30);
        let int_part = mix.digits(int_len);
        let frac = match mix.below(3) {
            0 => String::new(),
            1 => ".".into(),
            _ => {
                let frac_len = mix.below(30);
                format!(".{}", mix.digits(frac_len))
            }
        };
        let exp = match mix.below(4) {
            0 => String::new(),
            _ => format!(
                "{}{}{}",
                ["e", "E"][mix.below(2) as usize],
                ["", "+", "-"][mix.below(3) as usize],
                mix.below(400)
            ),
        };
        assert_same_parse(&format!("{sign}{int_part}{frac}{exp}"));
    }
}

/// m with a decimal point k digits from its right (zeros prepended as needed).
fn with_point(m: u64, k: usize) -> String {
    let digits = m.to_string();
    if k >= digits.len() {
        format!("0.{}{digits}", "0".repeat(k - digits.len()))
    } else {
        format!("{}.{}", &digits[..digits.len() - k], &digits[digits.len() - k..])
    }
}

#[test]
fn parse_f64_is_bit_identical_to_str_parse_on_plain_decimals_of_up_to_20_digits() {
    // Integers m over the whole u64 range, around 2^53 and small, with 0 to 30 fraction
    // digits: both sides of every limit of the integer paths (m <= 2^53 and k <= 22 for
    // the exact quotient, 19 digits and k <= 27 for the rounded one), as the sensor
    // files' values fall.
    let mut mix = Mix(5);
    for _ in 0..300_000 {
        let m = match mix.below(4) {
            0 => mix.below(1 << 54),
            1 => (1 << 53) - 2 + mix.below(5),
            2 => mix.next(),
            _ => mix.below(1_000_000),
        };
        let s = with_point(m, mix.below(31) as usize);
        assert_same_parse(&s);
        assert_same_parse(&format!("-{s}"));
    }
}

#[test]
fn parse_f64_rounds_short_midpoints_between_doubles_like_str_parse() {
    // (2a + 1) / 2^t with a 53-bit a is exactly halfway between two doubles; written as
    // (2a + 1)·5^t with t fraction digits it has at most 20 digits, so the integer
    // rounding path decides the tie (to even). One unit either side must not tie.
    let mut mix = Mix(13);
    for _ in 0..100_000 {
        let a = (1u64 << 52) + mix.below(1 << 52);
        let t = mix.below(5) as u32;
        let m = (2 * a + 1) * 5u64.pow(t);
        for n in [m - 1, m, m + 1] {
            assert_same_parse(&with_point(n, t as usize));
        }
    }
}

#[test]
fn parse_f64_rounds_long_mantissas_at_halfway_points_like_str_parse() {
    // The exact midpoint between two neighbouring doubles, and that midpoint nudged by one
    // unit in its last digit either way: the hardest inputs for correct rounding (they
    // need the big-decimal fallback, hundreds of digits).
    let mut mix = Mix(11);
    for _ in 0..3_000 {
        // Normal doubles from 2^-1000 up: the half ulp is itself a double, and 1100
        // fraction digits hold both expansions exactly.
        let exp_bits = 24 + mix.below(2046 - 24);
        let x = f64::from_bits((exp_bits << 52) | (mix.next() >> 12));
        let half_ulp = (x.next_up() - x) / 2.0;
        let mid = add_decimals(&format!("{x:.1100}"), &format!("{half_ulp:.1100}"));
        // A midpoint of doubles ≥ 2^53 is an integer ("1234." once trimmed).
        let mid = mid.trim_end_matches('0').trim_end_matches('.');
        assert_same_parse(mid);
        let (head, last) = mid.split_at(mid.len() - 1);
        if let Some(below) = last.as_bytes()[0].checked_sub(b'1') {
            assert_same_parse(&format!("{head}{}", char::from(below + b'0')));
        }
        let above = if mid.contains('.') {
            format!("{mid}1")
        } else {
            format!("{mid}.1")
        };
        assert_same_parse(&above);
    }
}

/// The fields as the reader before this one split them.
fn split_like_before(line: &str) -> Vec<&str> {
    line.trim_end_matches(['\n', '\r'])
        .split(',')
        .map(str::trim)
        .collect()
}

fn reader_over(dir: &tempfile::TempDir, bytes: &[u8]) -> CsvRowReader {
    let path = dir.path().join("x.csv");
    std::fs::write(&path, bytes).unwrap();
    CsvRowReader::open(&path).unwrap()
}

#[test]
fn fields_are_split_and_trimmed_exactly_like_str_split_and_trim() {
    let lines = [
        "a,b,c\n",
        " 1 ,\t2\t, 3\r\n",
        "1,2,3\r\r\n",
        "1,,\n",
        ",,\n",
        "1,2,3,4\n",
        "\u{a0}1\u{a0},\u{2003}2 \u{2003},\u{b}3\u{c}\n",
        "\u{85}x\u{85}, é ,ü\u{a0}ü\n",
        "1,2,\u{3000}\n",
        "1,2,3",
    ];
    let d = tempfile::tempdir().unwrap();
    let mut r = reader_over(&d, lines.concat().as_bytes());
    for (k, want_line) in lines.iter().enumerate().skip(1) {
        let row = match r.next_row().unwrap() {
            Ok(row) => (0..row.len()).map(|c| row.text_or_empty(c)).collect::<Vec<_>>(),
            Err(e) => vec![e.to_string()],
        };
        let want = split_like_before(want_line);
        if want.len() == 3 {
            assert_eq!(row, want, "line {}", k + 1);
        } else {
            let path = d.path().join("x.csv");
            assert_eq!(
                row,
                [format!(
                    "{}:{}: 4 fields, the header has 3",
                    path.display(),
                    k + 1
                )]
            );
        }
    }
    assert!(r.next_row().is_none());
    assert_eq!(r.line(), lines.len() as u64);
}

#[test]
fn blank_and_comment_lines_are_skipped_with_exact_line_numbers() {
    let text = "# c\nt,x\n\n  # indented\n\u{a0}\n\t\r\n1,2\n\u{2003}#x\n3,4\r\n\n";
    let d = tempfile::tempdir().unwrap();
    let mut r = reader_over(&d, text.as_bytes());
    assert_eq!(r.header(), ["t", "x"]);
    assert_eq!(r.header_line, 2);
    let mut got = Vec::new();
    while let Some(row) = r.next_row() {
        let row = row.unwrap();
        got.push((row.line, row.f64(0).unwrap(), row.f64(1).unwrap()));
    }
    assert_eq!(got, [(7, 1.0, 2.0), (9, 3.0, 4.0)]);
}

#[test]
fn lines_straddling_buffer_fills_read_whole() {
    // Rows of varied length and a few longer than the whole read buffer, so lines end at
    // every offset of a fill and some span several fills.
    let mut mix = Mix(3);
    let mut text = String::from("t,a,b\n");
    let mut want = Vec::new();
    for i in 0..30_000u64 {
        let pad = if i % 5_000 == 17 {
            READ_BUFFER_BYTES + 100
        } else {
            mix.below(300) as usize
        };
        let b = format!("{}{}", "9".repeat(pad), i);
        if i % 7_000 == 3 {
            text += &format!("# {}\n", "c".repeat(READ_BUFFER_BYTES * 2));
        }
        text += &format!("{i},{},{b}\n", mix.below(1000));
        want.push(b);
    }
    let d = tempfile::tempdir().unwrap();
    let mut r = reader_over(&d, text.as_bytes());
    let mut i = 0;
    while let Some(row) = r.next_row() {
        let row = row.unwrap();
        assert_eq!(row.f64(0).unwrap(), i as f64);
        assert_eq!(row.text(2).unwrap(), want[i], "row {i}");
        i += 1;
    }
    assert_eq!(i, want.len());
}

#[test]
fn a_line_that_is_not_utf8_gives_the_message_read_line_gave() {
    let mut s = String::new();
    let read_line_error = Cursor::new(b"0,\xff\n")
        .read_line(&mut s)
        .unwrap_err()
        .to_string();
    let d = tempfile::tempdir().unwrap();
    let mut r = reader_over(&d, b"t,x\n0,1\n\n0,\xff\n");
    assert!(r.next_row().unwrap().is_ok());
    let e = r.next_row().unwrap().unwrap_err();
    assert_eq!(
        e.to_string(),
        format!(
            "{}:4: cannot read: {read_line_error}",
            d.path().join("x.csv").display()
        )
    );
}

#[test]
fn value_errors_quote_the_trimmed_field() {
    let d = tempfile::tempdir().unwrap();
    let mut r = reader_over(&d, b"t,x\n 1e400 , abc \n");
    let row = r.next_row().unwrap().unwrap();
    let path = d.path().join("x.csv");
    assert_eq!(
        row.f64(0).unwrap_err().to_string(),
        format!("{}:2: field 't': not a finite number: '1e400'", path.display())
    );
    assert_eq!(
        row.f64(1).unwrap_err().to_string(),
        format!("{}:2: field 'x': not a number: 'abc'", path.display())
    );
}

#[test]
fn a_line_of_floats_is_read_in_one_pass_to_the_same_bits_and_anything_else_is_left_to_the_split() {
    // Lines of 4 fields: floats as the writers print them (Rust's shortest round trip),
    // in other notations (exponents, signs, long mantissas), and in forms the one pass must
    // leave to the split: white space, empty, non-finite or malformed fields, too many or
    // too few fields.
    let mut mix = Mix(11);
    let mut text = String::from("a,b,c,d\n");
    let mut plain = Vec::new();
    for _ in 0..50_000 {
        let mut is_plain = true;
        let mut fields: Vec<String> = (0..4)
            .map(|_| {
                // Uniform in ±1e6, and at the scale of 1 kHz increments (~1e-7).
                let x = ((mix.next() >> 11) as f64 / (1u64 << 53) as f64 - 0.5) * 2e6;
                let x = if mix.below(2) == 0 { x } else { x * 1e-13 };
                let (field, one_pass) = match mix.below(16) {
                    0 => (format!(" {x}"), false),
                    1 => (format!("{x}\t"), false),
                    2 => (["inf", "-inf", "NaN"][mix.below(3) as usize].to_string(), false),
                    3 => (format!("{x}x"), false),
                    4 => (format!("{x:e}"), true),
                    5 => (format!("{x:E}"), true),
                    6 => (format!("+{}", x.abs()), true),
                    7 => (format!("{}.", (x.abs() * 1e3).round()), true),
                    8 => (with_point(mix.next(), mix.below(40) as usize), true),
                    _ => (format!("{x}"), true),
                };
                is_plain &= one_pass;
                field
            })
            .collect();
        match mix.below(40) {
            0 => fields[mix.below(4) as usize].clear(),
            1 => fields.push("1".into()),
            2 => {
                fields.pop();
            }
            _ => {}
        }
        let empty = fields.iter().any(String::is_empty);
        is_plain &= fields.len() == 4 && !empty;
        plain.push(is_plain);
        text += &fields.join(",");
        text += ["\n", "\r\n"][mix.below(2) as usize];
    }
    let d = tempfile::tempdir().unwrap();
    let mut r = reader_over(&d, text.as_bytes());
    let (mut one_pass, mut rows) = (0, 0);
    for want_plain in plain {
        assert!(r.next_line().unwrap());
        let mut fast = [0.0; 4];
        let took = r.float_fields(&mut fast);
        let line = r.line();
        let split: Result<Vec<f64>, String> = match r.row() {
            Ok(row) => (0..4).map(|c| row.f64(c).map_err(|e| e.to_string())).collect(),
            Err(e) => Err(e.to_string()),
        };
        if took {
            let split = split
                .as_ref()
                .unwrap_or_else(|e| panic!("line {line}: one pass read it, the split: {e}"));
            assert!(
                fast.iter()
                    .zip(split.iter())
                    .all(|(a, b)| a.to_bits() == b.to_bits()),
                "line {line}: one pass {fast:?}, split {split:?}"
            );
            one_pass += 1;
        }
        // Every line of floats without white space takes the one pass, and no other.
        assert_eq!(took, want_plain, "line {line}: '{}'", r.line_str().trim_end());
        rows += 1;
    }
    assert!(!r.next_line().unwrap());
    assert!(one_pass > rows / 4, "{one_pass} of {rows} lines in one pass");
    assert!(one_pass < rows, "no line was left to the split");
}
