//! Run folders as other recorders write them: what FORMATS.md allows beyond what our own
//! simulator writes. The dialect (CRLF, comment lines, spaces around fields) must not
//! change a byte of the results; an acquisition clock that counts Unix seconds must move
//! every output time by its offset and nothing else.

mod common;

use common::*;
use pignav_core::runfolder::{read_all, FeatureOut, JunctionRow, JunctionTruth, TrajectoryRow};
use std::path::Path;
use std::time::Duration;

const LIMIT: Duration = Duration::from_secs(25);

/// The sensor and marker files a recorder writes (truth files are the scorer's).
const SENSOR_FILES: [&str; 4] = ["imu.csv", "odometer.csv", "agm.csv", "features.csv"];

/// 2025-12-14T00:00:00Z in Unix seconds: a GPS-disciplined acquisition clock.
const UNIX_OFFSET_S: f64 = 1_765_670_400.0;

/// Columns that hold acquisition-clock time, in any run-folder file.
const TIME_COLUMNS: [&str; 3] = ["t", "t_start", "t_end"];

fn copy_dir(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).unwrap();
    for e in std::fs::read_dir(from).unwrap() {
        let e = e.unwrap();
        std::fs::copy(e.path(), to.join(e.file_name())).unwrap();
    }
}

/// Rewrites `file` of `run` line by line: `f(line_index, line)` returns its new text.
fn rewrite(run: &Path, file: &str, mut f: impl FnMut(usize, &str) -> String) {
    let p = run.join(file);
    let text = std::fs::read_to_string(&p).unwrap();
    let out: String = text.lines().enumerate().map(|(i, l)| f(i, l)).collect();
    std::fs::write(&p, out).unwrap();
}

#[test]
fn a_recorders_own_csv_dialect_gives_the_same_bytes() {
    // CRLF line ends, a comment line before the header and another among the rows, a
    // space after every comma and one before the line end: all of it is the CSV dialect
    // of FORMATS.md, none of it is what our simulator writes.
    let dir = tempfile::tempdir().unwrap();
    let run = simulate(dir.path(), "e2e_scenario.toml", 21);
    let foreign = dir.path().join("foreign_run");
    copy_dir(&run, &foreign);
    for file in SENSOR_FILES {
        rewrite(&foreign, file, |i, line| {
            let spaced = line.split(',').collect::<Vec<_>>().join(", ");
            let comment = match i {
                0 => "# exported by another logger, v3.2\r\n",
                5 => "# operator note: PIG left the launcher trap\r\n",
                _ => "",
            };
            format!("{comment}{spaced} \r\n")
        });
    }
    let ours = dir.path().join("ours");
    let theirs = dir.path().join("theirs");
    run_ok(&run, &ours, "threads", &["--quiet"], LIMIT);
    run_ok(&foreign, &theirs, "threads", &["--quiet"], LIMIT);
    assert_same_results(&ours, &theirs, "foreign CSV dialect vs our simulator's");
}

/// Reverses the columns of a CSV line and appends `extra` (the header gets `extra_names`).
fn reverse_and_extend(i: usize, line: &str, extra_names: &str, extra: &str) -> String {
    let mut fields: Vec<&str> = line.split(',').collect();
    fields.reverse();
    let tail = if i == 0 { extra_names } else { extra };
    format!("{},{tail}\n", fields.join(","))
}

#[test]
fn a_recorders_column_order_and_own_columns_give_the_same_bytes() {
    // Every sensor file with its columns in reverse order and columns of the recorder's
    // own (a temperature, a wheel speed, a surveyor, a finding's depth and comment): the
    // contract's columns are found by name, the others named once and ignored.
    let dir = tempfile::tempdir().unwrap();
    let run = simulate(dir.path(), "e2e_scenario.toml", 22);
    let foreign = dir.path().join("foreign_run");
    copy_dir(&run, &foreign);
    let extras = [
        ("imu.csv", "temp_c", "21.5"),
        ("odometer.csv", "speed_mps", "1.25"),
        ("agm.csv", "surveyor", "JS"),
        ("features.csv", "depth_pct,comment", "12,external"),
    ];
    for (file, names, values) in extras {
        rewrite(&foreign, file, |i, line| {
            reverse_and_extend(i, line, names, values)
        });
    }
    let ours = dir.path().join("ours");
    run_ok(&run, &ours, "threads", &["--quiet"], LIMIT);
    for mode in ["threads", "processes"] {
        let theirs = dir.path().join(format!("theirs_{mode}"));
        let r = run_ok(&foreign, &theirs, mode, &[], LIMIT);
        assert_same_results(
            &ours,
            &theirs,
            &format!("reordered and extra columns vs ours ({mode})"),
        );
        for (file, names, _) in extras {
            let said = r
                .stderr
                .lines()
                .filter(|l| l.contains(&format!("{file}:1: column")) && l.contains("ignored"))
                .collect::<Vec<_>>();
            assert_eq!(
                said.len(),
                1,
                "{file} ({mode}): one warning naming '{names}'; stderr: {}",
                r.stderr
            );
            assert!(said[0].contains(&names.replace(',', "', '")), "{}", said[0]);
        }
    }
}

/// Adds `offset_s` to every time column of a CSV line (`header` names the columns).
fn shift_times(line: &str, header: &[String], offset_s: f64) -> String {
    let fields: Vec<String> = line
        .split(',')
        .zip(header)
        .map(|(v, name)| {
            if TIME_COLUMNS.contains(&name.as_str()) {
                let t: f64 = v.parse().unwrap();
                format!("{}", t + offset_s)
            } else {
                v.to_string()
            }
        })
        .collect();
    fields.join(",") + "\n"
}

/// Moves the whole run folder to a clock that starts at `offset_s`.
fn shift_run_clock(run: &Path, offset_s: f64) {
    for e in std::fs::read_dir(run).unwrap() {
        let name = e.unwrap().file_name().to_string_lossy().into_owned();
        if !name.ends_with(".csv") {
            continue;
        }
        let text = std::fs::read_to_string(run.join(&name)).unwrap();
        let header: Vec<String> = text
            .lines()
            .next()
            .unwrap()
            .split(',')
            .map(str::to_owned)
            .collect();
        rewrite(run, &name, |i, line| {
            if i == 0 {
                format!("{line}\n")
            } else {
                shift_times(line, &header, offset_s)
            }
        });
    }
    let p = run.join("run.toml");
    let mut config: toml::Table = std::fs::read_to_string(&p).unwrap().parse().unwrap();
    if let Some(end) = config.get_mut("end").and_then(toml::Value::as_table_mut) {
        if let Some(t) = end.get("t").and_then(toml::Value::as_float) {
            end.insert("t".into(), toml::Value::Float(t + offset_s));
        }
    }
    std::fs::write(&p, toml::to_string(&config).unwrap()).unwrap();
}

/// Horizontal and vertical distance (m) between two rows, on a local grid.
fn position_gap_m(a: &TrajectoryRow, b: &TrajectoryRow) -> f64 {
    const M_PER_DEG_LAT: f64 = 111_132.0;
    let m_per_deg_lon = M_PER_DEG_LAT * a.lat.to_radians().cos();
    let dn = (a.lat - b.lat) * M_PER_DEG_LAT;
    let de = (a.lon - b.lon) * m_per_deg_lon;
    let dd = a.h - b.h;
    (dn * dn + de * de + dd * dd).sqrt()
}

#[test]
fn unix_time_stamps_move_every_output_time_by_the_offset_and_nothing_else() {
    // A double near 1.77e9 s resolves 0.24 µs, so the sensor times themselves move by up
    // to that much when written; a stage that kept absolute time in f32 or in integer
    // milliseconds, or took differences of large times carelessly, would move far more.
    let dir = tempfile::tempdir().unwrap();
    let run = simulate(dir.path(), "e2e_scenario.toml", 22);
    let unix = dir.path().join("unix_run");
    copy_dir(&run, &unix);
    shift_run_clock(&unix, UNIX_OFFSET_S);
    let ours = dir.path().join("ours");
    let theirs = dir.path().join("theirs");
    run_ok(&run, &ours, "threads", &["--quiet"], LIMIT);
    run_ok(&unix, &theirs, "threads", &["--quiet"], LIMIT);

    // Two ulps of 1.77e9 s, and a tenth of a millimetre of position: far below any
    // error budget, far above what rounding the inputs' times to 0.24 µs does (seen:
    // 0.1 µs and 0.08 mm on pipeline-short).
    const TIME_TOLERANCE_S: f64 = 5e-7;
    const POSITION_TOLERANCE_M: f64 = 1e-3;
    for file in ["trajectory.csv", "smoothed.csv"] {
        let a = read_all::<TrajectoryRow>(&ours.join(file)).unwrap();
        let b = read_all::<TrajectoryRow>(&theirs.join(file)).unwrap();
        assert_eq!(a.len(), b.len(), "{file}: epochs");
        for (x, y) in a.iter().zip(&b) {
            let dt = (y.t - UNIX_OFFSET_S - x.t).abs();
            assert!(
                dt < TIME_TOLERANCE_S,
                "{file} t = {}: moved {dt} s off the offset",
                x.t
            );
            let gap = position_gap_m(x, y);
            assert!(
                gap < POSITION_TOLERANCE_M,
                "{file} t = {}: position {gap} m apart",
                x.t
            );
            assert!(
                (x.distance - y.distance).abs() < POSITION_TOLERANCE_M,
                "{file} t = {}",
                x.t
            );
        }
    }
    let a = read_all::<JunctionRow>(&ours.join("junctions.csv")).unwrap();
    let b = read_all::<JunctionRow>(&theirs.join("junctions.csv")).unwrap();
    assert_eq!(a.len(), b.len(), "junctions");
    assert!(!a.is_empty(), "the scenario has welds to detect");
    for (x, y) in a.iter().zip(&b) {
        assert!((y.t_start - UNIX_OFFSET_S - x.t_start).abs() < TIME_TOLERANCE_S);
        assert!((y.t_end - UNIX_OFFSET_S - x.t_end).abs() < TIME_TOLERANCE_S);
    }
    let a = read_all::<FeatureOut>(&ours.join("features.csv")).unwrap();
    let b = read_all::<FeatureOut>(&theirs.join("features.csv")).unwrap();
    assert_eq!(a.len(), b.len(), "features");
    for (x, y) in a.iter().zip(&b) {
        assert_eq!(x.id, y.id);
        assert!(
            (y.t - UNIX_OFFSET_S - x.t).abs() < TIME_TOLERANCE_S,
            "feature {}",
            x.id
        );
    }
}

/// Keeps the odometer rows at which wheel 1 has rolled `step_m` since the last kept row,
/// as a distance-triggered logger writes them, plus the first and the last row.
fn trigger_odometer_by_distance(run: &Path, step_m: f64) -> usize {
    let p = run.join("odometer.csv");
    let text = std::fs::read_to_string(&p).unwrap();
    let lines: Vec<&str> = text.lines().collect();
    let d1 = |l: &str| l.split(',').nth(1).unwrap().parse::<f64>().unwrap();
    let mut out = vec![lines[0], lines[1]];
    let mut last_m = d1(lines[1]);
    for l in &lines[2..lines.len() - 1] {
        if d1(l) - last_m >= step_m {
            out.push(l);
            last_m = d1(l);
        }
    }
    out.push(lines[lines.len() - 1]);
    std::fs::write(&p, out.join("\n") + "\n").unwrap();
    out.len() - 1
}

#[test]
fn a_distance_triggered_odometer_that_logs_nothing_at_rest_does_not_stall_the_engine() {
    // A logger that writes a row per 5 cm of wheel travel writes none in the launcher
    // (30 s) and none at a stall. The filter used to wait for the row after each epoch;
    // the mechanization waited for the filter's corrections (4 s of feedback delay) and
    // the ingest for the mechanization, so the run never ended. Now an epoch whose next
    // row is more than an epoch away goes on with the last row, in both modes alike.
    let _g = serial();
    let dir = tempfile::tempdir().unwrap();
    let run = simulate(dir.path(), "e2e_scenario.toml", 23);
    let triggered = dir.path().join("triggered_run");
    copy_dir(&run, &triggered);
    let rows = trigger_odometer_by_distance(&triggered, 0.05);
    assert!((500..2000).contains(&rows), "{rows} rows for ~52 m");
    let dense = dir.path().join("dense");
    let threads = dir.path().join("triggered_threads");
    let processes = dir.path().join("triggered_processes");
    run_ok(&run, &dense, "threads", &["--quiet"], LIMIT);
    run_ok(&triggered, &threads, "threads", &["--quiet"], LIMIT);
    run_ok(&triggered, &processes, "processes", &["--quiet"], LIMIT);
    assert_same_results(&threads, &processes, "triggered odometer, processes vs threads");
    // The 30 s in the launcher without a row is logged and counted, a 100 Hz odometer has
    // no gap.
    assert!(counter(&counters(&threads), "ingest", "odometer_gaps") >= 1);
    assert_eq!(counter(&counters(&dense), "ingest", "odometer_gaps"), 0);

    // The rows carry the same distances at their own times, only fewer of them: the
    // smoothed track may move by centimetres, not by the metres of a broken update.
    let a = read_all::<TrajectoryRow>(&dense.join("smoothed.csv")).unwrap();
    let b = read_all::<TrajectoryRow>(&threads.join("smoothed.csv")).unwrap();
    assert_eq!(a.len(), b.len(), "epochs");
    let worst_m = a
        .iter()
        .zip(&b)
        .map(|(x, y)| position_gap_m(x, y))
        .fold(0.0, f64::max);
    eprintln!("smoothed, 5 cm-triggered against 100 Hz odometer: worst gap {worst_m:.3} m");
    assert!(worst_m < 0.1, "worst gap {worst_m} m");
}

/// Deletes the data rows of `file` whose first column (time) `drop` selects.
fn drop_rows(run: &Path, file: &str, drop: impl Fn(f64) -> bool) -> usize {
    let mut dropped = 0;
    let p = run.join(file);
    let text = std::fs::read_to_string(&p).unwrap();
    let kept: String = text
        .lines()
        .enumerate()
        .filter(|(i, l)| {
            let t = l.split(',').next().and_then(|f| f.parse::<f64>().ok());
            let gone = *i > 0 && t.is_some_and(&drop);
            dropped += usize::from(gone);
            !gone
        })
        .map(|(_, l)| format!("{l}\n"))
        .collect();
    std::fs::write(&p, kept).unwrap();
    dropped
}

fn first_time(run: &Path, file: &str) -> f64 {
    let text = std::fs::read_to_string(run.join(file)).unwrap();
    text.lines()
        .nth(1)
        .unwrap()
        .split(',')
        .next()
        .unwrap()
        .parse()
        .unwrap()
}

/// The forward rows of `out` before `t_s`, as text (they must not depend on what follows).
fn forward_rows_before(out: &Path, t_s: f64) -> Vec<String> {
    let text = std::fs::read_to_string(out.join("trajectory.csv")).unwrap();
    text.lines()
        .skip(1)
        .filter(|l| l.split(',').next().unwrap().parse::<f64>().unwrap() < t_s)
        .map(str::to_owned)
        .collect()
}

#[test]
fn a_recorder_that_falls_silent_or_stops_the_imu_early_does_not_stall_the_engine() {
    // Two dropouts of acquisition boxes. (1) Every sensor silent for 0.35 s in motion:
    // epochs with no event at all used to be skipped by the ingest, so the mechanization
    // waited for the filter's corrections of epochs nobody sent and the run never ended.
    // (2) The IMU file ends 15 s before the odometer (5 s of motion and the 10 s in the
    // receiver), and an AGM is logged after both:
    // the AGM used to hang the run the same way, and the smoother refused to publish
    // its last rows behind the epoch closes of the odometer-only tail.
    let _g = serial();
    let dir = tempfile::tempdir().unwrap();
    let run = simulate(dir.path(), "e2e_scenario.toml", 24);
    let t0 = first_time(&run, "imu.csv");
    let full = dir.path().join("full");
    run_ok(&run, &full, "threads", &["--quiet"], LIMIT);

    let silent = dir.path().join("silent_run");
    copy_dir(&run, &silent);
    let (gap_from, gap_to) = (t0 + 50.0, t0 + 50.35);
    let in_gap = |t: f64| (gap_from..gap_to).contains(&t);
    assert!(drop_rows(&silent, "imu.csv", in_gap) > 100);
    assert!(drop_rows(&silent, "odometer.csv", in_gap) > 30);
    for (mode, out) in [("threads", "silent_threads"), ("processes", "silent_processes")] {
        run_ok(&silent, &dir.path().join(out), mode, &["--quiet"], LIMIT);
    }
    let silent_out = dir.path().join("silent_threads");
    assert_same_results(&silent_out, &dir.path().join("silent_processes"), "silent 0.35 s");
    assert_eq!(counter(&counters(&silent_out), "ingest", "imu_gaps"), 1);
    assert_eq!(
        forward_rows_before(&silent_out, gap_from - 1.0),
        forward_rows_before(&full, gap_from - 1.0),
        "the rows before the silence must not change"
    );

    let short = dir.path().join("short_imu_run");
    copy_dir(&run, &short);
    let text = std::fs::read_to_string(run.join("imu.csv")).unwrap();
    let t_last = text
        .lines()
        .last()
        .unwrap()
        .split(',')
        .next()
        .unwrap()
        .parse::<f64>()
        .unwrap();
    let imu_end = t_last - 15.0;
    drop_rows(&short, "imu.csv", |t| t > imu_end);
    let odometer_after = {
        let text = std::fs::read_to_string(short.join("odometer.csv")).unwrap();
        text.lines()
            .skip(1)
            .filter(|l| l.split(',').next().unwrap().parse::<f64>().unwrap() > imu_end)
            .count()
    };
    // A finding logged past the last wheel reading: written, extrapolated from the end.
    let odometer_text = std::fs::read_to_string(short.join("odometer.csv")).unwrap();
    let last_d1: f64 = odometer_text
        .lines()
        .last()
        .unwrap()
        .split(',')
        .nth(1)
        .unwrap()
        .parse()
        .unwrap();
    let mut features =
        std::fs::read_to_string(short.join("features.csv")).unwrap_or("distance,id,kind,clock\n".into());
    features.push_str(&format!("{},PAST_END,dent,12:00\n", last_d1 + 5.0));
    std::fs::write(short.join("features.csv"), features).unwrap();
    let mut agm = std::fs::read_to_string(short.join("agm.csv")).unwrap();
    agm.push_str(&format!("{},LATE,45.0,-75.0,80.0\n", t_last + 100.0));
    std::fs::write(short.join("agm.csv"), agm).unwrap();
    for (mode, out) in [("threads", "short_threads"), ("processes", "short_processes")] {
        run_ok(&short, &dir.path().join(out), mode, &["--quiet"], LIMIT);
    }
    let short_out = dir.path().join("short_threads");
    assert_same_results(&short_out, &dir.path().join("short_processes"), "IMU ends early");
    let c = counters(&short_out);
    // Every odometer row after the IMU's end but the first (the filter interpolates the
    // wheels at the last sample with it), and the late AGM.
    assert_eq!(
        counter(&c, "ingest", "after_imu_end"),
        (odometer_after - 1 + 1) as u64
    );
    // The receiver fix at the last odometer sample lies after the last epoch.
    assert_eq!(counter(&c, "filter", "references_unapplied"), 1);
    let found = read_all::<FeatureOut>(&short_out.join("features.csv")).unwrap();
    let past = found
        .iter()
        .find(|f| f.id == "PAST_END")
        .expect("the finding past the end is written");
    // 5 m past the last reading plus the travel the IMU did not see, in quadrature with
    // the track's own centimetres; the track's last epoch may lie up to one epoch (0.1 s,
    // ~0.15 m) before the IMU's last sample.
    let d1_at_imu_end: f64 = odometer_text
        .lines()
        .skip(1)
        .map(|l| {
            l.split(',')
                .map(|f| f.parse::<f64>().unwrap())
                .collect::<Vec<_>>()
        })
        .take_while(|r| r[0] <= imu_end)
        .last()
        .unwrap()[1];
    let beyond_m = 5.0 + last_d1 - d1_at_imu_end;
    assert!(beyond_m > 5.5, "{beyond_m} m");
    assert!(
        (past.std_h - beyond_m).abs() < 0.2,
        "σ {} m for {beyond_m} m beyond",
        past.std_h
    );
    assert!(counter(&c, "writer", "features_extrapolated") >= 1);
    let smoothed = read_all::<TrajectoryRow>(&short_out.join("smoothed.csv")).unwrap();
    let last = smoothed.last().unwrap();
    assert!(
        (last.t - imu_end).abs() < 0.2,
        "last smoothed epoch {} for an IMU ending at {imu_end}",
        last.t
    );
    assert_eq!(
        forward_rows_before(&short_out, imu_end - 1.0),
        forward_rows_before(&full, imu_end - 1.0),
        "the rows before the IMU's end must not change"
    );
}

#[test]
fn an_imu_with_turn_on_biases_run_toml_cannot_state_is_aligned_in_the_launcher() {
    // A recorder's IMU whose turn-on biases (100 °/h, 2000 µg) dwarf run.toml's bias
    // instability (3 °/h, 50 µg): the launcher's zero-rate updates used to see the gyro
    // bias as a 33 σ innovation and refuse it (30 of them here). The alignment now starts
    // the gyro bias at what the launcher shows, in processes as in threads.
    let _g = serial();
    let dir = tempfile::tempdir().unwrap();
    let run = simulate(dir.path(), "e2e_turn_on.toml", 25);
    let threads = dir.path().join("threads");
    let processes = dir.path().join("processes");
    run_ok(&run, &threads, "threads", &["--quiet"], LIMIT);
    run_ok(&run, &processes, "processes", &["--quiet"], LIMIT);
    assert_same_results(&threads, &processes, "turn-on biases, processes vs threads");
    let c = counters(&threads);
    assert_eq!(counter(&c, "filter", "zaru_updates_rejected"), 0);
    assert_eq!(counter(&c, "filter", "nhc_updates_rejected"), 0);
}

#[test]
fn an_imu_dropout_over_a_factory_bend_is_found_at_the_next_agm() {
    // A recorder loses the IMU rows over a 90° factory bend (0.85 s at 1.4 m/s): the coast
    // goes on straight, so the PIG is 90° off heading afterwards. The AGM 2 m past the
    // gap cannot tell; the next, 98 m on, lies where a 90° turn at the gap puts it, and
    // the filter takes it as that turn instead of refusing it and every AGM after.
    let dir = tempfile::tempdir().unwrap();
    let run = simulate(dir.path(), "e2e_hidden_bend.toml", 3);
    let bends: Vec<JunctionTruth> = read_all(&run.join("junctions_truth.csv")).unwrap();
    let bend = bends
        .iter()
        .find(|b| b.heading_change.abs() >= 60.0)
        .expect("the scenario has a 90° bend");
    let dropped = drop_rows(&run, "imu.csv", |t| {
        (bend.t_start - 0.06..bend.t_end + 0.05).contains(&t)
    });
    assert!(dropped > 300, "{dropped} IMU rows dropped");
    let out = dir.path().join("out");
    run_ok(&run, &out, "processes", &["--quiet"], LIMIT);
    assert_eq!(
        counter(&counters(&out), "filter", "position_updates_reanchored"),
        1
    );
    let horizontal = |sol: &str, stat: &str| scored_horizontal(&out, &run, sol, stat);
    // In real time the stretch up to that AGM is 90° off (the turned 98 m: up to 140 m);
    // smoothed it is turned back, within metres (2.1 m rms when written; unrecovered,
    // everything after the bend was off by the 90°).
    assert!(
        horizontal("trajectory", "max") > 50.0,
        "{}",
        horizontal("trajectory", "max")
    );
    assert!(
        horizontal("smoothed", "rms") < 5.0,
        "{}",
        horizontal("smoothed", "rms")
    );
}

#[test]
fn a_run_toml_that_overstates_the_launcher_time_is_cut_where_the_wheels_turn() {
    // The recorder says 45 s in the launcher; the PIG left after 30. Levelling over the
    // moving PIG and zero-velocity updates at 1 m/s made the filter diverge 30 s later
    // (a 2.4 km/s velocity correction). The odometer shows the launch: the static period
    // ends at the last reading at rest before the wheels turned 0.02 m.
    let _g = serial();
    let dir = tempfile::tempdir().unwrap();
    let run = simulate(dir.path(), "e2e_scenario.toml", 7);
    let overstated = dir.path().join("overstated");
    copy_dir(&run, &overstated);
    let toml = std::fs::read_to_string(overstated.join("run.toml")).unwrap();
    assert!(toml.contains("static_s = 30.0"), "{toml}");
    std::fs::write(
        overstated.join("run.toml"),
        toml.replacen("static_s = 30.0", "static_s = 45.0", 1),
    )
    .unwrap();
    let honest_out = dir.path().join("honest");
    run_ok(&run, &honest_out, "threads", &["--quiet"], LIMIT);
    let threads = dir.path().join("threads");
    let processes = dir.path().join("processes");
    let r = run_ok(&overstated, &threads, "threads", &[], LIMIT);
    run_ok(&overstated, &processes, "processes", &["--quiet"], LIMIT);
    // Every stage process cuts the period alike.
    assert_same_results(&threads, &processes, "overstated launcher, processes vs threads");
    assert!(
        r.stderr
            .contains("within run.toml's [start] static_s = 45 s: the launcher period is cut to 31."),
        "{}",
        r.stderr
    );
    assert_eq!(counter(&counters(&threads), "filter", "launcher_period_cut"), 1);
    let meta = run_metadata(&threads.join("run.mcap"));
    assert!(meta["launcher_period_cut"].contains("cut to 31."), "{meta:?}");
    assert_eq!(
        counter(&counters(&honest_out), "filter", "launcher_period_cut"),
        0
    );
    // What the wheels cannot show (the creep below 0.02 m, held at zero velocity) costs
    // centimetres, not the run.
    let honest = scored_horizontal(&honest_out, &run, "smoothed", "max");
    let cut = scored_horizontal(&threads, &run, "smoothed", "max");
    assert!(
        cut <= honest + 0.05,
        "smoothed max {cut} m against {honest} m with the true static_s"
    );
}

#[test]
fn a_launcher_heading_off_by_ten_sigma_is_put_right_back_to_the_launcher() {
    // The survey's launcher heading is 5° off against run.toml's heading_std of 0.5°. The
    // first AGM, 20 m on, lies 1.7 m across the track: the gate refuses it until P is
    // scaled up to explain it. Booked as noise of that epoch, the smoother left the
    // stretch before it 1.7 m off; scaled as the whole run's covariance, the smoother
    // turns the stretch back.
    let dir = tempfile::tempdir().unwrap();
    let run = simulate(dir.path(), "e2e_scenario.toml", 7);
    let text = std::fs::read_to_string(run.join("run.toml")).unwrap();
    let line = text
        .lines()
        .find(|l| l.starts_with("heading = "))
        .expect("a heading line")
        .to_string();
    let heading: f64 = line["heading = ".len()..].parse().unwrap();
    std::fs::write(
        run.join("run.toml"),
        text.replacen(&line, &format!("heading = {}", heading + 5.0), 1),
    )
    .unwrap();
    let out = dir.path().join("out");
    run_ok(&run, &out, "threads", &["--quiet"], LIMIT);
    assert_eq!(counter(&counters(&out), "filter", "position_updates_inflated"), 1);
    // 5° over the 20 m to the first AGM, in real time.
    assert!(scored_horizontal(&out, &run, "trajectory", "max") > 1.2);
    // Smoothed: 0.14 m when written (1.65 m before), against 0.04 m with the true heading.
    let smoothed = scored_horizontal(&out, &run, "smoothed", "max");
    assert!(smoothed < 0.3, "smoothed max {smoothed} m");
}

#[test]
fn a_field_bend_too_slow_for_the_detector_is_not_held_straight() {
    // At 0.2–0.4 m/s the 1.5° field bend turns under the detector's floor: held straight,
    // the holds turned it into gyro bias and the smoothed track went 0.53 m off (0.024 m
    // with no holds at all). The filter's bend guard sees the gyros turn the held axis past
    // their noise, puts the attitude and bias back, and holds again once the pipe is
    // straight. Its bound: the guard lets a held axis turn by its threshold (0.41° with
    // run.toml's gyro and the hold's wobble) before it acts, over the ≤ 10 m the PIG
    // covers before it does: 7 mrad × 10 m = 0.07 m.
    let dir = tempfile::tempdir().unwrap();
    let run = simulate(dir.path(), "e2e_slow_field_bend.toml", 4);
    let bends: Vec<JunctionTruth> = read_all(&run.join("junctions_truth.csv")).unwrap();
    let bend = bends
        .iter()
        .find(|b| b.kind == "bend")
        .expect("the scenario has its field bend");
    let rate = bend.heading_change.to_radians().abs() / (bend.t_end - bend.t_start);
    assert!(
        rate < 1e-3,
        "the bend turns at {rate} rad/s, under the detector's floor"
    );
    let guarded = dir.path().join("guarded");
    let unguarded = dir.path().join("unguarded");
    let config = dir.path().join("unguarded.toml");
    std::fs::write(&config, "[filter]\nbend_guard = false\n").unwrap();
    let processes = dir.path().join("processes");
    run_ok(&run, &guarded, "threads", &["--quiet"], LIMIT);
    run_ok(&run, &processes, "processes", &["--quiet"], LIMIT);
    assert_same_results(&guarded, &processes, "bend guard, processes vs threads");
    let no_guard = ["--quiet", "--config", config.to_str().unwrap()];
    run_ok(&run, &unguarded, "threads", &no_guard, LIMIT);
    let detected: Vec<JunctionRow> = read_all(&guarded.join("junctions.csv")).unwrap();
    assert!(
        detected
            .iter()
            .all(|j| j.t_end < bend.t_start || j.t_start > bend.t_end),
        "the detector found a junction in the bend: the run does not test the guard"
    );
    let c = counters(&guarded);
    assert!(counter(&c, "filter", "hold_segments_bent") >= 1);
    assert_eq!(counter(&counters(&unguarded), "filter", "hold_segments_bent"), 0);
    let held = scored_horizontal(&unguarded, &run, "smoothed", "max");
    let guard = scored_horizontal(&guarded, &run, "smoothed", "max");
    assert!(
        held > 0.3,
        "unguarded smoothed max {held} m: the holds hold the bend"
    );
    assert!(guard < 0.1, "guarded smoothed max {guard} m");
}

/// The rows of a CSV file after its header, as numbers (every field of our simulator's
/// sensor and truth files is one).
fn numeric_rows(run: &Path, file: &str) -> Vec<Vec<f64>> {
    let text = std::fs::read_to_string(run.join(file)).unwrap();
    text.lines()
        .skip(1)
        .map(|l| l.split(',').map(|f| f.parse().unwrap()).collect())
        .collect()
}

#[test]
fn an_imu_that_ends_with_the_wheels_gives_the_receiver_fix_its_epoch() {
    // A recorder that stops every sensor at one instant: the receiver fix (run.toml [end]
    // without t: "the last odometer sample") then falls after the last 10 Hz epoch, and
    // was dropped with the samples after it. The end of the inputs now closes an epoch
    // on the last sample.
    let dir = tempfile::tempdir().unwrap();
    let run = simulate(dir.path(), "e2e_scenario.toml", 21);
    let toml = std::fs::read_to_string(run.join("run.toml")).unwrap();
    let arrival = toml.lines().find(|l| l.starts_with("t = ")).expect("[end] t");
    std::fs::write(
        run.join("run.toml"),
        toml.replacen(&format!("{arrival}\n"), "", 1),
    )
    .unwrap();
    let full = dir.path().join("full");
    run_ok(&run, &full, "threads", &["--quiet"], LIMIT);
    let t_first = first_time(&run, "imu.csv");
    let odometer = numeric_rows(&run, "odometer.csv");
    let t_last = odometer.last().unwrap()[0];
    // The last odometer row in the receiver that lies half an epoch off the epoch grid.
    let t_cut = odometer
        .iter()
        .rev()
        .map(|r| r[0])
        .find(|t| ((t - t_first) / 0.1).fract() > 0.4 && ((t - t_first) / 0.1).fract() < 0.6)
        .unwrap();
    assert!(t_last - t_cut < 1.0, "cut at {t_cut}, the run ends at {t_last}");
    drop_rows(&run, "odometer.csv", |t| t > t_cut);
    drop_rows(&run, "imu.csv", |t| t > t_cut);
    let threads = dir.path().join("threads");
    let processes = dir.path().join("processes");
    run_ok(&run, &threads, "threads", &["--quiet"], LIMIT);
    run_ok(&run, &processes, "processes", &["--quiet"], LIMIT);
    assert_same_results(&threads, &processes, "inputs ending together");
    assert_eq!(counter(&counters(&threads), "filter", "references_unapplied"), 0);
    let t_imu_end = numeric_rows(&run, "imu.csv").last().unwrap()[0];
    assert!(t_cut - t_imu_end < 0.003, "the IMU ends at {t_imu_end}");
    let forward = read_all::<TrajectoryRow>(&threads.join("trajectory.csv")).unwrap();
    let last = forward.last().unwrap();
    assert_eq!(last.t, t_imu_end, "the last epoch is the last IMU sample");
    // The fix (σ 0.05 m, end_position_std_m) is in the last epoch's covariance.
    assert!(
        last.std_n < 0.05 && last.std_e < 0.05,
        "σ {} / {} m",
        last.std_n,
        last.std_e
    );
    assert_eq!(
        forward_rows_before(&threads, t_cut - 1.0),
        forward_rows_before(&full, t_cut - 1.0),
        "the rows before the end must not change"
    );
}

#[test]
fn a_tool_that_rolls_while_its_wheels_stand_still_keeps_its_roll() {
    // A recorder's tool turns about its axis at 0.3 °/s once stopped in the receiver,
    // the wheels still (a simulator with roll as a function of time writes this). The
    // zero-rate update there is the wrong model: the gate refuses it, and the lock-out
    // recovery used to force it through by teaching the gyro bias the turn, so the roll
    // stopped turning with the tool (7° off after 25 s of a foreign simulator's receiver).
    let dir = tempfile::tempdir().unwrap();
    let run = simulate(dir.path(), "e2e_scenario.toml", 21);
    // run.toml [end] t: the arrival in the receiver, 10 s before the end.
    let toml = std::fs::read_to_string(run.join("run.toml")).unwrap();
    let arrival = toml.lines().find(|l| l.starts_with("t = ")).expect("[end] t");
    let t_roll = arrival["t = ".len()..].parse::<f64>().unwrap() + 1.0;
    // An encoder that stands still reads the same count (our simulator adds its noise
    // to every row): the receiver is then a standstill for the filter.
    let mut parked: Option<String> = None;
    rewrite(&run, "odometer.csv", |i, line| {
        let t = line.split(',').next().unwrap().parse::<f64>();
        match (i, t) {
            (0, _) | (_, Err(_)) => format!("{line}\n"),
            (_, Ok(t)) if t < t_roll - 1.0 => format!("{line}\n"),
            (_, Ok(t)) => {
                let counts = line.split_once(',').unwrap().1.to_string();
                let counts = parked.get_or_insert(counts).clone();
                format!("{t},{counts}\n")
            }
        }
    });
    let rate = 0.3f64.to_radians();
    let text = std::fs::read_to_string(run.join("imu.csv")).unwrap();
    let mut lines = text.lines();
    let header = lines.next().unwrap();
    assert!(
        header.starts_with("t,dthx"),
        "{header}: the test writes increments"
    );
    let mut out = format!("{header}\n");
    let mut t_prev = f64::NAN;
    for l in lines {
        let r: Vec<f64> = l.split(',').map(|f| f.parse().unwrap()).collect();
        let (t, dt) = (r[0], r[0] - t_prev);
        t_prev = t;
        if t <= t_roll {
            out.push_str(&format!("{l}\n"));
            continue;
        }
        // Resolved in the body turned by φ about x: u' = R_x(φ)ᵀ u.
        let phi = rate * (t - t_roll);
        let (s, c) = phi.sin_cos();
        let turn = |y: f64, z: f64| (c * y + s * z, -s * y + c * z);
        let (gy, gz) = turn(r[2], r[3]);
        let (ay, az) = turn(r[5], r[6]);
        out.push_str(&format!(
            "{t},{:e},{gy:e},{gz:e},{:e},{ay:e},{az:e}\n",
            r[1] + rate * dt,
            r[4]
        ));
    }
    std::fs::write(run.join("imu.csv"), out).unwrap();
    let threads = dir.path().join("threads");
    let finished = run_ok(&run, &threads, "threads", &[], LIMIT);
    let truth = numeric_rows(&run, "truth.csv");
    let truth_end = truth.last().unwrap();
    let turned_deg = (rate * (truth_end[0] - t_roll)).to_degrees();
    assert!(turned_deg > 2.0, "the tool turns {turned_deg}° in the receiver");
    for sol in ["trajectory.csv", "smoothed.csv"] {
        let rows = read_all::<TrajectoryRow>(&threads.join(sol)).unwrap();
        let at_end = rows.iter().rev().find(|r| r.t <= truth_end[0]).unwrap();
        let err = (at_end.roll - truth_end[7] - turned_deg + 180.0).rem_euclid(360.0) - 180.0;
        // The gyros' own error over 9 s (ARW, bias) is millidegrees; the test allows 0.2°.
        assert!(err.abs() < 0.2, "{sol}: roll {err:+.3}° off at the end");
    }
    let c = counters(&threads);
    assert_eq!(counter(&c, "filter", "lockout_recoveries"), 0);
    // A standstill at every epoch from one after the arrival until the look-ahead
    // (0.3 s) runs past the last odometer row: 0.1 s epochs, ± one at either end.
    let t_last = numeric_rows(&run, "odometer.csv").last().unwrap()[0];
    let expected = (t_last - 0.3 - (t_roll - 1.0)) / 0.1;
    let stall = counter(&c, "filter", "stall_epochs") as f64;
    println!("{stall} stall epochs, {expected:.1} expected");
    assert!(
        (stall - expected).abs() <= 2.0,
        "{stall} stall epochs, {expected:.1} expected"
    );
    // A PIG parked in the receiver is no bad input: counted, not warned about.
    assert!(!finished.stderr.contains("stall_epochs"), "{}", finished.stderr);
}

#[test]
fn a_two_wheel_tool_with_a_dead_wheel_keeps_its_junction_distances() {
    // Of two wheels the median is the mean: a wheel that stops turning (jammed, lifted,
    // a dead encoder) halved the detector's distance, so every junction's log distance
    // and every joint length after it. The detector now leaves a stalled wheel out.
    let dir = tempfile::tempdir().unwrap();
    let run = simulate(dir.path(), "e2e_scenario.toml", 21);
    let two_wheels = |run: &Path, dead: bool| {
        let mut first_d2: Option<String> = None;
        rewrite(run, "odometer.csv", |i, line| {
            let f: Vec<&str> = line.split(',').collect();
            let d2 = if dead && i > 0 {
                first_d2.get_or_insert_with(|| f[2].to_string()).clone()
            } else {
                f[2].to_string()
            };
            format!("{},{},{d2}\n", f[0], f[1])
        });
    };
    let dead = dir.path().join("dead_run");
    copy_dir(&run, &dead);
    two_wheels(&run, false);
    two_wheels(&dead, true);
    let (good_out, dead_out) = (dir.path().join("good"), dir.path().join("dead"));
    run_ok(&run, &good_out, "threads", &["--quiet"], LIMIT);
    run_ok(&dead, &dead_out, "processes", &["--quiet"], LIMIT);
    let good: Vec<JunctionRow> = read_all(&good_out.join("junctions.csv")).unwrap();
    let found: Vec<JunctionRow> = read_all(&dead_out.join("junctions.csv")).unwrap();
    assert!(good.len() >= 3, "{} junctions", good.len());
    assert_eq!(good.len(), found.len());
    for (g, d) in good.iter().zip(&found) {
        // Up to one judging window (0.5 m) is lost once; the wheels' own scales differ
        // by ~0.5 %: 0.5 m + 0.01 × 52 m.
        assert!(
            (g.distance_start - d.distance_start).abs() < 1.0,
            "junction at {} m, {} m with the dead wheel",
            g.distance_start,
            d.distance_start
        );
    }
    assert_eq!(
        counter(&counters(&dead_out), "detector", "odometer_wheels_stalled"),
        1
    );
    assert_eq!(
        counter(&counters(&good_out), "detector", "odometer_wheels_stalled"),
        0
    );
}
