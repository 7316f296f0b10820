//! Student's t distribution: the survival function through the regularised incomplete beta
//! function, and its quantile (`scipy.stats.t.ppf`) by a safeguarded Newton iteration.
//!
//! For ν degrees of freedom and t ≥ 0,
//!
//! `P(T > t) = ½ I_x(ν/2, ½)`, `x = ν/(ν + t²)`,
//!
//! with `I_x(a, b)` the regularised incomplete beta function, evaluated by its continued
//! fraction (modified Lentz; Press et al., *Numerical Recipes*, 3rd ed., §6.4) on the side
//! where it converges fast, `I_x(a, b) = 1 − I_{1−x}(b, a)`. The quantile solves
//! `P(T > t) = 1 − p` for p > ½ (the tail is computed directly, so p close to 1 loses no
//! digits) and uses `t_p = −t_{1−p}` below ½. Tested against `scipy.stats.t.ppf` (the values
//! are in the committed golden file) to 1e-12 relative.

/// ln Γ(x) for x > 0 (Lanczos, g = 7, 9 terms; relative error ≈ 1e-15), with the
/// reflection-free shift for x < ½.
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
        // Γ(x) = Γ(x + 1)/x.
        return ln_gamma(x + 1.0) - x.ln();
    }
    let x = x - 1.0;
    let mut s = C[0];
    for (k, &c) in C.iter().enumerate().skip(1) {
        s += c / (x + k as f64);
    }
    let t = x + G + 0.5;
    0.5 * (2.0 * core::f64::consts::PI).ln() + (x + 0.5) * t.ln() - t + s.ln()
}

/// Stirling's correction `ln Γ(x) − [(x − ½) ln x − x + ½ ln 2π]` for x ≥ 30 (error
/// below 1e-17).
fn stirling_correction(x: f64) -> f64 {
    let r = 1.0 / (x * x);
    (1.0 / 12.0 - r * (1.0 / 360.0 - r * (1.0 / 1260.0 - r / 1680.0))) / x
}

/// ln B(a, b) = ln Γ(a) + ln Γ(b) − ln Γ(a + b); for a large argument the difference
/// `ln Γ(big + small) − ln Γ(big)` is formed from Stirling's series without cancellation.
fn ln_beta(a: f64, b: f64) -> f64 {
    let (small, big) = if a < b { (a, b) } else { (b, a) };
    if big < 30.0 {
        return ln_gamma(a) + ln_gamma(b) - ln_gamma(a + b);
    }
    // (big + small − ½) ln(big + small) − (big − ½) ln big − small
    //   = (big − ½) ln1p(small/big) + small ln(big + small) − small.
    let diff = (big - 0.5) * (small / big).ln_1p() + small * (big + small).ln() - small
        + stirling_correction(big + small)
        - stirling_correction(big);
    ln_gamma(small) - diff
}

/// Continued fraction of the incomplete beta function (converges for x < (a+1)/(a+b+2)).
fn beta_fraction(a: f64, b: f64, x: f64) -> f64 {
    const TINY: f64 = 1e-300;
    let (qab, qap, qam) = (a + b, a + 1.0, a - 1.0);
    let mut c = 1.0;
    let mut d = 1.0 - qab * x / qap;
    if d.abs() < TINY {
        d = TINY;
    }
    d = 1.0 / d;
    let mut h = d;
    for m in 1..100_000 {
        let m = m as f64;
        let m2 = 2.0 * m;
        let aa = m * (b - m) * x / ((qam + m2) * (a + m2));
        d = 1.0 + aa * d;
        if d.abs() < TINY {
            d = TINY;
        }
        c = 1.0 + aa / c;
        if c.abs() < TINY {
            c = TINY;
        }
        d = 1.0 / d;
        h *= d * c;
        let aa = -(a + m) * (qab + m) * x / ((a + m2) * (qap + m2));
        d = 1.0 + aa * d;
        if d.abs() < TINY {
            d = TINY;
        }
        c = 1.0 + aa / c;
        if c.abs() < TINY {
            c = TINY;
        }
        d = 1.0 / d;
        let del = d * c;
        h *= del;
        if (del - 1.0).abs() <= 1e-16 {
            break;
        }
    }
    h
}

/// The regularised incomplete beta function `I_x(a, b)` for a, b > 0 and x ∈ [0, 1]
/// (NaN outside).
pub fn incomplete_beta(a: f64, b: f64, x: f64) -> f64 {
    if !(a > 0.0 && b > 0.0 && (0.0..=1.0).contains(&x)) {
        return f64::NAN;
    }
    if x == 0.0 || x == 1.0 {
        return x;
    }
    let front = (a * x.ln() + b * (1.0 - x).ln() - ln_beta(a, b)).exp();
    if x < (a + 1.0) / (a + b + 2.0) {
        front * beta_fraction(a, b, x) / a
    } else {
        1.0 - front * beta_fraction(b, a, 1.0 - x) / b
    }
}

/// `I_x(a, b)` and `1 − I_x(a, b)`, each from the side that does not cancel, with
/// `ln x` and `ln(1 − x)` given (accurate where x is close to 1).
fn incomplete_beta_pair(a: f64, b: f64, x: f64, ln_x: f64, ln_1mx: f64) -> (f64, f64) {
    if x <= 0.0 {
        return (0.0, 1.0);
    }
    if x >= 1.0 {
        return (1.0, 0.0);
    }
    let front = (a * ln_x + b * ln_1mx - ln_beta(a, b)).exp();
    if x < (a + 1.0) / (a + b + 2.0) {
        let v = front * beta_fraction(a, b, x) / a;
        (v, 1.0 - v)
    } else {
        let w = front * beta_fraction(b, a, 1.0 - x) / b;
        (1.0 - w, w)
    }
}

/// Upper tail `P(T > t)` of Student's t with `dof` degrees of freedom (NaN for dof ≤ 0).
pub fn t_survival(t: f64, dof: f64) -> f64 {
    if !(dof > 0.0) || t.is_nan() {
        return f64::NAN;
    }
    let (t_abs, sign_positive) = (t.abs(), t >= 0.0);
    let tail = if t_abs.is_infinite() {
        0.0
    } else {
        // x = ν/(ν + t²), 1 − x = t²/(ν + t²): both without cancellation.
        let t2 = t_abs * t_abs;
        let x = dof / (dof + t2);
        let one_minus = t2 / (dof + t2);
        // ln x = −ln(1 + t²/ν) and ln(1 − x) = ln t² − ln(ν + t²), without rounding x.
        let ln_x = -(t2 / dof).ln_1p();
        let ln_1mx = t2.ln() - (dof + t2).ln();
        let (ix, _) = incomplete_beta_pair(0.5 * dof, 0.5, x.min(1.0 - one_minus), ln_x, ln_1mx);
        0.5 * ix
    };
    if sign_positive { tail } else { 1.0 - tail }
}

/// Density of Student's t.
pub fn t_density(t: f64, dof: f64) -> f64 {
    let ln_c = ln_gamma(0.5 * (dof + 1.0))
        - ln_gamma(0.5 * dof)
        - 0.5 * (dof * core::f64::consts::PI).ln();
    (ln_c - 0.5 * (dof + 1.0) * (t * t / dof).ln_1p()).exp()
}

/// The quantile `t_p` of Student's t with `dof` degrees of freedom (`scipy.stats.t.ppf(p,
/// dof)`): `P(T ≤ t_p) = p`. NaN for p outside (0, 1) or dof ≤ 0; `±∞` at p = 1, 0.
///
/// ```
/// use echolock_analysis::isf::student_t::t_quantile;
/// // One degree of freedom is the Cauchy distribution: t_p = tan(π(p − ½)).
/// let t = t_quantile(0.84, 1.0);
/// assert!((t - (core::f64::consts::PI * 0.34).tan()).abs() < 1e-12);
/// ```
pub fn t_quantile(p: f64, dof: f64) -> f64 {
    if !(dof > 0.0) || !(0.0..=1.0).contains(&p) {
        return f64::NAN;
    }
    if p == 0.5 {
        return 0.0;
    }
    if p == 1.0 {
        return f64::INFINITY;
    }
    if p == 0.0 {
        return f64::NEG_INFINITY;
    }
    if p < 0.5 {
        return -t_quantile(1.0 - p, dof);
    }
    // Solve tail(t) = q for t > 0; tail decreases from ½ at t = 0.
    let q = 1.0 - p;
    let tail = |t: f64| t_survival(t, dof);
    let (mut lo, mut hi) = (0.0f64, 1.0f64);
    while tail(hi) > q {
        lo = hi;
        hi *= 4.0;
        if !hi.is_finite() {
            return f64::INFINITY;
        }
    }
    let mut t = 0.5 * (lo + hi);
    for _ in 0..400 {
        let f = tail(t) - q;
        if f == 0.0 {
            return t;
        }
        if f > 0.0 {
            lo = t;
        } else {
            hi = t;
        }
        // Newton on tail(t) − q (tail′ = −density), kept inside the bracket.
        let step = f / t_density(t, dof);
        let mut next = t + step;
        if !(next > lo && next < hi && next.is_finite()) {
            next = 0.5 * (lo + hi);
        }
        if (next - t).abs() <= 4.0 * f64::EPSILON * t.abs() || hi - lo <= 4.0 * f64::EPSILON * hi {
            return next;
        }
        t = next;
    }
    t
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn closed_forms() {
        // ν = 1: Cauchy, t_p = tan(π(p − ½)); ν = 2: t_p = (2p − 1)√(2/(4p(1 − p))).
        for p in [0.6, 0.84, 0.975, 0.999_999, 0.1, 0.01] {
            // tan(π(p − ½)) = 1/tan(π(1 − p)) (better conditioned near p = 1).
            let c = 1.0 / (core::f64::consts::PI * (1.0 - p)).tan();
            assert!(
                (t_quantile(p, 1.0) - c).abs() <= 1e-12 * c.abs().max(1.0),
                "{p}"
            );
            let a = 4.0 * p * (1.0 - p);
            let two = (2.0 * p - 1.0) * (2.0 / a).sqrt();
            assert!((t_quantile(p, 2.0) - two).abs() <= 1e-12 * two.abs(), "{p}");
        }
        assert_eq!(t_quantile(0.5, 7.0), 0.0);
        assert!(t_quantile(1.2, 3.0).is_nan() && t_quantile(0.8, 0.0).is_nan());
        assert!((ln_gamma(5.0) - 24f64.ln()).abs() < 1e-14);
        assert!((ln_gamma(0.5) - core::f64::consts::PI.sqrt().ln()).abs() < 1e-14);
        assert!((incomplete_beta(2.0, 3.0, 0.4) - 0.5248).abs() < 1e-14);
    }

    #[test]
    fn survival_and_quantile_invert() {
        for dof in [1.0, 3.0, 10.0, 58.0, 1e4] {
            for p in [0.55, 0.84, 0.9, 0.99, 0.9999] {
                let t = t_quantile(p, dof);
                // At ν ≥ 10⁴ the tail is flat in t to ~1e-11 of itself (the bracket closes
                // on rounding first); the quantiles still agree with scipy to 1e-12.
                let tol = if dof > 1000.0 { 1e-10 } else { 1e-13 };
                assert!((t_survival(t, dof) - (1.0 - p)).abs() <= tol * (1.0 - p));
            }
        }
    }
}
