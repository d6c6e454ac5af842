//! The clone junction model's held pipe axis as a unit vector with a fixed tangent frame.
//!
//! Holding the axis's Euler pitch and heading goes wrong in steep pipe: ∂ψ/∂u grows as
//! 1/cos θ and ∂θ/∂u as 1/cos θ too (θ = −asin u_z), so near a riser's vertical run a hold
//! of σ = 0.05° on heading pins the axis's horizontal part to 0.05°·cos θ, and at the
//! vertical the heading is atan2 of noise. The axis vector has no such point: the hold
//! compares the held and the current axis in two directions across the held one, which
//! are fixed for the segment so that the clone states keep one meaning while the held axis
//! is corrected. In level pipe the two components are the pitch and cos θ · heading
//! differences to first order.

use nalgebra::{Matrix2x3, Vector2, Vector3};
use serde::{Deserialize, Serialize};

/// The held axis u (NED, unit) and the two unit directions across it the hold compares
/// in: `across[0]` = ∂u/∂θ, `across[1]` = ∂u/∂ψ / cos θ at the hold's start, u = across[0]
/// × across[1].
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct HeldAxis {
    pub axis_ned: [f64; 3],
    pub across_ned: [[f64; 3]; 2],
}

impl HeldAxis {
    /// The axis of pitch θ and heading ψ (rad) and its pitch/heading directions, which
    /// exist at any pitch (at the vertical ψ only picks which pair).
    pub fn from_pitch_heading(pitch_rad: f64, heading_rad: f64) -> Self {
        let (st, ct) = pitch_rad.sin_cos();
        let (sp, cp) = heading_rad.sin_cos();
        Self {
            axis_ned: [ct * cp, ct * sp, -st],
            across_ned: [[-st * cp, -st * sp, -ct], [-sp, cp, 0.0]],
        }
    }

    pub fn axis(&self) -> Vector3<f64> {
        Vector3::from(self.axis_ned)
    }

    /// The rows of the two across directions: the hold's measurement axes.
    pub fn across(&self) -> Matrix2x3<f64> {
        let [a, b] = self.across_ned;
        Matrix2x3::new(a[0], a[1], a[2], b[0], b[1], b[2])
    }

    /// The held axis less the current one `u_ned`, in the across directions.
    pub fn residual(&self, u_ned: &Vector3<f64>) -> [f64; 2] {
        let d = self.across() * (self.axis() - u_ned);
        [d[0], d[1]]
    }

    /// The held axis with its error `error` (est − true, in the across directions) taken
    /// out. The across directions turn with the axis, by the least rotation: they stay
    /// across it and the clone states keep their meaning to first order.
    pub fn corrected(&self, error: [f64; 2]) -> Self {
        let e = self.across();
        let u = (self.axis() - e.transpose() * Vector2::new(error[0], error[1])).normalize();
        let a0 = Vector3::from(self.across_ned[0]);
        let a0 = (a0 - u * u.dot(&a0)).normalize();
        let a1 = u.cross(&a0);
        Self {
            axis_ned: u.into(),
            across_ned: [a0.into(), a1.into()],
        }
    }

    /// Pitch and heading (rad) of the held axis.
    pub fn pitch_heading(&self) -> (f64, f64) {
        let u = self.axis();
        ((-u.z).clamp(-1.0, 1.0).asin(), u.y.atan2(u.x))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_across_directions_are_the_pitch_and_heading_derivatives_and_a_right_handed_frame() {
        for &(p, h) in &[
            (0.03, 1.2),
            (-0.4, -2.9),
            (89.9f64.to_radians(), 0.7),
            (std::f64::consts::FRAC_PI_2, -1.0),
        ] {
            let held = HeldAxis::from_pitch_heading(p, h);
            let (u, e) = (held.axis(), held.across());
            let e = [e.row(0).transpose(), e.row(1).transpose()];
            assert!((e[0].cross(&e[1]) - u).norm() < 1e-15);
            for v in e {
                assert!((v.norm() - 1.0).abs() < 1e-15 && v.dot(&u).abs() < 1e-15);
            }
            let d = 1e-7;
            let dp = (HeldAxis::from_pitch_heading(p + d, h).axis() - u) / d;
            assert!((dp - e[0]).norm() < 1e-6, "{dp} vs {}", e[0]);
            let dh = (HeldAxis::from_pitch_heading(p, h + d).axis() - u) / d;
            assert!((dh - e[1] * p.cos()).norm() < 1e-6);
            let (p2, h2) = held.pitch_heading();
            if p.cos() > 1e-3 {
                assert!((p2 - p).abs() < 1e-12 && (h2 - h).abs() < 1e-12);
            }
        }
    }

    #[test]
    fn in_level_pipe_the_residual_is_the_pitch_and_heading_difference() {
        let held = HeldAxis::from_pitch_heading(0.0, 0.5);
        let now = HeldAxis::from_pitch_heading(-2e-4, 0.5 - 3e-4).axis();
        let [dp, dh] = held.residual(&now);
        assert!(
            (dp - 2e-4).abs() < 1e-10 && (dh - 3e-4).abs() < 1e-10,
            "{dp} {dh}"
        );
    }

    #[test]
    fn a_vertical_axis_is_held_like_any_other() {
        // At the vertical the heading is atan2 of noise: two axes 1 mrad off the vertical
        // on opposite sides differ by 180° of heading but by 2 mrad of direction.
        let held = HeldAxis::from_pitch_heading(std::f64::consts::FRAC_PI_2, 0.3);
        let off = |az: f64| Vector3::new(1e-3 * az.cos(), 1e-3 * az.sin(), 1.0).normalize();
        let [a, b] = held.residual(&off(0.0));
        let [c, d] = held.residual(&off(std::f64::consts::PI));
        assert!(((a * a + b * b).sqrt() - 1e-3).abs() < 1e-9);
        assert!((a + c).abs() < 1e-12 && (b + d).abs() < 1e-12);
    }

    #[test]
    fn a_correction_moves_the_axis_by_the_error_and_keeps_the_frame() {
        let held = HeldAxis::from_pitch_heading(1.5, -0.2);
        let err = [2e-3, -1e-3];
        let fixed = held.corrected(err);
        // The corrected axis seen from the old one: it moved by −error.
        let [dp, dh] = held.residual(&fixed.axis());
        assert!(
            (dp - err[0]).abs() < 1e-8 && (dh - err[1]).abs() < 1e-8,
            "{dp} {dh}"
        );
        let e = fixed.across();
        let (a0, a1) = (e.row(0).transpose(), e.row(1).transpose());
        assert!((a0.cross(&a1) - fixed.axis()).norm() < 1e-15);
        assert!((a0 - Vector3::from(held.across_ned[0])).norm() < 3e-3);
    }
}
