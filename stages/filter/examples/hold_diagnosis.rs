//! How the junction-hold models handle the heading: for each seed and model (chapter,
//! clone), the hold counts and, per straight segment, the heading error of the forward
//! filter at the segment's middle, split into the launch-heading error (run.toml heading −
//! true start heading, unobservable on a closed loop) and the rest, with the filter's σ.
//! Used for the corridor analysis of docs/ACCURACY.md.
//!
//! ```text
//! cargo run -p pignav-filter --example hold_diagnosis -- [--seeds 1,2] [--scenario corridor]
//!     [--config '{"hold_std_deg":0.05}'] [--launch-offset-deg 0.1] [--trace-s 5] [--trace-window 50,90]
//! ```
//!
//! Consumes a simulated run (junction spans from the truth); prints tables to stdout.

use pignav_core::attitude::wrap_pi;
use pignav_core::runfolder::{read_all, JunctionTruth, RunFolder, TruthRow};
use pignav_filter::state::ATT;
use pignav_filter::{junctions_from_truth, run_offline_streaming, FilterConfig, JunctionModel, JunctionSpan};
use pignav_mechanization::{NavCorrection, NavState};

struct Args {
    seeds: Vec<u64>,
    scenario: String,
    cfg: FilterConfig,
    /// Added to run.toml's launch heading after simulating (deg).
    launch_offset_deg: f64,
    /// Print the heading error every this many seconds (0: not).
    trace_s: f64,
    /// Trace window (s).
    trace_window_s: (f64, f64),
}

fn args() -> Result<Args, String> {
    let mut a = Args {
        seeds: vec![1, 2],
        scenario: "corridor".into(),
        cfg: FilterConfig::default(),
        launch_offset_deg: 0.0,
        trace_s: 0.0,
        trace_window_s: (0.0, f64::INFINITY),
    };
    let mut it = std::env::args().skip(1);
    while let Some(k) = it.next() {
        let mut val = || it.next().ok_or(format!("{k} needs a value"));
        match k.as_str() {
            "--seeds" => {
                a.seeds = val()?
                    .split(',')
                    .map(|s| s.parse().map_err(|e| format!("--seeds {s}: {e}")))
                    .collect::<Result<_, _>>()?
            }
            "--scenario" => a.scenario = val()?,
            "--trace-s" => {
                let v = val()?;
                a.trace_s = v.parse().map_err(|e| format!("--trace-s {v}: {e}"))?
            }
            "--trace-window" => {
                let v = val()?;
                let (lo, hi) = v.split_once(',').ok_or(format!("--trace-window {v}: FROM,TO"))?;
                a.trace_window_s = (
                    lo.parse().map_err(|e| format!("--trace-window {v}: {e}"))?,
                    hi.parse().map_err(|e| format!("--trace-window {v}: {e}"))?,
                )
            }
            "--launch-offset-deg" => {
                let v = val()?;
                a.launch_offset_deg = v.parse().map_err(|e| format!("--launch-offset-deg {v}: {e}"))?
            }
            "--config" => a.cfg = serde_json::from_str(&val()?).map_err(|e| format!("--config: {e}"))?,
            other => {
                return Err(format!(
                    "unknown argument {other} (--seeds, --scenario, --config, --launch-offset-deg, --trace-s, --trace-window)"
                ))
            }
        }
    }
    Ok(a)
}

/// Middle times of the straight stretches between bends (and the launcher / receiver).
fn segment_middles(spans: &[JunctionSpan], t_move_s: f64, t_end_s: f64) -> Vec<f64> {
    let mut edges = vec![t_move_s];
    for s in spans.iter().filter(|s| s.kind.breaks_segment()) {
        edges.push(s.t_start_s);
        edges.push(s.t_end_s);
    }
    edges.push(t_end_s);
    edges
        .chunks(2)
        .filter(|c| c.len() == 2 && c[1] > c[0])
        .map(|c| 0.5 * (c[0] + c[1]))
        .collect()
}

/// Per segment: heading error minus the launch error (deg), heading σ (deg).
type SegmentHeading = Vec<(f64, f64)>;

struct Probe<'a> {
    spans: &'a [JunctionSpan],
    truth: &'a [TruthRow],
    mids: &'a [f64],
    dpsi0: f64,
    trace_s: f64,
    trace_from_s: f64,
    trace_until_s: f64,
}

fn run_model(run: &RunFolder, cfg: &FilterConfig, pr: &Probe) -> (SegmentHeading, String) {
    let (truth, mids, dpsi0) = (pr.truth, pr.mids, pr.dpsi0);
    let mut out = Vec::new();
    let mut next = 0;
    let mut next_trace = pr.trace_from_s;
    let summary = run_offline_streaming(run, cfg, Some(pr.spans), &mut |e| {
        let r = e.record;
        if pr.trace_s > 0.0 && r.t_s >= next_trace && r.t_s <= pr.trace_until_s {
            next_trace = r.t_s + pr.trace_s;
            if let Some(tr) = NavState::from_truth(truth, r.t_s) {
                let nav = r.nav.to_nav();
                let c = NavCorrection::from_error(&nav, &tr);
                // Track (velocity) direction error: what the position integrates.
                let track = |v: &nalgebra::Vector3<f64>| v.y.atan2(v.x);
                let track_err = (nav.v_ned_mps.norm() > 0.1)
                    .then(|| wrap_pi(track(&nav.v_ned_mps) - track(&tr.v_ned_mps) - dpsi0).to_degrees());
                println!(
                    "    t {:7.1}  heading error − launch error {:+.4} deg  σ {:.4}  track error − launch error {}",
                    r.t_s,
                    wrap_pi(c.attitude_error_rad[2] - dpsi0).to_degrees(),
                    r.p_post[(ATT + 2, ATT + 2)].sqrt().to_degrees(),
                    track_err.map_or("-".to_string(), |e| format!("{e:+.4} deg")),
                );
            }
        }
        if next < mids.len() && r.t_s >= mids[next] {
            next += 1;
            if let Some(tr) = NavState::from_truth(truth, r.t_s) {
                let nav = r.nav.to_nav();
                let psi_d = NavCorrection::from_error(&nav, &tr).attitude_error_rad[2];
                out.push((
                    wrap_pi(psi_d - dpsi0).to_degrees(),
                    r.p_post[(ATT + 2, ATT + 2)].sqrt().to_degrees(),
                ));
            }
        }
        Ok(())
    })
    .expect("filter run");
    let h = summary.filter.hold;
    (
        out,
        format!(
            "holds accepted {} rejected {}, segments {}",
            h.accepted, h.rejected, summary.filter.segments_started
        ),
    )
}

fn main() {
    let a = match args() {
        Ok(a) => a,
        Err(e) => {
            eprintln!("hold_diagnosis: {e}");
            std::process::exit(2);
        }
    };
    let mut sq = [0.0f64; 2];
    let mut n = 0.0;
    for &seed in &a.seeds {
        let dir = std::env::temp_dir().join(format!("pignav-hold-diag-{}-{seed}", std::process::id()));
        let sc = pignav_sim::load_scenario(&a.scenario).expect("scenario");
        pignav_sim::simulate(&sc, seed, &dir).expect("simulate");
        let mut run = RunFolder::open(&dir).expect("run folder");
        run.config.start.heading += a.launch_offset_deg;
        let spans =
            junctions_from_truth(&read_all::<JunctionTruth>(&run.path("junctions_truth.csv")).unwrap());
        let truth: Vec<TruthRow> = read_all(&run.path("truth.csv")).unwrap();
        let t_move = truth[0].t + run.config.start.static_s;
        let t_end = run
            .config
            .end
            .as_ref()
            .and_then(|e| e.t)
            .unwrap_or(truth[truth.len() - 1].t);
        let mids = segment_middles(&spans, t_move, t_end);
        let dpsi0 = wrap_pi((run.config.start.heading - truth[0].heading).to_radians());
        println!("seed {seed}: launch heading error {:+.4} deg", dpsi0.to_degrees());
        for (i, model) in [JunctionModel::Chapter, JunctionModel::Clone]
            .into_iter()
            .enumerate()
        {
            let cfg = FilterConfig {
                junction_model: model,
                ..a.cfg.clone()
            };
            let probe = Probe {
                spans: &spans,
                truth: &truth,
                mids: &mids,
                dpsi0,
                trace_s: a.trace_s,
                trace_from_s: a.trace_window_s.0,
                trace_until_s: a.trace_window_s.1,
            };
            let (seg, stats) = run_model(&run, &cfg, &probe);
            let cols: String = seg.iter().map(|(e, s)| format!(" {e:+.4}/{s:.4}")).collect();
            println!("  {model:?}: {stats}; heading error − launch error / σ per segment (deg):{cols}");
            sq[i] += seg.iter().map(|(e, _)| e * e).sum::<f64>() / seg.len().max(1) as f64;
        }
        n += 1.0;
        std::fs::remove_dir_all(&dir).ok();
    }
    println!(
        "rms over seeds of (heading error − launch error) at segment middles: chapter {:.4} deg, clone {:.4} deg",
        (sq[0] / n).sqrt(),
        (sq[1] / n).sqrt()
    );
}
