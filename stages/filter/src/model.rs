//! The INS error model: system matrix F, process noise Q, and the attitude-to-Euler
//! sensitivity used by the junction holds.
//!
//! Derived for this crate's conventions (Groves 2013 §14.2 with δr in NED metres instead
//! of curvilinear δL, δλ, δh; the chapter's printed eq. 3 blocks have sign and index
//! typos, so they are not used). With C_est = (I + [ψ×]) C, est − true errors and residual
//! sensor errors δω = ω̂ − ω = b_g, δf = b_a:
//!
//! - ψ̇  = −ω_in × ψ + C (b_g + s ⊙ ω_ib) − δω_in       (Groves eq. 14.64, with the
//!   gyro scale error s of eq. 4.17 in δω)
//! - δv̇ = −[fⁿ×] ψ + C b_a + δg − (2ω_ie + ω_en) × δv − (2δω_ie + δω_en) × v  (Groves eq. 14.65)
//! - δṙ = δv + (terms of order v/R, from differentiating the curvilinear definitions)
//! - ḃ = −b/τ + w, with w of strength 2σ²/τ (first-order Gauss–Markov; chapter eq. 4)

use crate::state::{Matrix, ATT, BA, BG, N, POS, SG, VEL};
use nalgebra::{Matrix2x3, Matrix3, Vector3};
use pignav_core::attitude::skew;
use pignav_core::earth;

/// Where F is evaluated: the nominal state over a propagation interval.
#[derive(Debug, Clone, Copy)]
pub struct Linearization {
    pub lat_rad: f64,
    pub h_m: f64,
    pub v_ned_mps: Vector3<f64>,
    /// Mean specific force over the interval, resolved in NED (m/s²).
    pub f_ned_mps2: Vector3<f64>,
    /// Mean C_b^n over the interval.
    pub c_bn: Matrix3<f64>,
    /// Mean C_b^n diag(ω_ib^b) over the interval (rad/s): how the gyro scale errors
    /// turn the attitude. Summed per sample, since the PIG rolls under it.
    pub c_bn_diag_rate: Matrix3<f64>,
}

/// Gauss–Markov correlation times (s) of the bias states.
#[derive(Debug, Clone, Copy)]
pub struct BiasModel {
    pub gyro_tau_s: f64,
    pub accel_tau_s: f64,
}

/// Sensitivities of ω_ie and ω_en to δr (NED m) and of ω_en to δv.
/// From Groves eq. 5.41 / 5.44 differentiated, with δL = δr_N/(R_M+h), δh = −δr_D.
fn rate_sensitivities(lin: &Linearization) -> (Matrix3<f64>, Matrix3<f64>, Matrix3<f64>) {
    let lat = lin.lat_rad;
    let (sl, cl) = lat.sin_cos();
    let rm = earth::meridian_radius_m(lat) + lin.h_m;
    let rn = earth::transverse_radius_m(lat) + lin.h_m;
    let v = lin.v_ned_mps;
    let w = earth::OMEGA_IE;
    let mut d_wie_dr = Matrix3::zeros();
    d_wie_dr[(0, 0)] = -w * sl / rm;
    d_wie_dr[(2, 0)] = -w * cl / rm;
    let mut d_wen_dr = Matrix3::zeros();
    d_wen_dr[(0, 2)] = v.y / (rn * rn);
    d_wen_dr[(1, 2)] = -v.x / (rm * rm);
    d_wen_dr[(2, 0)] = -v.y / (cl * cl * rn * rm);
    d_wen_dr[(2, 2)] = -v.y * sl / (cl * rn * rn);
    let mut d_wen_dv = Matrix3::zeros();
    d_wen_dv[(0, 1)] = 1.0 / rn;
    d_wen_dv[(1, 0)] = -1.0 / rm;
    d_wen_dv[(2, 1)] = -sl / (cl * rn);
    (d_wie_dr, d_wen_dr, d_wen_dv)
}

/// Position-error kinematics (δr NED m) from differentiating δr_N = (R_M+h)δL,
/// δr_E = (R_N+h)cos L δλ, δr_D = −δh against Groves eq. 5.56.
fn position_block(lin: &Linearization) -> Matrix3<f64> {
    let lat = lin.lat_rad;
    let rm = earth::meridian_radius_m(lat) + lin.h_m;
    let rn = earth::transverse_radius_m(lat) + lin.h_m;
    let v = lin.v_ned_mps;
    let t = lat.tan();
    Matrix3::new(
        -v.z / rm,
        0.0,
        v.x / rm,
        v.y * t / rm,
        -(v.z / rn + v.x * t / rm),
        v.y / rn,
        0.0,
        0.0,
        0.0,
    )
}

/// Continuous-time system matrix F (N×N) of the error state.
pub fn system_matrix(lin: &Linearization, bias: &BiasModel) -> Matrix {
    let (d_wie_dr, d_wen_dr, d_wen_dv) = rate_sensitivities(lin);
    let w_ie = earth::earth_rate_ned(lin.lat_rad);
    let w_en = earth::transport_rate_ned(lin.lat_rad, lin.h_m, &lin.v_ned_mps);
    let v_x = skew(&lin.v_ned_mps);
    let mut f = Matrix::zeros();
    let mut put = |r: usize, c: usize, m: &Matrix3<f64>| f.fixed_view_mut::<3, 3>(r, c).copy_from(m);
    put(POS, POS, &position_block(lin));
    put(POS, VEL, &Matrix3::identity());
    // δg: normal gravity falls off as 2g/r with height (Groves eq. 14.66 simplification).
    let g = earth::normal_gravity(lin.lat_rad, lin.h_m);
    let r_geo =
        (earth::meridian_radius_m(lin.lat_rad) * earth::transverse_radius_m(lin.lat_rad)).sqrt() + lin.h_m;
    let mut f_vr = v_x * (d_wie_dr * 2.0 + d_wen_dr);
    f_vr[(2, 2)] += 2.0 * g / r_geo;
    put(VEL, POS, &f_vr);
    put(VEL, VEL, &(-skew(&(w_ie * 2.0 + w_en)) + v_x * d_wen_dv));
    put(VEL, ATT, &(-skew(&lin.f_ned_mps2)));
    put(VEL, BA, &lin.c_bn);
    put(ATT, POS, &(-(d_wie_dr + d_wen_dr)));
    put(ATT, VEL, &(-d_wen_dv));
    put(ATT, ATT, &(-skew(&(w_ie + w_en))));
    put(ATT, BG, &lin.c_bn);
    put(ATT, SG, &lin.c_bn_diag_rate);
    for i in 0..3 {
        f[(BG + i, BG + i)] = -1.0 / bias.gyro_tau_s;
        f[(BA + i, BA + i)] = -1.0 / bias.accel_tau_s;
    }
    f
}

/// F across an IMU gap the mechanization coasted: the coast integrates no IMU data, so
/// nothing couples attitude or sensor errors into velocity, or velocity into attitude
/// (δv̇ = 0, ψ̇ = 0 up to the gap noise); only the position follows the velocity (the
/// same δṙ block as [`system_matrix`]) and the biases keep their Gauss–Markov decay.
pub fn coast_matrix(lin: &Linearization, bias: &BiasModel) -> Matrix {
    let mut f = Matrix::zeros();
    f.fixed_view_mut::<3, 3>(POS, POS).copy_from(&position_block(lin));
    f.fixed_view_mut::<3, 3>(POS, VEL).copy_from(&Matrix3::identity());
    for i in 0..3 {
        f[(BG + i, BG + i)] = -1.0 / bias.gyro_tau_s;
        f[(BA + i, BA + i)] = -1.0 / bias.accel_tau_s;
    }
    f
}

/// Diagonal continuous process-noise spectral densities (per state, units²/s).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct NoiseDensities {
    /// Velocity random walk² (m²/s³); isotropic, so C q Cᵀ = q I.
    pub vel: f64,
    /// Angle random walk² (rad²/s).
    pub att: f64,
    /// Gauss–Markov drive 2σ²/τ of the gyro bias ((rad/s)²/s).
    pub gyro_bias: f64,
    /// Gauss–Markov drive of the accelerometer bias ((m/s²)²/s).
    pub accel_bias: f64,
    /// Random walk of the odometer scale (1/s).
    pub odo_scale: f64,
}

impl NoiseDensities {
    /// Discrete Q ≈ Q_c Δt (Groves eq. 14.82, first order; Δt ≪ τ).
    pub fn discrete(&self, dt_s: f64, wheels: usize) -> [f64; N] {
        let mut q = [0.0; N];
        for i in 0..3 {
            q[VEL + i] = self.vel * dt_s;
            q[ATT + i] = self.att * dt_s;
            q[BG + i] = self.gyro_bias * dt_s;
            q[BA + i] = self.accel_bias * dt_s;
        }
        for w in 0..wheels.min(crate::state::MAX_FILTER_WHEELS) {
            q[crate::state::ODO + w] = self.odo_scale * dt_s;
        }
        q
    }
}

/// Rows d(pitch, heading)/dψ at C_b^n: a nav-frame rotation ψ equals Euler-rate-like
/// increments through ψ = M(θ, heading) [δroll δpitch δheading]ᵀ,
/// M = [cψcθ −sψ 0; sψcθ cψ 0; −sθ 0 1] (Titterton & Weston eq. 3.62, inverted).
pub fn euler_sensitivity(c_bn: &Matrix3<f64>) -> Matrix2x3<f64> {
    let (_, pitch, heading) = pignav_core::attitude::euler_from_dcm(c_bn);
    let (sh, ch) = heading.sin_cos();
    let t = pitch.tan();
    Matrix2x3::new(-sh, ch, 0.0, t * ch, t * sh, 1.0)
}

/// Identity plus F Δt: the transition over a short interval (Groves eq. 14.72, first order).
pub fn transition(f: &Matrix, dt_s: f64) -> Matrix {
    let mut phi = f * dt_s;
    for i in 0..N {
        phi[(i, i)] += 1.0;
    }
    phi
}
