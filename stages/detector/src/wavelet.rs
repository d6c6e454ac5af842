//! Daubechies-8 (db8) orthogonal filter bank, periodized, and soft-threshold denoising
//! (Donoho & Johnstone 1994), the chapter's wavelet baseline (4 levels of decomposition).
//!
//! Consumes a record whose length is a multiple of 2^levels; emits the detail-band
//! reconstruction after thresholding (the approximation, i.e. gravity and slow
//! accelerations, is dropped so that its amplitude measures jolts only).

/// db8 decomposition low-pass filter (Daubechies 1992, Table 6.1, as published by
/// PyWavelets `dec_lo`): 16 taps, Σ = √2, orthonormal under even shifts.
pub const DB8_DEC_LO: [f64; 16] = [
    -0.000_117_476_784_002_281_92,
    0.000_675_449_405_998_556_8,
    -0.000_391_740_372_995_977_1,
    -0.004_870_352_993_010_66,
    0.008_746_094_047_015_655,
    0.013_981_027_917_015_516,
    -0.044_088_253_931_064_72,
    -0.017_369_301_002_022_11,
    0.128_747_426_620_186,
    0.000_472_484_573_997_972_54,
    -0.284_015_542_962_428_1,
    -0.015_829_105_256_023_893,
    0.585_354_683_654_869_1,
    0.675_630_736_298_012_8,
    0.312_871_590_914_465_9,
    0.054_415_842_243_081_61,
];

/// Quadrature-mirror high pass: g[k] = (−1)^k h[L−1−k].
pub fn db8_dec_hi() -> [f64; 16] {
    let mut hi = [0.0; 16];
    for (k, v) in hi.iter_mut().enumerate() {
        let s = if k % 2 == 0 { 1.0 } else { -1.0 };
        *v = s * DB8_DEC_LO[15 - k];
    }
    hi
}

/// One analysis level, periodized: a[k] = Σ h[j] x[(2k+j) mod n], d likewise with g.
pub fn analyze(x: &[f64], approx: &mut [f64], detail: &mut [f64]) {
    let n = x.len();
    let hi = db8_dec_hi();
    for k in 0..n / 2 {
        let (mut a, mut d) = (0.0, 0.0);
        let base = 2 * k;
        if base + 16 <= n {
            // No wrap: the common case, without a modulo per tap.
            for (j, &v) in x[base..base + 16].iter().enumerate() {
                a += DB8_DEC_LO[j] * v;
                d += hi[j] * v;
            }
        } else {
            for j in 0..16 {
                let v = x[(base + j) % n];
                a += DB8_DEC_LO[j] * v;
                d += hi[j] * v;
            }
        }
        approx[k] = a;
        detail[k] = d;
    }
}

/// One synthesis level, the transpose of [`analyze`] (the transform is orthogonal).
pub fn synthesize(approx: &[f64], detail: &[f64], out: &mut [f64]) {
    let n = 2 * approx.len();
    let hi = db8_dec_hi();
    out[..n].iter_mut().for_each(|v| *v = 0.0);
    for k in 0..n / 2 {
        let base = 2 * k;
        let (a, d) = (approx[k], detail[k]);
        if base + 16 <= n {
            for (j, o) in out[base..base + 16].iter_mut().enumerate() {
                *o += DB8_DEC_LO[j] * a + hi[j] * d;
            }
        } else {
            for j in 0..16 {
                out[(base + j) % n] += DB8_DEC_LO[j] * a + hi[j] * d;
            }
        }
    }
}

/// Multi-level periodized db8 transform with preallocated buffers.
#[derive(Debug, Clone)]
pub struct Db8Bank {
    n: usize,
    levels: usize,
    /// Coefficients laid out as [a_L | d_L | d_{L−1} | … | d_1].
    coeffs: Vec<f64>,
    work: Vec<f64>,
    work2: Vec<f64>,
}

impl Db8Bank {
    /// `n` must be a positive multiple of 2^levels.
    pub fn new(n: usize, levels: usize) -> Option<Self> {
        let block = 1usize.checked_shl(levels as u32)?;
        if levels == 0 || n == 0 || !n.is_multiple_of(block) {
            return None;
        }
        Some(Self {
            n,
            levels,
            coeffs: vec![0.0; n],
            work: vec![0.0; n],
            work2: vec![0.0; n],
        })
    }
    pub fn len(&self) -> usize {
        self.n
    }
    pub fn is_empty(&self) -> bool {
        self.n == 0
    }
    pub fn levels(&self) -> usize {
        self.levels
    }
    /// Coefficients of the last [`Self::decompose`]: [a_L | d_L | … | d_1].
    pub fn coeffs(&self) -> &[f64] {
        &self.coeffs
    }
    pub fn coeffs_mut(&mut self) -> &mut [f64] {
        &mut self.coeffs
    }

    pub fn decompose(&mut self, x: &[f64]) {
        self.work[..self.n].copy_from_slice(&x[..self.n]);
        let mut len = self.n;
        for _ in 0..self.levels {
            let half = len / 2;
            let (a, d) = self.work2[..len].split_at_mut(half);
            analyze(&self.work[..len], a, d);
            self.coeffs[half..len].copy_from_slice(&self.work2[half..len]);
            self.work[..half].copy_from_slice(&self.work2[..half]);
            len = half;
        }
        self.coeffs[..len].copy_from_slice(&self.work[..len]);
    }

    /// Inverse of [`Self::decompose`] from the current coefficients into `out`.
    pub fn reconstruct(&mut self, out: &mut [f64]) {
        let mut len = self.n >> self.levels;
        self.work[..len].copy_from_slice(&self.coeffs[..len]);
        for _ in 0..self.levels {
            synthesize(&self.work[..len], &self.coeffs[len..2 * len], &mut self.work2);
            self.work[..2 * len].copy_from_slice(&self.work2[..2 * len]);
            len *= 2;
        }
        out[..self.n].copy_from_slice(&self.work[..self.n]);
    }

    /// Soft-threshold denoising: σ = MAD(d_1)/0.6745, λ = scale·σ·√(2 ln n); the
    /// approximation is zeroed, so `out` is the denoised detail band. Returns σ.
    pub fn denoise_details(&mut self, x: &[f64], scale: f64, out: &mut [f64]) -> f64 {
        self.decompose(x);
        let n = self.n;
        let d1 = n / 2;
        self.work[..d1].copy_from_slice(&self.coeffs[d1..n]);
        let sigma = median_abs(&mut self.work[..d1]) / 0.6745;
        let lambda = scale * sigma * (2.0 * (n as f64).ln()).sqrt();
        let n_approx = n >> self.levels;
        self.coeffs[..n_approx].iter_mut().for_each(|v| *v = 0.0);
        for c in &mut self.coeffs[n_approx..] {
            *c = c.signum() * (c.abs() - lambda).max(0.0);
        }
        self.reconstruct(out);
        sigma
    }
}

/// Median of |v| (reorders `v`).
fn median_abs(v: &mut [f64]) -> f64 {
    v.iter_mut().for_each(|x| *x = x.abs());
    let mid = v.len() / 2;
    let (_, m, _) = v.select_nth_unstable_by(mid, f64::total_cmp);
    *m
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn db8_filter_is_orthonormal_with_eight_vanishing_moments() {
        let sum: f64 = DB8_DEC_LO.iter().sum();
        assert!((sum - std::f64::consts::SQRT_2).abs() < 1e-12);
        for m in 0..8 {
            let s: f64 = (0..16 - 2 * m)
                .map(|k| DB8_DEC_LO[k] * DB8_DEC_LO[k + 2 * m])
                .sum();
            let want = if m == 0 { 1.0 } else { 0.0 };
            // The published 16-digit taps are orthonormal to ~2e-12.
            assert!((s - want).abs() < 1e-11, "shift {m}: {s}");
        }
        let hi = db8_dec_hi();
        for p in 0..8 {
            let s: f64 = (0..16).map(|k| hi[k] * (k as f64).powi(p)).sum();
            assert!(s.abs() / 15f64.powi(p) < 1e-9, "moment {p}: {s}");
        }
    }

    #[test]
    fn four_level_bank_reconstructs_perfectly() {
        let n = 64;
        let x: Vec<f64> = (0..n)
            .map(|i| ((i * 37 % 11) as f64 - 5.0) * 0.3 + (i as f64 * 0.2).sin())
            .collect();
        let mut bank = Db8Bank::new(n, 4).unwrap();
        bank.decompose(&x);
        // Orthogonal transform: energy is preserved (Parseval).
        let e_x: f64 = x.iter().map(|v| v * v).sum();
        let e_c: f64 = bank.coeffs().iter().map(|v| v * v).sum();
        assert!((e_x - e_c).abs() < 1e-10 * e_x);
        let mut y = vec![0.0; n];
        bank.reconstruct(&mut y);
        for (a, b) in x.iter().zip(&y) {
            assert!((a - b).abs() < 1e-10, "{a} vs {b}");
        }
    }

    #[test]
    fn bank_rejects_lengths_not_divisible_by_two_to_the_levels() {
        assert!(Db8Bank::new(40, 4).is_none());
        assert!(Db8Bank::new(48, 4).is_some());
        assert!(Db8Bank::new(64, 0).is_none());
    }

    #[test]
    fn denoising_a_constant_leaves_no_detail() {
        let x = vec![-9.81; 64];
        let mut bank = Db8Bank::new(64, 4).unwrap();
        let mut out = vec![1.0; 64];
        bank.denoise_details(&x, 1.0, &mut out);
        assert!(out.iter().all(|v| v.abs() < 1e-9));
    }
}
