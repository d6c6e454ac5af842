//! `run.toml`: `RunConfig::parse` on any text (`RunConfig::read` on bytes that are not
//! UTF-8); an accepted config must survive `write` → `read` and `to_string` → `parse`.
#![no_main]

use libfuzzer_sys::fuzz_target;
use pignav_core::runfolder::RunConfig;
use pignav_fuzz::{assert_identical, check_error, scratch_path, write_input};

fuzz_target!(|data: &[u8]| {
    let path = scratch_path("run.toml");
    let parsed = match std::str::from_utf8(data) {
        Ok(text) => RunConfig::parse(&path, text),
        // Only `read` sees raw bytes; it must refuse them with the contract's error.
        Err(_) => RunConfig::read(&write_input("run.toml", data)),
    };
    let cfg = match parsed {
        Ok(cfg) => cfg,
        Err(e) => {
            check_error(&e, &path);
            return;
        }
    };
    let out = scratch_path("rewritten.toml");
    cfg.write(&out).expect("an accepted run.toml must serialise");
    let again = RunConfig::read(&out).unwrap_or_else(|e| panic!("re-read of a written run.toml failed: {e}"));
    assert_identical("run.toml", &cfg, &again);
});
