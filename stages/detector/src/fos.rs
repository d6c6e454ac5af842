//! Fast orthogonal search (Korenberg 1989; the chapter eq. 5–16).
//!
//! Consumes a data record `y(n)`, `n = 0..N`, and a [`CandidateSet`] of functions
//! `p_m(n)`; emits the few terms that reduce the mean-squared error most, their weights
//! `a_m` on the original (non-orthogonal) candidates, the model output and the MSE.
//! Everything that depends only on the candidates (the tables `p_m(n)` and the time
//! averages of candidate pairs) lives in the [`CandidateSet`], built once; a fit then
//! costs one correlation of `y` with each candidate plus `O(K·M²)` recurrences, and never
//! forms the orthogonal functions `w_m(n)`.

use thiserror::Error;

/// One candidate function.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Candidate {
    /// `p(n) = 1`.
    Constant,
    /// `p(n) = sin(ω n)`, ω in rad/sample (eq. 16).
    Sin { omega_rad_per_sample: f64 },
    /// `p(n) = cos(ω n)`, ω in rad/sample (eq. 16).
    Cos { omega_rad_per_sample: f64 },
}

#[derive(Debug, Error, PartialEq)]
pub enum FosError {
    #[error("fos: record has {got} samples, the candidate set was built for {expected}")]
    LengthMismatch { expected: usize, got: usize },
    #[error("fos: sample {index} of the record is not finite")]
    NonFinite { index: usize },
    #[error("fos: candidate set: {0}")]
    BadCandidates(String),
}

/// Candidate functions over a record of fixed length, with their pair time averages.
#[derive(Debug, Clone)]
pub struct CandidateSet {
    n_samples: usize,
    labels: Vec<Candidate>,
    /// `p_m(n)`, row-major `[m][n]`.
    table: Vec<f64>,
    /// `\overline{p_m p_r}`, row-major `[m][r]`.
    avg_prod: Vec<f64>,
    constant: Option<usize>,
}

impl CandidateSet {
    /// A constant (if `constant`) followed by a sin/cos pair at each digital frequency
    /// (eq. 16). Frequencies must lie in (0, π) rad/sample.
    pub fn sinusoids(
        n_samples: usize,
        omegas_rad_per_sample: &[f64],
        constant: bool,
    ) -> Result<Self, FosError> {
        let mut labels = Vec::with_capacity(1 + 2 * omegas_rad_per_sample.len());
        if constant {
            labels.push(Candidate::Constant);
        }
        for &w in omegas_rad_per_sample {
            if !(w > 0.0 && w < std::f64::consts::PI) {
                return Err(FosError::BadCandidates(format!(
                    "frequency {w} rad/sample outside (0, π)"
                )));
            }
            labels.push(Candidate::Sin {
                omega_rad_per_sample: w,
            });
            labels.push(Candidate::Cos {
                omega_rad_per_sample: w,
            });
        }
        Self::from_labels(n_samples, labels)
    }

    fn from_labels(n_samples: usize, labels: Vec<Candidate>) -> Result<Self, FosError> {
        if n_samples < 2 {
            return Err(FosError::BadCandidates(format!("record length {n_samples} < 2")));
        }
        if labels.is_empty() {
            return Err(FosError::BadCandidates("no candidates".into()));
        }
        let k = labels.len();
        let mut table = vec![0.0; k * n_samples];
        for (m, c) in labels.iter().enumerate() {
            for n in 0..n_samples {
                let x = n as f64;
                table[m * n_samples + n] = match *c {
                    Candidate::Constant => 1.0,
                    Candidate::Sin {
                        omega_rad_per_sample: w,
                    } => (w * x).sin(),
                    Candidate::Cos {
                        omega_rad_per_sample: w,
                    } => (w * x).cos(),
                };
            }
        }
        let inv_n = 1.0 / n_samples as f64;
        let mut avg_prod = vec![0.0; k * k];
        for m in 0..k {
            for r in 0..=m {
                let pm = &table[m * n_samples..(m + 1) * n_samples];
                let pr = &table[r * n_samples..(r + 1) * n_samples];
                let v = pm.iter().zip(pr).map(|(a, b)| a * b).sum::<f64>() * inv_n;
                avg_prod[m * k + r] = v;
                avg_prod[r * k + m] = v;
            }
        }
        let constant = labels.iter().position(|c| *c == Candidate::Constant);
        Ok(Self {
            n_samples,
            labels,
            table,
            avg_prod,
            constant,
        })
    }

    pub fn n_samples(&self) -> usize {
        self.n_samples
    }
    pub fn len(&self) -> usize {
        self.labels.len()
    }
    pub fn is_empty(&self) -> bool {
        self.labels.is_empty()
    }
    pub fn candidate(&self, m: usize) -> Candidate {
        self.labels[m]
    }
    /// Index of the constant candidate, if the set has one.
    pub fn constant_index(&self) -> Option<usize> {
        self.constant
    }
    /// `p_m(n)`.
    pub fn value(&self, m: usize, n: usize) -> f64 {
        self.table[m * self.n_samples + n]
    }
    fn row(&self, m: usize) -> &[f64] {
        &self.table[m * self.n_samples..(m + 1) * self.n_samples]
    }
    fn avg(&self, m: usize, r: usize) -> f64 {
        self.avg_prod[m * self.labels.len() + r]
    }
}

/// The three stopping rules of the chapter (after eq. 15).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FosStop {
    /// Term budget, not counting the constant (which, if present, is always fitted first).
    pub max_terms: usize,
    /// Stop once MSE / \overline{y²} falls below this (0 disables).
    pub mse_ratio: f64,
    /// Stop when the best next term reduces the MSE by less than fitting white Gaussian
    /// noise would: Q < 4/(N+1) · MSE (Korenberg 1989).
    pub wgn_test: bool,
}

impl Default for FosStop {
    fn default() -> Self {
        Self {
            max_terms: 8,
            mse_ratio: 0.0,
            wgn_test: true,
        }
    }
}

/// Why a fit stopped.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum StopReason {
    TermBudget,
    MseRatio,
    WhiteNoise,
    /// Every remaining candidate is (numerically) a combination of the selected ones.
    Exhausted,
}

/// Result of a fit that allocates ([`fos`]).
#[derive(Debug, Clone, PartialEq)]
pub struct FosModel {
    /// Selected candidate indices, in order of selection (constant first if present).
    pub terms: Vec<usize>,
    /// Weights `a_m` on the original candidates, parallel to `terms` (eq. 5).
    pub coeffs: Vec<f64>,
    /// MSE reduction `Q_m` of each term (eq. 15), parallel to `terms`.
    pub q: Vec<f64>,
    /// Model output `Σ a_m p_m(n)`.
    pub output: Vec<f64>,
    /// Residual MSE (eq. 14).
    pub mse: f64,
    /// \overline{y²}.
    pub mean_square: f64,
    pub stop: StopReason,
}

/// Summary of a workspace fit; terms and coefficients stay in the workspace.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FitSummary {
    pub n_terms: usize,
    pub mse: f64,
    pub mean_square: f64,
    pub stop: StopReason,
}

/// Reusable scratch for repeated fits on one candidate set: no allocation per fit.
#[derive(Debug, Clone)]
pub struct FosWorkspace {
    k: usize,
    max_sel: usize,
    /// `\overline{y p_m}`.
    yp: Vec<f64>,
    /// Running `D(m,m)` of each unselected candidate after the current terms.
    dmm: Vec<f64>,
    /// Running `C(m)` of each unselected candidate.
    cm: Vec<f64>,
    /// `D(m, r)` for every candidate m against the r-th selected term, `[m][r]`.
    d: Vec<f64>,
    taken: Vec<bool>,
    sel: Vec<usize>,
    /// `α_{jr}` between selected terms, `[j][r]`, r < j.
    alpha: Vec<f64>,
    g: Vec<f64>,
    q: Vec<f64>,
    a: Vec<f64>,
}

/// Relative size under which `D(m,m)` marks a candidate as dependent on the selected ones.
const DEPENDENT_REL: f64 = 1e-10;

impl FosWorkspace {
    pub fn new(cands: &CandidateSet, max_terms: usize) -> Self {
        let k = cands.len();
        let max_sel = (max_terms + 1).min(k);
        Self {
            k,
            max_sel,
            yp: vec![0.0; k],
            dmm: vec![0.0; k],
            cm: vec![0.0; k],
            d: vec![0.0; k * max_sel],
            taken: vec![false; k],
            sel: Vec::with_capacity(max_sel),
            alpha: vec![0.0; max_sel * max_sel],
            g: vec![0.0; max_sel],
            q: vec![0.0; max_sel],
            a: vec![0.0; max_sel],
        }
    }

    /// Selected candidate indices of the last fit.
    pub fn terms(&self) -> &[usize] {
        &self.sel
    }
    /// Weights `a_m` of the last fit, parallel to [`Self::terms`].
    pub fn coeffs(&self) -> &[f64] {
        &self.a[..self.sel.len()]
    }
    /// `Q_m` of the last fit, parallel to [`Self::terms`].
    pub fn q(&self) -> &[f64] {
        &self.q[..self.sel.len()]
    }
    /// Model output at sample n, optionally leaving out the constant term.
    pub fn output_at(&self, cands: &CandidateSet, n: usize, with_constant: bool) -> f64 {
        self.sel
            .iter()
            .zip(self.coeffs())
            .filter(|(&m, _)| with_constant || Some(m) != cands.constant)
            .map(|(&m, &a)| a * cands.value(m, n))
            .sum()
    }

    /// Fits `y` (length `cands.n_samples()`); the term budget is `min(stop.max_terms,
    /// the budget this workspace was made for)`.
    pub fn fit(&mut self, cands: &CandidateSet, y: &[f64], stop: &FosStop) -> Result<FitSummary, FosError> {
        let n = cands.n_samples();
        if y.len() != n || self.k != cands.len() {
            return Err(FosError::LengthMismatch {
                expected: n,
                got: y.len(),
            });
        }
        if let Some(index) = y.iter().position(|v| !v.is_finite()) {
            return Err(FosError::NonFinite { index });
        }
        let inv_n = 1.0 / n as f64;
        let mean_square = dot(y, y) * inv_n;
        for m in 0..self.k {
            self.yp[m] = dot(cands.row(m), y) * inv_n;
            self.dmm[m] = cands.avg(m, m);
            self.cm[m] = self.yp[m];
            self.taken[m] = false;
        }
        self.sel.clear();
        let mut mse = mean_square;
        let budget = self
            .max_sel
            .min(stop.max_terms + usize::from(cands.constant.is_some()));
        let wgn_factor = 4.0 / (n as f64 + 1.0);
        let mut reason = StopReason::TermBudget;
        while self.sel.len() < budget {
            let forced = if self.sel.is_empty() { cands.constant } else { None };
            let best = forced.or_else(|| self.best_candidate(cands));
            let Some(m) = best else {
                reason = StopReason::Exhausted;
                break;
            };
            // Eq. 11, 15.
            let g = self.cm[m] / self.dmm[m];
            let q = g * g * self.dmm[m];
            if forced.is_none() && stop.wgn_test && q < wgn_factor * mse {
                reason = StopReason::WhiteNoise;
                break;
            }
            self.add_term(cands, m, g, q);
            mse = (mse - q).max(0.0); // eq. 14
            if stop.mse_ratio > 0.0 && mse < stop.mse_ratio * mean_square {
                reason = StopReason::MseRatio;
                break;
            }
        }
        self.back_substitute();
        Ok(FitSummary {
            n_terms: self.sel.len(),
            mse,
            mean_square,
            stop: reason,
        })
    }

    fn best_candidate(&self, cands: &CandidateSet) -> Option<usize> {
        let mut best: Option<(usize, f64)> = None;
        for m in 0..self.k {
            if self.taken[m] || self.dmm[m] <= DEPENDENT_REL * cands.avg(m, m) {
                continue;
            }
            let q = self.cm[m] * self.cm[m] / self.dmm[m];
            if best.is_none_or(|(_, bq)| q > bq) {
                best = Some((m, q));
            }
        }
        best.map(|(m, _)| m)
    }

    /// Appends candidate `m` as term r and updates D, α, C of the rest (eq. 12–13).
    fn add_term(&mut self, cands: &CandidateSet, m: usize, g: f64, q: f64) {
        let r = self.sel.len();
        let ms = self.max_sel;
        for i in 0..r {
            self.alpha[r * ms + i] = self.d[m * ms + i] / self.d[self.sel[i] * ms + i];
        }
        self.d[m * ms + r] = self.dmm[m];
        self.g[r] = g;
        self.q[r] = q;
        self.taken[m] = true;
        self.sel.push(m);
        let d_rr = self.dmm[m];
        let c_r = self.cm[m];
        for j in 0..self.k {
            if self.taken[j] {
                continue;
            }
            // D(j, r) = \overline{p_j p_r} − Σ_{i<r} α_{ri} D(j, i)  (eq. 12)
            let mut djr = cands.avg(j, m);
            for i in 0..r {
                djr -= self.alpha[r * ms + i] * self.d[j * ms + i];
            }
            self.d[j * ms + r] = djr;
            let a_jr = djr / d_rr;
            self.dmm[j] -= a_jr * djr;
            self.cm[j] -= a_jr * c_r; // eq. 13
        }
    }

    /// Orthogonal weights g to candidate weights a: w_j = p_j − Σ_{i<j} α_{ji} w_i.
    fn back_substitute(&mut self) {
        let len = self.sel.len();
        let ms = self.max_sel;
        self.a[..len].copy_from_slice(&self.g[..len]);
        for j in (0..len).rev() {
            let aj = self.a[j];
            for i in 0..j {
                self.a[i] -= self.alpha[j * ms + i] * aj;
            }
        }
    }
}

/// Fits `y` on `cands` and returns the full model (allocates; see [`FosWorkspace`] for
/// repeated fits).
pub fn fos(cands: &CandidateSet, y: &[f64], stop: &FosStop) -> Result<FosModel, FosError> {
    let mut ws = FosWorkspace::new(cands, stop.max_terms);
    let s = ws.fit(cands, y, stop)?;
    let output = (0..cands.n_samples())
        .map(|n| ws.output_at(cands, n, true))
        .collect();
    Ok(FosModel {
        terms: ws.terms().to_vec(),
        coeffs: ws.coeffs().to_vec(),
        q: ws.q().to_vec(),
        output,
        mse: s.mse,
        mean_square: s.mean_square,
        stop: s.stop,
    })
}

/// Σ aᵢbᵢ in four interleaved partial sums: an in-order f64 sum is one chain of
/// dependent adds (4 cycles each) that the compiler may not reorder; four chains run in
/// parallel and vectorise. Rounding differs from the in-order sum, both within the
/// standard bound n·ε·Σ|aᵢbᵢ| (Higham 2002, §4.2).
fn dot(a: &[f64], b: &[f64]) -> f64 {
    let n = a.len().min(b.len());
    let (a, b) = (&a[..n], &b[..n]);
    let mut acc = [0.0f64; 4];
    let (ca, cb) = (a.chunks_exact(4), b.chunks_exact(4));
    let (ra, rb) = (ca.remainder(), cb.remainder());
    for (x, y) in ca.zip(cb) {
        for l in 0..4 {
            acc[l] += x[l] * y[l];
        }
    }
    let tail: f64 = ra.iter().zip(rb).map(|(x, y)| x * y).sum();
    (acc[0] + acc[1]) + (acc[2] + acc[3]) + tail
}

#[cfg(test)]
mod tests {
    use super::dot;

    #[test]
    fn four_lane_dot_is_the_in_order_sum_within_the_rounding_bound() {
        for n in [0usize, 1, 3, 4, 7, 160, 161, 163] {
            let a: Vec<f64> = (0..n).map(|i| (0.37 * i as f64).sin() * 1e3).collect();
            let b: Vec<f64> = (0..n).map(|i| 1.0 + (1.3 * i as f64).cos()).collect();
            let in_order: f64 = a.iter().zip(&b).map(|(x, y)| x * y).sum();
            let abs: f64 = a.iter().zip(&b).map(|(x, y)| (x * y).abs()).sum();
            // Both sums are within n·ε·Σ|aᵢbᵢ| of the exact value.
            let bound = 2.0 * n as f64 * f64::EPSILON * abs;
            let d = (dot(&a, &b) - in_order).abs();
            assert!(d <= bound, "n = {n}: {d:e} > {bound:e}");
        }
        assert_eq!(dot(&[1.0, 2.0, 3.0, 4.0, 5.0], &[1.0; 5]), 15.0);
    }
}
