//! Shared checks of the fuzz targets for the run-folder readers of `pignav-core`.
//!
//! The readers take a `Path`, so every input is written to a per-process scratch file on
//! tmpfs (`/dev/shm`, else the temp dir) and read back through the public reader API,
//! exactly as `pignav run` would read it. Invariants asserted for every input:
//! - no panic;
//! - every `Err` displays as one line that starts with the file's path then `:`;
//! - whatever was read writes back with the crate's own writer and re-reads to an
//!   identical value (bit-exact: `-0.0` stays `-0.0`).

use pignav_core::InputError;
use std::fmt::Debug;
use std::path::{Path, PathBuf};
use std::sync::OnceLock;

/// The scratch directory of this process, created once.
fn scratch_dir() -> &'static Path {
    static DIR: OnceLock<PathBuf> = OnceLock::new();
    DIR.get_or_init(|| {
        let shm = Path::new("/dev/shm");
        let base = if shm.is_dir() {
            shm.to_path_buf()
        } else {
            std::env::temp_dir()
        };
        // Per process: `-jobs=N` runs N processes that must not share files.
        let dir = base.join(format!("pignav-fuzz-{}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("cannot create the fuzz scratch dir");
        dir
    })
}

/// A path in the scratch directory.
pub fn scratch_path(name: &str) -> PathBuf {
    scratch_dir().join(name)
}

/// Writes `data` to the scratch file `name` and returns its path.
pub fn write_input(name: &str, data: &[u8]) -> PathBuf {
    let p = scratch_path(name);
    std::fs::write(&p, data).expect("cannot write the fuzz input file");
    p
}

/// Whether a bare `\r` in an error is tolerated (`PIGNAV_FUZZ_ALLOW_CR=1`): the known
/// finding `fuzz/artifacts-regressions/*/cr_in_error*` is then skipped so a run can look
/// past it. Off by default, so the smoke run fails until core escapes quoted input.
fn allow_cr() -> bool {
    static ALLOW: OnceLock<bool> = OnceLock::new();
    *ALLOW.get_or_init(|| std::env::var_os("PIGNAV_FUZZ_ALLOW_CR").is_some_and(|v| v == "1"))
}

/// Asserts the error contract of `InputError` (error.rs): one line, `path:...`. A line
/// ends at `\n` or at a bare `\r` (a terminal returns the carriage and the message
/// overwrites its own start; many log viewers break the line there).
pub fn check_error(e: &InputError, path: &Path) {
    let shown = e.to_string();
    let prefix = format!("{}:", path.display());
    assert!(
        shown.starts_with(&prefix),
        "error does not start with the path {prefix:?}: {shown:?}"
    );
    assert!(!shown.contains('\n'), "error is not one line (\\n): {shown:?}");
    assert!(
        allow_cr() || !shown.contains('\r'),
        "error is not one line (\\r): {shown:?}"
    );
    assert_eq!(e.file, path, "error names another file: {shown:?}");
}

/// Asserts `a` and `b` are equal and print identically, so floats match bit for bit
/// (`PartialEq` alone takes `-0.0 == 0.0`).
pub fn assert_identical<T: Debug + PartialEq>(what: &str, a: &T, b: &T) {
    assert_eq!(a, b, "{what}: round trip changed the value");
    assert_eq!(
        format!("{a:?}"),
        format!("{b:?}"),
        "{what}: round trip changed a bit pattern"
    );
}

/// Drains a reader's rows: returns the rows before the first error (checking that error
/// and every later one), so no-panic holds for the whole file, not just its good prefix.
pub fn drain<T>(rows: impl Iterator<Item = Result<T, InputError>>, path: &Path) -> (Vec<T>, bool) {
    let mut good = Vec::new();
    let mut failed = false;
    for r in rows {
        match r {
            Ok(v) if !failed => good.push(v),
            Ok(_) => {}
            Err(e) => {
                check_error(&e, path);
                failed = true;
            }
        }
    }
    (good, failed)
}

/// Helpers of the `udp_frame` target (live-ingest datagrams).
pub mod udp {
    use pignav_ingest::SensorEvent;

    /// The input cut before every `PGNV` ([`pignav_ingest::udp::split_before_magic`]).
    pub fn datagrams(data: &[u8]) -> Vec<&[u8]> {
        pignav_ingest::udp::split_before_magic(data)
    }

    /// The merge order of `LiveMerge` / `RunReplay`: time, then imu < odometer < agm.
    pub fn event_key(e: &SensorEvent) -> (f64, u8) {
        let rank = match e {
            SensorEvent::Imu(_) => 0,
            SensorEvent::Odometer(_) => 1,
            SensorEvent::Agm(_) => 2,
        };
        (e.t_s(), rank)
    }
}
