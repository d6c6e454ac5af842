//! The bend guard: a check, inside a held straight segment, that the gyros agree the
//! pipe is straight.
//!
//! The holds take the pipe between two detected bends as straight. A field bend the
//! detector misses (a 1.5° bend over 20 m turns at 0.5 mrad/s at 0.4 m/s, under its
//! 1.5 mrad/s floor) is then held straight: each epoch's hold is a small step the χ² gate
//! passes, and the holds turn the bend into gyro bias (70 % of its rate within 30 s). On
//! a 600 s run at 0.2–0.4 m/s that made the smoothed track 26× worse than no holds.
//!
//! The guard turns the pipe axis by the gyros alone over trailing windows (up to
//! [`MARKS`] × `mark_every_s` back), each without what the holds taught the gyro bias
//! since the window began (put back into the rate); their corrections of the attitude are
//! not integrated. Each window's deflection is compared with what the gyros' noise, the
//! bias's uncertainty then and the PIG's wobble allow. Past it, the segment was not
//! straight: the filter takes back what the holds did over the window (the attitude goes
//! to the gyros' axis with every other update's correction kept, the bias loses the
//! holds' share; [`crate::Ekf::update_junction_hold`]), holds nothing until the pipe has
//! been straight for a probation, and then starts a new hold. The windows are bounded
//! because over a whole segment the bias the launcher left hides a bend (on the slow run
//! the gyro-only axis had drifted 0.8° in 520 s before its bend); the holds learn the
//! bias, so a window's start knows it well.

use nalgebra::{Matrix3, Vector3};
use serde::{Deserialize, Serialize};

/// Window starts kept.
pub const MARKS: usize = 8;

/// The gyros' noise model of the axis deflection, per axis across the pipe.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct DeflectionNoise {
    /// Angle random walk density N² (rad²/s).
    pub arw_rad2_per_s: f64,
    /// Gauss–Markov bias rate-random-walk density 2σ²/τ (rad²/s³).
    pub bias_rw_rad2_per_s3: f64,
    /// Deflection the pipe's own straightness and the PIG's wobble allow (rad²).
    pub wobble_rad2: f64,
}

/// Running sums since the hold started, over epochs k: the rotation of the navigation
/// frame's vectors by the compensated gyros across the axis, Σ P_k C_k ω_k Δt; the same
/// operator's Σ P_k C_k Δt and Σ P_k C_k B_k Δt, with P_k = I − u_k u_kᵀ (across the
/// body-x axis u_k) and B_k the gyro bias the holds fed back since the start. The roll
/// (many radians along u) is projected out epoch by epoch, where the axis is known.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct GuardSums {
    pub t_s: f64,
    pub rotation: [f64; 3],
    pub operator: [f64; 9],
    pub operator_bias: [f64; 3],
    /// B at this time (rad/s, body).
    pub hold_bias_rad_s: [f64; 3],
    /// The attitude corrections ψ (NED, rad) every other update fed back since the start.
    pub other_attitude_rad: [f64; 3],
    /// The holds' attitude correction in the current epoch, not yet fed back.
    pub hold_attitude_pending_rad: [f64; 3],
    /// The nominal body-x axis (NED) at this time.
    pub axis_ned: [f64; 3],
    /// Variance of the bias across the axis then (rad²/s²): the larger of body y and z.
    pub bias_var_rad2_s2: f64,
}

/// What a window found.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Deflection {
    /// The window's start.
    pub from: GuardSums,
    /// Rotation across the axis over the window (rad, NED), with the start's bias.
    pub rotation: Vector3<f64>,
    /// |rotation|² / variance.
    pub statistic: f64,
}

/// The sums now and the window starts.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct BendGuard {
    pub now: GuardSums,
    pub marks: [GuardSums; MARKS],
    /// Marks set (the newest at `(n_marks − 1) % MARKS`).
    pub n_marks: usize,
    pub mark_every_s: f64,
}

impl BendGuard {
    /// A guard from `t_s`, the pipe axis then `axis_ned` (unit, NED).
    pub fn start(t_s: f64, axis_ned: &Vector3<f64>, bias_var_rad2_s2: f64, mark_every_s: f64) -> Self {
        let now = GuardSums {
            t_s,
            axis_ned: (*axis_ned).into(),
            bias_var_rad2_s2,
            ..GuardSums::default()
        };
        let mut marks = [GuardSums::default(); MARKS];
        marks[0] = now;
        Self {
            now,
            marks,
            n_marks: 1,
            mark_every_s,
        }
    }

    /// Books what a hold update changed in the error state: attitude ψ and gyro bias.
    pub fn add_hold_correction(&mut self, attitude_rad: &Vector3<f64>, gyro_bias_rad_s: &Vector3<f64>) {
        let n = &mut self.now;
        n.hold_attitude_pending_rad = (Vector3::from(n.hold_attitude_pending_rad) + attitude_rad).into();
        n.hold_bias_rad_s = (Vector3::from(n.hold_bias_rad_s) + gyro_bias_rad_s).into();
    }

    /// Books the epoch's attitude correction fed back (every update's); what is not the
    /// holds' is kept as the other updates'.
    pub fn add_feedback(&mut self, attitude_rad: &Vector3<f64>) {
        let n = &mut self.now;
        let other = attitude_rad - Vector3::from(n.hold_attitude_pending_rad);
        n.other_attitude_rad = (Vector3::from(n.other_attitude_rad) + other).into();
        n.hold_attitude_pending_rad = [0.0; 3];
    }

    /// Adds one epoch ending at `t_s`: `rate_nb` is its mean compensated body rate less the
    /// navigation frame's rotation (ω_nb^b = ω_ib^b − C_n^b ω_in^n, Groves eq. 5.35),
    /// `c_bn` the attitude then and `axis_ned` the pipe axis (unit; the IMU's x unless it
    /// is misaligned on the tool, which rolls about the pipe's axis, not the IMU's). Over
    /// Δt the rate turns C_b^n by R(C_b^n ω Δt) on the left
    /// (C R(θ) = R(Cθ) C). `bias_var` is the bias's variance across the axis now, kept
    /// with a mark if one is due.
    pub fn add_epoch(
        &mut self,
        t_s: f64,
        c_bn: &Matrix3<f64>,
        axis_ned: &Vector3<f64>,
        rate_nb_rad_s: &Vector3<f64>,
        dt_s: f64,
        bias_var_rad2_s2: f64,
    ) {
        let u = *axis_ned;
        // Across the epoch's mean axis: a roll of φ projected with the end's axis leaves
        // φ·Δu/2 in the deflection, which a rolling PIG sums over a bend.
        let mid = (u + Vector3::from(self.now.axis_ned)).normalize();
        let across = (Matrix3::identity() - mid * mid.transpose()) * c_bn * dt_s;
        let n = &mut self.now;
        let rotation = Vector3::from(n.rotation) + across * rate_nb_rad_s;
        let operator = Matrix3::from_column_slice(&n.operator) + across;
        let operator_bias = Vector3::from(n.operator_bias) + across * Vector3::from(n.hold_bias_rad_s);
        n.rotation = rotation.into();
        n.operator.copy_from_slice(operator.as_slice());
        n.operator_bias = operator_bias.into();
        n.t_s = t_s;
        n.axis_ned = u.into();
        n.bias_var_rad2_s2 = bias_var_rad2_s2;
        let newest = self.marks[(self.n_marks - 1) % MARKS];
        if t_s - newest.t_s >= self.mark_every_s - 1e-9 {
            self.marks[self.n_marks % MARKS] = self.now;
            self.n_marks += 1;
        }
    }

    /// Rotation across the axis from `from` to now with `from`'s bias:
    /// Σ P C (ω + B_k − B_from) Δt = ΔΣPCω + ΔΣPCB − (ΔΣPC) B_from.
    fn rotation_since(&self, from: &GuardSums) -> Vector3<f64> {
        let (a, b) = (&self.now, from);
        let d_operator = Matrix3::from_column_slice(&a.operator) - Matrix3::from_column_slice(&b.operator);
        Vector3::from(a.rotation) - Vector3::from(b.rotation)
            + (Vector3::from(a.operator_bias) - Vector3::from(b.operator_bias))
            - d_operator * Vector3::from(b.hold_bias_rad_s)
    }

    /// Variance, per axis across the pipe, of a straight pipe's deflection over T from
    /// `from`: the wobble, the angle random walk N²T, the start's bias error σ_b²T², and
    /// the bias's random walk qT³/3 (the integral of a random-walk rate).
    pub fn deflection_var(noise: &DeflectionNoise, from: &GuardSums, t_s: f64) -> f64 {
        let dt = (t_s - from.t_s).max(0.0);
        noise.wobble_rad2
            + noise.arw_rad2_per_s * dt
            + from.bias_var_rad2_s2 * dt * dt
            + noise.bias_rw_rad2_per_s3 * dt * dt * dt / 3.0
    }

    /// The window whose deflection is the most significant, if any is past `chi2`
    /// (2 degrees of freedom) of its variance and past `min_rad`: the pipe turned.
    pub fn turned(&self, noise: &DeflectionNoise, chi2: f64, min_rad: f64) -> Option<Deflection> {
        let kept = self.n_marks.min(MARKS);
        (0..kept)
            .map(|i| {
                let from = self.marks[i];
                let rotation = self.rotation_since(&from);
                let statistic = rotation.norm_squared() / Self::deflection_var(noise, &from, self.now.t_s);
                Deflection {
                    from,
                    rotation,
                    statistic,
                }
            })
            .filter(|d| d.rotation.norm() > min_rad && d.statistic > chi2)
            .max_by(|a, b| a.statistic.total_cmp(&b.statistic))
    }
}

impl Deflection {
    /// The rotation that takes the pipe axis `axis_ned` onto the one the gyros turned the window's
    /// start axis to, corrected as every update but the holds corrected it (ψ rotates
    /// by R(−ψ)), across the axis (no roll): what undoes the holds. `now` is the guard's
    /// sums at the same time.
    pub fn axis_correction(&self, axis_ned: &Vector3<f64>, now: &GuardSums) -> Vector3<f64> {
        let start = Vector3::from(self.from.axis_ned);
        let others = Vector3::from(now.other_attitude_rad) - Vector3::from(self.from.other_attitude_rad);
        let gyros = start + self.rotation.cross(&start);
        let free = gyros - others.cross(&gyros);
        let nominal = *axis_ned;
        let s = nominal.cross(&free);
        if s.norm() < 1e-15 {
            return Vector3::zeros();
        }
        s / s.norm() * s.norm().atan2(nominal.dot(&free))
    }

    /// The gyro bias the holds fed back over the window (rad/s, body).
    pub fn hold_bias(&self, now: &GuardSums) -> Vector3<f64> {
        Vector3::from(now.hold_bias_rad_s) - Vector3::from(self.from.hold_bias_rad_s)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use pignav_core::attitude::{dcm_from_euler, dcm_from_rotation_vector, euler_from_dcm};

    const QUIET: DeflectionNoise = DeflectionNoise {
        arw_rad2_per_s: 1e-12,
        bias_rw_rad2_per_s3: 0.0,
        wobble_rad2: 0.0,
    };

    #[test]
    fn a_steady_yaw_rate_on_a_rolling_pig_turns_the_axis_as_the_attitude_does() {
        // Level, heading 30°, rolling at 2 rad/s (a PIG rolls at 6 °/m) while the axis
        // turns at 1 mrad/s about the NED down axis, in 10 ms steps.
        let c0 = dcm_from_euler(0.0, 0.0, 30f64.to_radians());
        let mut c = c0;
        let mut g = BendGuard::start(0.0, &c.column(0).into_owned(), 0.0, 2.0);
        for k in 1..=1000 {
            let rate = c.transpose() * Vector3::new(0.0, 0.0, 1e-3) + Vector3::new(2.0, 0.0, 0.0);
            c *= dcm_from_rotation_vector(&(rate * 0.01));
            g.add_epoch(k as f64 * 0.01, &c, &c.column(0).into_owned(), &rate, 0.01, 0.0);
        }
        let d = g.turned(&QUIET, 25.0, 1e-3).expect("the axis turned");
        assert_eq!(d.from.t_s, 0.0, "the longest window is the most significant");
        // The attitude's own axis moved by u₀ × u (10 mrad about down, and the 20 rad of
        // roll couple 0.1 mrad into the pitch); the guard's sum agrees to 1 %.
        let (u0, u) = (c0.column(0).into_owned(), c.column(0).into_owned());
        let moved = u0.cross(&u);
        assert!((moved.z - 0.01).abs() < 1e-5, "{moved}");
        assert!(
            (d.rotation - moved).norm() < 1e-4,
            "{} against {moved}",
            d.rotation
        );
        // The correction turns the start attitude onto the integrated axis.
        let turned = dcm_from_rotation_vector(&d.axis_correction(&c0.column(0).into_owned(), &g.now)) * c0;
        assert!((turned.column(0) - u).norm() < 1e-4);
        let (_, _, h) = euler_from_dcm(&turned);
        assert!((h - 30f64.to_radians() - 0.01).abs() < 1e-5);
    }

    #[test]
    fn the_bias_the_holds_taught_in_a_window_is_put_back_into_its_rate() {
        let c = Matrix3::identity();
        let axis = c.column(0).into_owned();
        let mut g = BendGuard::start(0.0, &axis, 0.0, 1.0);
        let still =
            |g: &mut BendGuard, k: usize| g.add_epoch(k as f64 * 0.1, &c, &axis, &Vector3::zeros(), 0.1, 0.0);
        (1..=10).for_each(|k| still(&mut g, k));
        // From t = 1 s the holds taught the bias 0.5 mrad/s about body z; the compensated
        // rate then reads zero, but a window's start bias sees the turn.
        g.add_hold_correction(&Vector3::zeros(), &Vector3::new(0.0, 0.0, 5e-4));
        (11..=30).for_each(|k| still(&mut g, k));
        let from_start = g.rotation_since(&g.marks[0]);
        assert!((from_start.z - 1e-3).abs() < 1e-12, "{from_start}");
        // The mark at 2 s has the taught bias already: nothing turned since.
        let from_2s = g.rotation_since(&g.marks[2]);
        assert_eq!(g.marks[2].t_s, 2.0);
        assert!(from_2s.norm() < 1e-12, "{from_2s}");
        let d = g.turned(&QUIET, 25.0, 1e-4).expect("turned");
        assert!((d.hold_bias(&g.now).z - 5e-4).abs() < 1e-15);
    }

    #[test]
    fn marks_keep_the_newest_windows() {
        let c = Matrix3::identity();
        let mut g = BendGuard::start(0.0, &c.column(0).into_owned(), 0.0, 2.0);
        for k in 1..=100 {
            g.add_epoch(
                k as f64 * 0.5,
                &c,
                &c.column(0).into_owned(),
                &Vector3::zeros(),
                0.5,
                0.0,
            );
        }
        // Marks at 0, 2, ..., 50 s: the last MARKS of them.
        let mut t: Vec<f64> = g.marks.iter().map(|m| m.t_s).collect();
        t.sort_by(f64::total_cmp);
        assert_eq!(t, vec![36.0, 38.0, 40.0, 42.0, 44.0, 46.0, 48.0, 50.0]);
    }

    #[test]
    fn the_variance_grows_with_each_noise_term() {
        let noise = DeflectionNoise {
            arw_rad2_per_s: 4.0,
            bias_rw_rad2_per_s3: 3.0,
            wobble_rad2: 1.0,
        };
        let from = GuardSums {
            t_s: 10.0,
            bias_var_rad2_s2: 2.0,
            ..GuardSums::default()
        };
        // T = 2 s: 1 + 4·2 + 2·4 + 3·8/3.
        assert!((BendGuard::deflection_var(&noise, &from, 12.0) - 25.0).abs() < 1e-12);
        assert_eq!(BendGuard::deflection_var(&noise, &from, 9.0), 1.0);
    }

    #[test]
    fn turned_needs_both_the_statistic_and_the_floor() {
        let c = Matrix3::identity();
        let mut g = BendGuard::start(0.0, &c.column(0).into_owned(), 0.0, 10.0);
        g.add_epoch(
            1.0,
            &c,
            &c.column(0).into_owned(),
            &Vector3::new(0.0, 0.0, 1e-3),
            1.0,
            0.0,
        );
        let noise = DeflectionNoise {
            arw_rad2_per_s: 1e-8,
            ..QUIET
        };
        // 1 mrad against σ = 0.1 mrad: 100 σ².
        assert!(g.turned(&noise, 25.0, 0.5e-3).is_some());
        assert!(g.turned(&noise, 25.0, 2e-3).is_none(), "under the floor");
        assert!(g.turned(&noise, 101.0, 0.5e-3).is_none(), "under the statistic");
    }
}
