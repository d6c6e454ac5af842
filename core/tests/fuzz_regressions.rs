//! Findings of the fuzz targets (`fuzz/`), reproduced through the normal reader API.
//! Each committed input under `fuzz/artifacts-regressions/<target>/` of a file target is
//! also replayed (the `udp_frame` ones by `stages/ingest/tests/fuzz_regressions.rs`).
//!
//! Finding 1 (all CSV readers): a bare `\r` inside a line is neither a line end nor
//! trimmed, and the error that quotes the bad field or header carries it verbatim, so the
//! message is not one line: a terminal returns the carriage and overwrites the path.
//! Fixed in `InputError`'s Display, which escapes control characters.

use pignav_core::runfolder::{
    read_all, AgmRecord, CsvRecord, FeatureOut, FeatureRecord, FeatureTruth, ImuReader, JunctionRow,
    JunctionTruth, Landmark, OdometerReader, RunConfig, TallyRow, TrajectoryRow, TruthRow,
};
use pignav_core::InputError;
use std::path::{Path, PathBuf};

fn write(dir: &Path, name: &str, bytes: &[u8]) -> PathBuf {
    let p = dir.join(name);
    std::fs::write(&p, bytes).unwrap();
    p
}

/// The first error of opening or reading `rows`.
fn first_err<T>(opened: Result<impl Iterator<Item = Result<T, InputError>>, InputError>) -> InputError {
    match opened {
        Err(e) => e,
        Ok(mut rows) => rows.find_map(Result::err).expect("the input must be refused"),
    }
}

/// The contract of error.rs: one line (no `\n`, no bare `\r`) starting `path:`,
/// followed by `rest_prefix`.
fn assert_one_line(e: &InputError, path: &Path, rest_prefix: &str) {
    let shown = e.to_string();
    let prefix = format!("{}:{rest_prefix}", path.display());
    assert!(
        shown.starts_with(&prefix),
        "{shown:?} does not start with {prefix:?}"
    );
    assert!(!shown.contains(['\n', '\r']), "error is not one line: {shown:?}");
}

#[test]
fn bare_cr_in_an_imu_field_stays_out_of_the_error() {
    let tmp = tempfile::tempdir().unwrap();
    let p = write(tmp.path(), "imu.csv", b"t,gx,gy,gz,ax,ay,az\n0,1\r2,0,0,0,0,0\n");
    let e = first_err(ImuReader::open(&p));
    assert_one_line(&e, &p, "2: field 'gx': not a number: ");
}

#[test]
fn bare_cr_in_the_imu_header_stays_out_of_the_error() {
    let tmp = tempfile::tempdir().unwrap();
    let p = write(tmp.path(), "imu.csv", b"d\r5");
    let e = first_err(ImuReader::open(&p));
    assert_one_line(&e, &p, "1: header is ");
}

#[test]
fn bare_cr_in_the_odometer_header_stays_out_of_the_error() {
    let tmp = tempfile::tempdir().unwrap();
    let p = write(tmp.path(), "odometer.csv", b"0\r.");
    let e = first_err(OdometerReader::open(&p));
    assert_one_line(&e, &p, "1: header is ");
}

#[test]
fn bare_cr_in_a_record_header_stays_out_of_the_error() {
    let tmp = tempfile::tempdir().unwrap();
    let p = write(tmp.path(), "agm.csv", b"\0\r\0");
    let e = read_all::<AgmRecord>(&p).unwrap_err();
    assert_one_line(&e, &p, "1: header is ");
}

#[test]
fn bare_cr_in_the_tally_bend_flag_stays_out_of_the_error() {
    let tmp = tempfile::tempdir().unwrap();
    let text = "joint,distance,length,lat,lon,h,heading,pitch,curv_h,curv_v,bend,strain_pct\n\
                1,0,12,45,-75,80,90,0,0,0,0\r1,0\n";
    let p = write(tmp.path(), "tally.csv", text.as_bytes());
    let e = read_all::<TallyRow>(&p).unwrap_err();
    assert_one_line(&e, &p, "2: field 'bend': expected 0 or 1, got ");
}

/// Replays one committed fuzz input through the reader its target drives.
fn replay(target: &str, input: &[u8], dir: &Path) -> Option<InputError> {
    match target {
        "run_toml" => {
            let p = write(dir, "run.toml", input);
            RunConfig::read(&p).err()
        }
        "imu_csv" => Some(first_err(ImuReader::open(&write(dir, "imu.csv", input)))),
        "odometer_csv" => Some(first_err(OdometerReader::open(&write(
            dir,
            "odometer.csv",
            input,
        )))),
        "csv_records" => {
            let (&sel, file) = input.split_first()?;
            let p = write(dir, "records.csv", file);
            // The selector of fuzz/fuzz_targets/csv_records.rs.
            match (sel as usize + 3) % 10 {
                0 => read::<AgmRecord>(&p),
                1 => read::<Landmark>(&p),
                2 => read::<FeatureRecord>(&p),
                3 => read::<TruthRow>(&p),
                4 => read::<JunctionTruth>(&p),
                5 => read::<FeatureTruth>(&p),
                6 => read::<TrajectoryRow>(&p),
                7 => read::<JunctionRow>(&p),
                8 => read::<FeatureOut>(&p),
                _ => read::<TallyRow>(&p),
            }
        }
        other => panic!("unknown fuzz target directory '{other}'"),
    }
}

fn read<T: CsvRecord>(p: &Path) -> Option<InputError> {
    read_all::<T>(p).err()
}

#[test]
fn every_committed_fuzz_input_gives_a_one_line_error() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../fuzz/artifacts-regressions");
    let tmp = tempfile::tempdir().unwrap();
    let mut replayed = 0;
    for target in std::fs::read_dir(&root).unwrap() {
        let target = target.unwrap();
        let name = target.file_name().into_string().unwrap();
        if name == "udp_frame" {
            // Live-ingest frames: replayed by stages/ingest/tests/fuzz_regressions.rs.
            continue;
        }
        for input in std::fs::read_dir(target.path()).unwrap() {
            let input = input.unwrap().path();
            let e = replay(&name, &std::fs::read(&input).unwrap(), tmp.path())
                .unwrap_or_else(|| panic!("{}: no longer refused", input.display()));
            assert_one_line(&e, &e.file, "");
            replayed += 1;
        }
    }
    assert!(
        replayed >= 4,
        "only {replayed} committed inputs under {}",
        root.display()
    );
}

/// The smoke run's finding once columns were read by name: a column the contract does not
/// name may hold any bytes, and a row short of it names it as the missing field.
#[test]
fn bare_cr_in_a_column_of_the_files_own_stays_out_of_the_error() {
    let tmp = tempfile::tempdir().unwrap();
    let p = write(
        tmp.path(),
        "imu.csv",
        b"t,gx,gy,gz,ax,ay,az,l\r\rvn\n0,0,0,0,0,0,-9.8\n",
    );
    let e = first_err(ImuReader::open(&p));
    assert_one_line(&e, &p, "2: field 'l\\r\\rvn': missing");
    let p = write(tmp.path(), "odometer.csv", b"t,d1,x\ry\n0,0\n");
    let e = first_err(OdometerReader::open(&p));
    assert_one_line(&e, &p, "2: field 'x\\ry': missing");
    let p = write(tmp.path(), "agm.csv", b"t,id,lat,lon,h,n\rb\n1,A,45,-75,80\n");
    let e = read_all::<AgmRecord>(&p).unwrap_err();
    assert_one_line(&e, &p, "2: field 'n\\rb': missing");
}
