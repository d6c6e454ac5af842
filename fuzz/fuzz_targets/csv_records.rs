//! Every small CSV of the contract: `read_all::<T>` for each `CsvRecord` type. The first
//! input byte `b` picks the type by `(b + 3) % 10`, so the seeds' letters `a`..`j` pick
//! the types in the order of the match below; the rest is the file. An accepted file
//! must survive `write_csv` → `read_all` exactly.
#![no_main]

use libfuzzer_sys::fuzz_target;
use pignav_core::runfolder::{
    read_all, write_csv, AgmRecord, CsvRecord, FeatureOut, FeatureRecord, FeatureTruth, JunctionRow,
    JunctionTruth, Landmark, TallyRow, TrajectoryRow, TruthRow,
};
use pignav_fuzz::{assert_identical, check_error, scratch_path, write_input};
use std::fmt::Debug;

fn round_trip<T: CsvRecord + Debug + PartialEq>(file: &[u8]) {
    let path = write_input("records.csv", file);
    let recs = match read_all::<T>(&path) {
        Ok(recs) => recs,
        Err(e) => {
            check_error(&e, &path);
            return;
        }
    };
    let out = scratch_path("records_rewritten.csv");
    write_csv(&out, &recs).expect("write_csv failed");
    let back = read_all::<T>(&out).unwrap_or_else(|e| panic!("re-read of a written file failed: {e}"));
    assert_identical(std::any::type_name::<T>(), &recs, &back);
}

fuzz_target!(|data: &[u8]| {
    let Some((&sel, file)) = data.split_first() else {
        return;
    };
    // `a` is 0x61 = 97: (97 + 3) % 10 = 0.
    match (sel as usize + 3) % 10 {
        0 => round_trip::<AgmRecord>(file),
        1 => round_trip::<Landmark>(file),
        2 => round_trip::<FeatureRecord>(file),
        3 => round_trip::<TruthRow>(file),
        4 => round_trip::<JunctionTruth>(file),
        5 => round_trip::<FeatureTruth>(file),
        6 => round_trip::<TrajectoryRow>(file),
        7 => round_trip::<JunctionRow>(file),
        8 => round_trip::<FeatureOut>(file),
        _ => round_trip::<TallyRow>(file),
    }
});
