//! Issue 8 item 4: bad run folders through `pignav run --mode threads`. Each case is
//! derived from one good simulated folder (tests/corpus/bad_input_base.toml, seed 5) by
//! editing a file. A case either fails with exit 1 and one error line naming file, line
//! and field, or succeeds with the recovery logged on stderr and counted in
//! OUT/latency/counters.csv. Never a panic (exit 101), never a hang (killed at 15 s).

mod common;

use common::*;
use std::path::{Path, PathBuf};
use std::time::Duration;

const LIMIT: Duration = Duration::from_secs(15);

struct Case {
    _dir: tempfile::TempDir,
    run: PathBuf,
    out: PathBuf,
    r: Finished,
}

impl Case {
    /// Simulates the good folder, applies `edit` to it, runs it.
    fn new(edit: impl FnOnce(&Path)) -> Case {
        Case::with_config(edit, None)
    }
    /// The same with `--config FILE`, FILE holding `pignav_toml`.
    fn with_config(edit: impl FnOnce(&Path), pignav_toml: Option<&str>) -> Case {
        let dir = tempfile::tempdir().unwrap();
        let run = simulate(dir.path(), "bad_input_base.toml", 5);
        edit(&run);
        let out = dir.path().join("out");
        let config = dir.path().join("pignav.toml");
        let mut extra = Vec::new();
        if let Some(text) = pignav_toml {
            std::fs::write(&config, text).unwrap();
            extra = vec!["--config", config.to_str().unwrap()];
        }
        let r = run_to_end(run_cmd(&run, &out, "threads", &extra), dir.path(), "run", LIMIT);
        assert_ne!(r.status.code(), Some(101), "panic: {}", r.stderr);
        assert!(!r.stderr.contains("panicked"), "{}", r.stderr);
        Case {
            _dir: dir,
            run,
            out,
            r,
        }
    }
    fn p(&self, name: &str) -> String {
        self.run.join(name).display().to_string()
    }
    /// Exit 1 with exactly one error line, equal to `want`.
    fn fails_with(&self, want: &str) {
        assert_eq!(self.r.status.code(), Some(1), "{}", self.r.stderr);
        let errors: Vec<&str> = self
            .r
            .stderr
            .lines()
            .filter(|l| l.starts_with("error:"))
            .collect();
        assert_eq!(errors, vec![want], "stderr: {}", self.r.stderr);
        assert!(
            !self.out.join("trajectory.csv").exists(),
            "no result after an input error"
        );
    }
    /// Exit 0 with a result.
    fn succeeds(&self) -> std::collections::BTreeMap<(String, String), u64> {
        assert!(self.r.status.success(), "{}", self.r.stderr);
        assert!(self.out.join("trajectory.csv").exists());
        counters(&self.out)
    }
    fn logs(&self, text: &str) {
        assert!(
            self.r.stderr.contains(text),
            "no '{text}' in stderr: {}",
            self.r.stderr
        );
    }
}

fn lines(run: &Path, file: &str) -> Vec<String> {
    std::fs::read_to_string(run.join(file))
        .unwrap()
        .lines()
        .map(str::to_string)
        .collect()
}
fn write(run: &Path, file: &str, l: &[String]) {
    std::fs::write(run.join(file), l.join("\n") + "\n").unwrap();
}
/// Sets field `col` of 1-based line `line` of `file`.
fn set_field(run: &Path, file: &str, line: usize, col: usize, value: &str) {
    let mut l = lines(run, file);
    let mut f: Vec<String> = l[line - 1].split(',').map(str::to_string).collect();
    f[col] = value.to_string();
    l[line - 1] = f.join(",");
    write(run, file, &l);
}
fn field(run: &Path, file: &str, line: usize, col: usize) -> String {
    lines(run, file)[line - 1]
        .split(',')
        .nth(col)
        .unwrap()
        .to_string()
}
fn edit_toml(run: &Path, from: &str, to: &str) -> usize {
    let text = std::fs::read_to_string(run.join("run.toml")).unwrap();
    let at = text
        .find(from)
        .unwrap_or_else(|| panic!("no '{from}' in run.toml"));
    std::fs::write(run.join("run.toml"), text.replacen(from, to, 1)).unwrap();
    text[..at].matches('\n').count() + 1
}

/// Recovery counters of the stages (the loss counters are checked by the engine tests).
const RECOVERIES: [(&str, &str); 16] = [
    ("ingest", "imu_gaps"),
    ("ingest", "odometer_wheels_reversed"),
    ("detector", "odometer_wheels_stalled"),
    ("ingest", "imu_same_time_rows"),
    ("ingest", "odometer_same_time_rows"),
    ("ingest", "imu_saturated"),
    ("mechanization", "increments_rejected_implausible"),
    ("mechanization", "increments_rejected_non_finite"),
    ("mechanization", "imu_gaps_coasted"),
    ("filter", "imu_gaps_inflated"),
    ("filter", "position_updates_rejected"),
    ("filter", "odometer_updates_rejected"),
    ("filter", "slip_exclusions"),
    ("filter", "wheel_offset_intervals_refused"),
    ("filter", "launcher_period_cut"),
    ("filter", "hold_segments_bent"),
];

fn assert_recoveries(c: &std::collections::BTreeMap<(String, String), u64>, want: &[(&str, &str, u64)]) {
    for (st, name) in RECOVERIES {
        let n = want.iter().find(|w| w.0 == st && w.1 == name).map_or(0, |w| w.2);
        assert_eq!(counter(c, st, name), n, "{st}.{name}");
    }
}

// ---- the control ---------------------------------------------------------------------

#[test]
fn the_good_folder_runs_clean_with_no_recovery() {
    let c = Case::new(|_| {});
    assert_recoveries(&c.succeeds(), &[]);
    assert!(!c.r.stderr.contains("WARN"), "{}", c.r.stderr);
}

// ---- errors: file, line, field -------------------------------------------------------

#[test]
fn malformed_number() {
    let c = Case::new(|r| set_field(r, "imu.csv", 100, 2, "abc"));
    c.fails_with(&format!(
        "error: stage 'ingest': {}:100: field 'gy': not a number: 'abc'",
        c.p("imu.csv")
    ));
}

#[test]
fn missing_column() {
    let c = Case::new(|r| {
        let l: Vec<String> = lines(r, "imu.csv")
            .iter()
            .map(|l| l.rsplit_once(',').unwrap().0.to_string())
            .collect();
        write(r, "imu.csv", &l);
    });
    c.fails_with(&format!(
        "error: {}:1: header is 't,gx,gy,gz,ax,ay', expected 't,gx,gy,gz,ax,ay,az' or 't,dthx,dthy,dthz,dvx,dvy,dvz'",
        c.p("imu.csv")
    ));
}

#[test]
fn row_with_a_missing_field() {
    let c = Case::new(|r| {
        let mut l = lines(r, "odometer.csv");
        l[700] = l[700].rsplit_once(',').unwrap().0.to_string();
        write(r, "odometer.csv", &l);
    });
    // names file, line and the first missing field
    c.fails_with(&format!(
        "error: stage 'ingest': {}:701: field 'd3': missing (row has 3 of 4 fields)",
        c.p("odometer.csv")
    ));
}

#[test]
fn nan_in_imu() {
    let c = Case::new(|r| set_field(r, "imu.csv", 4001, 1, "NaN"));
    c.fails_with(&format!(
        "error: stage 'ingest': {}:4001: field 'gx': not a finite number: 'NaN'",
        c.p("imu.csv")
    ));
}

#[test]
fn inf_in_odometer() {
    let c = Case::new(|r| set_field(r, "odometer.csv", 1001, 2, "inf"));
    c.fails_with(&format!(
        "error: stage 'ingest': {}:1001: field 'd2': not a finite number: 'inf'",
        c.p("odometer.csv")
    ));
}

#[test]
fn time_going_backwards() {
    let c = Case::new(|r| {
        let mut l = lines(r, "imu.csv");
        l.swap(499, 500);
        write(r, "imu.csv", &l);
    });
    let (t500, t501) = (field(&c.run, "imu.csv", 500, 0), field(&c.run, "imu.csv", 501, 0));
    c.fails_with(&format!(
        "error: stage 'ingest': {}:501: field 't': time goes backwards: {t501} after {t500} (line 500)",
        c.p("imu.csv")
    ));
}

#[test]
fn a_row_at_the_time_of_the_row_before_is_folded_in_logged_and_counted() {
    // The rates-form sample on line 501 stamped with line 500's time (a coarse clock), and
    // odometer line 100 written twice.
    let c = Case::new(|r| {
        let t = field(r, "imu.csv", 500, 0);
        set_field(r, "imu.csv", 501, 0, &t);
        let mut l = lines(r, "odometer.csv");
        l.insert(100, l[99].clone());
        write(r, "odometer.csv", &l);
    });
    assert_recoveries(
        &c.succeeds(),
        &[
            ("ingest", "imu_same_time_rows", 1),
            ("ingest", "odometer_same_time_rows", 1),
            // The dropped sample is missing: the interval across it is a one-sample gap.
            ("ingest", "imu_gaps", 1),
        ],
    );
    c.logs(&format!(
        "{}:501: field 't': same time as line 500 (a clock coarser than the sample rate?): sample dropped",
        c.p("imu.csv")
    ));
    c.logs(&format!(
        "{}:101: field 't': same time as line 100 (a repeat of it): dropped",
        c.p("odometer.csv")
    ));
}

#[test]
fn file_truncated_mid_row() {
    let c = Case::new(|r| {
        let mut l = lines(r, "imu.csv");
        l.truncate(3001);
        l[3000] = l[3000].split(',').take(2).collect::<Vec<_>>().join(",");
        write(r, "imu.csv", &l);
    });
    c.fails_with(&format!(
        "error: stage 'ingest': {}:3001: field 'gy': missing (row has 2 of 7 fields)",
        c.p("imu.csv")
    ));
}

#[test]
fn malformed_agm() {
    let c = Case::new(|r| set_field(r, "agm.csv", 2, 2, "north"));
    c.fails_with(&format!(
        "error: stage 'ingest': {}:2: field 'lat': not a number: 'north'",
        c.p("agm.csv")
    ));
}

#[test]
fn malformed_features_stop_the_run_before_it_is_processed() {
    let rows = ["distance,id,kind,clock", "10.0,F1,weld,", "12x,F2,dent,3:00"].map(String::from);
    let c = Case::new(|r| write(r, "features.csv", &rows));
    c.fails_with(&format!(
        "error: stage 'writer': {}:3: field 'distance': not a number: '12x'",
        c.p("features.csv")
    ));
    // At the writer's start, not after the whole run: no result file was begun.
    assert!(!c.out.join("trajectory.csv").exists() && !c.out.join("trajectory.csv.partial").exists());
}

#[test]
fn imu_file_with_header_only() {
    let c = Case::new(|r| write(r, "imu.csv", &lines(r, "imu.csv")[..1]));
    c.fails_with(&format!(
        "error: stage 'filter': {}: no data rows",
        c.p("imu.csv")
    ));
}

#[test]
fn imu_file_missing() {
    let c = Case::new(|r| std::fs::remove_file(r.join("imu.csv")).unwrap());
    c.fails_with(&format!("error: {}: required file is missing", c.p("imu.csv")));
}

#[test]
fn run_toml_missing_imu_specs() {
    let c = Case::new(|r| {
        let text = std::fs::read_to_string(r.join("run.toml")).unwrap();
        let start = text.find("[imu]").unwrap();
        let end = start + text[start..].find("\n[").unwrap() + 1;
        std::fs::write(r.join("run.toml"), format!("{}{}", &text[..start], &text[end..])).unwrap();
    });
    c.fails_with(&format!("error: {}:1: missing field `imu`", c.p("run.toml")));
}

#[test]
fn run_toml_negative_noise_spec() {
    let mut line = 0;
    let c = Case::new(|r| line = edit_toml(r, "gyro_arw = 0.15", "gyro_arw = -3.0"));
    c.fails_with(&format!(
        "error: {}:{line}: field 'imu.gyro_arw': must be positive, got -3",
        c.p("run.toml")
    ));
}

/// Turns the sign of the wheel columns `turned(column)` picks (1 = d1) in every odometer row.
fn negate_wheels(run: &Path, turned: impl Fn(usize) -> bool) {
    let mut l = lines(run, "odometer.csv");
    for row in l.iter_mut().skip(1) {
        let mut f: Vec<String> = row.split(',').map(str::to_string).collect();
        for (_, x) in f.iter_mut().enumerate().skip(1).filter(|(c, _)| turned(*c)) {
            *x = (-x.parse::<f64>().unwrap()).to_string();
        }
        *row = f.join(",");
    }
    write(run, "odometer.csv", &l);
}

#[test]
fn an_odometer_that_counts_backwards_is_an_error_naming_the_row() {
    // Every wheel's sign reversed: the run used to end with a track 1.2 km off and only
    // warnings (336 odometer updates refused).
    let c = Case::new(|r| negate_wheels(r, |_| true));
    assert_eq!(c.r.status.code(), Some(1), "{}", c.r.stderr);
    let errors: Vec<&str> = c.r.stderr.lines().filter(|l| l.starts_with("error:")).collect();
    assert_eq!(errors.len(), 1, "{}", c.r.stderr);
    let want = format!("error: {}:", c.p("odometer.csv"));
    assert!(
        errors[0].starts_with(&want)
            && errors[0]
                .contains(": field 'd1': the wheels count backwards: -10.0 m since the first reading"),
        "{}",
        errors[0]
    );
}

#[test]
fn one_wheel_counting_backwards_is_read_with_its_sign_turned() {
    // Wheel d2's encoder mounted mirrored: the slip screen dropped it as slipping, and the
    // junction detector, which takes the median of the wheels (with two, their mean: 0),
    // saw a PIG at rest, found no junction, and the holds held every bend straight.
    let c = Case::new(|r| negate_wheels(r, |c| c == 2));
    let counts = c.succeeds();
    c.logs(&format!(
        "{}: field 'd2': the wheel counts backwards while the others count forwards",
        c.p("odometer.csv")
    ));
    assert_recoveries(&counts, &[("ingest", "odometer_wheels_reversed", 1)]);
    // −(−x) = x: the run is the good folder's, to the byte.
    let good = Case::new(|_| {});
    assert_same_results(&good.out, &c.out, "one wheel reversed");
}

#[test]
fn run_toml_absurd_static_time() {
    let mut line = 0;
    let c = Case::new(|r| line = edit_toml(r, "static_s = 8.0", "static_s = 1e9"));
    c.fails_with(&format!(
        "error: {}:{line}: field 'start.static_s': 1000000000 is outside [0, 86400]",
        c.p("run.toml")
    ));
}

#[test]
fn run_toml_latitude_out_of_range() {
    let mut line = 0;
    let c = Case::new(|r| line = edit_toml(r, "lat = 45.0\n", "lat = 145.0\n"));
    c.fails_with(&format!(
        "error: {}:{line}: field 'start.lat': 145 is outside [-90, 90]",
        c.p("run.toml")
    ));
}

// ---- recoveries: logged and counted --------------------------------------------------

#[test]
fn a_recorders_own_run_toml_keys_are_named_and_ignored() {
    let plain = Case::new(|_| {});
    let mut lines = (0, 0, 0);
    let c = Case::new(|r| {
        lines.0 = edit_toml(
            r,
            "format_version = 1\n",
            "format_version = 1\noperator = \"ACME Pigging\"\n",
        ) + 1;
        lines.1 = edit_toml(r, "[imu]\n", "[imu]\nmodel = \"STIM300\"\n") + 1;
        let mut text = std::fs::read_to_string(r.join("run.toml")).unwrap();
        lines.2 = text.lines().count() + 2;
        text.push_str("\n[daq]\nfirmware = \"2.1\"\n");
        std::fs::write(r.join("run.toml"), text).unwrap();
    });
    c.succeeds();
    let note = |line: usize, key: &str| {
        format!(
            "{}:{line}: field '{key}': not a key of run.toml format_version 1; ignored",
            c.p("run.toml")
        )
    };
    c.logs(&note(lines.0, "operator"));
    c.logs(&note(lines.1, "imu.model"));
    c.logs(&note(lines.2, "daq"));
    assert_eq!(
        c.r.stderr.matches("not a key of run.toml").count(),
        3,
        "{}",
        c.r.stderr
    );
    for f in ["trajectory.csv", "smoothed.csv"] {
        let read = |o: &Path| std::fs::read(o.join(f)).unwrap();
        assert!(
            read(&c.out) == read(&plain.out),
            "{f} differs from the plain folder's"
        );
    }
}

#[test]
fn dropped_imu_samples_are_bridged_logged_and_counted() {
    let c = Case::new(|r| {
        let mut l = lines(r, "imu.csv");
        l.drain(5000..5040); // 40 samples = 0.1 s at 400 Hz, in motion
        write(r, "imu.csv", &l);
    });
    let counts = c.succeeds();
    // 41 intervals: beyond the 10 of `imu_gap_periods`, so coasted and inflated.
    assert_recoveries(
        &counts,
        &[
            ("ingest", "imu_gaps", 1),
            ("mechanization", "imu_gaps_coasted", 1),
            ("filter", "imu_gaps_inflated", 1),
        ],
    );
    c.logs(&format!(
        "{}:5001: field 't': gap of 0.102500 s (40 samples missing)",
        c.p("imu.csv")
    ));
    c.logs("stage ingest: recovered from bad input: imu_gaps = 1");
    c.logs("IMU gap of 0.102500 s after t=");
    c.logs("coasted (speed held, roll and turn extrapolated; 41 nominal intervals)");
}

#[test]
fn an_imu_dropout_in_the_launcher_is_left_out_of_the_alignment() {
    // 1 s of rows lost 2 s into the 8 s launcher: the increment across the hole is no
    // integral over it, and taken as one it diluted gravity enough to fail the launcher
    // as "not static".
    let c = Case::new(|r| {
        let mut l = lines(r, "imu.csv");
        l.drain(801..1201);
        write(r, "imu.csv", &l);
    });
    assert_recoveries(&c.succeeds(), &[("ingest", "imu_gaps", 1)]);
    c.logs("in the launcher: left out of the alignment");
}

// Saturated samples are skipped by ingest (logged, and counted as `imu_saturated`) and the
// next increment bridges them, so the mechanization never sees an implausible increment.

#[test]
fn saturated_gyro_samples_are_skipped_by_ingest_and_logged() {
    // 500 rad/s on 10 samples in motion, beyond the 100 rad/s limit of a sample
    let c = Case::new(|r| {
        for line in 5001..=5010 {
            set_field(r, "imu.csv", line, 3, "500");
        }
    });
    // Ten in a row leave an 11-interval increment: an IMU gap, coasted.
    assert_recoveries(
        &c.succeeds(),
        &[
            ("ingest", "imu_saturated", 10),
            ("mechanization", "imu_gaps_coasted", 1),
            ("filter", "imu_gaps_inflated", 1),
        ],
    );
    for line in [5001, 5010] {
        c.logs(&format!(
            "{}:{line}: field 'gz': saturated sample: |ω| = 500.0 rad/s > 100 rad/s, skipped",
            c.p("imu.csv")
        ));
    }
}

#[test]
fn ingest_takes_its_saturation_limits_from_the_mechanization_section_of_pignav_toml() {
    // 50 rad/s passes the default 100 rad/s limit, not a pignav.toml limit of 40 rad/s
    let c = Case::with_config(
        |r| set_field(r, "imu.csv", 5001, 3, "50"),
        Some("[mechanization]\nmax_rate_rad_s = 40.0\n"),
    );
    assert_recoveries(&c.succeeds(), &[("ingest", "imu_saturated", 1)]);
    c.logs(&format!(
        "{}:5001: field 'gz': saturated sample: |ω| = 50.0 rad/s > 40 rad/s, skipped",
        c.p("imu.csv")
    ));
}

#[test]
fn one_saturated_accelerometer_sample_is_skipped_by_ingest_and_logged() {
    // 3000 m/s² on one sample: the two trapezoid increments around it average ≈ 1500 m/s²,
    // under the mechanization's 2000 m/s² limit on an increment, so only ingest sees it
    let c = Case::new(|r| set_field(r, "imu.csv", 5001, 6, "3000"));
    assert_recoveries(&c.succeeds(), &[("ingest", "imu_saturated", 1)]);
    c.logs(&format!(
        "{}:5001: field 'az': saturated sample: |f| = 3000.0 m/s² > 2000 m/s², skipped",
        c.p("imu.csv")
    ));
}

#[test]
fn odometer_jump_on_one_wheel_is_excluded_as_slip() {
    let c = Case::new(|r| {
        let mut l = lines(r, "odometer.csv");
        for row in l.iter_mut().skip(1500) {
            let mut f: Vec<String> = row.split(',').map(str::to_string).collect();
            f[1] = (f[1].parse::<f64>().unwrap() + 5.0).to_string();
            *row = f.join(",");
        }
        write(r, "odometer.csv", &l);
    });
    // The interval of the jump teaches the wheel-offset calibration nothing either.
    assert_recoveries(
        &c.succeeds(),
        &[
            ("filter", "slip_exclusions", 1),
            ("filter", "wheel_offset_intervals_refused", 1),
        ],
    );
    c.logs("stage filter: recovered from bad input: slip_exclusions = 1");
    assert!(
        !c.r.stderr.contains("was excluded as slipping in"),
        "{}",
        c.r.stderr
    );
}

#[test]
fn a_dead_wheel_is_named_and_the_others_carry_the_run() {
    // Wheel d2 stops counting a third of the way into the motion (a broken encoder).
    let c = Case::new(|r| {
        let mut l = lines(r, "odometer.csv");
        let rows = l.len();
        let from = rows - 2 * (rows - 1) / 3;
        let stuck: String = l[from].split(',').nth(2).unwrap().to_string();
        for row in l.iter_mut().skip(from) {
            let mut f: Vec<String> = row.split(',').map(str::to_string).collect();
            f[2] = stuck.clone();
            *row = f.join(",");
        }
        write(r, "odometer.csv", &l);
    });
    let counts = c.succeeds();
    let excluded = counter(&counts, "filter", "slip_exclusions");
    // Most of the run's odometer intervals (the warning's rule); each one counted.
    assert!(excluded >= 10, "{excluded} exclusions");
    c.logs(&format!(
        "odometer.csv: wheel d2 was excluded as slipping in {excluded} of "
    ));
    c.logs("(dead, blocked, or a wrong pulse constant?); the other wheels carried the run");
    // The detector leaves it out of its distance too (with three wheels the median already
    // did).
    assert_eq!(counter(&counts, "detector", "odometer_wheels_stalled"), 1);
}

#[test]
fn agm_far_from_the_track_is_rejected_by_the_gate_and_counted() {
    // +0.001° of latitude = 111 m off, against a 0.1 m survey std
    let c = Case::new(|r| {
        let lat: f64 = field(r, "agm.csv", 2, 2).parse().unwrap();
        set_field(r, "agm.csv", 2, 2, &(lat + 0.001).to_string());
    });
    assert_recoveries(&c.succeeds(), &[("filter", "position_updates_rejected", 1)]);
    c.logs("stage filter: recovered from bad input: position_updates_rejected = 1");
}

#[test]
fn rates_in_deg_per_s_are_caught_as_implausible() {
    // ×57.3 keeps every rate of a PIG below the 100 rad/s limit, but the launcher's gyro
    // noise is then far above the run.toml ARW: the mechanization refuses to align on it.
    let c = Case::new(|r| {
        let mut l = lines(r, "imu.csv");
        for row in l.iter_mut().skip(1) {
            let mut f: Vec<String> = row.split(',').map(str::to_string).collect();
            for v in &mut f[1..4] {
                *v = (v.parse::<f64>().unwrap().to_degrees()).to_string();
            }
            *row = f.join(",");
        }
        write(r, "imu.csv", &l);
    });
    assert_eq!(c.r.status.code(), Some(1), "{}", c.r.stderr);
    let line =
        c.r.stderr
            .lines()
            .find(|l| l.starts_with("error:"))
            .unwrap_or_default()
            .to_owned();
    let want = format!(
        "error: stage 'mechanization': {}: field 'gx': static gyro noise",
        c.p("imu.csv")
    );
    assert!(line.starts_with(&want), "{line}");
    assert!(line.ends_with("rates in deg/s instead of rad/s?"), "{line}");
    // 57× per sample, 40× after the trapezoid of the rates form averages two samples.
    let ratio: f64 = line
        .split(" is ")
        .nth(1)
        .and_then(|r| r.split('x').next())
        .and_then(|r| r.parse().ok())
        .unwrap_or(0.0);
    assert!((35.0..=60.0).contains(&ratio), "{line}");
}

// ---- IMU dropouts longer than the feedback delay must not hang -------------------------

#[test]
fn long_imu_dropout_does_not_hang() {
    let c = Case::new(|r| {
        let mut l = lines(r, "imu.csv");
        l.drain(6000..6800);
        write(r, "imu.csv", &l);
    });
    c.succeeds();
}

#[test]
fn imu_file_cut_at_a_row_boundary_does_not_hang() {
    let c = Case::new(|r| write(r, "imu.csv", &lines(r, "imu.csv")[..3001]));
    assert_ne!(c.r.status.code(), None);
}

#[test]
fn imu_batch_samples_outside_the_wire_capacity_is_a_config_error() {
    let cap = pignav_topology::messages::IMU_BATCH;
    for v in [0, cap + 1] {
        let c = Case::with_config(|_| {}, Some(&format!("[engine]\nimu_batch_samples = {v}\n")));
        let cfg = c.out.parent().unwrap().join("pignav.toml");
        c.fails_with(&format!(
            "error: {}: field 'engine.imu_batch_samples': must be in [1, {cap}]",
            cfg.display()
        ));
    }
}

#[test]
fn a_look_ahead_the_feedback_delay_cannot_cover_is_refused_instead_of_deadlocking() {
    // The mechanization waits D = 40 epochs for the filter's corrections; the filter waits
    // for the detector to classify hold_margin_s past each epoch, and the detector may lag
    // by max_latency_s (0.5 s). A 4 s margin needs D ≥ 1 + 45 epochs: running it would
    // hang for good (D ≤ 5 did with the default 0.3 s margin).
    let c = Case::with_config(|_| {}, Some("[filter]\nhold_margin_s = 4.0\n"));
    c.fails_with(
        "error: topology: feedback_delay_epochs = 40 is less than the 46 epochs the filter may lag the mechanization \
         (1 + max([filter] hold_margin_s 4 + [detector] max_latency_s 0.5, [filter] standstill_lookahead_s 0.3) / \
         [engine] epoch_s 0.1): the feedback loop would deadlock",
    );
    // The filter also waits for the odometer standstill_lookahead_s past each epoch: 6 s
    // hung for good before it was counted here.
    let c = Case::with_config(|_| {}, Some("[filter]\nstandstill_lookahead_s = 6.0\n"));
    c.fails_with(
        "error: topology: feedback_delay_epochs = 40 is less than the 61 epochs the filter may lag the mechanization \
         (1 + max([filter] hold_margin_s 0.3 + [detector] max_latency_s 0.5, [filter] standstill_lookahead_s 6) / \
         [engine] epoch_s 0.1): the feedback loop would deadlock",
    );
}

#[test]
fn quiet_silences_the_stage_processes_too() {
    // A recovery every stage process would log (an odometer row written twice), in
    // processes mode: with --quiet nothing but errors may reach stderr, and there are none.
    let dir = tempfile::tempdir().unwrap();
    let run = simulate(dir.path(), "bad_input_base.toml", 5);
    let mut l = lines(&run, "odometer.csv");
    l.insert(100, l[99].clone());
    write(&run, "odometer.csv", &l);
    let out = dir.path().join("out");
    let r = run_to_end(
        run_cmd(&run, &out, "processes", &["--quiet"]),
        dir.path(),
        "run",
        LIMIT,
    );
    assert!(r.status.success(), "{}", r.stderr);
    assert_eq!(r.stderr.trim(), "", "--quiet: only errors on stderr");
    assert_eq!(counter(&counters(&out), "ingest", "odometer_same_time_rows"), 1);
}

#[test]
fn a_bad_scenario_and_a_bad_result_file_say_so_once() {
    // The error chain is joined into one line: an error that wraps another must not repeat
    // its text (it read "error: s.toml:3: …: s.toml:3: …").
    let dir = tempfile::tempdir().unwrap();
    let scenario = dir.path().join("s.toml");
    std::fs::write(&scenario, "base = \"pipeline-short\"\n[rates]\nimu_hz = -400.0\n").unwrap();
    // Exit 1 and stderr of `pignav ARGS`.
    let fails = |args: &[&std::ffi::OsStr]| {
        let out = std::process::Command::new(PIGNAV).args(args).output().unwrap();
        assert_eq!(out.status.code(), Some(1));
        String::from_utf8_lossy(&out.stderr).into_owned()
    };
    let run = dir.path().join("run");
    assert_eq!(
        fails(&[
            "simulate".as_ref(),
            "--scenario".as_ref(),
            scenario.as_ref(),
            "--out".as_ref(),
            run.as_ref()
        ]),
        format!(
            "error: {}:3: field 'rates.imu_hz': -400 is outside [1, 10000]\n",
            scenario.display()
        )
    );
    // A result folder whose trajectory.csv has a foreign header, scored against a truth.
    let out_dir = dir.path().join("out");
    std::fs::create_dir_all(&out_dir).unwrap();
    std::fs::write(
        out_dir.join("truth.csv"),
        "t,lat,lon,h,vn,ve,vd,roll,pitch,heading\n0,45,-75,80,0,0,0,0,0,90\n1,45,-75,80,0,0,0,0,0,90\n",
    )
    .unwrap();
    std::fs::write(out_dir.join("trajectory.csv"), "t,x\n1,2\n").unwrap();
    assert_eq!(
        fails(&[
            "score".as_ref(),
            "--out".as_ref(),
            out_dir.as_ref(),
            "--truth".as_ref(),
            out_dir.as_ref()
        ]),
        format!(
            "error: {}:1: header is 't,x', expected \
             't,distance,lat,lon,h,vn,ve,vd,roll,pitch,heading,std_n,std_e,std_d': no column 'distance'\n",
            out_dir.join("trajectory.csv").display()
        )
    );
}

#[test]
fn processes_mode_names_the_failing_stage_once_as_threads_mode_does() {
    // The stage process printed "error: stage ingest: stage 'ingest': …".
    let dir = tempfile::tempdir().unwrap();
    let run = simulate(dir.path(), "bad_input_base.toml", 5);
    set_field(&run, "imu.csv", 100, 2, "abc");
    let out = dir.path().join("out");
    let r = run_to_end(run_cmd(&run, &out, "processes", &[]), dir.path(), "run", LIMIT);
    assert_eq!(r.status.code(), Some(1), "{}", r.stderr);
    let first = r.stderr.lines().find(|l| l.starts_with("error:"));
    assert_eq!(
        first,
        Some(
            format!(
                "error: stage 'ingest': {}:100: field 'gy': not a number: 'abc'",
                run.join("imu.csv").display()
            )
            .as_str()
        ),
        "{}",
        r.stderr
    );
    // An error before the stage loop (the ingest reads agm.csv when it starts) says it
    // alike ("error: stage ingest: …" before).
    let mut agm = lines(&run, "agm.csv");
    agm[1] = agm[1].replacen(',', ",x,", 1);
    write(&run, "agm.csv", &agm);
    let r = run_to_end(run_cmd(&run, &out, "processes", &[]), dir.path(), "run", LIMIT);
    assert_eq!(r.status.code(), Some(1), "{}", r.stderr);
    let first = r
        .stderr
        .lines()
        .find(|l| l.starts_with("error:"))
        .unwrap_or_default();
    let want = format!("error: stage 'ingest': {}:2: ", run.join("agm.csv").display());
    assert!(first.starts_with(&want), "{}", r.stderr);
}

#[test]
fn a_reader_that_goes_away_ends_the_report_not_the_program() {
    // `pignav simulate … | head -0`: the summary line meets a closed pipe. println!
    // panicked there (exit 101, "failed printing to stdout: Broken pipe").
    let dir = tempfile::tempdir().unwrap();
    let mut child = std::process::Command::new(PIGNAV)
        .args(["simulate", "--scenario", "corridor", "--out"])
        .arg(dir.path().join("run"))
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    drop(child.stdout.take());
    let out = child.wait_with_output().unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{:?}: {stderr}", out.status);
    assert!(!stderr.contains("panicked"), "{stderr}");
    assert!(dir.path().join("run/imu.csv").is_file());
}
