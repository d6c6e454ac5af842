//! `imu.csv`: `ImuReader` over any bytes; the rows before the first error must survive
//! `write_imu` → `ImuReader` exactly, and a clean file must keep its form, nominal
//! period and gaps.
#![no_main]

use libfuzzer_sys::fuzz_target;
use pignav_core::runfolder::{write_imu, ImuReader};
use pignav_fuzz::{assert_identical, check_error, drain, scratch_path, write_input};

fuzz_target!(|data: &[u8]| {
    let path = write_input("imu.csv", data);
    let reader = match ImuReader::open(&path) {
        Ok(r) => r,
        Err(e) => {
            check_error(&e, &path);
            return;
        }
    };
    let form = reader.form();
    let mut reader = reader;
    let (rows, failed) = drain(reader.by_ref(), &path);
    assert!(
        rows.windows(2).all(|w| w[0].t < w[1].t),
        "accepted rows whose time does not strictly increase"
    );
    if rows.is_empty() {
        return;
    }
    let out = scratch_path("imu_rewritten.csv");
    write_imu(&out, form, &rows).expect("write_imu failed");
    let mut again = ImuReader::open(&out).unwrap_or_else(|e| panic!("re-open failed: {e}"));
    assert_eq!(again.form(), form, "imu form changed");
    let back: Vec<_> = again
        .by_ref()
        .map(|r| r.unwrap_or_else(|e| panic!("re-read of written imu.csv failed: {e}")))
        .collect();
    assert_identical("imu rows", &rows, &back);
    if !failed {
        // Same samples ⇒ same nominal period and gaps (lines differ: comments are gone).
        assert_identical("nominal dt", &reader.nominal_dt_s(), &again.nominal_dt_s());
        assert_eq!(reader.gap_count(), again.gap_count(), "gap count changed");
        let spans = |r: &ImuReader| -> Vec<_> {
            r.gaps()
                .iter()
                .map(|g| (g.t_before, g.t_after, g.missing_samples))
                .collect()
        };
        assert_identical("gaps", &spans(&reader), &spans(&again));
    }
});
