use super::*;
use nalgebra::{DMatrix, DVector, SMatrix};
use pignav_filter::state::{Matrix, Vector, N};
use pignav_filter::NavSnapshot;

/// xorshift64* with Box–Muller: deterministic test noise without extra crates.
struct Rng(u64);
impl Rng {
    fn uniform(&mut self) -> f64 {
        self.0 ^= self.0 >> 12;
        self.0 ^= self.0 << 25;
        self.0 ^= self.0 >> 27;
        (self.0.wrapping_mul(0x2545_F491_4F6C_DD1D) >> 11) as f64 / (1u64 << 53) as f64
    }
    fn normal(&mut self) -> f64 {
        let (u1, u2) = (self.uniform().max(1e-300), self.uniform());
        (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
    }
}

const M: usize = 4;

/// A closed-loop linear system: nominal n, truth s, error e = n − s; records as the EKF
/// writes them. Returns (records, the corrected nominals nₖ⁺, and the batch problem).
struct LinearRun {
    records: Vec<EpochRecord>,
    nominal_post: Vec<Vector>,
    phis: Vec<Matrix>,
    q: Matrix,
    hs: Vec<SMatrix<f64, M, N>>,
    r: SMatrix<f64, M, M>,
    zs: Vec<SMatrix<f64, M, 1>>,
    m0: Vector,
    p0: Matrix,
}

fn nav_at(t: f64) -> NavSnapshot {
    NavSnapshot {
        t_s: t,
        lat_rad: 0.8,
        lon_rad: -1.3,
        h_m: 50.0,
        v_ned_mps: [1.0, 0.0, 0.0],
        c_bn: [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
    }
}

fn linear_run(epochs: usize, seed: u64) -> LinearRun {
    let mut g = Rng(seed);
    let p0 = Matrix::from_diagonal(&Vector::from_fn(|i, _| 0.5 + (i % 5) as f64 * 0.3));
    let q = Matrix::from_diagonal(&Vector::from_fn(|i, _| 0.01 + 0.01 * (i % 3) as f64));
    let r = SMatrix::<f64, M, M>::from_diagonal(&SMatrix::<f64, M, 1>::from_fn(|i, _| 0.2 + 0.1 * i as f64));
    let m0 = Vector::from_fn(|_, _| g.normal());
    let mut truth = m0 + p0.map(f64::sqrt) * Vector::from_fn(|_, _| g.normal());
    let mut nominal = m0;
    let mut p = p0;
    let mut phi_prev = Matrix::identity();
    let mut p_pred = p0;
    let mut run = LinearRun {
        records: Vec::new(),
        nominal_post: Vec::new(),
        phis: Vec::new(),
        q,
        hs: Vec::new(),
        r,
        zs: Vec::new(),
        m0,
        p0,
    };
    for k in 0..epochs {
        if k > 0 {
            let phi = Matrix::identity() + Matrix::from_fn(|_, _| 0.05 * g.normal());
            truth = phi * truth + q.map(f64::sqrt) * Vector::from_fn(|_, _| g.normal());
            nominal = phi * nominal;
            p_pred = phi * p * phi.transpose() + q;
            p = p_pred;
            phi_prev = phi;
            run.phis.push(phi);
        }
        let h = SMatrix::<f64, M, N>::from_fn(|_, _| g.normal());
        let z = h * truth + r.map(f64::sqrt) * SMatrix::<f64, M, 1>::from_fn(|_, _| g.normal());
        // Error-state measurement: y = H n − z = H e − v.
        let y = h * nominal - z;
        let s = h * p * h.transpose() + r;
        let k_gain = p * h.transpose() * s.try_inverse().unwrap();
        let x_hat = k_gain * y;
        let ikh = Matrix::identity() - k_gain * h;
        p = ikh * p * ikh.transpose() + k_gain * r * k_gain.transpose();
        nominal -= x_hat;
        // The filter keeps P exactly symmetric; records store one triangle.
        pignav_filter::state::symmetrize(&mut p);
        pignav_filter::state::symmetrize(&mut p_pred);
        run.records.push(EpochRecord {
            t_s: k as f64,
            distance_m: k as f64,
            nav: nav_at(k as f64),
            correction: x_hat,
            p_post: p,
            p_pred,
            phi: phi_prev,
            hidden_turn: None,
            history_scale: 1.0,
        });
        run.nominal_post.push(nominal);
        run.hs.push(h);
        run.zs.push(z);
    }
    run
}

/// MAP of the whole truth trajectory by the information-form normal equations.
fn batch(run: &LinearRun) -> (DVector<f64>, DMatrix<f64>) {
    let k = run.records.len();
    let dim = k * N;
    let mut a = DMatrix::<f64>::zeros(dim, dim);
    let mut b = DVector::<f64>::zeros(dim);
    let add = |a: &mut DMatrix<f64>, i: usize, j: usize, m: &Matrix| {
        let mut v = a.view_mut((i * N, j * N), (N, N));
        v += m;
    };
    let p0i = run.p0.try_inverse().unwrap();
    add(&mut a, 0, 0, &p0i);
    b.rows_mut(0, N).copy_from(&(p0i * run.m0));
    let qi = run.q.try_inverse().unwrap();
    for (i, phi) in run.phis.iter().enumerate() {
        // (s_{i+1} − Φ s_i)ᵀ Q⁻¹ (…)
        add(&mut a, i + 1, i + 1, &qi);
        add(&mut a, i, i, &(phi.transpose() * qi * phi));
        add(&mut a, i + 1, i, &(-(qi * phi)));
        add(&mut a, i, i + 1, &(-(phi.transpose() * qi)));
    }
    let ri = run.r.try_inverse().unwrap();
    for (i, (h, z)) in run.hs.iter().zip(&run.zs).enumerate() {
        add(&mut a, i, i, &(h.transpose() * ri * h));
        let mut bv = b.rows_mut(i * N, N);
        bv += h.transpose() * ri * z;
    }
    let ch = a.clone().cholesky().unwrap();
    (ch.solve(&b), ch.inverse())
}

#[test]
fn rts_matches_batch_least_squares_on_a_closed_loop_linear_system() {
    let run = linear_run(25, 7);
    let smoothed = smooth_in_memory(&run.records);
    let (mean, cov) = batch(&run);
    let mut worst_mean = 0.0f64;
    let mut worst_cov = 0.0f64;
    for (k, s) in smoothed.iter().enumerate() {
        // Smoothed state = corrected nominal with the smoothed error removed.
        let est = run.nominal_post[k] - s.delta;
        let want = mean.rows(k * N, N);
        worst_mean = worst_mean.max((est - want).amax());
        let want_cov = cov.view((k * N, k * N), (N, N));
        worst_cov = worst_cov.max((s.cov - want_cov).amax());
    }
    eprintln!("worst |mean diff| {worst_mean:e}, worst |cov diff| {worst_cov:e}");
    assert!(worst_mean < 1e-9 && worst_cov < 1e-9);
    // The smoother must differ from the filter where later data exists.
    assert!(smoothed[0].delta.norm() > 1e-3);
    assert_eq!(smoothed.last().unwrap().delta, Vector::zeros());
}

#[test]
fn a_record_that_scaled_the_runs_covariance_scales_every_epoch_before_it_alike() {
    // A filter that scales P by s at epoch K (a refused reference, `history_scale`) keeps
    // every later P scaled. The smoother must treat the epochs before K as scaled too: the
    // same corrections as the run whose every covariance is s times larger, and s times its
    // covariances. Booked as noise at K, the correction would stop at K instead.
    let a = linear_run(25, 11);
    let (k_scaled, s) = (15, 400.0);
    let mut b = a.records.clone();
    for r in b.iter_mut().skip(k_scaled) {
        r.p_post *= s;
        r.p_pred *= s;
    }
    b[k_scaled].history_scale = s;
    let (sa, sb) = (smooth_in_memory(&a.records), smooth_in_memory(&b));
    let scale = |m: &Matrix| m.amax();
    for (k, (x, y)) in sa.iter().zip(&sb).enumerate() {
        let d = (x.delta - y.delta).amax();
        assert!(
            d <= 1e-9 * x.delta.amax().max(1e-3),
            "epoch {k}: deltas differ by {d:e}"
        );
        let c = (x.cov * s - y.cov).amax();
        assert!(
            c <= 1e-9 * s * scale(&x.cov),
            "epoch {k}: covariance off by {c:e}"
        );
        let want = if k < k_scaled { s } else { 1.0 };
        assert_eq!(y.scale, want, "epoch {k}");
    }
    // Before K the correction is there: the unscaled smoother of B would cut it by s.
    assert!(sb[k_scaled - 3].delta.amax() > 1e-3);
    // The fixed-lag pass (its own loop over cached gains) scales alike: a row whose
    // window holds K is the full smoother of that window, σ included.
    let mut sm = Smoother::new(SmootherConfig {
        mode: SmootherMode::FixedLag,
        lag_s: 5.0,
        publish_block_s: 0.0,
        fixed_lag_covariance: true,
        ..Default::default()
    })
    .unwrap();
    let lag_rows = collect(&mut sm, &b, None);
    for k in [k_scaled - 5, k_scaled - 1] {
        assert_eq!(lag_rows[k], reference_rows(&b[k..=k + 5])[0], "epoch {k}");
    }
}

fn collect(sm: &mut Smoother, recs: &[EpochRecord], mark_every: Option<usize>) -> Vec<TrajectoryRow> {
    let mut rows = Vec::new();
    for (i, r) in recs.iter().enumerate() {
        sm.push(r.clone(), &mut |row| rows.push(row)).unwrap();
        if mark_every.is_some_and(|m| (i + 1) % m == 0) {
            sm.mark_reference(&mut |row| rows.push(row)).unwrap();
        }
    }
    sm.finish(&mut |row| rows.push(row)).unwrap();
    rows
}

fn reference_rows(recs: &[EpochRecord]) -> Vec<TrajectoryRow> {
    recs.iter()
        .zip(smooth_in_memory(recs))
        .map(|(r, s)| smoothed_row(r, &s))
        .collect()
}

#[test]
fn full_mode_through_the_spill_file_equals_the_in_memory_pass() {
    let run = linear_run(40, 3);
    let dir = tempfile_dir();
    let cfg = SmootherConfig {
        mode: SmootherMode::Full,
        spill_dir: Some(dir.clone()),
        read_block_records: 3,
        ..Default::default()
    };
    let mut sm = Smoother::new(cfg).unwrap();
    let rows = collect(&mut sm, &run.records, None);
    assert_eq!(rows, reference_rows(&run.records));
    assert_eq!(sm.published(), 40);
    drop(sm);
    // Spill files are removed with the smoother.
    assert_eq!(std::fs::read_dir(&dir).unwrap().count(), 0);
}

#[test]
fn rows_between_a_gap_and_the_reference_that_found_its_turn_are_turned_back() {
    let plain = linear_run(40, 3);
    let turn = pignav_filter::HiddenTurn {
        t_gap_s: 9.5,
        turn_rad: 0.6,
        lat_rad: 0.8,
        lon_rad: -1.3001,
        h_m: 50.0,
    };
    let mut turned = plain.records.clone();
    turned[25].hidden_turn = Some(turn);
    // Nothing is smoothed back across the reference that found the turn (the gain into it
    // is zero): two stretches, each terminal at its end. Epochs 10..=24 follow the gap and
    // precede that reference: turned back.
    let mut want = reference_rows(&plain.records[..25]);
    want.extend(reference_rows(&plain.records[25..]));
    for row in &mut want[10..25] {
        turn.apply(row);
    }
    let full = SmootherConfig {
        mode: SmootherMode::Full,
        spill_dir: Some(tempfile_dir()),
        read_block_records: 3,
        ..Default::default()
    };
    let rows = collect(&mut Smoother::new(full).unwrap(), &turned, None);
    assert_eq!(rows, want);
    assert_ne!(
        want[10],
        reference_rows(&plain.records)[10],
        "the turn moves the row"
    );
    // Fixed-lag mends what is still in its window when the reference comes: with a
    // 20-epoch lag, every row of the stretch, each then smoothed back from past the break
    // like the full smoother's.
    let cfg = SmootherConfig {
        mode: SmootherMode::FixedLag,
        lag_s: 20.0,
        publish_block_s: 0.0,
        fixed_lag_covariance: true,
        ..Default::default()
    };
    let lagged = collect(&mut Smoother::new(cfg).unwrap(), &turned, None);
    assert_eq!(lagged[10..25], rows[10..25]);
}

fn tempfile_dir() -> PathBuf {
    static N_DIRS: std::sync::atomic::AtomicU64 = std::sync::atomic::AtomicU64::new(0);
    let d = std::env::temp_dir().join(format!(
        "pignav-smoother-test-{}-{}",
        std::process::id(),
        N_DIRS.fetch_add(1, std::sync::atomic::Ordering::Relaxed)
    ));
    std::fs::create_dir_all(&d).unwrap();
    d
}

#[test]
fn agm_segment_mode_publishes_each_stretch_smoothed_to_its_reference() {
    let run = linear_run(30, 11);
    let cfg = SmootherConfig {
        mode: SmootherMode::AgmSegment,
        spill_dir: Some(tempfile_dir()),
        ..Default::default()
    };
    let mut sm = Smoother::new(cfg).unwrap();
    let rows = collect(&mut sm, &run.records, Some(12));
    // Stretches [0,12), [12,24), [24,30): each smoothed on its own, terminal at its end.
    let mut want = reference_rows(&run.records[0..12]);
    want.extend(reference_rows(&run.records[12..24]));
    want.extend(reference_rows(&run.records[24..30]));
    assert_eq!(rows, want);
    assert!(rows.windows(2).all(|w| w[0].t < w[1].t));
}

#[test]
fn fixed_lag_publishes_after_the_lag_and_converges_to_the_full_smoother() {
    let run = linear_run(60, 5);
    let full = reference_rows(&run.records);
    let err_vs_full = |lag_s: f64| {
        let mut sm = Smoother::new(SmootherConfig {
            mode: SmootherMode::FixedLag,
            lag_s,
            publish_block_s: 0.0,
            fixed_lag_covariance: true,
            ..Default::default()
        })
        .unwrap();
        let mut rows = Vec::new();
        for (i, r) in run.records.iter().enumerate() {
            sm.push(r.clone(), &mut |row| rows.push(row)).unwrap();
            // Epochs are 1 s apart: epoch k is out once epoch k + lag is in.
            assert_eq!(rows.len(), (i + 1).saturating_sub(lag_s as usize));
            assert!(sm.pending() as f64 <= lag_s + 1.0);
        }
        sm.finish(&mut |row| rows.push(row)).unwrap();
        assert_eq!(rows.len(), 60);
        // Row k with lag L equals the full smoother of records [k, k+L].
        let k = 10;
        let l = lag_s as usize;
        let window = reference_rows(&run.records[k..=k + l]);
        assert_eq!(rows[k], window[0]);
        rows.iter()
            .zip(&full)
            .take(40)
            .map(|(a, b)| (a.lat - b.lat).abs() + (a.h - b.h).abs())
            .sum::<f64>()
    };
    let (short, long) = (err_vs_full(2.0), err_vs_full(15.0));
    // Without the covariance recursion the means are the same; σ is the forward one.
    let mut lean = Smoother::new(SmootherConfig {
        mode: SmootherMode::FixedLag,
        lag_s: 15.0,
        publish_block_s: 0.0,
        ..Default::default()
    })
    .unwrap();
    let lean_rows = collect(&mut lean, &run.records[..40], None);
    let exact = reference_rows(&run.records[10..=25]);
    assert_eq!(
        (lean_rows[10].lat, lean_rows[10].lon, lean_rows[10].h),
        (exact[0].lat, exact[0].lon, exact[0].h)
    );
    assert_eq!(lean_rows[10].std_n, run.records[10].p_post[(0, 0)].sqrt());
    assert!(
        long < short,
        "lag 15 s ({long}) should be closer to the full smoother than 2 s ({short})"
    );
}

#[test]
fn fixed_lag_blocks_share_one_pass_and_each_row_is_the_full_smoother_of_its_window() {
    // Epochs 1 s apart, lag 5 s, block 3 s: the first pass runs when epoch 8 arrives (the
    // window spans 8 s) and publishes epochs 0–3, the ones with ≥ 5 s of later data.
    let run = linear_run(40, 7);
    let (lag, block) = (5usize, 3usize);
    let mut sm = Smoother::new(SmootherConfig {
        mode: SmootherMode::FixedLag,
        lag_s: lag as f64,
        publish_block_s: block as f64,
        fixed_lag_covariance: true,
        ..Default::default()
    })
    .unwrap();
    let mut rows = Vec::new();
    let mut window_end = Vec::new();
    for (i, r) in run.records.iter().enumerate() {
        let before = rows.len();
        let predicted = sm.push_runs_pass(r.t_s, false);
        sm.push(r.clone(), &mut |row| rows.push(row)).unwrap();
        assert_eq!(predicted, rows.len() > before, "pass predicted for epoch {i}");
        window_end.extend(std::iter::repeat_n(i, rows.len() - before));
        let want = if i < lag + block {
            0
        } else {
            (i - lag - block) / (block + 1) * (block + 1) + block + 1
        };
        assert_eq!(rows.len(), want, "published after epoch {i}");
        assert!(sm.pending() as usize <= lag + block + 1);
    }
    sm.finish(&mut |row| rows.push(row)).unwrap();
    assert_eq!(rows.len(), 40);
    assert!(rows.windows(2).all(|w| w[0].t < w[1].t));
    // Every row published online is exactly the full smoother of [k, window end], so it
    // saw between `lag` and `lag + block` epochs of later data.
    for (k, &end) in window_end.iter().enumerate() {
        assert!((lag..=lag + block).contains(&(end - k)), "epoch {k} out at {end}");
        assert_eq!(rows[k], reference_rows(&run.records[k..=end])[0], "epoch {k}");
    }
}

#[test]
fn fixed_lag_refuses_a_negative_or_nan_block() {
    for v in [-1.0, f64::NAN, f64::INFINITY] {
        let err = Smoother::new(SmootherConfig {
            mode: SmootherMode::FixedLag,
            publish_block_s: v,
            ..Default::default()
        })
        .unwrap_err();
        assert!(err.to_string().contains("publish_block_s must be ≥ 0"), "{err}");
    }
}

#[test]
fn freeze_thaw_continues_bit_identically_in_every_mode() {
    let run = linear_run(30, 9);
    for mode in [
        SmootherMode::FixedLag,
        SmootherMode::Full,
        SmootherMode::AgmSegment,
    ] {
        let cfg = SmootherConfig {
            mode,
            lag_s: 5.0,
            spill_dir: Some(tempfile_dir()),
            ..Default::default()
        };
        let mut whole = Smoother::new(cfg.clone()).unwrap();
        let want = collect(&mut whole, &run.records, Some(10));
        let mut first = Smoother::new(cfg).unwrap();
        let mut rows = Vec::new();
        for (i, r) in run.records[..17].iter().enumerate() {
            first.push(r.clone(), &mut |row| rows.push(row)).unwrap();
            if (i + 1) % 10 == 0 {
                first.mark_reference(&mut |row| rows.push(row)).unwrap();
            }
        }
        let json = serde_json::to_string(&first.freeze().unwrap()).unwrap();
        drop(first);
        let mut second = Smoother::thaw(serde_json::from_str(&json).unwrap()).unwrap();
        for (i, r) in run.records.iter().enumerate().skip(17) {
            second.push(r.clone(), &mut |row| rows.push(row)).unwrap();
            if (i + 1) % 10 == 0 {
                second.mark_reference(&mut |row| rows.push(row)).unwrap();
            }
        }
        second.finish(&mut |row| rows.push(row)).unwrap();
        assert_eq!(rows, want, "{mode:?}");
    }
}

#[test]
fn out_of_order_records_are_refused() {
    let run = linear_run(3, 1);
    let mut sm = Smoother::new(SmootherConfig::default()).unwrap();
    sm.push(run.records[1].clone(), &mut |_| {}).unwrap();
    let e = sm.push(run.records[0].clone(), &mut |_| {}).unwrap_err();
    assert_eq!(
        e.to_string(),
        "smoother: record at t=0 after t=1: records must be time-ordered"
    );
}

#[test]
fn smoothing_an_offline_run_back_from_the_receiver_removes_a_heading_error() {
    use pignav_filter::synthetic::StraightRun;
    // The launcher survey is 0.5° off: unobservable, so the forward cross-track error grows
    // to ~0.5 m at the receiver; the receiver fix, smoothed backward, removes most of it.
    let spec = StraightRun {
        surveyed_heading_error_deg: 0.5,
        ..Default::default()
    };
    let dir = tempfile_dir();
    spec.write(&dir).unwrap();
    let run = pignav_core::runfolder::RunFolder::open(&dir).unwrap();
    let res = pignav_filter::run_offline(&run, &pignav_filter::FilterConfig::default(), None).unwrap();
    let mut sm = Smoother::new(SmootherConfig {
        spill_dir: Some(dir.clone()),
        ..Default::default()
    })
    .unwrap();
    let smoothed = collect(&mut sm, &res.records, None);
    assert_eq!(smoothed.len(), res.rows.len());
    let err = |row: &TrajectoryRow| {
        let (lat, lon, h) = spec.position(row.t);
        let g = pignav_core::earth::LocalGrid::new(lat, lon, h);
        let v = g.to_ned(row.lat.to_radians(), row.lon.to_radians(), row.h);
        v.x.hypot(v.y)
    };
    // Just before the receiver (forward error at its largest) and half way along.
    let k_late = res.rows.len() - 11;
    let k_mid = res.rows.len() - 300;
    let (f_late, s_late) = (err(&res.rows[k_late]), err(&smoothed[k_late]));
    let (f_mid, s_mid) = (err(&res.rows[k_mid]), err(&smoothed[k_mid]));
    eprintln!("forward {f_mid:.3}/{f_late:.3} m, smoothed {s_mid:.3}/{s_late:.3} m (mid/late)");
    assert!(f_late > 0.3, "the heading error must show forward: {f_late}");
    assert!(s_late < 0.25 * f_late && s_mid < 0.25 * f_mid.max(0.1));
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn the_clone_hold_lets_the_smoother_fix_a_segment_heading_the_chapter_hold_freezes_it() {
    use pignav_filter::synthetic::StraightRun;
    use pignav_filter::JunctionModel;
    // One straight segment from the launcher, surveyed heading 0.5° off, receiver fix at
    // the end. The clone keeps the segment's heading uncertain, so the fix corrects it
    // backward; the chapter's hold treats the start heading as exact and little moves.
    let spec = StraightRun {
        surveyed_heading_error_deg: 0.5,
        ..Default::default()
    };
    let dir = tempfile_dir();
    spec.write(&dir).unwrap();
    let run = pignav_core::runfolder::RunFolder::open(&dir).unwrap();
    let mid_errors = |model: JunctionModel| {
        let cfg = pignav_filter::FilterConfig {
            junction_model: model,
            ..Default::default()
        };
        let res = pignav_filter::run_offline(&run, &cfg, Some(&[])).unwrap();
        assert!(res.summary.filter.hold.accepted > 500, "{model:?}");
        let mut sm = Smoother::new(SmootherConfig {
            spill_dir: Some(dir.clone()),
            ..Default::default()
        })
        .unwrap();
        let smoothed = collect(&mut sm, &res.records, None);
        let k = res.rows.len() - 300;
        let err = |row: &TrajectoryRow| {
            let (lat, lon, h) = spec.position(row.t);
            let g = pignav_core::earth::LocalGrid::new(lat, lon, h);
            let v = g.to_ned(row.lat.to_radians(), row.lon.to_radians(), row.h);
            v.x.hypot(v.y)
        };
        (err(&res.rows[k]), err(&smoothed[k]))
    };
    let (clone_fwd, clone_sm) = mid_errors(JunctionModel::Clone);
    let (chapter_fwd, chapter_sm) = mid_errors(JunctionModel::Chapter);
    eprintln!("clone {clone_fwd:.3} → {clone_sm:.3} m, chapter {chapter_fwd:.3} → {chapter_sm:.3} m");
    // 0.5° over ~31 m ≈ 0.27 m forward for both.
    assert!(clone_fwd > 0.2 && chapter_fwd > 0.2);
    assert!(clone_sm < 0.05, "{clone_sm}");
    // The chapter's P has the heading exact: only the receiver fix its gate refused, applied
    // after scaling the run's covariance, moves the segment, by a fifth (0.27 → 0.22 m).
    assert!(chapter_sm > 0.5 * chapter_fwd, "{chapter_sm}");
    assert!(chapter_sm > 20.0 * clone_sm, "{chapter_sm} against {clone_sm}");
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn finish_with_progress_reports_both_passes_to_the_total_and_publishes_the_same_rows() {
    // 600 records: more than two reporting steps of 256 in each pass.
    let run = linear_run(600, 9);
    let cfg = || SmootherConfig {
        mode: SmootherMode::Full,
        spill_dir: Some(tempfile_dir()),
        ..Default::default()
    };
    let mut plain = Smoother::new(cfg()).unwrap();
    let want = collect(&mut plain, &run.records, None);
    let mut sm = Smoother::new(cfg()).unwrap();
    for r in &run.records {
        sm.push(r.clone(), &mut |_| {
            panic!("full mode publishes nothing before finish")
        })
        .unwrap();
    }
    let (mut rows, mut seen) = (Vec::new(), Vec::new());
    sm.finish_with_progress(&mut |row| rows.push(row), &mut |p| seen.push(p))
        .unwrap();
    assert_eq!(rows, want, "progress must not change the output");
    assert!(seen.iter().all(|p| p.total == 1200));
    assert!(seen.windows(2).all(|w| w[0].done < w[1].done), "{seen:?}");
    let phases: Vec<Phase> = seen.iter().map(|p| p.phase).collect();
    let first_publish = phases.iter().position(|p| *p == Phase::Publish).unwrap();
    assert!(phases[..first_publish].iter().all(|p| *p == Phase::Backward));
    assert_eq!(
        seen[first_publish].done, 601,
        "the backward pass is one step per record"
    );
    assert_eq!(
        seen.last(),
        Some(&Progress {
            phase: Phase::Done,
            done: 1200,
            total: 1200
        })
    );
    // Reports are throttled: two phase starts, one per 256 steps, the end.
    assert_eq!(seen.len(), 2 + 1200 / 256 + 1);
}

#[test]
fn encoded_records_give_the_same_rows_as_decoded_ones_in_every_mode() {
    let run = linear_run(40, 5);
    for mode in [
        SmootherMode::Full,
        SmootherMode::AgmSegment,
        SmootherMode::FixedLag,
    ] {
        let cfg = SmootherConfig {
            mode,
            lag_s: 1.0,
            spill_dir: Some(tempfile_dir()),
            read_block_records: 4,
            ..Default::default()
        };
        let want = collect(&mut Smoother::new(cfg.clone()).unwrap(), &run.records, Some(7));
        let mut sm = Smoother::new(cfg).unwrap();
        let mut got = Vec::new();
        for (i, r) in run.records.iter().enumerate() {
            let mut bytes = Vec::new();
            r.encode(&mut bytes);
            sm.push_encoded(&bytes, &mut |row| got.push(row)).unwrap();
            if (i + 1) % 7 == 0 {
                sm.mark_reference(&mut |row| got.push(row)).unwrap();
            }
        }
        sm.finish(&mut |row| got.push(row)).unwrap();
        assert_eq!(got, want, "{mode:?}");
        assert_eq!(got.len(), 40, "{mode:?}");
    }
}

#[test]
fn encoded_records_of_the_wrong_size_or_order_are_refused() {
    let run = linear_run(3, 1);
    let mut sm = Smoother::new(SmootherConfig::default()).unwrap();
    let mut b1 = Vec::new();
    run.records[1].encode(&mut b1);
    let mut b0 = Vec::new();
    run.records[0].encode(&mut b0);
    sm.push_encoded(&b1, &mut |_| {}).unwrap();
    let e = sm.push_encoded(&b1[..8], &mut |_| {}).unwrap_err();
    assert_eq!(
        e.to_string(),
        format!("smoother: spill file: record of 8 bytes, want {}", b1.len())
    );
    let e = sm.push_encoded(&b0, &mut |_| {}).unwrap_err();
    assert_eq!(
        e.to_string(),
        "smoother: record at t=0 after t=1: records must be time-ordered"
    );
    assert_eq!(sm.pending(), 1);
}

#[test]
fn cholesky_solve_is_bit_identical_to_nalgebra() {
    use pignav_filter::state::{Matrix, N};
    let mut s = 17u64;
    let mut next = || {
        s = s
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        ((s >> 11) as f64 / (1u64 << 53) as f64) - 0.5
    };
    for trial in 0..20 {
        // SPD with entries over many magnitudes, as P_{k+1|k} has.
        let a = Matrix::from_fn(|i, _| next() * 10f64.powi(-((i + trial) as i32 % 9)));
        let p = a * a.transpose() + Matrix::identity() * 1e-12;
        let b = Matrix::from_fn(|_, _| next());
        let ch = p.cholesky().expect("SPD");
        let want = ch.solve(&b);
        let got = crate::rts::cholesky_solve(ch.l_dirty(), &b);
        for k in 0..N * N {
            assert_eq!(
                got.as_slice()[k].to_bits(),
                want.as_slice()[k].to_bits(),
                "trial {trial} entry {k}"
            );
        }
        // And it is a solve: P X = B.
        assert!(
            (p * got - b).amax() <= 1e-10 * p.amax() * got.amax(),
            "trial {trial}"
        );
    }
}

#[test]
fn matmul_is_bit_identical_to_nalgebra() {
    use pignav_filter::state::{Matrix, N};
    let mut s = 29u64;
    let mut next = || {
        s = s
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        ((s >> 11) as f64 / (1u64 << 53) as f64) - 0.5
    };
    for trial in 0..10 {
        let a = Matrix::from_fn(|i, j| next() * 10f64.powi(-(((i + j + trial) % 11) as i32)));
        let mut b = Matrix::from_fn(|_, _| next());
        b[(3, 4)] = 0.0;
        b[(0, 2)] = -0.0;
        let want = a * b;
        let got = crate::rts::matmul(&a, &b);
        for k in 0..N * N {
            assert_eq!(
                got.as_slice()[k].to_bits(),
                want.as_slice()[k].to_bits(),
                "trial {trial} entry {k}"
            );
        }
    }
}
