//! From a [`Scenario`] to the seed-free plan of a run: speed profile, geometry, and the
//! events along the path (junctions, markers, findings, landmarks). Everything here is
//! drawn from `geometry_seed`, never from the noise seed, so the same scenario gives the
//! same path whatever `--seed` is.

use crate::path::{Axis, Bump, Geometry, Roll, SpeedProfile};
use crate::scenario::{CorridorSpec, Kind, MotionSpec, PipeModelSpec, Scenario, TurnDirection};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// Peak of the quintic smoothstep's slope: a speed change Δv over T has peak
/// acceleration 1.875·Δv/T.
const SMOOTHSTEP_PEAK_SLOPE: f64 = 1.875;

/// A true junction: a bend, or a weld / floor bump, with its span.
#[derive(Debug, Clone, PartialEq)]
pub struct JunctionSpan {
    /// `bend`, `weld` or `bump`.
    pub kind: &'static str,
    pub s_start_m: f64,
    pub s_end_m: f64,
    pub t_start_s: f64,
    pub t_end_s: f64,
    pub heading_change_deg: f64,
    pub pitch_change_deg: f64,
}

/// An inspection finding at a true path length.
#[derive(Debug, Clone, PartialEq)]
pub struct Finding {
    pub id: String,
    pub kind: &'static str,
    pub clock: String,
    pub s_m: f64,
    pub t_s: f64,
}

/// A point of the path passed at `t_s` (AGM or landmark).
#[derive(Debug, Clone, PartialEq)]
pub struct Passage {
    pub id: String,
    pub s_m: f64,
    pub t_s: f64,
}

/// The seed-free plan of a run.
#[derive(Debug, Clone)]
pub struct Plan {
    pub speed: SpeedProfile,
    pub geom: Geometry,
    /// When the PIG comes to rest at the end (start of the end static period).
    pub t_motion_end_s: f64,
    /// End of the run.
    pub t_end_s: f64,
    /// Time-ordered by `t_start_s`.
    pub junctions: Vec<JunctionSpan>,
    pub agms: Vec<Passage>,
    pub findings: Vec<Finding>,
    pub landmarks: Vec<Passage>,
}

impl Plan {
    pub fn new(sc: &Scenario) -> Self {
        let first = Self::build(sc, 0.0);
        if sc.kind != Kind::Corridor {
            return first;
        }
        // The bump dips cost a few cm of travel; drive that much longer so the loop closes.
        let loop_m = first.geom.last_turn_end_m();
        Self::build(sc, loop_m - first.length_m())
    }

    fn build(sc: &Scenario, extra_m: f64) -> Self {
        let mut rng = ChaCha8Rng::seed_from_u64(sc.geometry_seed);
        let heading0 = sc.start.heading.to_radians();
        let mut speed = SpeedProfile::default();
        speed.push(sc.start.static_s, 0.0, false);
        let mut geom = Geometry::new(heading0, 0.0);
        let mut junctions = Vec::new();
        let mut findings = Vec::new();
        let mut agms = Vec::new();
        let mut landmarks = Vec::new();
        match sc.kind {
            Kind::Static => {}
            Kind::Pipeline => {
                let (m, p) = (sc.motion.as_ref().unwrap(), sc.pipe.as_ref().unwrap());
                plan_pipeline_speed(&mut speed, m, &mut rng);
                let length_m = speed.base_end_s_m();
                geom.roll = Roll {
                    c0_rad_per_m: m.roll_deg_per_m.to_radians(),
                    c1_rad_per_m: m.roll_amplitude_deg_per_m.to_radians(),
                    wavelength_m: m.roll_wavelength_m,
                };
                plan_pipe_bends(&mut geom, p, length_m, &mut rng);
                plan_bumps(
                    &mut geom,
                    length_m,
                    || p.joint_length_m + p.joint_jitter_m * rng.gen_range(-1.0..=1.0),
                    p.weld_length_m,
                    p.weld_bump_m,
                );
                findings = plan_findings(p, length_m, &mut rng);
                let spacing = sc.agm.as_ref().unwrap().spacing_m;
                agms = (1..)
                    .map(|k| k as f64 * spacing)
                    .take_while(|&s| s < length_m - 1.0)
                    .enumerate()
                    .map(|(i, s_m)| Passage {
                        id: format!("AGM{:02}", i + 1),
                        s_m,
                        t_s: 0.0,
                    })
                    .collect();
            }
            Kind::Corridor => {
                let c = sc.corridor.as_ref().unwrap();
                let loop_m = plan_corridor(&mut geom, &mut speed, c, extra_m);
                let (lo, hi) = (c.bump_spacing_min_m, c.bump_spacing_max_m);
                plan_bumps(
                    &mut geom,
                    loop_m - 1.0,
                    || rng.gen_range(lo..=hi),
                    c.bump_length_m,
                    c.bump_height_m,
                );
                landmarks = (0..c.landmarks)
                    .map(|k| Passage {
                        id: format!("L{}", k + 1),
                        s_m: (k as f64 + 0.5) / c.landmarks as f64 * loop_m,
                        t_s: 0.0,
                    })
                    .collect();
            }
        }
        let t_motion_end_s = speed.end_t_s();
        speed.push(sc.start.end_static_s, 0.0, false);
        let t_end_s = speed.end_t_s();
        let (dip_fraction, kind) = match sc.kind {
            Kind::Pipeline => (sc.pipe.as_ref().unwrap().weld_dip_fraction, "weld"),
            Kind::Corridor => (sc.corridor.as_ref().unwrap().bump_dip_fraction, "bump"),
            Kind::Static => (0.0, "bump"),
        };
        let min_dip_s = 12.0 / sc.rates.imu_hz;
        let bumps: Vec<Bump> = geom.bumps().to_vec();
        for b in &bumps {
            let Some(t0) = speed.time_at(b.s0_m, t_motion_end_s) else {
                continue;
            };
            let v = speed.eval(t0).1;
            let dur = (b.len_m / v.max(1e-3)).clamp(min_dip_s, 1.0);
            if dip_fraction > 0.0 && v > 0.05 {
                speed.add_dip(t0, dur, dip_fraction * v);
            }
            let t_pass = speed
                .time_at(b.s0_m + b.len_m, t_motion_end_s)
                .unwrap_or(t_motion_end_s);
            junctions.push(JunctionSpan {
                kind,
                s_start_m: b.s0_m,
                s_end_m: b.s0_m + b.len_m,
                t_start_s: t0,
                t_end_s: t_pass.max(t0 + dur),
                heading_change_deg: 0.0,
                pitch_change_deg: 0.0,
            });
        }
        let s_final = speed.eval(t_end_s).0;
        for t in geom.turns() {
            let s_end = t.s0_m + t.len_m();
            if s_end > s_final + 1e-3 {
                continue;
            }
            let (dh, dp) = match t.axis {
                Axis::Heading => (t.delta_rad.to_degrees(), 0.0),
                Axis::Pitch => (0.0, t.delta_rad.to_degrees()),
            };
            junctions.push(JunctionSpan {
                kind: "bend",
                s_start_m: t.s0_m,
                s_end_m: s_end,
                t_start_s: speed.time_at(t.s0_m, t_end_s).unwrap_or(t_end_s),
                t_end_s: speed.time_at(s_end, t_end_s).unwrap_or(t_end_s),
                heading_change_deg: dh,
                pitch_change_deg: dp,
            });
        }
        junctions.sort_by(|a, b| a.t_start_s.total_cmp(&b.t_start_s));
        let passage_time = |s_m: f64| speed.time_at(s_m, t_end_s);
        let keep_passed = |list: Vec<Passage>| -> Vec<Passage> {
            list.into_iter()
                .filter_map(|p| passage_time(p.s_m).map(|t_s| Passage { t_s, ..p }))
                .collect()
        };
        let agms = keep_passed(agms);
        let landmarks = keep_passed(landmarks);
        let findings = findings
            .into_iter()
            .filter_map(|f| passage_time(f.s_m).map(|t_s| Finding { t_s, ..f }))
            .collect();
        Self {
            speed,
            geom,
            t_motion_end_s,
            t_end_s,
            junctions,
            agms,
            findings,
            landmarks,
        }
    }

    /// True path length at the end of the run (m).
    pub fn length_m(&self) -> f64 {
        self.speed.eval(self.t_end_s).0
    }

    /// Surge phases (t0, duration) where the odometer wheels may slip.
    pub fn surges(&self) -> Vec<(f64, f64)> {
        self.speed
            .segments()
            .iter()
            .filter(|g| g.surge)
            .map(|g| (g.t0_s, g.dur_s))
            .collect()
    }

    /// Sorted times at which the kinematics change analytic piece.
    pub fn breakpoints_t(&self) -> Vec<f64> {
        let mut t = Vec::new();
        self.speed.breakpoints(&mut t);
        let mut s = Vec::new();
        self.geom.breakpoints_m(&mut s);
        t.extend(s.into_iter().filter_map(|s| self.speed.time_at(s, self.t_end_s)));
        t.sort_by(f64::total_cmp);
        t.dedup();
        t
    }
}

/// Speed changes of a pipeline run: random cruise speeds, stalls followed by surges, and
/// a stop at the target length or duration.
fn plan_pipeline_speed(p: &mut SpeedProfile, m: &MotionSpec, rng: &mut ChaCha8Rng) {
    let ramp = |dv: f64, accel: f64| (SMOOTHSTEP_PEAK_SLOPE * dv.abs() / accel).max(0.5);
    let t_start = p.end_t_s();
    let t_cap = if m.duration_s > 0.0 {
        t_start + m.duration_s
    } else {
        f64::INFINITY
    };
    loop {
        let (s_now, t_now, v_now) = (p.base_end_s_m(), p.end_t_s(), p.current_speed_mps());
        let v1 = rng.gen_range(m.speed_min_mps..=m.speed_max_mps);
        let t_ramp = ramp(v1 - v_now, m.accel_mps2);
        let cruise = rng.gen_range(m.cruise_min_s..=m.cruise_max_s);
        let t_stop = ramp(v1, m.accel_mps2);
        let s_ramp = 0.5 * (v_now + v1) * t_ramp;
        let s_plan = s_now + s_ramp + v1 * cruise + 0.5 * v1 * t_stop;
        let t_plan = t_now + t_ramp + cruise + t_stop;
        if s_plan >= m.length_m || t_plan >= t_cap {
            let by_length = (m.length_m - s_now - s_ramp - 0.5 * v1 * t_stop) / v1;
            let by_time = t_cap - t_now - t_ramp - t_stop;
            p.push(t_ramp, v1, false);
            p.push(by_length.min(by_time).max(0.0), v1, false);
            p.push(t_stop, 0.0, false);
            return;
        }
        p.push(t_ramp, v1, false);
        p.push(cruise, v1, false);
        let stall_probability = (m.stalls_per_km * v1 * cruise / 1000.0).min(1.0);
        if rng.gen_bool(stall_probability) {
            p.push(ramp(v1, m.surge_accel_mps2), 0.0, false);
            p.push(rng.gen_range(m.stall_min_s..=m.stall_max_s), 0.0, false);
            p.push(
                ramp(m.surge_speed_mps, m.surge_accel_mps2),
                m.surge_speed_mps,
                true,
            );
        }
    }
}

/// Field bends (a few degrees over 10–20 m) and factory bends (radius ≈ 3 D; 22.5°, 45°,
/// 90° horizontal; 22.5°, 45° vertical), pitch kept within ±max_pitch.
fn plan_pipe_bends(g: &mut Geometry, p: &PipeModelSpec, length_m: f64, rng: &mut ChaCha8Rng) {
    let per_km = p.field_bends_per_km + p.factory_bends_per_km;
    if per_km <= 0.0 {
        return;
    }
    let mean_gap_m = 1000.0 / per_km;
    let e = p.easement_fraction;
    let max_pitch = p.max_pitch_deg.to_radians();
    let mut s = 20.0;
    loop {
        s += (mean_gap_m * rng.gen_range(0.5..1.5)).max(5.0);
        let factory = rng.gen_bool(p.factory_bends_per_km / per_km);
        let mut axis = if rng.gen_bool(p.vertical_fraction) {
            Axis::Pitch
        } else {
            Axis::Heading
        };
        let sign = if rng.gen_bool(0.5) { 1.0 } else { -1.0 };
        let (delta, len) = if factory {
            let choices: &[f64] = if axis == Axis::Pitch {
                &[22.5, 45.0]
            } else {
                &[22.5, 45.0, 90.0]
            };
            let delta = choices[rng.gen_range(0..choices.len())].to_radians();
            let radius = p.factory_bend_radius_d * p.outer_diameter_m;
            (delta, delta * radius / (1.0 - e))
        } else {
            (
                rng.gen_range(0.5..=p.field_bend_max_deg).to_radians(),
                rng.gen_range(p.field_bend_min_length_m..=p.field_bend_max_length_m),
            )
        };
        if s + len > length_m - 5.0 {
            return;
        }
        let mut delta = sign * delta;
        if axis == Axis::Pitch {
            let pitch = g.final_angles().1;
            if (pitch + delta).abs() > max_pitch {
                delta = -delta;
            }
            if (pitch + delta).abs() > max_pitch {
                axis = Axis::Heading;
            }
        }
        g.push_turn(s, e * len, (1.0 - 2.0 * e) * len, delta, axis);
        s += len;
    }
}

/// Bumps (girth welds, floor protrusions) at gaps drawn by `next_gap`, up to `until_m`.
fn plan_bumps(g: &mut Geometry, until_m: f64, mut next_gap: impl FnMut() -> f64, len_m: f64, amp_m: f64) {
    let mut s = next_gap();
    while s + len_m < until_m {
        g.push_bump(Bump {
            s0_m: s,
            len_m,
            amp_m,
        });
        s += next_gap();
    }
}

fn plan_findings(p: &PipeModelSpec, length_m: f64, rng: &mut ChaCha8Rng) -> Vec<Finding> {
    const KINDS: [&str; 5] = ["metal_loss", "dent", "metal_loss", "lamination", "valve"];
    let n = (p.findings_per_km * length_m / 1000.0).round() as usize;
    if length_m < 50.0 {
        return Vec::new();
    }
    let mut s: Vec<f64> = (0..n).map(|_| rng.gen_range(20.0..length_m - 20.0)).collect();
    s.sort_by(f64::total_cmp);
    s.into_iter()
        .enumerate()
        .map(|(i, s_m)| Finding {
            id: format!("F{:04}", i + 1),
            kind: KINDS[rng.gen_range(0..KINDS.len())],
            clock: format!("{}:{:02}", rng.gen_range(1..=12), 15 * rng.gen_range(0..4)),
            s_m,
            t_s: 0.0,
        })
        .collect()
}

/// The corridor loop: four straights and four 90° eased corners (opposite sides equal,
/// so the loop closes), driven at constant speed from rest to rest. Returns its length.
fn plan_corridor(g: &mut Geometry, p: &mut SpeedProfile, c: &CorridorSpec, extra_m: f64) -> f64 {
    let e = c.easement_fraction;
    let quarter = std::f64::consts::FRAC_PI_2;
    let turn_len = quarter * c.turn_radius_m / (1.0 - e);
    let sign = match c.turn {
        TurnDirection::Right => 1.0,
        TurnDirection::Left => -1.0,
    };
    let mut s = 0.0;
    for side in [c.length_m, c.width_m, c.length_m, c.width_m] {
        s += side - turn_len;
        g.push_turn(
            s,
            e * turn_len,
            (1.0 - 2.0 * e) * turn_len,
            sign * quarter,
            Axis::Heading,
        );
        s += turn_len;
    }
    let t_ramp = SMOOTHSTEP_PEAK_SLOPE * c.speed_mps / c.accel_mps2;
    p.push(t_ramp, c.speed_mps, false);
    p.push(
        (s + extra_m - c.speed_mps * t_ramp) / c.speed_mps,
        c.speed_mps,
        false,
    );
    p.push(t_ramp, 0.0, false);
    s
}
