//! The χ² distribution's survival function, for goodness-of-fit p-values:
//! `P(χ²_ν ≥ x) = Q(ν/2, x/2)`, the regularised upper incomplete gamma function, by its
//! series for `x < a + 1` and Lentz's continued fraction otherwise (Press et al., *Numerical
//! Recipes*, 3rd ed., §6.2), with `ln Γ` from the Lanczos approximation (g = 7, 9 terms).

/// `ln Γ(x)` for `x > 0` (relative error below 1e-14 over the range used here).
pub fn ln_gamma(x: f64) -> f64 {
    const G: f64 = 7.0;
    const C: [f64; 9] = [
        0.999_999_999_999_809_9,
        676.520_368_121_885_1,
        -1_259.139_216_722_402_8,
        771.323_428_777_653_1,
        -176.615_029_162_140_6,
        12.507_343_278_686_905,
        -0.138_571_095_265_720_12,
        9.984_369_578_019_572e-6,
        1.505_632_735_149_311_6e-7,
    ];
    if x < 0.5 {
        // Reflection: Γ(x) Γ(1 − x) = π / sin(πx).
        let pi = core::f64::consts::PI;
        return (pi / (pi * x).sin()).ln() - ln_gamma(1.0 - x);
    }
    let x = x - 1.0;
    let mut a = C[0];
    let t = x + G + 0.5;
    for (i, c) in C.iter().enumerate().skip(1) {
        a += c / (x + i as f64);
    }
    0.5 * (2.0 * core::f64::consts::PI).ln() + (x + 0.5) * t.ln() - t + a.ln()
}

/// Regularised upper incomplete gamma `Q(a, x) = Γ(a, x)/Γ(a)` for `a > 0`, `x ≥ 0`.
pub fn gamma_q(a: f64, x: f64) -> f64 {
    if !(a > 0.0) || !(x >= 0.0) {
        return f64::NAN;
    }
    if x == 0.0 {
        return 1.0;
    }
    if x.is_infinite() {
        return 0.0;
    }
    let ln_pre = a * x.ln() - x - ln_gamma(a);
    if x < a + 1.0 {
        // P(a, x) = e^{−x} x^a / Γ(a+1) Σ x^n / ((a+1)…(a+n)).
        let mut term = 1.0 / a;
        let mut sum = term;
        let mut ap = a;
        for _ in 0..10_000 {
            ap += 1.0;
            term *= x / ap;
            sum += term;
            if term.abs() < sum.abs() * 1e-16 {
                break;
            }
        }
        1.0 - sum * ln_pre.exp()
    } else {
        // Q(a, x) = e^{−x} x^a / Γ(a) · 1/(x + 1 − a − 1·(1−a)/(x + 3 − a − …)).
        let tiny = 1e-300;
        let mut b = x + 1.0 - a;
        let mut c = 1.0 / tiny;
        let mut d = 1.0 / b;
        let mut h = d;
        for i in 1..10_000 {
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
        ln_pre.exp() * h
    }
}

/// `P(χ²_dof ≥ chi2)`: the p-value of a χ² goodness-of-fit statistic (NaN for `dof = 0`).
pub fn chi2_survival(chi2: f64, dof: usize) -> f64 {
    if dof == 0 {
        return f64::NAN;
    }
    gamma_q(0.5 * dof as f64, 0.5 * chi2.max(0.0))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn known_values() {
        // Γ(5) = 24, Γ(1/2) = √π.
        assert!((ln_gamma(5.0) - 24f64.ln()).abs() < 1e-13);
        assert!((ln_gamma(0.5) - core::f64::consts::PI.sqrt().ln()).abs() < 1e-13);
        // Two degrees of freedom: e^{−x/2}.
        for x in [0.1, 1.0, 3.0, 10.0, 40.0] {
            let q = chi2_survival(x, 2);
            assert!((q / (-0.5 * x).exp() - 1.0).abs() < 1e-12, "{x}: {q}");
        }
        // One degree of freedom: erfc(√(x/2)); x = 3.841459 is the 95 % point.
        assert!((chi2_survival(3.841_458_820_694_124, 1) - 0.05).abs() < 1e-10);
        // Ten degrees of freedom: 18.307038 is the 95 % point, 23.209251 the 99 % point.
        assert!((chi2_survival(18.307_038_053_275_146, 10) - 0.05).abs() < 1e-10);
        assert!((chi2_survival(23.209_251_158_954_356, 10) - 0.01).abs() < 1e-10);
        assert_eq!(chi2_survival(0.0, 4), 1.0);
        assert!(chi2_survival(1e4, 4) < 1e-300);
        assert!(chi2_survival(1.0, 0).is_nan());
    }
}
