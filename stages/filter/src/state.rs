//! Error-state layout. All error states follow NavCorrection's convention (estimate minus
//! truth) for navigation; sensor states are the *residual* errors still present in the
//! compensated measurements (true minus the running estimate), so feedback adds them.

use nalgebra::{SMatrix, SVector};
use pignav_mechanization::NavCorrection;

/// Odometer wheels whose scale factor is in the state.
pub const MAX_FILTER_WHEELS: usize = 4;
/// Error-state dimension: 15 INS + wheel scales + 2 clone states (pitch, heading hold) +
/// 2 IMU-to-pipe misalignment angles + 3 gyro scale errors.
pub const N: usize = 15 + MAX_FILTER_WHEELS + 2 + 2 + 3;

/// δr NED (m).
pub const POS: usize = 0;
/// δv NED (m/s).
pub const VEL: usize = 3;
/// ψ attitude error, NED (rad): C_est = R(ψ) C_true.
pub const ATT: usize = 6;
/// Residual gyro bias (rad/s) left in the compensated rates.
pub const BG: usize = 9;
/// Residual accelerometer bias (m/s²) left in the compensated specific force.
pub const BA: usize = 12;
/// Residual odometer scale error per wheel (relative): measured = (1 + k) true.
pub const ODO: usize = 15;
/// Error of the current straight segment's held axis (rad), est − true, along its two
/// across directions ([`crate::held_axis`]): pitch and cos θ · heading in level pipe.
pub const CLONE: usize = 15 + MAX_FILTER_WHEELS;
/// Residual misalignment of the IMU on the pipe axis (rad), true − estimate: (pitch, yaw)
/// of the axis in the body frame, which points along (1, yaw, −pitch) to first order. The
/// non-holonomic constraint holds along the axis, not along the IMU's x.
pub const MIS: usize = CLONE + 2;
/// Residual gyro scale error per body axis (relative) left in the compensated rates:
/// ω̂ = (1 + s) ⊙ ω + b_g. Datasheet MEMS scale errors are 10²–10³ ppm, which run.toml
/// cannot state (`gyro_scale_std_ppm` in pignav.toml); in a PIG that rolls all the time
/// the x axis sees most of it.
pub const SG: usize = MIS + 2;

pub type Vector = SVector<f64, N>;
pub type Matrix = SMatrix<f64, N, N>;
pub type Row = nalgebra::SMatrix<f64, 1, N>;

/// The feedback that removes the error state `v` (its navigation and IMU parts).
pub fn correction_of_state(v: &Vector) -> NavCorrection {
    let v3 = |i: usize| nalgebra::Vector3::new(v[i], v[i + 1], v[i + 2]);
    NavCorrection {
        position_error_ned_m: v3(POS),
        velocity_error_ned_mps: v3(VEL),
        attitude_error_rad: v3(ATT),
        gyro_bias_delta_rad_s: v3(BG),
        gyro_scale_delta: v3(SG),
        accel_bias_delta_mps2: v3(BA),
    }
}

/// Inverse of [`correction_of_state`] (the other states zero).
pub fn state_of_correction(c: &NavCorrection) -> Vector {
    let mut v = Vector::zeros();
    for (at, x) in [
        (POS, c.position_error_ned_m),
        (VEL, c.velocity_error_ned_mps),
        (ATT, c.attitude_error_rad),
        (BG, c.gyro_bias_delta_rad_s),
        (SG, c.gyro_scale_delta),
        (BA, c.accel_bias_delta_mps2),
    ] {
        v.fixed_rows_mut::<3>(at).copy_from(&x);
    }
    v
}

/// Column-major copy of a fixed matrix, for serde snapshots and spill files.
pub fn matrix_to_vec(m: &Matrix) -> Vec<f64> {
    m.as_slice().to_vec()
}

/// Inverse of [`matrix_to_vec`]; `None` on a wrong length.
pub fn matrix_from_slice(v: &[f64]) -> Option<Matrix> {
    (v.len() == N * N).then(|| Matrix::from_column_slice(v))
}

pub fn vector_from_slice(v: &[f64]) -> Option<Vector> {
    (v.len() == N).then(|| Vector::from_column_slice(v))
}

/// Forces exact symmetry (rounding in Φ P Φᵀ breaks it slowly).
pub fn symmetrize(p: &mut Matrix) {
    for i in 0..N {
        for j in (i + 1)..N {
            let m = 0.5 * (p[(i, j)] + p[(j, i)]);
            p[(i, j)] = m;
            p[(j, i)] = m;
        }
    }
}
