//! `odometer.csv`: `OdometerReader` over any bytes; the rows before the first error must
//! survive `write_odometer` → `OdometerReader` exactly, with the same wheel count.
#![no_main]

use libfuzzer_sys::fuzz_target;
use pignav_core::runfolder::{write_odometer, OdometerReader};
use pignav_fuzz::{assert_identical, check_error, drain, scratch_path, write_input};

fuzz_target!(|data: &[u8]| {
    let path = write_input("odometer.csv", data);
    let reader = match OdometerReader::open(&path) {
        Ok(r) => r,
        Err(e) => {
            check_error(&e, &path);
            return;
        }
    };
    let wheels = reader.wheels();
    let (rows, _) = drain(reader, &path);
    assert!(
        rows.iter()
            .all(|r| r.wheels == wheels && r.d[wheels..].iter().all(|&d| d == 0.0)),
        "a row disagrees with the header's wheel count"
    );
    assert!(
        rows.windows(2).all(|w| w[0].t < w[1].t),
        "accepted rows whose time does not strictly increase"
    );
    if rows.is_empty() {
        return;
    }
    let out = scratch_path("odometer_rewritten.csv");
    write_odometer(&out, wheels, &rows).expect("write_odometer failed");
    let again = OdometerReader::open(&out).unwrap_or_else(|e| panic!("re-open failed: {e}"));
    assert_eq!(again.wheels(), wheels, "wheel count changed");
    let back: Vec<_> = again
        .map(|r| r.unwrap_or_else(|e| panic!("re-read of written odometer.csv failed: {e}")))
        .collect();
    assert_identical("odometer rows", &rows, &back);
});
