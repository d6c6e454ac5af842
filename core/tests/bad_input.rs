//! Every bad input to the run-folder readers, with the exact error text it must give
//! (`file:line: field 'x': message`), and exact write → read round trips of every record.

use pignav_core::runfolder::{
    read_all, write_csv, write_imu, write_odometer, AgmRecord, CsvRecord, FeatureOut, FeatureRecord,
    FeatureTruth, ImuForm, ImuReader, ImuRecord, JunctionRow, JunctionTruth, Landmark, OdometerReader,
    OdometerRecord, RunConfig, RunFolder, TallyRow, TrajectoryRow, TruthRow, MAX_WHEELS,
};
use pignav_core::InputError;
use std::fmt::Debug;
use std::path::{Path, PathBuf};

const RATES: &str = "t,gx,gy,gz,ax,ay,az\n";
const INCREMENTS: &str = "t,dthx,dthy,dthz,dvx,dvy,dvz\n";
const REST: &str = "0,0,0,0,0,-9.8";

/// The FORMATS.md example `run.toml`; line numbers below refer to it.
const GOOD_TOML: &str = pignav_core::runfolder::FORMATS_EXAMPLE;

fn write(dir: &Path, name: &str, text: impl AsRef<[u8]>) -> PathBuf {
    let p = dir.join(name);
    std::fs::write(&p, text).unwrap();
    p
}

/// The first error of a stream, after draining the good rows before it.
fn first_error<T: Debug>(rows: impl Iterator<Item = Result<T, InputError>>) -> String {
    for r in rows {
        if let Err(e) = r {
            return e.to_string();
        }
    }
    panic!("no error in the stream");
}

/// Writes `text` as imu.csv and returns the first error of opening or reading it.
fn imu_error(text: &str) -> (PathBuf, String) {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path();
    let p = write(dir, "imu.csv", text);
    let msg = match ImuReader::open(&p) {
        Err(e) => e.to_string(),
        Ok(r) => first_error(r),
    };
    (p, msg)
}

fn odometer_error(text: &str) -> (PathBuf, String) {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path();
    let p = write(dir, "odometer.csv", text);
    let msg = match OdometerReader::open(&p) {
        Err(e) => e.to_string(),
        Ok(r) => first_error(r),
    };
    (p, msg)
}

fn read_error<T: CsvRecord + Debug>(name: &str, text: &str) -> (PathBuf, String) {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path();
    let p = write(dir, name, text);
    (p.clone(), read_all::<T>(&p).unwrap_err().to_string())
}

fn toml_error(text: &str) -> (PathBuf, String) {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path();
    let p = write(dir, "run.toml", text);
    (p.clone(), RunConfig::read(&p).unwrap_err().to_string())
}

fn imu_rows(ts: &[f64]) -> String {
    let mut s = RATES.to_owned();
    for t in ts {
        s.push_str(&format!("{t},{REST}\n"));
    }
    s
}

// ---- numbers and fields ----

#[test]
fn malformed_number_names_line_field_and_text() {
    let (p, e) = imu_error(&format!("{RATES}0,{REST}\n0.01,abc,0,0,0,0,-9.8\n"));
    assert_eq!(e, format!("{}:3: field 'gx': not a number: 'abc'", p.display()));
    let (p, e) = imu_error(&format!("{RATES}0,{REST}\n0.01,0,0,0,0,0,-9.8.1\n"));
    assert_eq!(
        e,
        format!("{}:3: field 'az': not a number: '-9.8.1'", p.display())
    );
    let (p, e) = odometer_error("t,d1,d2\n0,0,0\n0.1,0.1,1e\n");
    assert_eq!(e, format!("{}:3: field 'd2': not a number: '1e'", p.display()));
    let (p, e) = read_error::<AgmRecord>("agm.csv", "t,id,lat,lon,h\n12,A1,45,-75,8O\n");
    assert_eq!(e, format!("{}:2: field 'h': not a number: '8O'", p.display()));
}

#[test]
fn empty_field_is_reported_as_empty() {
    let (p, e) = imu_error(&format!("{RATES}0,{REST}\n0.01,,0,0,0,0,-9.8\n"));
    assert_eq!(e, format!("{}:3: field 'gx': empty", p.display()));
    // Blanks only are empty too, not a parse failure of "  ".
    let (p, e) = odometer_error("t,d1\n0,0\n  ,0.1\n");
    assert_eq!(e, format!("{}:3: field 't': empty", p.display()));
    let (p, e) = read_error::<AgmRecord>("agm.csv", "t,id,lat,lon,h\n12,,45,-75,80\n");
    assert_eq!(e, format!("{}:2: field 'id': empty", p.display()));
}

#[test]
fn nan_and_infinities_are_not_finite_numbers() {
    for (bad, col) in [
        ("NaN", "gy"),
        ("nan", "gy"),
        ("inf", "gy"),
        ("-inf", "gy"),
        ("infinity", "gy"),
    ] {
        let (p, e) = imu_error(&format!("{RATES}0,{REST}\n0.01,0,{bad},0,0,0,-9.8\n"));
        assert_eq!(
            e,
            format!("{}:3: field '{col}': not a finite number: '{bad}'", p.display())
        );
    }
    let (p, e) = odometer_error("t,d1\n0,0\nNaN,0.1\n");
    assert_eq!(
        e,
        format!("{}:3: field 't': not a finite number: 'NaN'", p.display())
    );
    // A number too large for f64 overflows to infinity: refused the same way.
    let (p, e) = read_error::<TruthRow>(
        "truth.csv",
        "t,lat,lon,h,vn,ve,vd,roll,pitch,heading\n0,45,-75,1e999,0,0,0,0,0,0\n",
    );
    assert_eq!(
        e,
        format!("{}:2: field 'h': not a finite number: '1e999'", p.display())
    );
}

#[test]
fn wrong_field_count_names_the_line() {
    let (p, e) = imu_error(&format!("{RATES}0,{REST}\n0.01,0,0,0,0,-9.8\n"));
    assert_eq!(
        e,
        format!("{}:3: field 'az': missing (row has 6 of 7 fields)", p.display())
    );
    let (p, e) = imu_error(&format!("{RATES}0,{REST},\n"));
    assert_eq!(e, format!("{}:2: 8 fields, the header has 7", p.display()));
    // A decimal comma splits a number into two fields.
    let (p, e) = odometer_error("t,d1,d2\n0,0,0\n0.1,0,1,0,1\n");
    assert_eq!(e, format!("{}:3: 5 fields, the header has 3", p.display()));
}

#[test]
fn a_short_row_names_its_first_missing_field() {
    // Line 17: 15 good rows after the header, then a row cut after 'ax'.
    let good: String = (0..15).map(|i| format!("{},{REST}\n", i as f64 * 0.01)).collect();
    let (p, e) = imu_error(&format!("{RATES}{good}0.15,0,0,0,0\n"));
    assert_eq!(
        e,
        format!("{}:17: field 'ay': missing (row has 5 of 7 fields)", p.display())
    );
    // One field only: the first column after it.
    let (p, e) = imu_error(&format!("{RATES}0,{REST}\n0.01\n"));
    assert_eq!(
        e,
        format!("{}:3: field 'gx': missing (row has 1 of 7 fields)", p.display())
    );
    // Increments form: its own column names.
    let (p, e) = imu_error("t,dthx,dthy,dthz,dvx,dvy,dvz\n0,0,0,0,0,0,0\n0.01,0,0,0,0,0\n");
    assert_eq!(
        e,
        format!("{}:3: field 'dvz': missing (row has 6 of 7 fields)", p.display())
    );
    let (p, e) = odometer_error("t,d1,d2,d3\n0,0,0,0\n0.1,0.1\n");
    assert_eq!(
        e,
        format!("{}:3: field 'd2': missing (row has 2 of 4 fields)", p.display())
    );
    let (p, e) = read_error::<AgmRecord>("agm.csv", "t,id,lat,lon,h\n10,A1,45\n");
    assert_eq!(
        e,
        format!("{}:2: field 'lon': missing (row has 3 of 5 fields)", p.display())
    );
}

// ---- headers ----

#[test]
fn imu_header_must_name_one_of_the_two_forms() {
    let expected = "expected 't,gx,gy,gz,ax,ay,az' or 't,dthx,dthy,dthz,dvx,dvy,dvz'";
    for header in [
        "t,gx,gy,gz,ax,ay",
        "time,gx,gy,gz,ax,ay,az",
        "t,dthx,dthy,dthz,dvx,dvy,dz",
        "t,dthx,dthy,dthz,ax,ay,az",
    ] {
        let (p, e) = imu_error(&format!("{header}\n0,{REST}\n"));
        assert_eq!(e, format!("{}:1: header is '{header}', {expected}", p.display()));
    }
    let both = "t,gx,gy,gz,ax,ay,az,dthx,dthy,dthz,dvx,dvy,dvz";
    let (p, e) = imu_error(&format!("{both}\n"));
    assert_eq!(
        e,
        format!("{}:1: header is '{both}', {expected}, not both", p.display())
    );
    let twice = "t,gx,gy,gz,ax,ay,az,gx";
    let (p, e) = imu_error(&format!("{twice}\n"));
    assert_eq!(e, format!("{}:1: header is '{twice}', {expected}", p.display()));
    let dir = tempfile::tempdir().unwrap();
    let rates = ImuReader::open(&write(dir.path(), "a.csv", format!("{RATES}0,{REST}\n"))).unwrap();
    assert_eq!(rates.form(), ImuForm::Rates);
    let incr = ImuReader::open(&write(dir.path(), "b.csv", format!("{INCREMENTS}0,{REST}\n"))).unwrap();
    assert_eq!(incr.form(), ImuForm::Increments);
}

/// The records of an IMU file read from `text`.
fn imu_records(text: &str) -> Vec<ImuRecord> {
    let dir = tempfile::tempdir().unwrap();
    ImuReader::open(&write(dir.path(), "imu.csv", text))
        .unwrap()
        .collect::<Result<Vec<_>, _>>()
        .unwrap()
}

#[test]
fn imu_columns_are_read_by_name_in_any_order_and_others_ignored() {
    let canonical = imu_records("t,gx,gy,gz,ax,ay,az\n0,0.1,0.2,0.3,1,2,-9.8\n0.01,0.4,0.5,0.6,3,4,-9.7\n");
    let recorder = imu_records(
        "temp_c,az,ay,ax,t,gz,gy,gx,status\n21.5,-9.8,2,1,0,0.3,0.2,0.1,ok\n21.6,-9.7,4,3,0.01,0.6,0.5,0.4,ok\n",
    );
    assert_eq!(recorder, canonical);
    assert_eq!(canonical.len(), 2);
    // An error still names the file's column.
    let (p, e) = imu_error("az,t,gx,gy,gz,ax,ay\n-9.8,0,0,0,0,0,x\n");
    assert_eq!(e, format!("{}:2: field 'ay': not a number: 'x'", p.display()));
}

#[test]
fn odometer_header_is_t_then_d1_to_dn() {
    for header in ["t", "t,d2", "t,d1,d3", "time,d1", "t,d1,d1", "t,d0,d1"] {
        let (p, e) = odometer_error(&format!("{header}\n0,0\n"));
        assert_eq!(
            e,
            format!(
                "{}:1: header is '{header}', expected 't,d1[,d2,...]'",
                p.display()
            )
        );
    }
    let nine: Vec<String> = (1..=9).map(|i| format!("d{i}")).collect();
    let (p, e) = odometer_error(&format!("t,{}\n", nine.join(",")));
    assert_eq!(
        e,
        format!("{}:1: 9 wheels, at most {MAX_WHEELS} are supported", p.display())
    );
    let dir = tempfile::tempdir().unwrap();
    let r = OdometerReader::open(&write(dir.path(), "o.csv", "t,d1,d2\n0,0,0\n")).unwrap();
    assert_eq!(r.wheels(), 2);
    // By name: wheels in any order, among a recorder's own columns.
    let read = |name: &str, text: &str| -> Vec<OdometerRecord> {
        let r = OdometerReader::open(&write(dir.path(), name, text)).unwrap();
        assert_eq!(r.wheels(), 2);
        r.collect::<Result<Vec<_>, _>>().unwrap()
    };
    let canonical = read("c.csv", "t,d1,d2\n0,0,0\n0.1,0.25,0.5\n");
    let recorder = read("r.csv", "d2,speed,t,d1\n0,0,0,0\n0.5,2.5,0.1,0.25\n");
    assert_eq!(recorder, canonical);
}

#[test]
fn small_files_are_read_by_column_name() {
    let (p, e) = read_error::<AgmRecord>("agm.csv", "t,id,lat,lon\n12,A1,45,-75\n");
    assert_eq!(
        e,
        format!(
            "{}:1: header is 't,id,lat,lon', expected 't,id,lat,lon,h': no column 'h'",
            p.display()
        )
    );
    let (p, e) = read_error::<AgmRecord>("agm.csv", "t,id,lat,lon,h,t\n");
    assert_eq!(
        e,
        format!(
            "{}:1: header is 't,id,lat,lon,h,t', expected 't,id,lat,lon,h': column 't' appears twice",
            p.display()
        )
    );
    let dir = tempfile::tempdir().unwrap();
    let canonical: Vec<AgmRecord> =
        read_all(&write(dir.path(), "a.csv", "t,id,lat,lon,h\n12,A1,45,-75,80\n")).unwrap();
    let sheet: Vec<AgmRecord> = read_all(&write(
        dir.path(),
        "b.csv",
        "id,lat,lon,h,t,surveyor,notes\nA1,45,-75,80,12,JS,north bank\n",
    ))
    .unwrap();
    assert_eq!(sheet, canonical);
    // A vendor's finding list: the contract's columns among its own, clock or not.
    let findings: Vec<FeatureRecord> = read_all(&write(
        dir.path(),
        "f.csv",
        "id,kind,depth_pct,length_mm,distance,clock,comment\nF1,metal loss,23,40,12.5,4:30,external\n",
    ))
    .unwrap();
    let no_clock: Vec<FeatureRecord> = read_all(&write(
        dir.path(),
        "g.csv",
        "kind,id,distance,depth_pct\nweld,F2,14,0\n",
    ))
    .unwrap();
    let want = |distance: f64, id: &str, kind: &str, clock: &str| FeatureRecord {
        distance,
        id: id.into(),
        kind: kind.into(),
        clock: clock.into(),
    };
    assert_eq!(findings, vec![want(12.5, "F1", "metal loss", "4:30")]);
    assert_eq!(no_clock, vec![want(14.0, "F2", "weld", "")]);
}

// ---- time order ----

#[test]
fn time_going_backwards_names_both_lines() {
    let (p, e) = imu_error(&imu_rows(&[0.0, 0.01, 0.02, 0.015]));
    assert_eq!(
        e,
        format!(
            "{}:5: field 't': time goes backwards: 0.015 after 0.02 (line 4)",
            p.display()
        )
    );
    let (p, e) = odometer_error("t,d1\n0,0\n0.1,0.1\n0.05,0.2\n");
    assert_eq!(
        e,
        format!(
            "{}:4: field 't': time goes backwards: 0.05 after 0.1 (line 3)",
            p.display()
        )
    );
    let (p, e) = read_error::<AgmRecord>("agm.csv", "t,id,lat,lon,h\n20,A2,45,-75,80\n10,A1,45,-75,80\n");
    assert_eq!(
        e,
        format!("{}:3: field 't': goes backwards: 10 after 20", p.display())
    );
}

/// Every record of `text` as `file`, read to the end with `R`.
fn read_records<R: Iterator<Item = Result<T, InputError>>, T: Debug>(
    file: &str,
    text: &str,
    open: impl Fn(&Path) -> Result<R, InputError>,
) -> (Vec<T>, R) {
    let tmp = tempfile::tempdir().unwrap();
    let p = write(tmp.path(), file, text);
    let mut r = open(&p).unwrap();
    let recs = r.by_ref().map(Result::unwrap).collect();
    (recs, r)
}

#[test]
fn a_row_at_the_time_of_the_row_before_keeps_what_it_measured() {
    // Increments from a clock coarser than the rate: the second row at t = 0.01 is added
    // to the next one, which then holds the integral over both intervals.
    let text =
        format!("{INCREMENTS}0,0,0,0,0,0,0\n0.01,1,0,0,0.5,0,0\n0.01,2,0,0,0.25,0,0\n0.02,4,0,0,0,0,1\n");
    let (recs, r) = read_records("imu.csv", &text, ImuReader::open);
    let t: Vec<f64> = recs.iter().map(|r| r.t).collect();
    assert_eq!(t, [0.0, 0.01, 0.02]);
    assert_eq!(
        (recs[2].gyro[0], recs[2].accel[0], recs[2].accel[2]),
        (6.0, 0.25, 1.0)
    );
    let sum = |f: &dyn Fn(&ImuRecord) -> f64| recs.iter().map(f).sum::<f64>();
    assert_eq!(sum(&|r| r.gyro[0]), 7.0, "no increment lost or counted twice");
    assert_eq!((r.same_time().rows, r.same_time().repeats), (1, 0));
    assert_eq!(r.gap_count(), 0, "the row holding both intervals misses nothing");
    // A row written twice is a repeat, dropped in either form, not added.
    let text = format!("{INCREMENTS}0,0,0,0,0,0,0\n0.01,1,0,0,0,0,0\n0.01,1,0,0,0,0,0\n0.02,1,0,0,0,0,0\n");
    let (recs, r) = read_records("imu.csv", &text, ImuReader::open);
    assert_eq!(recs.iter().map(|r| r.gyro[0]).sum::<f64>(), 2.0);
    assert_eq!((r.same_time().rows, r.same_time().repeats), (1, 1));
    // Rates: a sample at the time of the one before is dropped.
    let text = format!("{RATES}0,{REST}\n0.01,{REST}\n0.01,1,0,0,0,0,-9.8\n0.02,{REST}\n");
    let (recs, r) = read_records("imu.csv", &text, ImuReader::open);
    assert_eq!(recs.len(), 3);
    assert!(recs.iter().all(|r| r.gyro[0] == 0.0));
    assert_eq!(r.same_time().rows, 1);
    // Odometer: the second reading at one time is dropped.
    let (recs, r) = read_records(
        "odometer.csv",
        "t,d1\n0,0\n# pause\n0,0.1\n0.1,0.2\n",
        OdometerReader::open,
    );
    assert_eq!(recs.iter().map(|r| r.d[0]).collect::<Vec<_>>(), [0.0, 0.2]);
    assert_eq!((r.same_time().rows, r.same_time().repeats), (1, 0));
    // Going back is still refused.
    let (p, e) = imu_error(&imu_rows(&[0.0, 0.01, 0.01, 0.005]));
    assert_eq!(
        e,
        format!(
            "{}:5: field 't': time goes backwards: 0.005 after 0.01 (line 3)",
            p.display()
        )
    );
}

// ---- IMU gaps ----

/// 100 Hz sample times `i·0.01` for `i` in `0..n`, without the `missing` indices.
fn times_100hz(n: u32, missing: &[u32]) -> Vec<f64> {
    (0..n)
        .filter(|i| !missing.contains(i))
        .map(|i| f64::from(i) * 0.01)
        .collect()
}

fn read_gaps(text: &str) -> ImuReader {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path();
    let mut r = ImuReader::open(&write(dir, "imu.csv", text)).unwrap();
    for rec in r.by_ref() {
        rec.unwrap();
    }
    r
}

#[test]
fn imu_gap_is_detected_with_its_size() {
    let ts = times_100hz(60, &[25, 26, 27]);
    let r = read_gaps(&imu_rows(&ts));
    assert_eq!(r.rows_read(), 57);
    assert_eq!(r.gap_count(), 1);
    let g = r.gaps()[0];
    // Sample 28 is the 26th data row: line 27.
    assert_eq!(g.line, 27);
    assert_eq!((g.t_before, g.t_after), (24.0 * 0.01, 28.0 * 0.01));
    assert_eq!(g.missing_samples, 3);
    assert!((g.duration_s() - 0.04).abs() < 1e-12);
    assert!((r.nominal_dt_s().unwrap() - 0.01).abs() < 1e-12);
}

#[test]
fn imu_gap_among_the_first_sixteen_intervals_is_found_afterwards() {
    let ts = times_100hz(40, &[5]);
    let r = read_gaps(&imu_rows(&ts));
    assert_eq!(r.gap_count(), 1);
    let g = r.gaps()[0];
    assert_eq!(g.line, 7, "sample 6 is the 6th data row");
    assert_eq!(g.missing_samples, 1);
    assert_eq!((g.t_before, g.t_after), (4.0 * 0.01, 6.0 * 0.01));
}

#[test]
fn several_gaps_are_all_counted() {
    let ts = times_100hz(200, &[3, 50, 51, 120, 121, 122, 123, 124]);
    let r = read_gaps(&imu_rows(&ts));
    assert_eq!(r.gap_count(), 3);
    let missing: Vec<u64> = r.gaps().iter().map(|g| g.missing_samples).collect();
    assert_eq!(missing, vec![1, 2, 5]);
}

// Defects found in review of core's readers, each pinned by a test of the right behaviour.

#[test]

fn imu_early_gap_line_is_right_with_comments_after_it() {
    let ts = times_100hz(40, &[5]);
    let mut text = RATES.to_owned();
    for (k, t) in ts.iter().enumerate() {
        if k == 10 {
            text.push_str("# operator note\n\n");
        }
        text.push_str(&format!("{t},{REST}\n"));
    }
    let r = read_gaps(&text);
    // Sample 6 is the 6th data row, the comment comes later: line 7 (core says 9).
    assert_eq!(r.gaps()[0].line, 7);
}

#[test]

fn imu_gap_in_a_short_file_is_found() {
    let r = read_gaps(&imu_rows(&times_100hz(10, &[5, 6])));
    assert_eq!(r.gap_count(), 1);
}

#[test]

fn a_byte_order_mark_before_the_header_is_ignored() {
    let dir = tempfile::tempdir().unwrap();
    let p = write(dir.path(), "imu.csv", format!("\u{feff}{RATES}0,{REST}\n"));
    assert_eq!(
        ImuReader::open(&p).map(|r| r.count()).map_err(|e| e.to_string()),
        Ok(1)
    );
}

#[test]

fn output_feature_latitude_out_of_range_is_refused() {
    let (p, e) = read_error::<FeatureOut>(
        "features.csv",
        "distance,id,kind,clock,t,lat,lon,h,std_h\n1,F1,weld,,0,95,-75,80,1\n",
    );
    assert_eq!(
        e,
        format!("{}:2: field 'lat': latitude 95 outside [-90, 90]", p.display())
    );
}

#[test]
fn a_launcher_without_time_at_rest_is_refused_naming_static_s() {
    let (p, e) = toml_error(&GOOD_TOML.replace("static_s = 60.0", "static_s = 0"));
    let line = GOOD_TOML.lines().position(|l| l.starts_with("static_s")).unwrap() + 1;
    assert!(
        e.starts_with(&format!(
            "{}:{line}: field 'start.static_s': 0 s at rest",
            p.display()
        )),
        "{e}"
    );
}

#[test]
fn a_misspelt_optional_run_toml_key_is_refused() {
    let (_, e) = toml_error(&GOOD_TOML.replace("joint_length_m = 12.2", "joint_length = 12.2"));
    assert!(e.contains(":28:") && e.contains("joint_length"), "{e}");
}

// ---- comments, blank lines, line endings ----

#[test]
fn comments_and_blank_lines_are_skipped_and_lines_still_counted() {
    let text =
        format!("# acquisition box 7\n\n{RATES}# start\n0,{REST}\n\n   \n# note\n0.01,x,0,0,0,0,-9.8\n");
    let (p, e) = imu_error(&text);
    assert_eq!(e, format!("{}:9: field 'gx': not a number: 'x'", p.display()));
    let (p, e) = imu_error(&format!("# box 7\n\nt,gx,gy\n0,{REST}\n"));
    assert_eq!(
        e,
        format!(
            "{}:3: header is 't,gx,gy', expected 't,gx,gy,gz,ax,ay,az' or 't,dthx,dthy,dthz,dvx,dvy,dvz'",
            p.display()
        )
    );
    let dir = tempfile::tempdir().unwrap();
    let p = write(dir.path(), "odometer.csv", "# c\nt,d1\n# c\n0,0\n\n0.1,0.25\n");
    let recs: Vec<OdometerRecord> = OdometerReader::open(&p).unwrap().map(Result::unwrap).collect();
    assert_eq!(recs.len(), 2);
    assert_eq!(recs[1].distances(), &[0.25]);
}

#[test]
fn crlf_line_endings_read_like_lf() {
    let (p, e) = imu_error(&format!(
        "t,gx,gy,gz,ax,ay,az\r\n0,{REST}\r\n0.01,0,0,0,0,0,oops\r\n"
    ));
    assert_eq!(e, format!("{}:3: field 'az': not a number: 'oops'", p.display()));
    let dir = tempfile::tempdir().unwrap();
    let p = write(dir.path(), "o.csv", "t,d1\r\n0,0\r\n0.1,0.5\r\n");
    let recs: Vec<OdometerRecord> = OdometerReader::open(&p).unwrap().map(Result::unwrap).collect();
    assert_eq!(recs[1].d[0], 0.5);
}

#[test]
fn invalid_utf8_names_the_line() {
    let mut bytes = format!("{RATES}0,{REST}\n").into_bytes();
    bytes.extend_from_slice(b"0.01,0,0,\xff,0,0,-9.8\n");
    let dir = tempfile::tempdir().unwrap();
    let p = write(dir.path(), "imu.csv", bytes);
    let e = first_error(ImuReader::open(&p).unwrap());
    assert_eq!(
        e,
        format!(
            "{}:3: cannot read: stream did not contain valid UTF-8",
            p.display()
        )
    );
}

#[test]
fn free_text_saved_in_a_windows_code_page_is_read_as_windows_1252() {
    // A spreadsheet export: "45°" and "Überlappung" in Windows-1252, not UTF-8.
    let mut bytes = b"distance,id,kind,clock\n12.5,F1,dent 45\xb0,3:00\n".to_vec();
    bytes.extend_from_slice(b"# inspector: J\xfcrgen\n20.0,F2,\xdcberlappung,\n30.0,F3,weld,\n");
    let dir = tempfile::tempdir().unwrap();
    let p = write(dir.path(), "features.csv", &bytes);
    let recs: Vec<FeatureRecord> = read_all(&p).unwrap();
    let kinds: Vec<&str> = recs.iter().map(|r| r.kind.as_str()).collect();
    assert_eq!(kinds, ["dent 45°", "Überlappung", "weld"]);
    assert_eq!(recs[0].distance, 12.5);
    // The same byte in a numeric file is corruption, not a code page.
    let mut imu = format!("{RATES}0,{REST}\n").into_bytes();
    imu.extend_from_slice(b"0.01,0,0,0,0,0,-9.8 \xb0\n");
    let p = write(dir.path(), "imu.csv", imu);
    let e = first_error(ImuReader::open(&p).unwrap());
    assert!(
        e.ends_with(":3: cannot read: stream did not contain valid UTF-8"),
        "{e}"
    );
}

// ---- empty and truncated files ----

#[test]
fn empty_file_has_no_header_line() {
    for text in ["", "\n\n", "# only a comment\n"] {
        let (p, e) = imu_error(text);
        assert_eq!(e, format!("{}: empty file: no header line", p.display()));
    }
    let (p, e) = odometer_error("");
    assert_eq!(e, format!("{}: empty file: no header line", p.display()));
    let (p, e) = read_error::<AgmRecord>("agm.csv", "");
    assert_eq!(e, format!("{}: empty file: no header line", p.display()));
}

#[test]
fn a_complete_last_line_without_newline_is_read() {
    let dir = tempfile::tempdir().unwrap();
    let p = write(
        dir.path(),
        "agm.csv",
        "t,id,lat,lon,h\n10,A1,45,-75,80\n20,A2,45.5,-75.25,81.5",
    );
    let agms: Vec<AgmRecord> = read_all(&p).unwrap();
    assert_eq!(agms.len(), 2);
    assert_eq!((agms[1].lat, agms[1].lon, agms[1].h), (45.5, -75.25, 81.5));
}

#[test]
fn a_half_written_last_row_is_an_error() {
    let (p, e) = imu_error(&format!("{RATES}0,{REST}\n0.01,{REST}\n0.02,0.001,0.0"));
    assert_eq!(
        e,
        format!("{}:4: field 'gz': missing (row has 3 of 7 fields)", p.display())
    );
    let (p, e) = odometer_error("t,d1,d2\n0,0,0\n0.1,0.1");
    assert_eq!(
        e,
        format!("{}:3: field 'd2': missing (row has 2 of 3 fields)", p.display())
    );
    // Cut right after a separator: the last field is empty.
    let (p, e) = imu_error(&format!("{RATES}0,{REST}\n0.01,0,0,0,0,0,"));
    assert_eq!(e, format!("{}:3: field 'az': empty", p.display()));
}

// ---- run folder and run.toml ----

fn run_folder(files: &[(&str, &str)]) -> tempfile::TempDir {
    let tmp = tempfile::tempdir().unwrap();
    for (name, text) in files {
        write(tmp.path(), name, text);
    }
    tmp
}

#[test]
fn missing_run_folder_and_required_files() {
    let tmp = run_folder(&[]);
    let dir = tmp.path();
    let gone = dir.join("no-such-run");
    assert_eq!(
        RunFolder::open(&gone).unwrap_err().to_string(),
        format!("{}: run folder does not exist", gone.display())
    );
    assert_eq!(
        RunFolder::open(dir).unwrap_err().to_string(),
        format!(
            "{}: cannot read: No such file or directory (os error 2)",
            dir.join("run.toml").display()
        )
    );
    let tmp = run_folder(&[("run.toml", GOOD_TOML), ("odometer.csv", "t,d1\n")]);
    let dir = tmp.path();
    assert_eq!(
        RunFolder::open(dir).unwrap_err().to_string(),
        format!("{}: required file is missing", dir.join("imu.csv").display())
    );
    let tmp = run_folder(&[("run.toml", GOOD_TOML), ("imu.csv", RATES)]);
    let dir = tmp.path();
    assert_eq!(
        RunFolder::open(dir).unwrap_err().to_string(),
        format!("{}: required file is missing", dir.join("odometer.csv").display())
    );
}

#[test]
fn absurd_specs_name_line_and_field() {
    let cases = [
        (
            "gyro_arw = 0.3",
            "gyro_arw = 50",
            "15: field 'imu.gyro_arw': absurd value 50 (above 10)",
        ),
        (
            "gyro_bias_tau = 300",
            "gyro_bias_tau = 0",
            "17: field 'imu.gyro_bias_tau': must be positive, got 0",
        ),
        (
            "accel_bias_instability = 50",
            "accel_bias_instability = nan",
            "19: field 'imu.accel_bias_instability': not a finite number: NaN",
        ),
        (
            "scale_std = 0.01",
            "scale_std = 0.9",
            "22: field 'odometer.scale_std': absurd value 0.9 (above 0.5)",
        ),
        (
            "position_std = 0.1",
            "position_std = inf",
            "25: field 'agm.position_std': not a finite number: inf",
        ),
        (
            "lat = 45.0",
            "lat = 95.0",
            "3: field 'start.lat': 95 is outside [-90, 90]",
        ),
        (
            "heading_std = 0.5",
            "heading_std = -1",
            "7: field 'start.heading_std': -1 is outside [0, 180]",
        ),
        (
            "lon = -74.99",
            "lon = -190",
            "11: field 'end.lon': -190 is outside [-180, 180]",
        ),
        (
            "joint_length_m = 12.2",
            "joint_length_m = 1200",
            "28: field 'pipe.joint_length_m': absurd value 1200 (above 100)",
        ),
    ];
    for (good, bad, tail) in cases {
        assert!(GOOD_TOML.contains(good), "{good}");
        let (p, e) = toml_error(&GOOD_TOML.replacen(good, bad, 1));
        assert_eq!(e, format!("{}:{tail}", p.display()), "{bad}");
    }
}

#[test]
fn missing_and_mistyped_specs_are_reported() {
    let (p, e) = toml_error(&GOOD_TOML.replace("noise_std = 0.02\n", ""));
    assert_eq!(e, format!("{}:21: missing field `noise_std`", p.display()));
    let (p, e) = toml_error(&GOOD_TOML.replace("gyro_arw = 0.3", "gyro_arw = \"0.3\""));
    assert_eq!(
        e,
        format!("{}:15: invalid type: string \"0.3\", expected f64", p.display())
    );
    let no_odometer = GOOD_TOML.replace("[odometer]\nscale_std = 0.01\nnoise_std = 0.02\n", "");
    let (p, e) = toml_error(&no_odometer);
    assert_eq!(e, format!("{}:1: missing field `odometer`", p.display()));
}

#[test]
fn agm_csv_without_an_agm_table_is_refused() {
    let no_agm = GOOD_TOML.replace("[agm]\nposition_std = 0.1\n", "");
    let tmp = run_folder(&[
        ("run.toml", &no_agm),
        ("imu.csv", RATES),
        ("odometer.csv", "t,d1\n"),
        ("agm.csv", "t,id,lat,lon,h\n"),
    ]);
    let dir = tmp.path();
    assert_eq!(
        RunFolder::open(dir).unwrap_err().to_string(),
        format!(
            "{}: field 'agm.position_std': missing: agm.csv is present, so [agm] position_std is required",
            dir.join("run.toml").display()
        )
    );
    std::fs::remove_file(dir.join("agm.csv")).unwrap();
    let run = RunFolder::open(dir).unwrap();
    assert!(run.config.agm.is_none());
    assert!(run.agms().unwrap().is_empty());
}

// ---- small files ----

#[test]
fn features_with_and_without_the_clock_column() {
    let dir = tempfile::tempdir().unwrap();
    let with = write(
        dir.path(),
        "a.csv",
        "distance,id,kind,clock\n12.5,F1,weld,\n30,F2,dent,4:30\n",
    );
    let without = write(dir.path(), "b.csv", "distance,id,kind\n12.5,F1,weld\n");
    let a: Vec<FeatureRecord> = read_all(&with).unwrap();
    assert_eq!((a[0].clock.as_str(), a[1].clock.as_str()), ("", "4:30"));
    assert_eq!(a[1].kind, "dent");
    let b: Vec<FeatureRecord> = read_all(&without).unwrap();
    assert_eq!(
        b,
        vec![FeatureRecord {
            distance: 12.5,
            id: "F1".into(),
            kind: "weld".into(),
            clock: String::new()
        }]
    );
    // Without the clock column a row with a clock field has one field too many.
    let (p, e) = read_error::<FeatureRecord>("features.csv", "distance,id,kind\n12.5,F1,weld,3:00\n");
    assert_eq!(e, format!("{}:2: 4 fields, the header has 3", p.display()));
    let (p, e) = read_error::<FeatureRecord>("features.csv", "distance,id\n12.5,F1\n");
    assert_eq!(
        e,
        format!(
            "{}:1: header is 'distance,id', expected 'distance,id,kind,clock': no column 'kind'",
            p.display()
        )
    );
    let (p, e) = read_error::<FeatureRecord>("features.csv", "distance,id,kind\n12.5,F1,\n");
    assert_eq!(e, format!("{}:2: field 'kind': empty", p.display()));
}

#[test]
fn latitude_and_longitude_out_of_range() {
    let (p, e) = read_error::<AgmRecord>("agm.csv", "t,id,lat,lon,h\n10,A1,91,-75,80\n");
    assert_eq!(
        e,
        format!("{}:2: field 'lat': latitude 91 outside [-90, 90]", p.display())
    );
    let (p, e) = read_error::<Landmark>("landmarks.csv", "t,id,lat,lon,h\n10,L1,45,-180.5,80\n");
    assert_eq!(
        e,
        format!(
            "{}:2: field 'lon': longitude -180.5 outside [-180, 180]",
            p.display()
        )
    );
    let (p, e) = read_error::<TruthRow>(
        "truth.csv",
        "t,lat,lon,h,vn,ve,vd,roll,pitch,heading\n0,45,-75,80,0,0,0,0,0,0\n1,-90.001,-75,80,0,0,0,0,0,0\n",
    );
    assert_eq!(
        e,
        format!(
            "{}:3: field 'lat': latitude -90.001 outside [-90, 90]",
            p.display()
        )
    );
}

#[test]
fn junction_end_before_start_is_refused() {
    let header = "t_start,t_end,distance_start,distance_end,kind,heading_change,pitch_change\n";
    let (p, e) = read_error::<JunctionTruth>(
        "junctions_truth.csv",
        &format!("{header}10,9.5,100,101,bend,45,0\n"),
    );
    assert_eq!(
        e,
        format!("{}:2: field 't_end': t_end 9.5 before t_start 10", p.display())
    );
}

#[test]
fn tally_bend_flag_must_be_zero_or_one() {
    let header = "joint,distance,length,lat,lon,h,heading,pitch,curv_h,curv_v,bend,strain_pct\n";
    let (p, e) = read_error::<TallyRow>(
        "tally.csv",
        &format!("{header}1,0,12.2,45,-75,80,90,0,0,0,yes,0\n"),
    );
    assert_eq!(
        e,
        format!("{}:2: field 'bend': expected 0 or 1, got 'yes'", p.display())
    );
}

// ---- exact round trips ----

/// Awkward doubles: shortest-form printing must bring each back bit for bit.
const AWKWARD: [f64; 8] = [
    0.1 + 0.2,
    1.0 / 3.0,
    -0.0,
    5e-324,
    f64::MIN_POSITIVE,
    1.797_693_134_862_315_7e308,
    -std::f64::consts::PI,
    123_456_789.012_345_68,
];

/// `{:?}` of a record prints every f64 in shortest round-trip form and keeps the sign
/// of zero, so equal Debug text is bit-identical floats.
fn same_bits<T: Debug>(a: &[T], b: &[T]) {
    assert_eq!(format!("{a:?}"), format!("{b:?}"));
}

fn round_trip<T: CsvRecord + Debug>(rows: &[T]) {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("x.csv");
    write_csv(&p, rows).unwrap();
    let back: Vec<T> = read_all(&p).unwrap();
    same_bits(rows, &back);
}

/// Latitudes (deg) with full 17-digit mantissas.
fn lat(k: usize) -> f64 {
    45.0 + 1.0 / (k as f64 + 3.0)
}

#[test]
fn every_small_record_round_trips_exactly() {
    let n = AWKWARD.len();
    let a = |k: usize| AWKWARD[k % n];
    round_trip(
        &(0..n)
            .map(|k| AgmRecord {
                t: k as f64 + 0.1,
                id: format!("A{k}"),
                lat: lat(k),
                lon: -75.0 - 1.0 / 7.0,
                h: a(k),
            })
            .collect::<Vec<_>>(),
    );
    round_trip(
        &(0..n)
            .map(|k| Landmark {
                t: k as f64 * 0.7,
                id: format!("L {k}"),
                lat: -lat(k),
                lon: 179.999_999_999_999_97,
                h: a(k + 1),
            })
            .collect::<Vec<_>>(),
    );
    round_trip(
        &(0..n)
            .map(|k| FeatureRecord {
                distance: a(k),
                id: format!("F{k}"),
                kind: "metal loss".into(),
                clock: if k % 2 == 0 { String::new() } else { "4:30".into() },
            })
            .collect::<Vec<_>>(),
    );
    round_trip(
        &(0..n)
            .map(|k| TruthRow {
                t: k as f64 / 3.0,
                lat: lat(k),
                lon: -75.0,
                h: a(k),
                vn: a(k + 1),
                ve: a(k + 2),
                vd: a(k + 3),
                roll: a(k + 4),
                pitch: a(k + 5),
                heading: a(k + 6),
            })
            .collect::<Vec<_>>(),
    );
    round_trip(
        &(0..n)
            .map(|k| JunctionTruth {
                t_start: k as f64,
                t_end: k as f64 + 0.1 + 0.2,
                distance_start: a(k),
                distance_end: a(k + 1),
                kind: "bend".into(),
                heading_change: a(k + 2),
                pitch_change: a(k + 3),
            })
            .collect::<Vec<_>>(),
    );
    round_trip(
        &(0..n)
            .map(|k| FeatureTruth {
                id: format!("W{k}"),
                kind: "weld".into(),
                clock: if k % 3 == 0 { String::new() } else { "12:00".into() },
                distance: a(k),
                s_true: a(k + 1),
                t: a(k + 2),
                lat: lat(k),
                lon: 10.0 / 3.0,
                h: a(k + 3),
            })
            .collect::<Vec<_>>(),
    );
    round_trip(
        &(0..n)
            .map(|k| TrajectoryRow {
                t: k as f64 * 0.1,
                distance: a(k),
                lat: lat(k),
                lon: -1.0 / 3.0,
                h: a(k + 1),
                vn: a(k + 2),
                ve: a(k + 3),
                vd: a(k + 4),
                roll: a(k + 5),
                pitch: a(k + 6),
                heading: a(k + 7),
                std_n: a(k),
                std_e: a(k + 1),
                std_d: a(k + 2),
            })
            .collect::<Vec<_>>(),
    );
    round_trip(
        &(0..n)
            .map(|k| JunctionRow {
                t_start: k as f64,
                t_end: k as f64 + 1.0 / 3.0,
                distance_start: a(k),
                distance_end: a(k + 1),
                heading_change: a(k + 2),
                pitch_change: a(k + 3),
            })
            .collect::<Vec<_>>(),
    );
    round_trip(
        &(0..n)
            .map(|k| FeatureOut {
                distance: a(k),
                id: format!("F{k}"),
                kind: "dent".into(),
                clock: String::new(),
                t: a(k + 1),
                lat: lat(k),
                lon: 0.1,
                h: a(k + 2),
                std_h: a(k + 3),
            })
            .collect::<Vec<_>>(),
    );
    round_trip(
        &(0..n)
            .map(|k| TallyRow {
                joint: k as u64 * 1_000_000_007,
                distance: a(k),
                length: a(k + 1),
                lat: lat(k),
                lon: 0.2,
                h: a(k + 2),
                heading: a(k + 3),
                pitch: a(k + 4),
                curv_h: a(k + 5),
                curv_v: a(k + 6),
                bend: k % 2 == 1,
                strain_pct: a(k + 7),
            })
            .collect::<Vec<_>>(),
    );
}

#[test]
fn a_comma_in_a_text_field_is_written_as_a_semicolon() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("features.csv");
    let rec = FeatureRecord {
        distance: 1.0,
        id: "F,1".into(),
        kind: "dent\nx".into(),
        clock: "3,00".into(),
    };
    write_csv(&p, [&rec]).unwrap();
    let back: Vec<FeatureRecord> = read_all(&p).unwrap();
    assert_eq!(
        (back[0].id.as_str(), back[0].kind.as_str(), back[0].clock.as_str()),
        ("F;1", "dent;x", "3;00")
    );
}

#[test]
fn imu_and_odometer_round_trip_exactly_in_every_form() {
    let dir = tempfile::tempdir().unwrap();
    let n = AWKWARD.len();
    let imu: Vec<ImuRecord> = (0..n)
        .map(|k| ImuRecord {
            t: k as f64 * 0.01 + 1e-9,
            gyro: [AWKWARD[k], AWKWARD[(k + 1) % n], AWKWARD[(k + 2) % n]],
            accel: [
                AWKWARD[(k + 3) % n],
                AWKWARD[(k + 4) % n],
                -9.806_65 + AWKWARD[(k + 5) % n] * 1e-300,
            ],
        })
        .collect();
    for form in [ImuForm::Rates, ImuForm::Increments] {
        let p = dir.path().join("imu.csv");
        write_imu(&p, form, &imu).unwrap();
        let r = ImuReader::open(&p).unwrap();
        assert_eq!(r.form(), form);
        let back: Vec<ImuRecord> = r.map(Result::unwrap).collect();
        same_bits(&imu, &back);
    }
    for wheels in [1, 3, MAX_WHEELS] {
        let odo: Vec<OdometerRecord> = (0..n)
            .map(|k| {
                let mut d = [0.0; MAX_WHEELS];
                for (w, x) in d.iter_mut().enumerate().take(wheels) {
                    *x = AWKWARD[(k + w) % n];
                }
                OdometerRecord {
                    t: k as f64 / 7.0,
                    wheels,
                    d,
                }
            })
            .collect();
        let p = dir.path().join("odometer.csv");
        write_odometer(&p, wheels, &odo).unwrap();
        let r = OdometerReader::open(&p).unwrap();
        assert_eq!(r.wheels(), wheels);
        let back: Vec<OdometerRecord> = r.map(Result::unwrap).collect();
        same_bits(&odo, &back);
    }
}

#[test]
fn run_toml_round_trips_exactly_with_and_without_optional_tables() {
    let dir = tempfile::tempdir().unwrap();
    let full = RunConfig::parse(Path::new("run.toml"), GOOD_TOML).unwrap();
    let mut minimal = full.clone();
    minimal.end = None;
    minimal.agm = None;
    minimal.pipe = None;
    let mut awkward = full.clone();
    awkward.start.lat = 45.0 + 1.0 / 3.0;
    awkward.start.heading = -0.0;
    awkward.imu.gyro_arw = 0.1 + 0.2;
    awkward.end.as_mut().unwrap().t = None;
    for cfg in [full, minimal, awkward] {
        let p = dir.path().join("run.toml");
        cfg.write(&p).unwrap();
        let back = RunConfig::read(&p).unwrap();
        assert_eq!(format!("{back:?}"), format!("{cfg:?}"));
    }
}

#[test]
fn header_only_sensor_files_are_an_error() {
    let (p, e) = imu_error(RATES);
    assert_eq!(e, format!("{}: no data rows", p.display()));
    let (p, e) = odometer_error("t,d1,d2\n# nothing yet\n");
    assert_eq!(e, format!("{}: no data rows", p.display()));
}

#[test]
fn agm_rows_listed_out_of_time_order_are_sorted_not_refused() {
    // A survey sheet in chainage order for a PIG that ran the other way.
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path();
    write(dir, "run.toml", GOOD_TOML);
    write(dir, "imu.csv", format!("{RATES}0,{REST}\n"));
    write(dir, "odometer.csv", "t,d1\n0,0\n");
    write(
        dir,
        "agm.csv",
        "t,id,lat,lon,h\n300.5,M3,45.002,-75,80\n200,M2,45.001,-75,80\n100.25,M1,45.0,-75,80\n",
    );
    let run = pignav_core::runfolder::RunFolder::open(dir).unwrap();
    let agms = run.agms().unwrap();
    let got: Vec<(&str, f64)> = agms.iter().map(|a| (a.id.as_str(), a.t)).collect();
    assert_eq!(got, vec![("M1", 100.25), ("M2", 200.0), ("M3", 300.5)]);
    // A bad value in an unordered file is still an error with its line.
    write(
        dir,
        "agm.csv",
        "t,id,lat,lon,h\n300.5,M3,45.002,-75,80\n200,M2,95,-75,80\n",
    );
    let e = run.agms().unwrap_err().to_string();
    assert!(e.contains("agm.csv:3: field 'lat'"), "{e}");
}
