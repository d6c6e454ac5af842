//! The RTS step on the closed-loop error state (derivation in the crate docs).

use pignav_filter::state::{symmetrize, Matrix, Vector};
use pignav_filter::EpochRecord;

/// Smoothed error (relative to the corrected nominal of its epoch) and covariance.
#[derive(Debug, Clone, PartialEq)]
pub struct Smoothed {
    pub delta: Vector,
    pub cov: Matrix,
}

impl Smoothed {
    /// At the last epoch of a stretch the smoothed estimate is the forward one: zero error
    /// relative to the corrected nominal, covariance P_{k|k}.
    pub fn terminal(rec: &EpochRecord) -> Self {
        Self {
            delta: Vector::zeros(),
            cov: rec.p_post,
        }
    }
}

/// One backward step from epoch k+1 to k:
/// C = P_{k|k} Φᵀ P_{k+1|k}⁻¹, δ_k = C (δ_{k+1} + x̂_{k+1|k+1}),
/// P_k = P_{k|k} + C (P_{k+1} − P_{k+1|k}) Cᵀ (Rauch, Tung & Striebel 1965; Simon 2006 §9.4.2,
/// with the closed-loop shift of the crate docs).
pub fn rts_step(rec_k: &EpochRecord, rec_k1: &EpochRecord, next: &Smoothed) -> Smoothed {
    let c = rts_gain(rec_k, rec_k1);
    Smoothed {
        delta: smoothed_delta(&c, rec_k1, &next.delta),
        cov: smoothed_cov(&c, rec_k, rec_k1, &next.cov),
    }
}

/// The smoother gain C_k = P_{k|k} Φᵀ P_{k+1|k}⁻¹ (depends on the two records only).
pub fn rts_gain(rec_k: &EpochRecord, rec_k1: &EpochRecord) -> Matrix {
    let a = rec_k1.phi * rec_k.p_post; // Φ P_{k|k} = (P_{k|k} Φᵀ)ᵀ
                                       // Cᵀ = P_{k+1|k}⁻¹ Φ P_{k|k}: solve rather than invert.
    solve_spd(&rec_k1.p_pred, &a).transpose()
}

/// δ_k = C_k (δ_{k+1} + x̂_{k+1|k+1}).
pub fn smoothed_delta(c: &Matrix, rec_k1: &EpochRecord, next_delta: &Vector) -> Vector {
    c * (next_delta + rec_k1.correction)
}

/// P_k = P_{k|k} + C_k (P_{k+1} − P_{k+1|k}) C_kᵀ.
pub fn smoothed_cov(c: &Matrix, rec_k: &EpochRecord, rec_k1: &EpochRecord, next_cov: &Matrix) -> Matrix {
    let mut cov = rec_k.p_post + c * (next_cov - rec_k1.p_pred) * c.transpose();
    symmetrize(&mut cov);
    cov
}

/// P⁻¹ B for a symmetric positive (semi)definite P: Cholesky, with an LU fallback for a
/// P that rounding made indefinite (states without process noise and no information).
fn solve_spd(p: &Matrix, b: &Matrix) -> Matrix {
    if let Some(ch) = p.cholesky() {
        return ch.solve(b);
    }
    p.lu().solve(b).unwrap_or_else(Matrix::zeros)
}

/// Backward pass over records in memory (the reference the spilled modes must match):
/// smoothed estimate of every epoch, terminal at the last one.
pub fn smooth_in_memory(records: &[EpochRecord]) -> Vec<Smoothed> {
    let Some(last) = records.last() else {
        return Vec::new();
    };
    let mut out = vec![Smoothed::terminal(last)];
    for k in (0..records.len() - 1).rev() {
        let s = rts_step(
            &records[k],
            &records[k + 1],
            out.last().unwrap_or(&Smoothed::terminal(last)),
        );
        out.push(s);
    }
    out.reverse();
    out
}
