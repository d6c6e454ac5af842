//! Where the forward filter's covariance and its errors disagree: per-state normalised
//! errors (e²/σ²; 1 expected for a consistent filter) in 30 s bins, per seed and pooled
//! over the seeds, plus the errors at every position reference. Used for the consistency
//! analysis of docs/ACCURACY.md.
//!
//! ```text
//! cargo run -p pignav-filter --example nees_diagnosis -- [--seeds 1,9] [--scenario pipeline-short]
//!     [--config '{"nhc_std_mps":0.002}'] [--chapter] [--quiet]
//! ```
//!
//! Consumes a simulated run (junction spans from the truth, as tests/consistency.rs) and
//! the true odometer scales from the simulator's model; prints tables to stdout.

use nalgebra::Matrix3;
use pignav_core::attitude::euler_from_dcm;
use pignav_core::runfolder::{read_all, JunctionTruth, RunFolder, TruthRow};
use pignav_filter::chi2::{fraction_inside_95, nav_nees, nees_bounds_95};
use pignav_filter::state::{ATT, ODO, POS, VEL};
use pignav_filter::{junctions_from_truth, run_offline_streaming, FilterConfig, JunctionModel};
use pignav_mechanization::{NavCorrection, NavState};
use std::collections::BTreeMap;

const BIN_S: f64 = 30.0;
/// Columns of a bin: normalised squared errors.
const COLS: [&str; 11] = [
    "along", "cross", "down", "vfwd", "vlat", "vdown", "psiN", "psiE", "head", "kmean", "nees3",
];

#[derive(Default, Clone)]
struct Bin {
    n: f64,
    inside: f64,
    sums: [f64; COLS.len()],
}

fn print_bins(title: &str, bins: &BTreeMap<i64, Bin>) {
    println!(
        "{title}\n    t inside | {}",
        COLS.map(|c| format!("{c:>6}")).join("")
    );
    for (k, b) in bins {
        let cols: String = b.sums.iter().map(|s| format!("{:6.2}", s / b.n)).collect();
        println!("{:5.0} {:6.2} | {cols}", *k as f64 * BIN_S, b.inside / b.n);
    }
}

struct Args {
    seeds: Vec<u64>,
    scenario: String,
    cfg: FilterConfig,
    quiet: bool,
}

fn args() -> Args {
    let mut a = Args {
        seeds: vec![1, 9],
        scenario: "pipeline-short".into(),
        cfg: FilterConfig::default(),
        quiet: false,
    };
    let mut it = std::env::args().skip(1);
    while let Some(k) = it.next() {
        match k.as_str() {
            "--seeds" => {
                let v = it.next().expect("--seeds 1,2,3");
                a.seeds = v.split(',').map(|s| s.parse().expect("seed")).collect();
            }
            "--scenario" => a.scenario = it.next().expect("--scenario NAME"),
            "--config" => {
                let model = a.cfg.junction_model;
                a.cfg = serde_json::from_str(&it.next().expect("--config JSON")).expect("FilterConfig JSON");
                a.cfg.junction_model = model;
            }
            "--chapter" => a.cfg.junction_model = JunctionModel::Chapter,
            "--quiet" => a.quiet = true,
            other => panic!("unknown argument {other}"),
        }
    }
    a
}

fn main() {
    let a = args();
    let (lo, hi) = nees_bounds_95(3);
    let mut pooled: BTreeMap<i64, Bin> = BTreeMap::new();
    for &seed in &a.seeds {
        let dir = std::env::temp_dir().join(format!("pignav-nees-diag-{}-{seed}", std::process::id()));
        let sc = pignav_sim::load_scenario(&a.scenario).expect("scenario");
        pignav_sim::simulate(&sc, seed, &dir).expect("simulate");
        let plan = pignav_sim::Plan::new(&sc);
        let k_true = pignav_sim::OdometerModel::new(&sc.odometer, &plan.surges(), seed, true)
            .scale_errors()
            .to_vec();
        let run = RunFolder::open(&dir).expect("run folder");
        let spans =
            junctions_from_truth(&read_all::<JunctionTruth>(&run.path("junctions_truth.csv")).unwrap());
        let truth: Vec<TruthRow> = read_all(&run.path("truth.csv")).unwrap();
        let t_move = truth[0].t + run.config.start.static_s;
        let wheels = k_true.len();
        let mut k_est = vec![0.0; wheels];
        let mut bins: BTreeMap<i64, Bin> = BTreeMap::new();
        let (mut n3s, mut n9s) = (Vec::new(), Vec::new());
        println!("seed {seed}: true wheel scales {k_true:?}");
        run_offline_streaming(&run, &a.cfg, Some(&spans), &mut |e| {
            let r = e.record;
            // The running scale estimate is the sum of the scale corrections fed back.
            for (w, k) in k_est.iter_mut().enumerate() {
                *k += r.correction[ODO + w];
            }
            let t = r.t_s;
            let Some(tr) = NavState::from_truth(&truth, t).filter(|_| t > t_move) else {
                return Ok(());
            };
            let nav = r.nav.to_nav();
            let Some((n3, n9)) = nav_nees(&nav, &r.p_post, &tr) else {
                return Ok(());
            };
            n3s.push(n3);
            n9s.push(n9);
            let c = NavCorrection::from_error(&nav, &tr);
            // Position in the path frame (along, cross, down) of the true heading.
            let (_, _, hd) = euler_from_dcm(&tr.c_bn);
            let (s, co) = hd.sin_cos();
            let rot = Matrix3::new(co, s, 0.0, -s, co, 0.0, 0.0, 0.0, 1.0);
            let pr = rot * r.p_post.fixed_view::<3, 3>(POS, POS) * rot.transpose();
            let er = rot * c.position_error_ned_m;
            // Velocity in the body frame.
            let cb = tr.c_bn.transpose();
            let pv = cb * r.p_post.fixed_view::<3, 3>(VEL, VEL) * tr.c_bn;
            let ev = cb * c.velocity_error_ned_mps;
            let psi = c.attitude_error_rad;
            let (mut ke, mut kvar) = (0.0, 0.0);
            for i in 0..wheels {
                ke += (k_est[i] - k_true[i]) / wheels as f64;
                for j in 0..wheels {
                    kvar += r.p_post[(ODO + i, ODO + j)] / (wheels * wheels) as f64;
                }
            }
            let vals = [
                er[0] * er[0] / pr[(0, 0)],
                er[1] * er[1] / pr[(1, 1)],
                er[2] * er[2] / pr[(2, 2)],
                ev[0] * ev[0] / pv[(0, 0)],
                ev[1] * ev[1] / pv[(1, 1)],
                ev[2] * ev[2] / pv[(2, 2)],
                psi[0] * psi[0] / r.p_post[(ATT, ATT)],
                psi[1] * psi[1] / r.p_post[(ATT + 1, ATT + 1)],
                psi[2] * psi[2] / r.p_post[(ATT + 2, ATT + 2)],
                ke * ke / kvar,
                n3,
            ];
            if e.reference && !a.quiet {
                println!(
                    "  reference t {t:.1}: along {:+.3}/{:.3} cross {:+.3}/{:.3} down {:+.3}/{:.3} m, \
                     mean scale {:+.6}/{:.6}, heading {:+.4}/{:.4} deg (error/σ)",
                    er[0],
                    pr[(0, 0)].sqrt(),
                    er[1],
                    pr[(1, 1)].sqrt(),
                    er[2],
                    pr[(2, 2)].sqrt(),
                    ke,
                    kvar.sqrt(),
                    psi[2].to_degrees(),
                    r.p_post[(ATT + 2, ATT + 2)].sqrt().to_degrees()
                );
            }
            for b in [
                bins.entry((t / BIN_S).floor() as i64).or_default(),
                pooled.entry((t / BIN_S).floor() as i64).or_default(),
            ] {
                b.n += 1.0;
                b.inside += f64::from(u8::from(n3 >= lo && n3 <= hi));
                for (s, v) in b.sums.iter_mut().zip(vals) {
                    *s += v;
                }
            }
            Ok(())
        })
        .expect("filter run");
        if !a.quiet {
            print_bins(&format!("seed {seed}, normalised squared errors"), &bins);
        }
        println!(
            "seed {seed}: position NEES mean {:.2}, inside 95 % bounds {:.1} %; 9-state NEES mean {:.2}, inside {:.1} %",
            n3s.iter().sum::<f64>() / n3s.len() as f64,
            100.0 * fraction_inside_95(&n3s, 3),
            n9s.iter().sum::<f64>() / n9s.len() as f64,
            100.0 * fraction_inside_95(&n9s, 9)
        );
        std::fs::remove_dir_all(&dir).ok();
    }
    print_bins(&format!("pooled over seeds {:?}", a.seeds), &pooled);
}
