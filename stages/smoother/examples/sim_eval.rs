//! Simulate a scenario, run the forward EKF and the full RTS smoother, and print errors
//! against the truth and NEES consistency. A tuning aid, not part of the product.
//!
//! `cargo run --release -p pignav-smoother --example sim_eval -- corridor 7 clone [lever]`

use pignav_core::earth::LocalGrid;
use pignav_core::runfolder::{read_all, JunctionTruth, Landmark, RunFolder, TrajectoryRow, TruthRow};
use pignav_filter::chi2::{fraction_inside_95, nav_nees};
use pignav_filter::{junctions_from_truth, run_offline, FilterConfig, JunctionModel};
use pignav_mechanization::NavState;
use pignav_smoother::{Smoother, SmootherConfig};

fn row_at(rows: &[TrajectoryRow], t: f64) -> Option<(f64, f64, f64)> {
    let i = rows.partition_point(|r| r.t < t);
    if i == 0 || i >= rows.len() {
        return None;
    }
    let (a, b) = (&rows[i - 1], &rows[i]);
    let f = (t - a.t) / (b.t - a.t);
    Some((
        a.lat + f * (b.lat - a.lat),
        a.lon + f * (b.lon - a.lon),
        a.h + f * (b.h - a.h),
    ))
}

fn horiz(lat: f64, lon: f64, h: f64, rlat: f64, rlon: f64, rh: f64) -> f64 {
    let g = LocalGrid::new(rlat.to_radians(), rlon.to_radians(), rh);
    let v = g.to_ned(lat.to_radians(), lon.to_radians(), h);
    v.x.hypot(v.y)
}

fn report(name: &str, rows: &[TrajectoryRow], truth: &[TruthRow], landmarks: &[Landmark]) {
    let errs: Vec<f64> = rows
        .iter()
        .filter_map(|r| {
            let t = NavState::from_truth(truth, r.t)?;
            Some(horiz(
                r.lat,
                r.lon,
                r.h,
                t.lat_rad.to_degrees(),
                t.lon_rad.to_degrees(),
                t.h_m,
            ))
        })
        .collect();
    let max = errs.iter().cloned().fold(0.0, f64::max);
    let rms = (errs.iter().map(|e| e * e).sum::<f64>() / errs.len().max(1) as f64).sqrt();
    let lm: Vec<f64> = landmarks
        .iter()
        .filter_map(|l| {
            let (a, b, c) = row_at(rows, l.t)?;
            Some(horiz(a, b, c, l.lat, l.lon, l.h))
        })
        .collect();
    let lm_max = lm.iter().cloned().fold(0.0, f64::max);
    let lm_mean = lm.iter().sum::<f64>() / lm.len().max(1) as f64;
    println!("{name:>10}: horizontal max {max:.3} m rms {rms:.3} m; landmarks max {lm_max:.3} mean {lm_mean:.3} m ({} landmarks)", lm.len());
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().collect();
    let scenario = args.get(1).map_or("corridor", String::as_str);
    let seed: u64 = args.get(2).map_or(Ok(7), |s| s.parse())?;
    let model = match args.get(3).map_or("clone", String::as_str) {
        "chapter" => JunctionModel::Chapter,
        "none" => JunctionModel::None,
        _ => JunctionModel::Clone,
    };
    let dir = std::env::temp_dir().join(format!("pignav-sim-eval-{scenario}-{seed}"));
    if !dir.join("run.toml").is_file() {
        let sc = pignav_sim::load_scenario(scenario)?;
        pignav_sim::simulate(&sc, seed, &dir)?;
    }
    let run = RunFolder::open(&dir)?;
    // PIGNAV_FILTER: a TOML [filter] table body overriding the defaults.
    let mut cfg: FilterConfig = match std::env::var("PIGNAV_FILTER") {
        Ok(t) => toml::from_str(&t)?,
        Err(_) => FilterConfig::default(),
    };
    cfg.junction_model = model;
    if let Some(offsets) = args.get(4) {
        cfg.wheel_lever_arms_m = offsets
            .split(',')
            .map(|o| [0.0, o.parse().unwrap_or(0.0), 0.0])
            .collect();
    }
    let jt: Vec<JunctionTruth> = read_all(&run.path("junctions_truth.csv"))?;
    let spans = junctions_from_truth(&jt);
    let t0 = std::time::Instant::now();
    let res = run_offline(&run, &cfg, Some(&spans))?;
    let t_fwd = t0.elapsed();
    let truth: Vec<TruthRow> = read_all(&run.path("truth.csv"))?;
    let landmarks: Vec<Landmark> = if run.has("landmarks.csv") {
        read_all(&run.path("landmarks.csv"))?
    } else {
        Vec::new()
    };
    let t1 = std::time::Instant::now();
    let mut sm = Smoother::new(SmootherConfig::default())?;
    let mut smoothed = Vec::new();
    for r in &res.records {
        sm.push(r.clone(), &mut |row| smoothed.push(row))?;
    }
    sm.finish(&mut |row| smoothed.push(row))?;
    println!(
        "full RTS over {} records: {:.3} s",
        res.records.len(),
        t1.elapsed().as_secs_f64()
    );
    println!(
        "{scenario} seed {seed} model {model:?}: {} epochs, forward {:.2} s",
        res.rows.len(),
        t_fwd.as_secs_f64()
    );
    println!("{:?}", res.summary.filter);
    for probe_t in [65.0, 100.0, 150.0, 200.0, 260.0] {
        let i = res
            .rows
            .partition_point(|r| r.t < probe_t)
            .min(res.rows.len() - 1);
        if let Some(tr) = NavState::from_truth(&truth, res.rows[i].t) {
            let th = tr.euler_rad().2.to_degrees();
            let d = |h: f64| pignav_core::attitude::wrap_pi((h - th).to_radians()).to_degrees();
            println!(
                "t={:.0}: heading error forward {:+.4}° smoothed {:+.4}°",
                res.rows[i].t,
                d(res.rows[i].heading),
                d(smoothed[i].heading)
            );
        }
    }
    report("forward", &res.rows, &truth, &landmarks);
    report("smoothed", &smoothed, &truth, &landmarks);
    let (mut n3, mut n9) = (Vec::new(), Vec::new());
    for r in &res.records {
        if let Some(t) = NavState::from_truth(&truth, r.t_s) {
            if let Some((a, b)) = nav_nees(&r.nav.to_nav(), &r.p_post, &t) {
                n3.push(a);
                n9.push(b);
            }
        }
    }
    let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len().max(1) as f64;
    println!(
        "NEES forward: position mean {:.2} (3) inside95 {:.1} %; nav9 mean {:.2} (9) inside95 {:.1} %",
        mean(&n3),
        100.0 * fraction_inside_95(&n3, 3),
        mean(&n9),
        100.0 * fraction_inside_95(&n9, 9)
    );
    Ok(())
}
