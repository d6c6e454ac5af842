//! Attitude algebra. `c_bn` is the direction-cosine matrix C_b^n that resolves a body
//! (FRD) vector in NED; Euler angles are roll φ, pitch θ, heading ψ in the aerospace
//! z-y-x sequence: C_b^n = R_z(ψ) R_y(θ) R_x(φ) (Groves eq. 2.22).

use nalgebra::{Matrix3, Vector3};

/// Skew-symmetric matrix [v×] so that skew(a) * b = a × b.
pub fn skew(v: &Vector3<f64>) -> Matrix3<f64> {
    Matrix3::new(0.0, -v.z, v.y, v.z, 0.0, -v.x, -v.y, v.x, 0.0)
}

/// C_b^n from roll, pitch, heading (rad). Groves eq. 2.22.
pub fn dcm_from_euler(roll_rad: f64, pitch_rad: f64, heading_rad: f64) -> Matrix3<f64> {
    let (sf, cf) = roll_rad.sin_cos();
    let (st, ct) = pitch_rad.sin_cos();
    let (sp, cp) = heading_rad.sin_cos();
    Matrix3::new(
        ct * cp,
        -cf * sp + sf * st * cp,
        sf * sp + cf * st * cp,
        ct * sp,
        cf * cp + sf * st * sp,
        -sf * cp + cf * st * sp,
        -st,
        sf * ct,
        cf * ct,
    )
}

/// (roll, pitch, heading) in rad from C_b^n; heading in (-π, π]. Groves eq. 2.17.
pub fn euler_from_dcm(c_bn: &Matrix3<f64>) -> (f64, f64, f64) {
    let roll = c_bn[(2, 1)].atan2(c_bn[(2, 2)]);
    let (pitch, heading) = pitch_heading_from_dcm(c_bn);
    (roll, pitch, heading)
}

/// (pitch, heading) in rad of [`euler_from_dcm`], bit for bit, without the roll's atan2
/// (for consumers of the track direction only). Groves eq. 2.17.
pub fn pitch_heading_from_dcm(c_bn: &Matrix3<f64>) -> (f64, f64) {
    let pitch = (-c_bn[(2, 0)]).atan2((c_bn[(2, 1)].powi(2) + c_bn[(2, 2)].powi(2)).sqrt());
    let heading = c_bn[(1, 0)].atan2(c_bn[(0, 0)]);
    (pitch, heading)
}

/// sin(a)/a and (1 − cos a)/a² of the Rodrigues formula for |φ|² = `a2` (Groves eq. 2.37).
fn rodrigues_coefficients(a2: f64) -> (f64, f64) {
    // Series below 1e-8 rad² keeps full precision where sin(a)/a loses it.
    if a2 < 1e-8 {
        (
            1.0 - a2 / 6.0 + a2 * a2 / 120.0,
            0.5 - a2 / 24.0 + a2 * a2 / 720.0,
        )
    } else {
        let a = a2.sqrt();
        (a.sin() / a, (1.0 - a.cos()) / a2)
    }
}

/// Exact rotation matrix of a rotation vector (Rodrigues). Groves eq. 2.37.
pub fn dcm_from_rotation_vector(phi: &Vector3<f64>) -> Matrix3<f64> {
    let a2 = phi.norm_squared();
    let (f1, f2) = rodrigues_coefficients(a2);
    // I + f1 [φ×] + f2 [φ×]², with [φ×]² = φφᵀ − |φ|² I (Groves eq. 2.37 / 2.27): nine
    // products instead of a 3×3 matrix product.
    let (x, y, z) = (phi.x, phi.y, phi.z);
    let (sx, sy, sz) = (f1 * x, f1 * y, f1 * z);
    let (xy, xz, yz) = (f2 * x * y, f2 * x * z, f2 * y * z);
    Matrix3::new(
        1.0 + f2 * (x * x - a2),
        xy - sz,
        xz + sy,
        xy + sz,
        1.0 + f2 * (y * y - a2),
        yz - sx,
        xz - sy,
        yz + sx,
        1.0 + f2 * (z * z - a2),
    )
}

/// Rotation vector of a rotation matrix (inverse of [`dcm_from_rotation_vector`]).
pub fn rotation_vector_from_dcm(c: &Matrix3<f64>) -> Vector3<f64> {
    let v = Vector3::new(
        c[(2, 1)] - c[(1, 2)],
        c[(0, 2)] - c[(2, 0)],
        c[(1, 0)] - c[(0, 1)],
    );
    let cos_a = ((c.trace() - 1.0) / 2.0).clamp(-1.0, 1.0);
    let sin_a = v.norm() / 2.0;
    let a = sin_a.atan2(cos_a);
    if a < 1e-6 {
        v * (0.5 + a * a / 12.0)
    } else {
        v * (a / (2.0 * sin_a))
    }
}

/// Re-orthonormalises a DCM (removes numerical drift) by the symmetric correction
/// C ← C (3I − CᵀC)/2, which is exact to second order in the drift.
pub fn orthonormalize(c: &Matrix3<f64>) -> Matrix3<f64> {
    let e = c.transpose() * c;
    c * (Matrix3::identity() * 3.0 - e) * 0.5
}

/// Steeper than this a pipe is vertical for its heading: its axis has no horizontal
/// direction left to take one from (at 85° an attitude error of 0.1 mrad moves atan2 of
/// the horizontal part by 0.07°; at 89.99° by 30°).
pub const VERTICAL_PITCH_RAD: f64 = 85.0 * std::f64::consts::PI / 180.0;

/// Wraps an angle in degrees into [0, 360).
pub fn wrap_deg_360(deg: f64) -> f64 {
    let w = deg.rem_euclid(360.0);
    if w >= 360.0 {
        0.0
    } else {
        w
    }
}

/// Wraps an angle in radians into (−π, π].
pub fn wrap_pi(rad: f64) -> f64 {
    let w = (rad + std::f64::consts::PI).rem_euclid(std::f64::consts::TAU) - std::f64::consts::PI;
    if w <= -std::f64::consts::PI {
        w + std::f64::consts::TAU
    } else {
        w
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rodrigues_outer_product_form_matches_the_skew_square_form() {
        for phi in [
            Vector3::new(0.3, -0.5, 0.8),
            Vector3::new(1e-5, 2e-5, -3e-6),
            Vector3::new(-2.9, 0.1, 0.4),
            Vector3::zeros(),
        ] {
            let (f1, f2) = rodrigues_coefficients(phi.norm_squared());
            let s = skew(&phi);
            let reference = Matrix3::identity() + s * f1 + s * s * f2;
            let c = dcm_from_rotation_vector(&phi);
            // Elements are ≤ 1 in size; the two forms round differently by a few ε.
            assert!(
                (c - reference).amax() <= 8.0 * f64::EPSILON,
                "{phi}: {}",
                (c - reference).amax()
            );
            assert!((c * c.transpose() - Matrix3::identity()).amax() <= 8.0 * f64::EPSILON);
        }
    }

    #[test]
    fn pitch_heading_is_euler_without_roll_bit_for_bit() {
        for &(r, p, h) in &[
            (0.3, -0.2, 2.9),
            (-3.0, 1.2, -0.4),
            (0.0, 0.0, 0.0),
            (1.0, -1.5, 3.1),
        ] {
            let c = dcm_from_euler(r, p, h);
            let (_, pitch, heading) = euler_from_dcm(&c);
            assert_eq!(pitch_heading_from_dcm(&c), (pitch, heading));
        }
    }

    #[test]
    fn euler_round_trip() {
        for &(r, p, y) in &[(0.1, -0.2, 2.5), (-3.0, 1.2, -0.3), (0.0, 0.0, 0.0)] {
            let c = dcm_from_euler(r, p, y);
            assert!((c.transpose() * c - Matrix3::identity()).norm() < 1e-15);
            let (r2, p2, y2) = euler_from_dcm(&c);
            assert!((r2 - r).abs() < 1e-14 && (p2 - p).abs() < 1e-14 && (y2 - y).abs() < 1e-14);
        }
    }

    #[test]
    fn rotation_vector_round_trip_and_body_rotation() {
        let phi = Vector3::new(0.3, -0.2, 0.5);
        let c = dcm_from_rotation_vector(&phi);
        assert!((rotation_vector_from_dcm(&c) - phi).norm() < 1e-14);
        // Roll by +90°: body y (right) ends up along NED down for a level, north-facing body.
        let roll = dcm_from_rotation_vector(&Vector3::new(std::f64::consts::FRAC_PI_2, 0.0, 0.0));
        let y_b = roll * Vector3::y();
        assert!((y_b - Vector3::z()).norm() < 1e-15);
        assert!((roll - dcm_from_euler(std::f64::consts::FRAC_PI_2, 0.0, 0.0)).norm() < 1e-15);
    }

    #[test]
    fn wraps() {
        assert_eq!(wrap_deg_360(-90.0), 270.0);
        assert_eq!(wrap_deg_360(360.0), 0.0);
        assert!((wrap_pi(3.5) - (3.5 - std::f64::consts::TAU)).abs() < 1e-15);
    }
}
