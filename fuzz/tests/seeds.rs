//! The committed seeds are what their names say: every `bad_` seed is refused (with the
//! error contract), every other seed is read in full without an error. The minimised
//! fuzzer corpus next to them (40-hex names, README.md) is any bytes and is not checked.

use pignav_core::runfolder::{
    read_all, AgmRecord, CsvRecord, FeatureOut, FeatureRecord, FeatureTruth, ImuReader, JunctionRow,
    JunctionTruth, Landmark, OdometerReader, RunConfig, TallyRow, TrajectoryRow, TruthRow,
};
use pignav_core::InputError;
use pignav_ingest::udp::{encode_frame, parse_frame};
use std::path::{Path, PathBuf};

fn seeds(target: &str) -> Vec<PathBuf> {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("corpus").join(target);
    let mut v: Vec<PathBuf> = std::fs::read_dir(&dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| !is_minimised(p))
        .collect();
    v.sort();
    assert!(v.len() >= 10, "{}: only {} seeds", dir.display(), v.len());
    v
}

/// A file of the minimised corpus: libFuzzer names inputs by their SHA-1.
fn is_minimised(p: &Path) -> bool {
    let name = p.file_name().unwrap().to_str().unwrap();
    name.len() == 40 && name.bytes().all(|b| b.is_ascii_hexdigit())
}

fn is_bad(p: &Path) -> bool {
    let name = p.file_name().unwrap().to_str().unwrap();
    name.starts_with("bad_") || name.contains("_bad_")
}

/// The first error of opening or reading a stream, after all its rows.
fn stream_err<T>(
    opened: Result<impl Iterator<Item = Result<T, InputError>>, InputError>,
) -> Option<InputError> {
    match opened {
        Err(e) => Some(e),
        Ok(rows) => rows.filter_map(Result::err).next(),
    }
}

fn check(p: &Path, err: Option<InputError>) {
    match (is_bad(p), err) {
        (true, None) => panic!("{}: a bad seed was accepted", p.display()),
        (false, Some(e)) => panic!("{}: a good seed was refused: {e}", p.display()),
        (true, Some(e)) => {
            let shown = e.to_string();
            assert!(shown.starts_with(&format!("{}:", p.display())), "{shown}");
        }
        (false, None) => {}
    }
}

#[test]
fn run_toml_seeds_are_what_they_say() {
    for p in seeds("run_toml") {
        check(&p, RunConfig::read(&p).err());
    }
}

#[test]
fn imu_seeds_are_what_they_say() {
    for p in seeds("imu_csv") {
        check(&p, stream_err(ImuReader::open(&p)));
    }
}

#[test]
fn odometer_seeds_are_what_they_say() {
    for p in seeds("odometer_csv") {
        check(&p, stream_err(OdometerReader::open(&p)));
    }
}

fn read<T: CsvRecord>(p: &Path) -> Option<InputError> {
    read_all::<T>(p).err()
}

#[test]
fn record_seeds_are_what_they_say() {
    let tmp = tempfile::tempdir().unwrap();
    let mut kinds = std::collections::BTreeSet::new();
    for p in seeds("csv_records") {
        let bytes = std::fs::read(&p).unwrap();
        let (&sel, file) = bytes.split_first().unwrap();
        // The file name starts with the selector letter (csv_records.rs).
        assert_eq!(
            p.file_name().unwrap().as_encoded_bytes()[0],
            sel,
            "{}",
            p.display()
        );
        kinds.insert(sel);
        let body = tmp.path().join(p.file_name().unwrap());
        std::fs::write(&body, file).unwrap();
        let err = match (sel as usize + 3) % 10 {
            0 => read::<AgmRecord>(&body),
            1 => read::<Landmark>(&body),
            2 => read::<FeatureRecord>(&body),
            3 => read::<TruthRow>(&body),
            4 => read::<JunctionTruth>(&body),
            5 => read::<FeatureTruth>(&body),
            6 => read::<TrajectoryRow>(&body),
            7 => read::<JunctionRow>(&body),
            8 => read::<FeatureOut>(&body),
            _ => read::<TallyRow>(&body),
        };
        check(&body, err);
    }
    assert_eq!(kinds.len(), 10, "a record type has no seed: {kinds:?}");
}

#[test]
fn udp_seeds_are_what_they_say() {
    let (mut good, mut bad, mut sequences) = (0, 0, 0);
    for p in seeds("udp_frame") {
        let bytes = std::fs::read(&p).unwrap();
        let name = p.file_name().unwrap().to_str().unwrap();
        match parse_frame(&bytes) {
            _ if name.starts_with("seq_") => {
                // Several datagrams: each piece from a PGNV to the next is one.
                let pieces = pignav_fuzz::udp::datagrams(&bytes);
                assert!(pieces.len() >= 5, "{name}: {} datagrams", pieces.len());
                sequences += 1;
            }
            Ok(f) if !is_bad(&p) => {
                assert_eq!(encode_frame(&f).unwrap(), bytes, "{name}: not canonical");
                good += 1;
            }
            Err(_) if is_bad(&p) => bad += 1,
            other => panic!("{name}: {other:?}"),
        }
    }
    assert_eq!((good, bad, sequences), (8, 16, 2));
}
