//! FOS against direct least squares, and recovery of sinusoids in seeded noise.

use nalgebra::{DMatrix, DVector};
use pignav_detector::fos::{fos, Candidate, CandidateSet, FosError, FosStop, StopReason};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};
use std::f64::consts::PI;

fn grid(n_freqs: usize, n: usize) -> Vec<f64> {
    // Off-bin frequencies so the candidates are genuinely non-orthogonal.
    (1..=n_freqs)
        .map(|k| 2.0 * PI * (k as f64 + 0.37) / n as f64)
        .collect()
}

fn signal(n: usize, comps: &[(f64, f64, f64)], offset: f64, sigma: f64, seed: u64) -> Vec<f64> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let noise = Normal::new(0.0, sigma).unwrap();
    (0..n)
        .map(|i| {
            let x = i as f64;
            offset
                + comps
                    .iter()
                    .map(|&(w, a, ph)| a * (w * x + ph).sin())
                    .sum::<f64>()
                + noise.sample(&mut rng)
        })
        .collect()
}

#[test]
fn fos_coefficients_equal_direct_least_squares_on_the_selected_terms() {
    let n = 200;
    let omegas = grid(30, n);
    let cands = CandidateSet::sinusoids(n, &omegas, true).unwrap();
    let y = signal(
        n,
        &[
            (omegas[3], 1.5, 0.4),
            (omegas[11], 0.7, -1.0),
            (omegas[12], 0.4, 2.0),
        ],
        0.3,
        0.2,
        7,
    );
    let stop = FosStop {
        max_terms: 9,
        mse_ratio: 0.0,
        wgn_test: false,
    };
    let m = fos(&cands, &y, &stop).unwrap();
    assert_eq!(m.terms.len(), 10);
    assert_eq!(m.stop, StopReason::TermBudget);
    // Direct LS with QR on the same columns.
    let a = DMatrix::from_fn(n, m.terms.len(), |i, j| cands.value(m.terms[j], i));
    let b = DVector::from_vec(y.clone());
    let qr = a.clone().qr();
    let rhs = qr.q().transpose() * &b;
    let x = qr.r().solve_upper_triangular(&rhs).unwrap();
    let scale = x.amax();
    for (j, &c) in m.coeffs.iter().enumerate() {
        assert!((c - x[j]).abs() <= 1e-9 * scale, "term {j}: fos {c} ls {}", x[j]);
    }
    // MSE of eq. 14 equals the residual of the fit, and the output is the fitted series.
    let fitted = &a * &x;
    let resid: f64 = (0..n).map(|i| (y[i] - fitted[i]).powi(2)).sum::<f64>() / n as f64;
    assert!((m.mse - resid).abs() <= 1e-9 * resid);
    for i in 0..n {
        assert!((m.output[i] - fitted[i]).abs() <= 1e-9 * scale);
    }
}

#[test]
fn fos_recovers_frequencies_and_amplitudes_of_sinusoids_in_noise() {
    let n = 256;
    let omegas = grid(40, n);
    let cands = CandidateSet::sinusoids(n, &omegas, true).unwrap();
    let sigma = 0.3;
    let truth = [
        (omegas[5], 2.0, 0.3),
        (omegas[17], 1.0, 1.2),
        (omegas[29], 0.6, -2.1),
    ];
    for seed in 0..5 {
        let y = signal(n, &truth, -9.8, sigma, 100 + seed);
        let m = fos(
            &cands,
            &y,
            &FosStop {
                max_terms: 20,
                ..FosStop::default()
            },
        )
        .unwrap();
        assert_eq!(m.stop, StopReason::WhiteNoise, "seed {seed}");
        for &(w, amp, _) in &truth {
            let coef = |want_sin: bool| {
                m.terms
                    .iter()
                    .zip(&m.coeffs)
                    .find_map(|(&t, &c)| match cands.candidate(t) {
                        Candidate::Sin {
                            omega_rad_per_sample: o,
                        } if want_sin && o == w => Some(c),
                        Candidate::Cos {
                            omega_rad_per_sample: o,
                        } if !want_sin && o == w => Some(c),
                        _ => None,
                    })
            };
            let (s, c) = (coef(true).unwrap_or(0.0), coef(false).unwrap_or(0.0));
            let got = s.hypot(c);
            // LS amplitude error of a sinusoid: σ·√(2/N) per coefficient; allow 4σ.
            let tol = 4.0 * sigma * (2.0 / n as f64).sqrt();
            assert!((got - amp).abs() < tol, "seed {seed} ω {w}: {got} vs {amp}");
        }
        // The WGN rule admits a term at ~4.6 % per candidate (χ²₁ > 4), so with 80
        // candidates a few spurious ones, but it stops long before the budget.
        assert!(m.terms.len() <= 1 + 6 + 8, "seed {seed}: {} terms", m.terms.len());
        // The residual MSE is the noise variance, to sampling error.
        assert!(
            (m.mse / (sigma * sigma) - 1.0).abs() < 0.25,
            "seed {seed}: mse {}",
            m.mse
        );
        let c0 = m
            .terms
            .iter()
            .position(|&t| cands.candidate(t) == Candidate::Constant);
        assert_eq!(c0, Some(0));
    }
}

#[test]
fn mse_ratio_rule_stops_once_the_signal_is_explained() {
    let n = 128;
    let omegas = grid(20, n);
    let cands = CandidateSet::sinusoids(n, &omegas, false).unwrap();
    let y: Vec<f64> = (0..n).map(|i| 3.0 * (omegas[4] * i as f64).cos()).collect();
    let m = fos(
        &cands,
        &y,
        &FosStop {
            max_terms: 10,
            mse_ratio: 1e-6,
            wgn_test: false,
        },
    )
    .unwrap();
    assert_eq!(m.stop, StopReason::MseRatio);
    assert_eq!(m.terms.len(), 1);
    assert!(
        matches!(cands.candidate(m.terms[0]), Candidate::Cos { omega_rad_per_sample } if omega_rad_per_sample == omegas[4])
    );
    assert!((m.coeffs[0] - 3.0).abs() < 1e-12);
}

#[test]
fn pure_noise_selects_almost_nothing() {
    let n = 200;
    let cands = CandidateSet::sinusoids(n, &grid(30, n), true).unwrap();
    let mut total = 0;
    for seed in 0..20 {
        let y = signal(n, &[], 0.0, 1.0, seed);
        let m = fos(
            &cands,
            &y,
            &FosStop {
                max_terms: 40,
                ..FosStop::default()
            },
        )
        .unwrap();
        assert_eq!(m.stop, StopReason::WhiteNoise);
        // Every admitted term passed Q ≥ 4/(N+1)·MSE; together they explain little.
        let explained: f64 = m.q[1..].iter().sum();
        assert!(explained < 0.25 * m.mean_square, "seed {seed}: {explained}");
        total += m.terms.len() - 1;
    }
    assert!(total <= 20 * 8, "{total} spurious terms over 20 records");
}

#[test]
fn bad_records_are_errors() {
    let cands = CandidateSet::sinusoids(16, &[0.5], true).unwrap();
    assert_eq!(
        fos(&cands, &[0.0; 15], &FosStop::default()).unwrap_err(),
        FosError::LengthMismatch {
            expected: 16,
            got: 15
        }
    );
    let mut y = vec![0.0; 16];
    y[3] = f64::NAN;
    assert_eq!(
        fos(&cands, &y, &FosStop::default()).unwrap_err(),
        FosError::NonFinite { index: 3 }
    );
    assert!(CandidateSet::sinusoids(16, &[4.0], true).is_err());
}
