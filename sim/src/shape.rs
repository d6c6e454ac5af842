//! Smooth shape functions on x ∈ [0, 1] with their derivatives and integrals, all
//! analytic, so the kinematics built from them can be differentiated exactly.

/// Quintic smoothstep S(x) = 10x³ − 15x⁴ + 6x⁵ (C2: S' and S'' vanish at both ends),
/// with S' and S''. x is clamped to [0, 1].
pub fn smoothstep(x: f64) -> (f64, f64, f64) {
    let x = x.clamp(0.0, 1.0);
    let x2 = x * x;
    (
        x2 * x * (10.0 - 15.0 * x + 6.0 * x2),
        30.0 * x2 * (1.0 - x) * (1.0 - x),
        60.0 * x - 180.0 * x2 + 120.0 * x2 * x,
    )
}

/// ∫₀ˣ S(u) du = 2.5x⁴ − 3x⁵ + x⁶ (equals 1/2 at x = 1); linear continuation past 1.
pub fn smoothstep_integral(x: f64) -> f64 {
    if x <= 0.0 {
        return 0.0;
    }
    if x >= 1.0 {
        return 0.5 + (x - 1.0);
    }
    let x4 = x.powi(4);
    x4 * (2.5 - 3.0 * x + x * x)
}

/// C4 pulse P(x) = 1024x⁵(1 − x)⁵ (peak 1 at x = ½, zero with four derivatives at both
/// ends, so a fixed-step integrator crossing its ends loses only O(h⁵) accuracy), with
/// P' and P''. Zero outside [0, 1].
pub fn pulse(x: f64) -> (f64, f64, f64) {
    if !(0.0..=1.0).contains(&x) {
        return (0.0, 0.0, 0.0);
    }
    let y = 1.0 - x;
    let xy = x * y;
    let (xy3, u) = (xy * xy * xy, 1.0 - 2.0 * x);
    (
        1024.0 * xy3 * xy * xy,
        5120.0 * xy3 * xy * u,
        5120.0 * xy3 * (4.0 * u * u - 2.0 * xy),
    )
}

/// ∫₀ˣ P(u) du (equals 256/693 at x = 1), constant past 1.
pub fn pulse_integral(x: f64) -> f64 {
    let x = x.clamp(0.0, 1.0);
    // The series cancels badly near 1; P is symmetric, so use ∫₀ˣ = area − ∫₀^(1−x) there.
    if x > 0.5 {
        return PULSE_AREA - pulse_integral_series(1.0 - x);
    }
    pulse_integral_series(x)
}

/// 1024·Σ_k C(5,k)(−1)^k x^(6+k)/(6+k), in Horner form; accurate for x ≤ ½.
fn pulse_integral_series(x: f64) -> f64 {
    let c = [
        1.0 / 6.0,
        -5.0 / 7.0,
        10.0 / 8.0,
        -10.0 / 9.0,
        5.0 / 10.0,
        -1.0 / 11.0,
    ];
    let poly = c.iter().rev().fold(0.0, |acc, &ck| acc * x + ck);
    1024.0 * x.powi(6) * poly
}

/// ∫₀¹ P(u) du.
pub const PULSE_AREA: f64 = 256.0 / 693.0;

#[cfg(test)]
mod tests {
    use super::*;

    fn num_deriv(f: impl Fn(f64) -> f64, x: f64) -> f64 {
        let h = 1e-6;
        (f(x + h) - f(x - h)) / (2.0 * h)
    }

    #[test]
    fn derivatives_and_integrals_are_consistent() {
        for &x in &[0.1, 0.27, 0.5, 0.83] {
            let (s, s1, s2) = smoothstep(x);
            assert!((num_deriv(|u| smoothstep(u).0, x) - s1).abs() < 1e-8);
            assert!((num_deriv(|u| smoothstep(u).1, x) - s2).abs() < 1e-7);
            assert!((num_deriv(smoothstep_integral, x) - s).abs() < 1e-9);
            let (p, p1, p2) = pulse(x);
            assert!((num_deriv(|u| pulse(u).0, x) - p1).abs() < 1e-8);
            assert!((num_deriv(|u| pulse(u).1, x) - p2).abs() < 1e-7);
            assert!((num_deriv(pulse_integral, x) - p).abs() < 1e-9);
        }
        assert!((smoothstep_integral(1.0) - 0.5).abs() < 1e-15);
        assert!((pulse_integral(0.5) - 0.5 * PULSE_AREA).abs() < 1e-15);
        assert!(pulse_integral(1.0) == PULSE_AREA);
        assert_eq!(pulse(0.5).0, 1.0);
        // C2 at the ends: value, slope and curvature vanish.
        assert_eq!(smoothstep(0.0), (0.0, 0.0, 0.0));
        let (s, s1, s2) = smoothstep(1.0);
        assert!((s - 1.0).abs() < 1e-15 && s1.abs() < 1e-15 && s2.abs() < 1e-12);
        let (p, p1, p2) = pulse(1.0);
        assert!(p.abs() < 1e-15 && p1.abs() < 1e-15 && p2.abs() < 1e-12);
    }
}
