//! χ² distribution: CDF and quantiles for innovation gating and NEES bounds.
//! Regularized lower incomplete gamma by series / continued fraction (Press et al.,
//! *Numerical Recipes* 3rd ed. §6.2), quantile by bisection.

/// ln Γ(x), Lanczos approximation (Numerical Recipes eq. 6.1.5), |error| < 2e-10 relative.
fn ln_gamma(x: f64) -> f64 {
    const COF: [f64; 6] = [
        76.180_091_729_471_46,
        -86.505_320_329_416_77,
        24.014_098_240_830_91,
        -1.231_739_572_450_155,
        0.120_865_097_386_617_9e-2,
        -0.539_523_938_495_3e-5,
    ];
    let mut y = x;
    let tmp = x + 5.5;
    let tmp = tmp - (x + 0.5) * tmp.ln();
    let mut ser = 1.000_000_000_190_015;
    for c in COF {
        y += 1.0;
        ser += c / y;
    }
    -tmp + (2.506_628_274_631_000_5 * ser / x).ln()
}

/// P(a, x), the regularized lower incomplete gamma function.
fn gamma_p(a: f64, x: f64) -> f64 {
    if x <= 0.0 {
        return 0.0;
    }
    let gln = ln_gamma(a);
    if x < a + 1.0 {
        let (mut ap, mut sum) = (a, 1.0 / a);
        let mut del = sum;
        for _ in 0..1000 {
            ap += 1.0;
            del *= x / ap;
            sum += del;
            if del.abs() < sum.abs() * 1e-16 {
                break;
            }
        }
        sum * (-x + a * x.ln() - gln).exp()
    } else {
        // Lentz continued fraction for Q(a, x).
        let tiny = 1e-300;
        let mut b = x + 1.0 - a;
        let mut c = 1.0 / tiny;
        let mut d = 1.0 / b;
        let mut h = d;
        for i in 1..1000 {
            let an = -(i as f64) * (i as f64 - a);
            b += 2.0;
            d = an * d + b;
            if d.abs() < tiny {
                d = tiny;
            }
            c = b + an / c;
            if c.abs() < tiny {
                c = tiny;
            }
            d = 1.0 / d;
            let del = d * c;
            h *= del;
            if (del - 1.0).abs() < 1e-16 {
                break;
            }
        }
        1.0 - (-x + a * x.ln() - gln).exp() * h
    }
}

/// CDF of χ² with `dof` degrees of freedom.
pub fn chi2_cdf(x: f64, dof: usize) -> f64 {
    gamma_p(dof as f64 / 2.0, x / 2.0)
}

/// Quantile: the x with CDF(x) = p (0 < p < 1).
pub fn chi2_quantile(p: f64, dof: usize) -> f64 {
    let (mut lo, mut hi) = (0.0, (dof as f64) * 10.0 + 100.0);
    for _ in 0..200 {
        let mid = 0.5 * (lo + hi);
        if chi2_cdf(mid, dof) < p {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    0.5 * (lo + hi)
}

/// Two-sided 95 % bounds of a single-run NEES with `dof` degrees of freedom
/// (Bar-Shalom, Li & Kirubarajan 2001 §5.4.2).
pub fn nees_bounds_95(dof: usize) -> (f64, f64) {
    (chi2_quantile(0.025, dof), chi2_quantile(0.975, dof))
}

/// Normalized estimation error squared eᵀ P⁻¹ e; `None` when P is not positive definite.
pub fn nees<const D: usize>(
    err: &nalgebra::SVector<f64, D>,
    cov: &nalgebra::SMatrix<f64, D, D>,
) -> Option<f64> {
    let chol = nalgebra::Cholesky::new(*cov)?;
    Some(err.dot(&chol.solve(err)))
}

/// Fraction of NEES values inside their 95 % bounds.
pub fn fraction_inside_95(nees_values: &[f64], dof: usize) -> f64 {
    if nees_values.is_empty() {
        return 0.0;
    }
    let (lo, hi) = nees_bounds_95(dof);
    nees_values.iter().filter(|&&v| v >= lo && v <= hi).count() as f64 / nees_values.len() as f64
}

/// NEES of a navigation solution against the truth: (position, 3 dof) and (position,
/// velocity, attitude, 9 dof), error in NavCorrection's convention, covariance the first
/// 9×9 block of `p`. `None` when a block is not positive definite.
pub fn nav_nees(
    est: &pignav_mechanization::NavState,
    p: &crate::state::Matrix,
    truth: &pignav_mechanization::NavState,
) -> Option<(f64, f64)> {
    let c = pignav_mechanization::NavCorrection::from_error(est, truth);
    let mut e = nalgebra::SVector::<f64, 9>::zeros();
    for i in 0..3 {
        e[i] = c.position_error_ned_m[i];
        e[3 + i] = c.velocity_error_ned_mps[i];
        e[6 + i] = c.attitude_error_rad[i];
    }
    let p9: nalgebra::SMatrix<f64, 9, 9> = p.fixed_view::<9, 9>(0, 0).into_owned();
    let p3: nalgebra::Matrix3<f64> = p.fixed_view::<3, 3>(0, 0).into_owned();
    let e3 = nalgebra::Vector3::new(e[0], e[1], e[2]);
    Some((nees(&e3, &p3)?, nees(&e, &p9)?))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn quantiles_match_published_tables() {
        // Values from standard χ² tables (e.g. NIST/SEMATECH e-Handbook §1.3.6.7.4).
        let cases = [
            (0.95, 1, 3.841_458_820_694_124),
            (0.99, 2, 9.210_340_371_976_182),
            (0.975, 15, 27.488_392_863_442_98),
            (0.025, 15, 6.262_137_795_043_251),
            (0.999, 3, 16.266_236_196_238_13),
            (0.025, 9, 2.700_389_499_980_86),
        ];
        for (p, k, want) in cases {
            let got = chi2_quantile(p, k);
            assert!((got - want).abs() < 1e-7 * want, "p={p} k={k}: {got} vs {want}");
        }
    }

    #[test]
    fn nav_nees_of_known_errors() {
        use pignav_core::attitude::dcm_from_euler;
        let truth = pignav_mechanization::NavState {
            t_s: 0.0,
            lat_rad: 0.7,
            lon_rad: 0.1,
            h_m: 10.0,
            v_ned_mps: nalgebra::Vector3::new(1.0, 0.0, 0.0),
            c_bn: dcm_from_euler(0.1, 0.0, 1.0),
        };
        // 2 m down error (estimate lower), 0.1 m/s north; σ 1 m and 0.1 m/s, 0.01 rad.
        let est = pignav_mechanization::NavState {
            h_m: 8.0,
            v_ned_mps: nalgebra::Vector3::new(1.1, 0.0, 0.0),
            ..truth
        };
        let mut p = crate::state::Matrix::identity();
        for i in 3..6 {
            p[(i, i)] = 0.01;
        }
        for i in 6..9 {
            p[(i, i)] = 1e-4;
        }
        let (n3, n9) = nav_nees(&est, &p, &truth).unwrap();
        assert!((n3 - 4.0).abs() < 1e-9, "{n3}");
        assert!((n9 - 5.0).abs() < 1e-9, "{n9}");
    }

    #[test]
    fn nees_of_a_one_sigma_error_is_its_dimension() {
        let cov = nalgebra::Matrix3::from_diagonal(&nalgebra::Vector3::new(4.0, 9.0, 0.25));
        let e = nalgebra::Vector3::new(2.0, 3.0, 0.5);
        assert!((nees(&e, &cov).unwrap() - 3.0).abs() < 1e-12);
        assert!(nees(&e, &(-cov)).is_none());
        assert_eq!(fraction_inside_95(&[0.1, 3.0, 20.0, 2.0], 3), 0.5);
    }
}
