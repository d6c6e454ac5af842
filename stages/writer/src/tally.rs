//! `tally.csv`: the pipe tally, one row per joint between detected girth welds.
//!
//! Consumes the weld spans (from `junctions.csv` or any `(t_start, t_end, distance_start,
//! distance_end)` list) and the best track, streamed. Emits one [`TallyRow`] per joint:
//! joint 1 runs from the first track epoch to the first weld, joint k+1 from weld k to
//! weld k+1, the last one to the last epoch, so `joints = welds + 1` for welds inside the
//! track. A weld sits at the middle of its span in time; its distance and coordinates are
//! the track's, interpolated there.
//!
//! Curvature is the joint's mean: the change of the tangent between its two ends over its
//! length, κ_h = Δψ·cos θ̄ / L, κ_v = Δθ / L (ψ heading unwrapped, θ pitch, θ̄ the joint's
//! mean pitch; Frenet–Serret in heading/pitch form, integrated along the joint). A joint
//! with an end in a vertical run (a riser), where ψ is noise, takes κ from the angle
//! between its end tangents instead, κ = ∠(t₀, t₁) / L, κ_h = ±√(κ² − κ_v²). For a
//! uniform arc that is 1/R; for a joint holding a short factory bend (0.5 m of a 12 m
//! joint) it is bend angle / joint length whatever the bend's place in the joint, which a
//! least-squares slope of ψ(s) is not (a step of Δ at distance a into a joint of length L
//! has slope 6Δ·a(L−a)/L³: 1.5·Δ/L mid-joint, 0 at the ends). A 3D bend's own 1/R is not
//! resolvable at the track's epoch spacing and is no per-joint quantity. Bending strain
//! ε = κ·D/2 (beam theory, outer fibre) with κ = √(κ_h² + κ_v²).
//!
//! A junction is a weld when its span along the pipe is short and it turns little (a field
//! bend of under 2° is a junction too, but one metres long) or lies inside a bend's span
//! (a weld in a factory bend, whose reported turn is the bend's across the weld).

use crate::features::lerp_row;
use pignav_core::attitude::{wrap_deg_360, VERTICAL_PITCH_RAD};
use pignav_core::runfolder::{
    names, write_csv, CsvRecord, CsvRowReader, JunctionRow, TallyRow, TrajectoryRow,
};
use pignav_core::InputError;
use serde::{Deserialize, Serialize};
use std::path::Path;

/// Tally options (pignav.toml `[writer.tally]`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TallyConfig {
    /// A joint is flagged `bend` when its total curvature |κ| reaches this (1/km).
    /// Default 5 /km (radius 200 m: 3.5° over a 12 m joint). A 3D factory bend of a 6"
    /// line has κ ≈ 1/(3·0.168 m) ≈ 2000 /km, a field bend of 3° over 12 m ≈ 4.4 /km.
    pub bend_threshold_per_km: f64,
    /// A junction counts as a girth weld when both its heading and pitch change stay
    /// below this (deg); larger ones are bends and fall inside a joint (a short junction
    /// inside a bend's span is a weld whatever it turns). Default 2°.
    pub weld_max_angle_change_deg: f64,
    /// ... and its span along the pipe (m) stays below this; a field bend turning less than
    /// the angle limit spans metres. Default 2 m (a weld's jolt spans 0.1 m of path, the
    /// detector reports ≤ 0.5 m; the shortest field bends span ≥ 7 m).
    pub weld_max_span_m: f64,
}

impl Default for TallyConfig {
    fn default() -> Self {
        Self {
            bend_threshold_per_km: 5.0,
            weld_max_angle_change_deg: 2.0,
            weld_max_span_m: 2.0,
        }
    }
}

/// A detected girth weld: its span in time and log distance.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Weld {
    pub t_start: f64,
    pub t_end: f64,
    pub distance_start: f64,
    pub distance_end: f64,
}

impl From<&JunctionRow> for Weld {
    fn from(j: &JunctionRow) -> Self {
        Self {
            t_start: j.t_start,
            t_end: j.t_end,
            distance_start: j.distance_start,
            distance_end: j.distance_end,
        }
    }
}

impl Weld {
    fn t_mid(&self) -> f64 {
        0.5 * (self.t_start + self.t_end)
    }
}

/// The junctions that are welds, per `config`: short ones that turn little, and short
/// ones inside a turning junction's span (the detector reports a weld inside a bend as a
/// junction of its own, whose angle change is the bend's turn across the weld).
pub fn welds_from_junctions(junctions: &[JunctionRow], config: &TallyConfig) -> Vec<Weld> {
    let turns = |j: &JunctionRow| {
        j.heading_change.abs() >= config.weld_max_angle_change_deg
            || j.pitch_change.abs() >= config.weld_max_angle_change_deg
    };
    let bends: Vec<&JunctionRow> = junctions.iter().filter(|j| turns(j)).collect();
    let inside_a_bend = |j: &JunctionRow| {
        bends.iter().any(|b| {
            !std::ptr::eq(*b, j)
                && b.t_start <= j.t_start
                && j.t_end <= b.t_end
                && b.t_end - b.t_start > j.t_end - j.t_start
        })
    };
    junctions
        .iter()
        .filter(|j| (j.distance_end - j.distance_start).abs() < config.weld_max_span_m)
        .filter(|j| !turns(j) || inside_a_bend(j))
        .map(Weld::from)
        .collect()
}

/// What building a tally found.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct TallySummary {
    pub joints: usize,
    pub bends: usize,
    /// Welds outside the track's time span, left out.
    pub welds_outside_track: usize,
    /// Joints of no length: curvature reported as 0.
    pub degenerate_joints: usize,
    /// No outer diameter: every strain is 0.
    pub strain_unknown: bool,
}

/// Least-squares sums of y against s (s relative to the joint start for precision).
#[derive(Debug, Clone, Copy, Default)]
struct Fit {
    n: f64,
    s: f64,
    ss: f64,
    psi: f64,
    s_psi: f64,
    theta: f64,
    s_theta: f64,
}

impl Fit {
    fn add(&mut self, s: f64, psi: f64, theta: f64) {
        self.n += 1.0;
        self.s += s;
        self.ss += s * s;
        self.psi += psi;
        self.s_psi += s * psi;
        self.theta += theta;
        self.s_theta += s * theta;
    }

    /// Slopes (dψ/ds, dθ/ds) of the normal equations; `None` with no spread in s.
    fn slopes(&self) -> Option<(f64, f64)> {
        let sxx = self.ss - self.s * self.s / self.n;
        if self.n < 2.0 || sxx <= 1e-12 * self.ss.max(1.0) {
            return None;
        }
        let sxy = |sy: f64, y: f64| sy - self.s * y / self.n;
        Some((
            sxy(self.s_psi, self.psi) / sxx,
            sxy(self.s_theta, self.theta) / sxx,
        ))
    }
}

/// One joint being accumulated.
#[derive(Debug, Clone, Copy)]
struct OpenJoint {
    start: Epoch,
    fit: Fit,
}

/// A track epoch with its heading unwrapped along the run (radians).
#[derive(Debug, Clone, Copy)]
struct Epoch {
    row: TrajectoryRow,
    psi_rad: f64,
}

struct Builder {
    d_m: Option<f64>,
    config: TallyConfig,
    rows: Vec<TallyRow>,
    summary: TallySummary,
    open: Option<OpenJoint>,
}

impl Builder {
    fn add(&mut self, e: &Epoch) {
        if let Some(j) = &mut self.open {
            j.fit.add(
                e.row.distance - j.start.row.distance,
                e.psi_rad,
                e.row.pitch.to_radians(),
            );
        }
    }

    /// Ends the open joint at `end` and opens the next one there.
    fn close(&mut self, end: &Epoch, reopen: bool) {
        self.add(end);
        if let Some(j) = self.open.take() {
            let row = self.joint_row(&j, end);
            self.rows.push(row);
        }
        if reopen {
            self.open = Some(OpenJoint {
                start: *end,
                fit: Fit::default(),
            });
            self.add(end);
        }
    }

    fn joint_row(&mut self, j: &OpenJoint, end: &Epoch) -> TallyRow {
        let f = &j.fit;
        let start = &j.start.row;
        let length = end.row.distance - start.distance;
        // Heading and pitch of the joint: the fitted lines at the joint's middle, so that
        // uneven sampling (a stop, the weld points) does not pull them to one end.
        let (dpsi_fit, dtheta_fit) = f.slopes().unwrap_or((0.0, 0.0));
        let s_bar = f.s / f.n;
        let mean_psi = f.psi / f.n + dpsi_fit * (0.5 * length - s_bar);
        let mean_theta = f.theta / f.n + dtheta_fit * (0.5 * length - s_bar);
        // Mean curvature: the tangent's turn between the joint's ends over its length
        // (Frenet–Serret, κ_h = dψ/ds·cos θ, κ_v = dθ/ds, integrated over the joint).
        let (k_h, k_v) = if length > 1e-6 {
            let (theta0, theta1) = (start.pitch.to_radians(), end.row.pitch.to_radians());
            let dpsi = end.psi_rad - j.start.psi_rad;
            let k_v = (end.row.pitch - start.pitch).to_radians() / length;
            if theta0.abs().max(theta1.abs()) > VERTICAL_PITCH_RAD {
                let (t0, t1) = (tangent(j.start.psi_rad, theta0), tangent(end.psi_rad, theta1));
                let turn = t0.cross(&t1).norm().atan2(t0.dot(&t1));
                let k_h_abs = ((turn / length).powi(2) - k_v * k_v).max(0.0).sqrt();
                (k_h_abs.copysign(dpsi), k_v)
            } else {
                (dpsi * mean_theta.cos() / length, k_v)
            }
        } else {
            self.summary.degenerate_joints += 1;
            (0.0, 0.0)
        };
        let k = k_h.hypot(k_v);
        let bend = k * 1000.0 >= self.config.bend_threshold_per_km;
        self.summary.bends += usize::from(bend);
        // Outer-fibre bending strain ε = κ·D/2 (Euler–Bernoulli beam), in percent.
        let strain_pct = self.d_m.map_or(0.0, |d| k * d / 2.0 * 100.0);
        TallyRow {
            joint: self.rows.len() as u64 + 1,
            distance: start.distance,
            length,
            lat: start.lat,
            lon: start.lon,
            h: start.h,
            heading: wrap_deg_360(mean_psi.to_degrees()),
            pitch: mean_theta.to_degrees(),
            curv_h: k_h * 1000.0,
            curv_v: k_v * 1000.0,
            bend,
            strain_pct,
        }
    }
}

/// The unit tangent of the pipe in NED at heading `psi_rad`, pitch `theta_rad`.
fn tangent(psi_rad: f64, theta_rad: f64) -> nalgebra::Vector3<f64> {
    let (sp, cp) = psi_rad.sin_cos();
    let (st, ct) = theta_rad.sin_cos();
    nalgebra::Vector3::new(ct * cp, ct * sp, -st)
}

/// Builds the tally from `welds` (any order) and the time-ordered `track` file.
pub fn build_tally(
    welds: &[Weld],
    track: &Path,
    outer_diameter_m: Option<f64>,
    config: &TallyConfig,
) -> Result<(Vec<TallyRow>, TallySummary), InputError> {
    let mut weld_t: Vec<f64> = welds.iter().map(Weld::t_mid).filter(|t| t.is_finite()).collect();
    weld_t.sort_by(f64::total_cmp);
    let d_m = outer_diameter_m.filter(|d| d.is_finite() && *d > 0.0);
    let mut b = Builder {
        d_m,
        config: config.clone(),
        rows: Vec::new(),
        summary: TallySummary {
            strain_unknown: d_m.is_none(),
            welds_outside_track: welds.len() - weld_t.len(),
            ..Default::default()
        },
        open: None,
    };
    let mut reader = CsvRowReader::open(track)?;
    reader.map_columns(TrajectoryRow::HEADER, 0)?;
    let mut next_weld = 0;
    let mut prev: Option<Epoch> = None;
    while let Some(row) = reader.next_row() {
        let row = TrajectoryRow::parse(&row?)?;
        let Some(p) = prev else {
            // Welds before the track starts cannot be placed.
            while next_weld < weld_t.len() && weld_t[next_weld] < row.t {
                next_weld += 1;
                b.summary.welds_outside_track += 1;
            }
            let first = Epoch {
                row,
                psi_rad: row.heading.to_radians(),
            };
            b.open = Some(OpenJoint {
                start: first,
                fit: Fit::default(),
            });
            b.add(&first);
            prev = Some(first);
            continue;
        };
        let cur = Epoch {
            row,
            psi_rad: p.psi_rad + pignav_core::attitude::wrap_pi((row.heading - p.row.heading).to_radians()),
        };
        while next_weld < weld_t.len() && weld_t[next_weld] <= row.t {
            let w = lerp_row(&p.row, &row, weld_t[next_weld].max(p.row.t));
            let frac = if row.t > p.row.t {
                (w.t - p.row.t) / (row.t - p.row.t)
            } else {
                1.0
            };
            let at = Epoch {
                row: w,
                psi_rad: p.psi_rad + (cur.psi_rad - p.psi_rad) * frac,
            };
            b.close(&at, true);
            next_weld += 1;
        }
        b.add(&cur);
        prev = Some(cur);
    }
    let Some(last) = prev else {
        return Err(InputError::file(track, "no data rows: cannot build a tally"));
    };
    b.summary.welds_outside_track += weld_t.len() - next_weld;
    // The last epoch was already added; close without adding it twice.
    if let Some(j) = b.open.take() {
        let row = b.joint_row(&j, &last);
        b.rows.push(row);
    }
    b.summary.joints = b.rows.len();
    if b.summary.strain_unknown {
        tracing::warn!("run.toml [pipe] outer_diameter_m absent: tally strain_pct written as 0");
    }
    if b.summary.welds_outside_track > 0 {
        tracing::warn!(
            "{} welds lie outside the track's time span and were left out of the tally",
            b.summary.welds_outside_track
        );
    }
    Ok((b.rows, b.summary))
}

/// Builds the tally and writes it to `out` (atomically).
pub fn write_tally(
    welds: &[Weld],
    track: &Path,
    outer_diameter_m: Option<f64>,
    config: &TallyConfig,
    out: &Path,
) -> Result<TallySummary, InputError> {
    let (rows, summary) = build_tally(welds, track, outer_diameter_m, config)?;
    write_csv(out, &rows).map_err(|e| InputError::file(out, format!("cannot write: {e}")))?;
    Ok(summary)
}

/// `tally.csv` of a result folder from its `junctions.csv` (the weld-like ones, per
/// `config`) and its best track; `outer_diameter_m` is run.toml `[pipe] outer_diameter_m`.
pub fn tally_for_result(
    dir: &Path,
    outer_diameter_m: Option<f64>,
    config: &TallyConfig,
) -> Result<TallySummary, InputError> {
    let junctions: Vec<JunctionRow> = pignav_core::runfolder::read_all(&dir.join(names::JUNCTIONS))?;
    let welds = welds_from_junctions(&junctions, config);
    write_tally(
        &welds,
        &crate::best_track(dir),
        outer_diameter_m,
        config,
        &dir.join(names::TALLY),
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use pignav_core::runfolder::read_all;

    const STEP_M: f64 = 0.1;
    const SPEED_MPS: f64 = 2.0;
    const R_H_M: f64 = 100.0;
    const R_V_M: f64 = 50.0;
    const D_M: f64 = 0.1683;

    /// Heading (deg) and pitch (deg) of the synthetic line at distance s: straight to 24 m,
    /// a horizontal arc of radius 100 m across north from 24 to 36 m, a sag bend of radius
    /// 50 m from 36 to 48 m, straight on to 60 m.
    fn attitude_at(s: f64) -> (f64, f64) {
        let psi0 = 355f64.to_radians();
        let psi = psi0 + (s.clamp(24.0, 36.0) - 24.0) / R_H_M;
        let theta = (s.clamp(36.0, 48.0) - 36.0) / R_V_M;
        (wrap_deg_360(psi.to_degrees()), theta.to_degrees())
    }

    fn write_track(path: &Path, length_m: f64) {
        write_noisy_track(path, length_m, 0.0);
    }

    /// The line with a deterministic attitude ripple of `noise_deg` amplitude (a stand-in
    /// for estimation noise: period 0.7 m, incommensurate with the 12 m joints).
    fn write_noisy_track(path: &Path, length_m: f64, noise_deg: f64) {
        write_line(path, length_m, |s| {
            let (heading, pitch) = attitude_at(s);
            let ripple = noise_deg * (s * std::f64::consts::TAU / 0.7).sin();
            (wrap_deg_360(heading + ripple), pitch - ripple)
        });
    }

    /// A track sampled every `STEP_M` with heading and pitch (deg) from `attitude(s)`.
    fn write_line(path: &Path, length_m: f64, attitude: impl Fn(f64) -> (f64, f64)) {
        let n = (length_m / STEP_M).round() as usize;
        let rows: Vec<TrajectoryRow> = (0..=n)
            .map(|i| {
                let s = i as f64 * STEP_M;
                let (heading, pitch) = attitude(s);
                TrajectoryRow {
                    t: s / SPEED_MPS,
                    distance: s,
                    lat: 45.0 + s * 1e-5,
                    lon: -75.0,
                    h: 80.0,
                    heading,
                    pitch,
                    ..Default::default()
                }
            })
            .collect();
        pignav_core::runfolder::write_csv(path, &rows).unwrap();
    }

    fn weld_at(s: f64) -> Weld {
        let t = s / SPEED_MPS;
        Weld {
            t_start: t - 0.05,
            t_end: t + 0.05,
            distance_start: s - 0.1,
            distance_end: s + 0.1,
        }
    }

    #[test]
    fn arcs_give_their_curvature_and_strain() {
        let dir = tempfile::tempdir().unwrap();
        let track = dir.path().join("smoothed.csv");
        write_track(&track, 60.0);
        let welds: Vec<Weld> = [36.0, 12.0, 48.0, 24.0].map(weld_at).to_vec();
        let out = dir.path().join("tally.csv");
        let summary = write_tally(&welds, &track, Some(D_M), &TallyConfig::default(), &out).unwrap();
        let rows: Vec<TallyRow> = read_all(&out).unwrap();
        assert_eq!(rows.len(), welds.len() + 1);
        assert_eq!(summary.joints, 5);
        assert_eq!(summary.welds_outside_track, 0);
        for (k, r) in rows.iter().enumerate() {
            assert_eq!(r.joint, k as u64 + 1);
            // Upstream weld at 0, 12, 24, 36, 48 m; each joint 12 m long.
            assert!((r.distance - 12.0 * k as f64).abs() < 1e-9, "{r:?}");
            assert!((r.length - 12.0).abs() < 1e-9, "{r:?}");
            assert!((r.lat - (45.0 + r.distance * 1e-5)).abs() < 1e-12);
            let k_per_m = r.curv_h.hypot(r.curv_v) / 1000.0;
            // ε = κ·D/2, in percent.
            assert!((r.strain_pct - k_per_m * D_M / 2.0 * 100.0).abs() <= 1e-15 * r.strain_pct.max(1.0));
        }
        let kh = 1000.0 / R_H_M;
        let kv = 1000.0 / R_V_M;
        // Horizontal arc across north: 1/R within 1 %, no vertical curvature.
        assert!((rows[2].curv_h - kh).abs() < 0.01 * kh, "{:?}", rows[2]);
        assert!(rows[2].curv_v.abs() < 1e-9);
        assert!(rows[2].bend);
        // Its heading at mid-joint is 355° + 6 m / 100 m rad, wrapped.
        let mid = wrap_deg_360(355.0 + (0.06f64).to_degrees());
        assert!((rows[2].heading - mid).abs() < 1e-6, "{}", rows[2].heading);
        // Sag bend: 1/R_v, no horizontal curvature.
        assert!((rows[3].curv_v - kv).abs() < 0.01 * kv, "{:?}", rows[3]);
        assert!(rows[3].curv_h.abs() < 1e-9);
        assert!((rows[3].strain_pct - kv / 1000.0 * D_M / 2.0 * 100.0).abs() < 0.01 * rows[3].strain_pct);
        for r in [&rows[0], &rows[1], &rows[4]] {
            assert!(r.curv_h.abs() < 1e-9 && r.curv_v.abs() < 1e-9, "{r:?}");
            assert!(!r.bend);
        }
        assert_eq!(summary.bends, 2);
    }

    #[test]
    fn no_diameter_means_zero_strain_and_outside_welds_are_counted() {
        let dir = tempfile::tempdir().unwrap();
        let track = dir.path().join("smoothed.csv");
        write_track(&track, 60.0);
        let welds = [weld_at(-5.0), weld_at(30.0), weld_at(70.0)];
        let (rows, summary) = build_tally(&welds, &track, None, &TallyConfig::default()).unwrap();
        assert_eq!(rows.len(), 2);
        assert_eq!(summary.welds_outside_track, 2);
        assert!(summary.strain_unknown);
        assert!(rows.iter().all(|r| r.strain_pct == 0.0));
        assert!(rows[0].curv_h > 0.0);
    }

    #[test]
    fn bend_junctions_are_not_welds() {
        let j = |h: f64| JunctionRow {
            t_start: 1.0,
            t_end: 1.2,
            distance_start: 2.0,
            distance_end: 2.4,
            heading_change: h,
            pitch_change: 0.0,
        };
        let welds = welds_from_junctions(&[j(0.3), j(-45.0), j(1.5)], &TallyConfig::default());
        assert_eq!(welds.len(), 2);
        assert_eq!(welds[0], Weld::from(&j(0.3)));
    }

    #[test]
    fn empty_or_wrong_track_is_an_error_naming_the_file() {
        let dir = tempfile::tempdir().unwrap();
        let track = dir.path().join("smoothed.csv");
        std::fs::write(&track, TrajectoryRow::HEADER.join(",") + "\n").unwrap();
        let e = build_tally(&[], &track, None, &TallyConfig::default())
            .unwrap_err()
            .to_string();
        assert!(e.contains("smoothed.csv") && e.contains("no data rows"), "{e}");
        std::fs::write(&track, "t,x\n1,2\n").unwrap();
        let e = build_tally(&[], &track, None, &TallyConfig::default())
            .unwrap_err()
            .to_string();
        assert!(e.contains("smoothed.csv"), "{e}");
    }

    #[test]
    fn result_folder_tally_uses_the_weld_junctions_only() {
        let dir = tempfile::tempdir().unwrap();
        write_track(&dir.path().join(names::SMOOTHED), 60.0);
        let j = |s: f64, dh: f64| {
            let w = weld_at(s);
            JunctionRow {
                t_start: w.t_start,
                t_end: w.t_end,
                distance_start: w.distance_start,
                distance_end: w.distance_end,
                heading_change: dh,
                pitch_change: 0.0,
            }
        };
        write_csv(
            &dir.path().join(names::JUNCTIONS),
            &[j(12.0, 0.2), j(30.0, 6.9), j(48.0, -0.1)],
        )
        .unwrap();
        let summary = tally_for_result(dir.path(), Some(D_M), &TallyConfig::default()).unwrap();
        assert_eq!(summary.joints, 3);
        let rows: Vec<TallyRow> = read_all(&dir.path().join(names::TALLY)).unwrap();
        assert_eq!(
            rows.iter().map(|r| r.distance.round() as i64).collect::<Vec<_>>(),
            vec![0, 12, 48]
        );
        // The 12-48 m joint holds both arcs, so it is a bend.
        assert!(rows[1].bend && !rows[0].bend && !rows[2].bend);
    }

    #[test]
    fn curvature_survives_attitude_noise() {
        let dir = tempfile::tempdir().unwrap();
        let track = dir.path().join("smoothed.csv");
        // ±0.05° ripple on heading and pitch, about what a good smoother leaves.
        write_noisy_track(&track, 60.0, 0.05);
        let welds: Vec<Weld> = [12.0, 24.0, 36.0, 48.0].map(weld_at).to_vec();
        let (rows, _) = build_tally(&welds, &track, Some(D_M), &TallyConfig::default()).unwrap();
        let (kh, kv) = (1000.0 / R_H_M, 1000.0 / R_V_M);
        assert!((rows[2].curv_h - kh).abs() < 0.01 * kh, "{:?}", rows[2]);
        assert!((rows[3].curv_v - kv).abs() < 0.01 * kv, "{:?}", rows[3]);
        // Straight joints stay well under the bend threshold.
        for r in [&rows[0], &rows[1], &rows[4]] {
            assert!(r.curv_h.hypot(r.curv_v) < 0.5, "{r:?}");
            assert!(!r.bend);
        }
    }

    /// A 45° factory bend of radius 3 D (arc 0.40 m) turning right across north, starting
    /// `a_m` into the 12-24 m joint.
    fn bend_at(a_m: f64) -> impl Fn(f64) -> (f64, f64) {
        const ANGLE_DEG: f64 = 45.0;
        let arc_m = ANGLE_DEG.to_radians() * 3.0 * D_M;
        move |s| {
            let turned = ((s - 12.0 - a_m) / arc_m).clamp(0.0, 1.0) * ANGLE_DEG;
            (wrap_deg_360(340.0 + turned), 2.0)
        }
    }

    #[test]
    fn a_riser_bends_in_the_vertical_only_whatever_heading_its_vertical_run_shows() {
        // A 90° elbow down in joint 2 (12-24 m), a vertical joint 3, a 90° elbow back up to
        // level at the same heading in joint 4. In the vertical the heading is atan2 noise.
        let elbow = |s: f64, at: f64| ((s - at) / 0.8).clamp(0.0, 1.0) * 90.0;
        let attitude = |s: f64| {
            let pitch = -elbow(s, 17.0) + elbow(s, 41.0);
            let heading = if pitch < -89.0 {
                (s * 7919.0) % 360.0
            } else {
                340.0
            };
            (heading, pitch)
        };
        let dir = tempfile::tempdir().unwrap();
        let track = dir.path().join("smoothed.csv");
        write_line(&track, 48.0, attitude);
        let welds: Vec<Weld> = [12.0, 24.0, 36.0].map(weld_at).to_vec();
        let (rows, summary) = build_tally(&welds, &track, Some(D_M), &TallyConfig::default()).unwrap();
        assert_eq!(rows.len(), 4);
        let elbow_per_km = 90f64.to_radians() / 12.0 * 1000.0;
        for (r, sign) in [(&rows[1], -1.0), (&rows[3], 1.0)] {
            assert!(
                (r.curv_v - sign * elbow_per_km).abs() < 1e-9 * elbow_per_km,
                "{r:?}"
            );
            assert!(r.curv_h.abs() < 1e-6 * elbow_per_km, "{r:?}");
            let strain = elbow_per_km / 1000.0 * D_M / 2.0 * 100.0;
            assert!((r.strain_pct - strain).abs() < 1e-6 * strain, "{r:?}");
        }
        let vertical = &rows[2];
        assert!(vertical.curv_h.hypot(vertical.curv_v) < 1e-6, "{vertical:?}");
        assert_eq!(summary.bends, 2);
    }

    #[test]
    fn a_short_bend_counts_its_angle_over_the_joint_length_wherever_it_sits() {
        // Joint-mean curvature = 45° / 12 m, cos(2°) of it horizontal, for the bend near
        // either weld or mid-joint (a least-squares slope of ψ(s) gives 6Δ·a(L−a)/L³: 46 %
        // of that at a = 1 m, 150 % mid-joint).
        let want = 45f64.to_radians() * 2f64.to_radians().cos() / 12.0 * 1000.0;
        for a_m in [0.7, 5.8, 10.9] {
            let dir = tempfile::tempdir().unwrap();
            let track = dir.path().join("smoothed.csv");
            write_line(&track, 36.0, bend_at(a_m));
            let welds: Vec<Weld> = [12.0, 24.0].map(weld_at).to_vec();
            let (rows, summary) = build_tally(&welds, &track, Some(D_M), &TallyConfig::default()).unwrap();
            assert_eq!(rows.len(), 3);
            let r = &rows[1];
            assert!(
                (r.curv_h - want).abs() < 1e-6 * want,
                "bend at {a_m} m: {r:?}, want {want}"
            );
            assert!(r.curv_v.abs() < 1e-9, "{r:?}");
            assert!(r.bend && !rows[0].bend && !rows[2].bend);
            assert_eq!(summary.bends, 1);
            for straight in [&rows[0], &rows[2]] {
                assert!(straight.curv_h.abs() < 1e-9, "{straight:?}");
            }
        }
    }

    #[test]
    fn a_long_junction_under_the_angle_limit_is_a_field_bend_not_a_weld() {
        let j = |span_m: f64| JunctionRow {
            t_start: 100.0,
            t_end: 100.0 + span_m / 2.0,
            distance_start: 200.0,
            distance_end: 200.0 + span_m,
            heading_change: -1.6,
            pitch_change: 0.0,
        };
        // The 0.45 m span is the longest weld the detector reported on pipeline-short; the
        // 7.8 m one a 0.6° field bend it reported there.
        let welds = welds_from_junctions(&[j(0.06), j(0.45), j(7.8), j(10.8)], &TallyConfig::default());
        assert_eq!(welds, vec![Weld::from(&j(0.06)), Weld::from(&j(0.45))]);
    }

    #[test]
    fn a_weld_inside_a_factory_bend_is_a_weld() {
        // As the detector reported them on a simulated 45° bend with a weld 0.2 m into it:
        // the bend over 0.29 s, the weld inside it turning 20° across its 0.07 s.
        let bend = JunctionRow {
            t_start: 321.0075,
            t_end: 321.295,
            distance_start: 671.776,
            distance_end: 672.532,
            heading_change: 45.0,
            pitch_change: 0.0,
        };
        let weld = JunctionRow {
            t_start: 321.135,
            t_end: 321.2025,
            distance_start: 672.111,
            distance_end: 672.286,
            heading_change: 19.96,
            pitch_change: 0.0,
        };
        let lone = JunctionRow {
            t_start: 400.0,
            t_end: 400.07,
            ..weld
        };
        let welds = welds_from_junctions(&[bend, weld, lone], &TallyConfig::default());
        assert_eq!(
            welds,
            vec![Weld::from(&weld)],
            "the bend and a lone 20° turn are no welds"
        );
    }
}
