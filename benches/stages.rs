//! Per-stage cost of the pignav algorithms, one criterion group per stage, on realistic
//! inputs from pignav-sim: a `pipeline-short` scenario at 1 kHz (10 s in the launcher,
//! then 50 s of motion). IMU increments come from the in-memory `Trajectory` with the
//! scenario's IMU error model; run.toml, odometer, AGMs and `imu.csv` come from the same
//! scenario simulated into a temporary run folder; epoch records for the smoother and
//! rows for the writer from the offline forward filter over that folder.
//!
//! Every figure is per element (IMU sample, epoch, row, message): criterion reports
//! time per iteration and, with `Throughput::Elements(1)`, elements/s.
//! State that a call mutates irreversibly (EKF updates) is cloned outside the timed
//! region (`iter_batched`); streams (mechanization, detector, smoother, reader) are
//! timed over a window that starts from a prepared state (`iter_custom`).
//!
//!     cargo bench --bench stages                 # all groups, ~1–2 min
//!     cargo bench --bench stages -- filter       # one group

use criterion::{black_box, criterion_group, criterion_main, BatchSize, Criterion, Throughput};
use pignav_core::imu::ImuIncrement;
use pignav_core::runfolder::{names, ImuReader, OdometerRecord, RunFolder, TrajectoryRow};
use pignav_detector::{DetectorConfig, JunctionDetector};
use pignav_filter::{run_offline, Ekf, EpochRecord, FilterConfig, Phase, Standstill};
use pignav_mechanization::{NavState, Strapdown, StrapdownConfig};
use pignav_sim::{ImuErrorModel, Scenario, Trajectory};
use pignav_smoother::{Smoother, SmootherConfig, SmootherMode};
use pignav_writer::{McapRecorder, ResultWriter, Track};
use std::sync::OnceLock;
use std::time::{Duration, Instant};

const SEED: u64 = 1;
const IMU_HZ: f64 = 1000.0;
/// Launcher rest (s); motion starts after it.
const STATIC_S: f64 = 10.0;
/// Time of the EKF snapshot (s): well into the motion, past the first AGM-free stretch.
const SNAPSHOT_T_S: f64 = 30.0;

const SCENARIO: &str = r#"
base = "pipeline-short"
[start]
static_s = 10.0
end_static_s = 2.0
[rates]
imu_hz = 1000.0
[motion]
duration_s = 50.0
"#;

/// Everything the benches share, built once.
struct Inputs {
    _dir: tempfile::TempDir,
    run: RunFolder,
    /// (t, increment with errors) from the in-memory trajectory.
    increments: Vec<ImuIncrement>,
    /// Mechanization state before sample `MECH_AT` and the samples that follow.
    sd_at: Strapdown,
    /// (nominal state, compensated increment) per sample, as the filter sees them.
    nav_inc: Vec<(NavState, ImuIncrement)>,
    /// EKF at an epoch in motion, before its updates.
    ekf_epoch: Ekf,
    /// Nav state and wheel distances at that epoch.
    nav_epoch: NavState,
    /// The odometer sample (t_s, distances) the snapshot epoch updates with.
    wheels_epoch: (f64, Vec<f64>),
    /// EKF right after that epoch closed, and the index into `nav_inc` of the next sample.
    ekf_after: Ekf,
    next_sample: usize,
    /// Forward epoch records and rows of the offline filter over the run folder.
    records: Vec<EpochRecord>,
    rows: Vec<TrajectoryRow>,
}

const MECH_AT: usize = 20_000;

fn inputs() -> &'static Inputs {
    static CELL: OnceLock<Inputs> = OnceLock::new();
    CELL.get_or_init(build_inputs)
}

fn nav_from_truth(t: &pignav_sim::TrueState) -> NavState {
    NavState {
        t_s: t.t_s,
        lat_rad: t.lat_rad,
        lon_rad: t.lon_rad,
        h_m: t.h_m,
        v_ned_mps: t.v_ned,
        c_bn: t.c_bn,
    }
}

fn build_inputs() -> Inputs {
    let started = Instant::now();
    let sc = Scenario::from_toml_str(SCENARIO, "benches/stages.rs").expect("bench scenario");
    assert_eq!(sc.rates.imu_hz, IMU_HZ);
    let dir = tempfile::tempdir().expect("tempdir");
    let run_dir = dir.path().join("run");
    pignav_sim::simulate(&sc, SEED, &run_dir).expect("simulate");
    let run = RunFolder::open(&run_dir).expect("run folder");
    let traj = Trajectory::new(&sc);
    let increments: Vec<ImuIncrement> = traj
        .increments_with_errors(ImuErrorModel::new(&sc.imu, SEED))
        .collect();
    let odometer: Vec<OdometerRecord> = run
        .odometer()
        .expect("odometer")
        .map(|r| r.expect("row"))
        .collect();
    let nav0 = nav_from_truth(&traj.state_at(0.0));

    // Mechanization + EKF as the offline filter drives them, on the in-memory increments.
    let mut sd = Strapdown::new(nav0, StrapdownConfig::default());
    let mut ekf = Ekf::new(FilterConfig::default(), &run.config, &nav0).expect("ekf");
    let mut nav_inc = Vec::with_capacity(increments.len());
    let mut sd_at = None;
    let mut snap: Option<(Ekf, NavState, (f64, Vec<f64>))> = None;
    let mut after: Option<(Ekf, usize)> = None;
    let mut odo_i = 0usize;
    for (k, inc) in increments.iter().enumerate() {
        if k == MECH_AT {
            sd_at = Some(sd.clone());
        }
        sd.step(inc);
        let comp = sd.last_compensated().copied().unwrap_or(*inc);
        nav_inc.push((*sd.state(), comp));
        if !ekf.predict(sd.state(), &comp) {
            continue;
        }
        let nav = *sd.state();
        while odo_i + 1 < odometer.len() && odometer[odo_i + 1].t <= nav.t_s + 1e-9 {
            odo_i += 1;
        }
        let d = odometer[odo_i].distances().to_vec();
        let d_t_s = odometer[odo_i].t;
        let take_snapshot = snap.is_none() && nav.t_s >= SNAPSHOT_T_S;
        if take_snapshot {
            snap = Some((ekf.clone(), nav, (d_t_s, d.clone())));
        }
        if nav.t_s <= STATIC_S {
            ekf.update_static(&nav, Standstill::Launcher);
        } else {
            ekf.update_nhc(&nav);
            ekf.update_odometer(&nav, d_t_s, &d);
            ekf.update_junction_hold(&nav, Phase::Straight { segment: 1 });
        }
        let c = ekf.feedback();
        sd.apply_correction(&c);
        ekf.close_epoch(sd.state());
        if take_snapshot {
            after = Some((ekf.clone(), k + 1));
        }
    }
    let (ekf_epoch, nav_epoch, wheels_epoch) = snap.expect("snapshot epoch inside the run");
    let (ekf_after, next_sample) = after.expect("epoch after the snapshot");
    assert!(
        ekf_epoch.hold().is_some(),
        "the junction hold must be active at the snapshot"
    );

    let offline = run_offline(&run, &FilterConfig::default(), None).expect("offline filter");
    eprintln!(
        "bench inputs: {} IMU samples, {} epochs, {} odometer rows in {:.1} s",
        increments.len(),
        offline.records.len(),
        odometer.len(),
        started.elapsed().as_secs_f64()
    );
    Inputs {
        _dir: dir,
        run,
        sd_at: sd_at.expect("run longer than MECH_AT samples"),
        increments,
        nav_inc,
        ekf_epoch,
        nav_epoch,
        wheels_epoch,
        ekf_after,
        next_sample,
        records: offline.records,
        rows: offline.rows,
    }
}

/// Times `iters` calls of `step` over `items`, restarting from `make()` (untimed) each
/// time the window is used up.
fn stream<S, T>(iters: u64, make: &dyn Fn() -> S, items: &[T], step: &mut dyn FnMut(&mut S, &T)) -> Duration {
    let mut total = Duration::ZERO;
    let mut done = 0u64;
    while done < iters {
        let mut s = make();
        let n = (items.len() as u64).min(iters - done) as usize;
        let t = Instant::now();
        for it in &items[..n] {
            step(&mut s, it);
        }
        total += t.elapsed();
        done += n as u64;
        black_box(&s);
    }
    total
}

fn mechanization(c: &mut Criterion) {
    let inp = inputs();
    let mut g = c.benchmark_group("mechanization");
    g.throughput(Throughput::Elements(1));
    let window = &inp.increments[MECH_AT..MECH_AT + 10_000];
    g.bench_function("strapdown_step_per_sample", |b| {
        b.iter_custom(|iters| {
            stream(iters, &|| inp.sd_at.clone(), window, &mut |sd, inc| {
                black_box(sd.step(inc));
            })
        })
    });
    g.finish();
}

fn filter(c: &mut Criterion) {
    let inp = inputs();
    let mut g = c.benchmark_group("filter");
    g.throughput(Throughput::Elements(1));
    let epoch = &inp.nav_inc[inp.next_sample..inp.next_sample + 100];
    g.bench_function("predict_per_sample", |b| {
        b.iter_custom(|iters| {
            stream(iters, &|| inp.ekf_after.clone(), epoch, &mut |ekf, (nav, inc)| {
                black_box(ekf.predict(nav, inc));
            })
        })
    });
    let nav = inp.nav_epoch;
    let batched = |b: &mut criterion::Bencher, f: &dyn Fn(&mut Ekf)| {
        b.iter_batched(
            || inp.ekf_epoch.clone(),
            |mut ekf| {
                f(&mut ekf);
                ekf
            },
            BatchSize::SmallInput,
        )
    };
    g.bench_function("update_nhc", |b| {
        batched(b, &|e| {
            black_box(e.update_nhc(&nav));
        })
    });
    g.bench_function("update_odometer", |b| {
        batched(b, &|e| {
            black_box(e.update_odometer(&nav, inp.wheels_epoch.0, &inp.wheels_epoch.1));
        })
    });
    g.bench_function("update_position", |b| {
        batched(b, &|e| {
            black_box(e.update_position(&nav, nav.lat_rad, nav.lon_rad, nav.h_m, nav.t_s - 0.05, 0.1));
        })
    });
    g.bench_function("update_junction_hold", |b| {
        batched(b, &|e| {
            black_box(e.update_junction_hold(&nav, Phase::Straight { segment: 1 }));
        })
    });
    g.bench_function("feedback_and_close_epoch", |b| {
        batched(b, &|e| {
            black_box(e.feedback());
            black_box(e.close_epoch(&nav));
        })
    });
    g.finish();
}

fn detector(c: &mut Criterion) {
    let inp = inputs();
    let mut g = c.benchmark_group("detector");
    g.throughput(Throughput::Elements(1));
    let warm = 15_000;
    let make = || {
        let mut d = JunctionDetector::new(DetectorConfig::default(), IMU_HZ).expect("detector");
        for inc in &inp.increments[..warm] {
            d.push_imu(inc).expect("push_imu");
        }
        d
    };
    let start = make();
    let window = &inp.increments[warm..warm + 10_000];
    g.bench_function("push_imu_per_sample", |b| {
        b.iter_custom(|iters| {
            stream(iters, &|| start.clone(), window, &mut |d, inc| {
                d.push_imu(inc).expect("push_imu");
                if d.classified_up_to_s().is_some() {
                    black_box(d.drain_events());
                }
            })
        })
    });
    g.finish();
}

fn smoother(c: &mut Criterion) {
    let inp = inputs();
    let mut g = c.benchmark_group("smoother");
    g.throughput(Throughput::Elements(1));
    let cfg = SmootherConfig {
        mode: SmootherMode::FixedLag,
        ..SmootherConfig::default()
    };
    // Fill the lag window first, so every timed push publishes one epoch.
    let warm = ((cfg.lag_s / 0.1) as usize + 10).min(inp.records.len() / 2);
    let window = &inp.records[warm..];
    let make = || {
        let mut s = Smoother::new(cfg.clone()).expect("smoother");
        for r in &inp.records[..warm] {
            s.push(r.clone(), &mut |row| {
                black_box(row);
            })
            .expect("push");
        }
        s
    };
    g.bench_function(format!("fixed_lag_{}s_push_per_epoch", cfg.lag_s), |b| {
        b.iter_custom(|iters| {
            // The record clone is part of the cost: the stage decodes a fresh one per epoch.
            stream(iters, &make, window, &mut |s, r| {
                s.push(r.clone(), &mut |row| {
                    black_box(row);
                })
                .expect("push");
            })
        })
    });
    g.finish();
}

fn ingest(c: &mut Criterion) {
    let inp = inputs();
    let mut g = c.benchmark_group("runfolder");
    g.throughput(Throughput::Elements(1));
    let path = inp.run.path(names::IMU);
    g.bench_function("imu_reader_per_row", |b| {
        b.iter_custom(|iters| {
            let mut total = Duration::ZERO;
            let mut done = 0u64;
            while done < iters {
                let t = Instant::now();
                let mut r = ImuReader::open(&path).expect("imu.csv");
                for rec in r.by_ref().take((iters - done) as usize) {
                    black_box(rec.expect("row"));
                    done += 1;
                }
                total += t.elapsed();
            }
            total
        })
    });
    g.finish();
}

fn writer(c: &mut Criterion) {
    let inp = inputs();
    let mut g = c.benchmark_group("writer");
    g.throughput(Throughput::Elements(1));
    let dir = tempfile::tempdir().expect("tempdir");
    let rows = &inp.rows;
    g.bench_function("mcap_record_track_per_message", |b| {
        b.iter_custom(|iters| {
            let path = dir.path().join("bench.mcap");
            let mut m = McapRecorder::create(&path).expect("mcap");
            let t = Instant::now();
            for k in 0..iters as usize {
                m.record_track(Track::Forward, &rows[k % rows.len()])
                    .expect("record");
            }
            let d = t.elapsed();
            black_box(m.finish().expect("finish"));
            d
        })
    });
    g.bench_function("result_writer_on_forward_per_row", |b| {
        b.iter_custom(|iters| {
            let out = dir.path().join("out");
            let mut w = ResultWriter::create(&out, false).expect("result writer");
            let t = Instant::now();
            for k in 0..iters as usize {
                w.on_forward(&rows[k % rows.len()]).expect("row");
            }
            let d = t.elapsed();
            black_box(w.finish().expect("finish"));
            d
        })
    });
    g.finish();
}

/// Evidence for the optimisations proposed in BENCHMARKS.md, on the same inputs:
/// (1) the fixed-lag backward pass as `Smoother::publish_lagged` writes it (a 21×21
/// covariance copied at each of the ~300 steps although only the last one is used)
/// against the same pass with the copy hoisted out; (2) moving a `Message` (sized by its
/// largest variant) through a bounded crossbeam channel, as threads mode does, against
/// moving a `Box<Message>`.
fn proposals(c: &mut Criterion) {
    use pignav_smoother::{rts_gain, smoothed_delta, Smoothed};
    use std::collections::VecDeque;
    let inp = inputs();
    let mut g = c.benchmark_group("proposals");
    g.throughput(Throughput::Elements(1));
    let lag = 300usize.min(inp.records.len() - 1);
    let window: VecDeque<EpochRecord> = inp.records[..=lag].iter().cloned().collect();
    let gains: VecDeque<_> = (0..lag).map(|k| rts_gain(&window[k], &window[k + 1])).collect();
    g.bench_function(format!("fixed_lag_backward_{lag}_as_written"), |b| {
        b.iter(|| {
            let n = window.len();
            let mut s = Smoothed::terminal(&window[n - 1]);
            for k in (0..n - 1).rev() {
                s.delta = smoothed_delta(&gains[k], &window[k + 1], &s.delta);
                s.cov = window[k].p_post;
            }
            black_box(s)
        })
    });
    g.bench_function(format!("fixed_lag_backward_{lag}_cov_hoisted"), |b| {
        b.iter(|| {
            let n = window.len();
            let mut s = Smoothed::terminal(&window[n - 1]);
            for k in (0..n - 1).rev() {
                s.delta = smoothed_delta(&gains[k], &window[k + 1], &s.delta);
            }
            s.cov = window[0].p_post;
            black_box(s)
        })
    });
    use pignav_topology::messages::ImuBatch;
    use pignav_topology::{Header, Message};
    eprintln!(
        "size_of: Message {} B, ImuBatch {} B, Box<Message> {} B",
        std::mem::size_of::<Message>(),
        std::mem::size_of::<ImuBatch>(),
        std::mem::size_of::<Box<Message>>()
    );
    let (tx, rx) = crossbeam_channel::bounded::<Message>(16);
    g.bench_function("channel_message_by_value", |b| {
        b.iter(|| {
            tx.send(Message::from(ImuBatch::empty(Header::default())))
                .expect("send");
            black_box(rx.recv().expect("recv"))
        })
    });
    let (btx, brx) = crossbeam_channel::bounded::<Box<Message>>(16);
    g.bench_function("channel_message_boxed", |b| {
        b.iter(|| {
            btx.send(Box::new(Message::from(ImuBatch::empty(Header::default()))))
                .expect("send");
            black_box(brx.recv().expect("recv"))
        })
    });
    g.finish();
}

fn config() -> Criterion {
    Criterion::default()
        .sample_size(10)
        .warm_up_time(Duration::from_millis(500))
        .measurement_time(Duration::from_secs(2))
        .without_plots()
}

criterion_group! {
    name = stages;
    config = config();
    targets = mechanization, filter, detector, smoother, ingest, writer, proposals
}
criterion_main!(stages);
