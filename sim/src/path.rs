//! The analytic path: speed profile s(t), geometry ψ(s), θ(s) with eased curvature,
//! roll φ(s), and vertical bumps at welds or floor protrusions. Every quantity and the
//! derivatives the kinematics need are closed-form, so the strapdown quantities derived
//! from them are exact, not finite-differenced.

use crate::shape::{pulse, pulse_integral, smoothstep, smoothstep_integral, PULSE_AREA};

/// One speed transition (or a constant-speed phase when `v0_mps == v1_mps`):
/// ṡ = v0 + (v1 − v0)·S((t − t0)/dur), S the quintic smoothstep.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SpeedSegment {
    pub t0_s: f64,
    pub dur_s: f64,
    pub v0_mps: f64,
    pub v1_mps: f64,
    /// Path length at `t0_s`.
    pub s0_m: f64,
    /// An acceleration out of a stall: the odometer wheels may slip.
    pub surge: bool,
}

impl SpeedSegment {
    fn eval(&self, t_s: f64) -> (f64, f64, f64) {
        let tau = t_s - self.t0_s;
        let dv = self.v1_mps - self.v0_mps;
        if self.dur_s <= 0.0 || dv == 0.0 {
            return (self.s0_m + self.v0_mps * tau, self.v0_mps, 0.0);
        }
        let x = tau / self.dur_s;
        let (sm, sm1, _) = smoothstep(x);
        (
            self.s0_m + self.v0_mps * tau + dv * self.dur_s * smoothstep_integral(x),
            self.v0_mps + dv * sm,
            dv / self.dur_s * sm1,
        )
    }

    pub fn end_s(&self) -> f64 {
        self.t0_s + self.dur_s
    }
}

/// A short speed dip (axial jolt at a weld or bump): ṡ −= amp·P((t − t0)/dur).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SpeedDip {
    pub t0_s: f64,
    pub dur_s: f64,
    pub amp_mps: f64,
    /// Path length lost to all earlier dips.
    deficit_before_m: f64,
}

/// s(t), ṡ(t), s̈(t): contiguous segments plus dips. C2 in ṡ everywhere.
#[derive(Debug, Clone, Default)]
pub struct SpeedProfile {
    segments: Vec<SpeedSegment>,
    dips: Vec<SpeedDip>,
}

impl SpeedProfile {
    /// Appends a phase of `dur_s` that goes from the current speed to `v1_mps`.
    pub fn push(&mut self, dur_s: f64, v1_mps: f64, surge: bool) {
        let (t0_s, s0_m, v0_mps) = match self.segments.last() {
            Some(last) => {
                let (s, v, _) = last.eval(last.end_s());
                (last.end_s(), s, v)
            }
            None => (0.0, 0.0, 0.0),
        };
        self.segments.push(SpeedSegment {
            t0_s,
            dur_s,
            v0_mps,
            v1_mps,
            s0_m,
            surge,
        });
    }

    /// End of the last phase (s).
    pub fn end_t_s(&self) -> f64 {
        self.segments.last().map_or(0.0, SpeedSegment::end_s)
    }

    /// Path length at the end without dips (m).
    pub fn base_end_s_m(&self) -> f64 {
        self.base(self.end_t_s()).0
    }

    pub fn current_speed_mps(&self) -> f64 {
        self.segments.last().map_or(0.0, |s| s.v1_mps)
    }

    pub fn segments(&self) -> &[SpeedSegment] {
        &self.segments
    }

    pub fn dips(&self) -> &[SpeedDip] {
        &self.dips
    }

    fn base(&self, t_s: f64) -> (f64, f64, f64) {
        let i = self.segments.partition_point(|g| g.t0_s <= t_s);
        match i {
            0 => (0.0, 0.0, 0.0),
            _ => {
                let g = &self.segments[i - 1];
                if t_s <= g.end_s() {
                    g.eval(t_s)
                } else {
                    let (s, v, _) = g.eval(g.end_s());
                    (s + v * (t_s - g.end_s()), v, 0.0)
                }
            }
        }
    }

    /// Adds a dip starting at `t0_s`; dips must be added in time order and not overlap.
    pub fn add_dip(&mut self, t0_s: f64, dur_s: f64, amp_mps: f64) {
        let deficit_before_m = self
            .dips
            .last()
            .map_or(0.0, |d| d.deficit_before_m + d.amp_mps * d.dur_s * PULSE_AREA);
        self.dips.push(SpeedDip {
            t0_s,
            dur_s,
            amp_mps,
            deficit_before_m,
        });
    }

    /// (s, ṡ, s̈) at `t_s`.
    pub fn eval(&self, t_s: f64) -> (f64, f64, f64) {
        let (mut s, mut v, mut a) = self.base(t_s);
        let j = self.dips.partition_point(|d| d.t0_s <= t_s);
        if j > 0 {
            let d = &self.dips[j - 1];
            let x = (t_s - d.t0_s) / d.dur_s;
            let (p, p1, _) = pulse(x);
            s -= d.deficit_before_m + d.amp_mps * d.dur_s * pulse_integral(x);
            v -= d.amp_mps * p;
            a -= d.amp_mps / d.dur_s * p1;
        }
        (s, v, a)
    }

    /// First time at which the path length reaches `s_m` (bisection; s(t) never
    /// decreases). `None` if it is never reached before `t_max_s`.
    pub fn time_at(&self, s_m: f64, t_max_s: f64) -> Option<f64> {
        if self.eval(t_max_s).0 < s_m {
            return None;
        }
        let (mut lo, mut hi) = (0.0, t_max_s);
        for _ in 0..200 {
            let mid = 0.5 * (lo + hi);
            if mid <= lo || mid >= hi {
                break;
            }
            if self.eval(mid).0 >= s_m {
                hi = mid;
            } else {
                lo = mid;
            }
        }
        Some(hi)
    }

    /// Times at which ṡ stops being analytic in one piece (segment and dip ends): the
    /// increment quadrature splits there.
    pub fn breakpoints(&self, out: &mut Vec<f64>) {
        for g in &self.segments {
            out.extend([g.t0_s, g.end_s()]);
        }
        for d in &self.dips {
            out.extend([d.t0_s, d.t0_s + d.dur_s]);
        }
    }
}

/// Which Euler angle a turn changes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Axis {
    /// Horizontal bend: heading.
    Heading,
    /// Vertical bend: pitch.
    Pitch,
}

/// A bend with curvature easements: curvature rises by a smoothstep over `ease_m`,
/// holds `kappa` over `hold_m`, falls by a smoothstep over `ease_m`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Turn {
    pub s0_m: f64,
    pub ease_m: f64,
    pub hold_m: f64,
    /// Total angle change (rad).
    pub delta_rad: f64,
    pub axis: Axis,
    heading_before_rad: f64,
    pitch_before_rad: f64,
}

impl Turn {
    pub fn len_m(&self) -> f64 {
        2.0 * self.ease_m + self.hold_m
    }

    /// Peak curvature (rad/m): the total angle is κ·(ease + hold).
    pub fn kappa_max(&self) -> f64 {
        self.delta_rad / (self.ease_m + self.hold_m)
    }

    /// Angle change so far and curvature at path length `s_m` (inside or past the turn).
    fn eval(&self, s_m: f64) -> (f64, f64) {
        let k = self.kappa_max();
        let (e, c) = (self.ease_m, self.hold_m);
        let x = s_m - self.s0_m;
        if x <= 0.0 {
            (0.0, 0.0)
        } else if x < e {
            (k * e * smoothstep_integral(x / e), k * smoothstep(x / e).0)
        } else if x < e + c {
            (k * (0.5 * e + (x - e)), k)
        } else if x < 2.0 * e + c {
            let y = (x - e - c) / e;
            (
                k * (0.5 * e + c + e * (0.5 - smoothstep_integral(1.0 - y))),
                k * smoothstep(1.0 - y).0,
            )
        } else {
            (self.delta_rad, 0.0)
        }
    }
}

/// A vertical (NED up) C4 bump of the centreline: δ(s) = amp·P((s − s0)/len).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Bump {
    pub s0_m: f64,
    pub len_m: f64,
    pub amp_m: f64,
}

/// Roll about the pipe axis as a function of path length: φ'(s) = c0 + c1·sin(2πs/λ).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Roll {
    pub c0_rad_per_m: f64,
    pub c1_rad_per_m: f64,
    pub wavelength_m: f64,
}

impl Roll {
    /// (φ, dφ/ds).
    fn eval(&self, s_m: f64) -> (f64, f64) {
        if self.c1_rad_per_m == 0.0 || self.wavelength_m <= 0.0 {
            return (self.c0_rad_per_m * s_m, self.c0_rad_per_m);
        }
        let w = std::f64::consts::TAU / self.wavelength_m;
        (
            self.c0_rad_per_m * s_m + self.c1_rad_per_m / w * (1.0 - (w * s_m).cos()),
            self.c0_rad_per_m + self.c1_rad_per_m * (w * s_m).sin(),
        )
    }
}

/// Geometry sample at a path length.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct GeomSample {
    pub heading_rad: f64,
    pub pitch_rad: f64,
    pub roll_rad: f64,
    /// dψ/ds, dθ/ds, dφ/ds (rad/m).
    pub dheading: f64,
    pub dpitch: f64,
    pub droll: f64,
    /// Vertical bump δ (up, m), dδ/ds, d²δ/ds².
    pub bump_m: f64,
    pub dbump: f64,
    pub ddbump: f64,
}

/// Seed-free path geometry: turns (non-overlapping, in order), bumps, roll.
#[derive(Debug, Clone)]
pub struct Geometry {
    heading0_rad: f64,
    pitch0_rad: f64,
    turns: Vec<Turn>,
    bumps: Vec<Bump>,
    pub roll: Roll,
}

impl Geometry {
    pub fn new(heading0_rad: f64, pitch0_rad: f64) -> Self {
        Self {
            heading0_rad,
            pitch0_rad,
            turns: Vec::new(),
            bumps: Vec::new(),
            roll: Roll::default(),
        }
    }

    /// Heading and pitch after the last turn.
    pub fn final_angles(&self) -> (f64, f64) {
        self.turns
            .last()
            .map_or((self.heading0_rad, self.pitch0_rad), |t| match t.axis {
                Axis::Heading => (t.heading_before_rad + t.delta_rad, t.pitch_before_rad),
                Axis::Pitch => (t.heading_before_rad, t.pitch_before_rad + t.delta_rad),
            })
    }

    /// End of the last turn (m).
    pub fn last_turn_end_m(&self) -> f64 {
        self.turns.last().map_or(0.0, |t| t.s0_m + t.len_m())
    }

    /// Appends a turn starting at `s0_m` (after the previous one ends).
    pub fn push_turn(&mut self, s0_m: f64, ease_m: f64, hold_m: f64, delta_rad: f64, axis: Axis) {
        debug_assert!(s0_m >= self.last_turn_end_m());
        let (heading_before_rad, pitch_before_rad) = self.final_angles();
        self.turns.push(Turn {
            s0_m,
            ease_m,
            hold_m,
            delta_rad,
            axis,
            heading_before_rad,
            pitch_before_rad,
        });
    }

    /// Appends a bump (in path-length order, non-overlapping).
    pub fn push_bump(&mut self, bump: Bump) {
        self.bumps.push(bump);
    }

    pub fn turns(&self) -> &[Turn] {
        &self.turns
    }

    pub fn bumps(&self) -> &[Bump] {
        &self.bumps
    }

    pub fn eval(&self, s_m: f64) -> GeomSample {
        let mut g = GeomSample {
            heading_rad: self.heading0_rad,
            pitch_rad: self.pitch0_rad,
            ..Default::default()
        };
        let i = self.turns.partition_point(|t| t.s0_m <= s_m);
        if i > 0 {
            let t = &self.turns[i - 1];
            let (angle, kappa) = t.eval(s_m);
            g.heading_rad = t.heading_before_rad;
            g.pitch_rad = t.pitch_before_rad;
            match t.axis {
                Axis::Heading => {
                    g.heading_rad += angle;
                    g.dheading = kappa;
                }
                Axis::Pitch => {
                    g.pitch_rad += angle;
                    g.dpitch = kappa;
                }
            }
        }
        let j = self.bumps.partition_point(|b| b.s0_m <= s_m);
        if j > 0 {
            let b = &self.bumps[j - 1];
            let (p, p1, p2) = pulse((s_m - b.s0_m) / b.len_m);
            g.bump_m = b.amp_m * p;
            g.dbump = b.amp_m * p1 / b.len_m;
            g.ddbump = b.amp_m * p2 / (b.len_m * b.len_m);
        }
        let (r, dr) = self.roll.eval(s_m);
        g.roll_rad = r;
        g.droll = dr;
        g
    }

    /// Path lengths where the geometry changes analytic piece.
    pub fn breakpoints_m(&self, out: &mut Vec<f64>) {
        for t in &self.turns {
            out.extend([
                t.s0_m,
                t.s0_m + t.ease_m,
                t.s0_m + t.ease_m + t.hold_m,
                t.s0_m + t.len_m(),
            ]);
        }
        for b in &self.bumps {
            out.extend([b.s0_m, b.s0_m + b.len_m]);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn turn_reaches_its_angle_with_continuous_curvature() {
        let mut g = Geometry::new(0.0, 0.0);
        g.push_turn(10.0, 0.5, 1.0, std::f64::consts::FRAC_PI_2, Axis::Heading);
        let end = g.eval(12.0 + 1e-9);
        assert!((end.heading_rad - std::f64::consts::FRAC_PI_2).abs() < 1e-15);
        // Heading is the integral of curvature: check by Simpson over the turn.
        let n = 2000;
        let h = 2.0 / n as f64;
        let mut sum = 0.0;
        for i in 0..=n {
            let w = if i == 0 || i == n {
                1.0
            } else if i % 2 == 1 {
                4.0
            } else {
                2.0
            };
            sum += w * g.eval(10.0 + i as f64 * h).dheading;
        }
        assert!((sum * h / 3.0 - std::f64::consts::FRAC_PI_2).abs() < 1e-10);
        // Curvature is continuous at every breakpoint.
        for s in [10.0, 10.5, 11.5, 12.0] {
            let a = g.eval(s - 1e-9).dheading;
            let b = g.eval(s + 1e-9).dheading;
            assert!((a - b).abs() < 1e-6, "kink at {s}: {a} vs {b}");
        }
    }

    #[test]
    fn speed_profile_integrates_and_inverts() {
        let mut p = SpeedProfile::default();
        p.push(5.0, 0.0, false);
        p.push(2.0, 2.0, false);
        p.push(10.0, 2.0, false);
        p.push(2.0, 0.0, false);
        // 2 s ramp covers v·T/2 = 2 m each way, 20 m cruise.
        assert!((p.base_end_s_m() - 24.0).abs() < 1e-12);
        p.add_dip(9.0, 0.05, 0.1);
        let (s_end, v_end, _) = p.eval(19.0);
        assert!((s_end - (24.0 - 0.1 * 0.05 * PULSE_AREA)).abs() < 1e-12);
        assert!(v_end.abs() < 1e-15);
        let t = p.time_at(12.0, 19.0).unwrap();
        assert!((p.eval(t).0 - 12.0).abs() < 1e-9);
    }
}
