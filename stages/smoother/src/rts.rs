//! The RTS step on the closed-loop error state (derivation in the crate docs).

use pignav_filter::state::{symmetrize, Matrix, Vector, N};
use pignav_filter::EpochRecord;

/// Smoothed error (relative to the corrected nominal of its epoch) and covariance.
#[derive(Debug, Clone, PartialEq)]
pub struct Smoothed {
    pub delta: Vector,
    pub cov: Matrix,
    /// S_k, the product of the history scales of the records after k: the filter's
    /// P_{k|k} times S_k is that covariance as the end of the stretch knows it.
    pub scale: f64,
}

impl Smoothed {
    /// At the last epoch of a stretch the smoothed estimate is the forward one: zero error
    /// relative to the corrected nominal, covariance P_{k|k}.
    pub fn terminal(rec: &EpochRecord) -> Self {
        Self {
            delta: Vector::zeros(),
            cov: rec.p_post,
            scale: 1.0,
        }
    }
}

/// One backward step from epoch k+1 to k:
/// C = P_{k|k} Φᵀ P_{k+1|k}⁻¹, δ_k = C (δ_{k+1} + x̂_{k+1|k+1}),
/// P_k = P_{k|k} + C (P_{k+1} − P_{k+1|k}) Cᵀ (Rauch, Tung & Striebel 1965; Simon 2006 §9.4.2,
/// with the closed-loop shift of the crate docs). A record whose reference scaled the
/// covariance of the run before it by s (`history_scale`) scales the P of every record
/// before it alike: with S_k the product of the scales after k, P_{k|k} is S_k P_{k|k}
/// and P_{k+1|k} is S_{k+1} P_{k+1|k}.
pub fn rts_step(rec_k: &EpochRecord, rec_k1: &EpochRecord, next: &Smoothed) -> Smoothed {
    let c = rts_gain(rec_k, rec_k1);
    Smoothed {
        delta: smoothed_delta(&c, rec_k1, &next.delta),
        cov: smoothed_cov(&c, rec_k, rec_k1, next),
        scale: next.scale * rec_k1.history_scale,
    }
}

/// The smoother gain C_k = P_{k|k} Φᵀ P_{k+1|k}⁻¹ (depends on the two records only: the
/// common scale S_{k+1} cancels, leaving P_{k|k} times record k+1's own scale).
/// Zero into a record that found a turn hidden in an IMU gap: that correction is not a
/// linear error of the epochs before it, which the smoother turns back geometrically
/// instead (`HiddenTurn`); through the gain the reference's residual update leaked 5° of
/// heading into them on top of the turn.
pub fn rts_gain(rec_k: &EpochRecord, rec_k1: &EpochRecord) -> Matrix {
    if rec_k1.hidden_turn.is_some() {
        return Matrix::zeros();
    }
    let a = matmul(&rec_k1.phi, &scaled(&rec_k.p_post, rec_k1.history_scale)); // Φ P_{k|k} = (P_{k|k} Φᵀ)ᵀ
                                                                               // Cᵀ = P_{k+1|k}⁻¹ Φ P_{k|k}: solve rather than invert.
    solve_spd(&rec_k1.p_pred, &a).transpose()
}

/// δ_k = C_k (δ_{k+1} + x̂_{k+1|k+1}).
pub fn smoothed_delta(c: &Matrix, rec_k1: &EpochRecord, next_delta: &Vector) -> Vector {
    c * (next_delta + rec_k1.correction)
}

/// P_k = S_k P_{k|k} + C_k (P_{k+1} − S_{k+1} P_{k+1|k}) C_kᵀ, S_k = S_{k+1} s_{k+1}.
pub fn smoothed_cov(c: &Matrix, rec_k: &EpochRecord, rec_k1: &EpochRecord, next: &Smoothed) -> Matrix {
    let s_k = next.scale * rec_k1.history_scale;
    let innovation = next.cov - scaled(&rec_k1.p_pred, next.scale);
    let mut cov = scaled(&rec_k.p_post, s_k) + matmul(&matmul(c, &innovation), &c.transpose());
    symmetrize(&mut cov);
    cov
}

/// `p` times a history scale (untouched at 1, the scale of every epoch without an inflation
/// after it, so those give the bytes they gave before scales existed).
fn scaled(p: &Matrix, scale: f64) -> Matrix {
    if scale == 1.0 {
        *p
    } else {
        p * scale
    }
}

/// P⁻¹ B for a symmetric positive (semi)definite P: Cholesky, with an LU fallback for a
/// P that rounding made indefinite (states without process noise and no information).
fn solve_spd(p: &Matrix, b: &Matrix) -> Matrix {
    if let Some(ch) = p.cholesky() {
        return cholesky_solve(ch.l_dirty(), b);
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

/// P⁻¹ B from P's Cholesky factor L (the lower triangle of `l`; the rest is ignored).
/// Bit-identical to nalgebra 0.33's `Cholesky::solve` (test
/// `cholesky_solve_is_bit_identical_to_nalgebra`): the same forward substitution
/// (b_k ← −(b_i/L_ii) L_ki + b_k) and back substitution (b_i ← (b_i − L_{i+1..,i}·b_{i+1..})/L_ii,
/// the dot in nalgebra's `dotx` order: 8 running sums over whole chunks of 8, combined as
/// res += a0+a4, += a1+a5, += a2+a6, += a3+a7, then the remaining terms one by one). The N right-hand
/// sides are independent, so they run side by side: rows of B are contiguous (Bᵀ).
pub fn cholesky_solve(l: &Matrix, b: &Matrix) -> Matrix {
    let ls = l.as_slice();
    let lij = |i: usize, j: usize| ls[j * N + i];
    // rows[k] = row k of B, over all right-hand sides.
    let mut rows = [[0.0; N]; N];
    for (c, col) in b.as_slice().chunks_exact(N).enumerate() {
        for (k, v) in col.iter().enumerate() {
            rows[k][c] = *v;
        }
    }
    for i in 0..N {
        let d = lij(i, i);
        let mut coeff = rows[i];
        for x in coeff.iter_mut() {
            *x /= d;
        }
        rows[i] = coeff;
        for (k, row) in rows.iter_mut().enumerate().skip(i + 1) {
            let lki = lij(k, i);
            for (y, q) in row.iter_mut().zip(&coeff) {
                *y += -q * lki;
            }
        }
    }
    for i in (0..N).rev() {
        let first = i + 1;
        let whole = first + (N - first) / 8 * 8;
        let mut acc = [[0.0; N]; 8];
        for k0 in (first..whole).step_by(8) {
            for (m, am) in acc.iter_mut().enumerate() {
                let lk = lij(k0 + m, i);
                for (a, y) in am.iter_mut().zip(&rows[k0 + m]) {
                    *a += lk * y;
                }
            }
        }
        let mut dot = [0.0; N];
        for m in 0..4 {
            for (r, (a, b)) in dot.iter_mut().zip(acc[m].iter().zip(&acc[m + 4])) {
                *r += a + b;
            }
        }
        for (k, row) in rows.iter().enumerate().take(N).skip(whole) {
            let lk = lij(k, i);
            for (r, y) in dot.iter_mut().zip(row) {
                *r += lk * y;
            }
        }
        let d = lij(i, i);
        for (x, r) in rows[i].iter_mut().zip(&dot) {
            *x = (*x - r) / d;
        }
    }
    let mut x = Matrix::zeros();
    for (c, col) in x.as_mut_slice().chunks_exact_mut(N).enumerate() {
        for (k, v) in col.iter_mut().enumerate() {
            *v = rows[k][c];
        }
    }
    x
}

/// A B in nalgebra 0.33's order for fixed sizes (column j of the product = Σ_k A_{·k} B_kj,
/// k ascending, the first term not added to zero), bit-identical to `a * b` (test
/// `matmul_is_bit_identical_to_nalgebra`) on plain contiguous columns.
pub fn matmul(a: &Matrix, b: &Matrix) -> Matrix {
    let (as_, bs) = (a.as_slice(), b.as_slice());
    let mut out = Matrix::zeros();
    for (oc, bc) in out.as_mut_slice().chunks_exact_mut(N).zip(bs.chunks_exact(N)) {
        for (o, x) in oc.iter_mut().zip(&as_[..N]) {
            *o = x * bc[0];
        }
        for (k, bkj) in bc.iter().enumerate().skip(1) {
            for (o, x) in oc.iter_mut().zip(&as_[k * N..(k + 1) * N]) {
                *o += x * bkj;
            }
        }
    }
    out
}
