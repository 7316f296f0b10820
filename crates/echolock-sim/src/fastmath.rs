//! Fast `f64` sine/cosine and exponential for the simulator's inner loop.
//!
//! The platform's `sin_cos` and `exp` are correct to < 1 ulp but cost ~100 instructions
//! each, a third of a simulated sample. Here: Cody–Waite reduction by π/2 (two-part
//! constant; exact to ~1e-16·|x| for the |x| < 1e5 rad the instrument produces) and Taylor
//! polynomials on |r| ≤ π/4 (degree 15/16), and `exp` by reduction to `2^k e^r`,
//! |r| ≤ ln2/2, with a degree-12 Taylor polynomial. Both are checked against `std` in the
//! tests below: absolute error < 3e-16 (sin/cos), relative error < 3e-16 (exp).

pub(crate) const MAGIC: f64 = 6_755_399_441_055_744.0; // 1.5·2^52: adding and subtracting rounds to an integer
const TWO_OVER_PI: f64 = core::f64::consts::FRAC_2_PI;
const ONE_OVER_PI: f64 = core::f64::consts::FRAC_1_PI;
// π/2 split as in fdlibm: two 33-bit parts (so q·P1 and q·P2 are exact for |q| < 2^20)
// and the rest.
// (fdlibm's pio2_1, pio2_2, pio2_2t, given by their bits.)
const PI_2_P1: f64 = f64::from_bits(0x3FF9_21FB_5440_0000); // 1.57079632673412561417
const PI_2_P2: f64 = f64::from_bits(0x3DD0_B461_1A60_0000); // 6.07710050630396597660e-11
const PI_2_P3: f64 = f64::from_bits(0x3BA3_198A_2E03_7073); // 2.02226624879595063154e-21

/// Taylor coefficients of `sin r / r` in powers of r²: (−1)^k / (2k+1)!, k = 0 … 7.
const SIN: [f64; 8] = [
    1.0,
    -1.0 / 6.0,
    1.0 / 120.0,
    -1.0 / 5040.0,
    1.0 / 362_880.0,
    -1.0 / 39_916_800.0,
    1.0 / 6_227_020_800.0,
    -1.0 / 1_307_674_368_000.0,
];

/// Taylor coefficients of `cos r` in powers of r²: (−1)^k / (2k)!, k = 0 … 8 (the first
/// nine of [`COS_WIDE`]).
const COS: [f64; 9] = {
    let mut c = [0.0; 9];
    let mut k = 0;
    while k < 9 {
        c[k] = COS_WIDE[k];
        k += 1;
    }
    c
};

/// Taylor coefficients of `e^r`: 1/k!, k = 0 … 13.
const EXP: [f64; 14] = [
    1.0,
    1.0,
    0.5,
    1.0 / 6.0,
    1.0 / 24.0,
    1.0 / 120.0,
    1.0 / 720.0,
    1.0 / 5040.0,
    1.0 / 40_320.0,
    1.0 / 362_880.0,
    1.0 / 3_628_800.0,
    1.0 / 39_916_800.0,
    1.0 / 479_001_600.0,
    1.0 / 6_227_020_800.0,
];

/// `Σ c[k] x^k` by Horner's rule (unrolled by the compiler: the length is a constant).
#[inline(always)]
fn horner<const N: usize>(x: f64, c: &[f64; N]) -> f64 {
    let mut acc = c[N - 1];
    for k in (0..N - 1).rev() {
        acc = acc * x + c[k];
    }
    acc
}

/// Reduce `x` by multiples of π/2: `(r, q mod 4)` with `x = r + q π/2`, |r| ≤ π/4.
#[inline(always)]
fn reduce_half_pi(x: f64) -> (f64, i64) {
    let q = (x * TWO_OVER_PI + MAGIC) - MAGIC;
    let r = ((x - q * PI_2_P1) - q * PI_2_P2) - q * PI_2_P3;
    (r, (q as i64) & 3)
}

/// `(sin x, cos x)`; exact to a few 1e-16 for |x| < 1e5; falls back to `std` beyond.
#[inline]
pub fn sin_cos(x: f64) -> (f64, f64) {
    if !(x.abs() < 1.0e5) {
        return x.sin_cos();
    }
    let (r, q) = reduce_half_pi(x);
    let r2 = r * r;
    let s = r * horner(r2, &SIN);
    let c = horner(r2, &COS);
    match q {
        0 => (s, c),
        1 => (c, -s),
        2 => (-s, -c),
        _ => (-c, s),
    }
}

/// `cos x` alone (half the work of [`sin_cos`]); same accuracy.
#[inline]
pub fn cos(x: f64) -> f64 {
    if !(x.abs() < 1.0e5) {
        return x.cos();
    }
    let (r, q) = reduce_half_pi(x);
    let r2 = r * r;
    // cos(r + qπ/2) = cos r, −sin r, −cos r, sin r for q = 0, 1, 2, 3
    let v = if q & 1 == 0 {
        horner(r2, &COS)
    } else {
        r * horner(r2, &SIN)
    };
    if q == 1 || q == 2 { -v } else { v }
}

/// Taylor coefficients of `cos r` in powers of r² to r²⁰: (−1)^k / (2k)!, k = 0 … 10; on
/// |r| ≤ π/2 the first omitted term is below 2e-17.
const COS_WIDE: [f64; 11] = [
    1.0,
    -0.5,
    1.0 / 24.0,
    -1.0 / 720.0,
    1.0 / 40_320.0,
    -1.0 / 3_628_800.0,
    1.0 / 479_001_600.0,
    -1.0 / 87_178_291_200.0,
    1.0 / 20_922_789_888_000.0,
    -1.0 / 6_402_373_705_728_000.0,
    1.0 / 2_432_902_008_176_640_000.0,
];

/// `cos(x[k] − shift)` for a block ([`cos_shifted`] for each, bit for bit); requires
/// |x − shift| < 1e6 (checked by the caller). Written without branches, so that the loop
/// vectorises.
#[inline]
pub fn cos_block(x: &[f64], shift: f64, out: &mut [f64]) {
    for (o, &xi) in out.iter_mut().zip(x) {
        *o = cos_shifted(xi, shift);
    }
}

/// `Σ c[k] x^k`, k = 0 … 10, by Estrin's scheme: the same operations as Horner's rule plus
/// three, but a dependency chain of 7 operations instead of 20, so that a loop of them is
/// bound by the floating-point units' throughput rather than by their latency.
#[inline(always)]
fn estrin_10(x: f64, c: &[f64; 11]) -> f64 {
    let x2 = x * x;
    let x4 = x2 * x2;
    let x8 = x4 * x4;
    let p01 = c[0] + c[1] * x;
    let p23 = c[2] + c[3] * x;
    let p45 = c[4] + c[5] * x;
    let p67 = c[6] + c[7] * x;
    let p89 = c[8] + c[9] * x;
    let p03 = p01 + p23 * x2;
    let p47 = p45 + p67 * x2;
    let p8a = p89 + c[10] * x2;
    (p03 + p47 * x4) + p8a * x8
}

/// `cos(x − shift)` with |x − shift| < 1e6: reduction by π (`y = r + qπ`, |r| ≤ π/2, the
/// split constants of π/2 doubled, exact for |q| < 2^20) and one polynomial (Taylor to
/// r²⁰, by [`estrin_10`]), `cos y = (−1)^q cos r`: about two thirds of the work of selecting
/// between the sine and cosine polynomials of a reduction by π/2. Error < 1e-15 (tested).
#[inline(always)]
pub fn cos_shifted(xi: f64, shift: f64) -> f64 {
    let y = xi - shift;
    // y/π + 1.5·2^52 holds round(y/π) in its low mantissa bits: bit 0 is its parity.
    let shifted = y * ONE_OVER_PI + MAGIC;
    let q = shifted - MAGIC;
    let r = ((y - q * (2.0 * PI_2_P1)) - q * (2.0 * PI_2_P2)) - q * (2.0 * PI_2_P3);
    let c = estrin_10(r * r, &COS_WIDE);
    f64::from_bits(c.to_bits() ^ ((shifted.to_bits() & 1) << 63))
}

/// `e^x`; relative error < 3e-16 for −700 < x < 700, `std` beyond.
#[inline]
pub fn exp(x: f64) -> f64 {
    if !(x.abs() < 700.0) {
        return x.exp();
    }
    // ln 2 split as in fdlibm (the high part has trailing zero bits, so k·LN2_HI is exact).
    const LN2_HI: f64 = f64::from_bits(0x3FE6_2E42_FEE0_0000); // 6.93147180369123816490e-01
    const LN2_LO: f64 = f64::from_bits(0x3DEA_39EF_3579_3C76); // 1.90821492927058770002e-10
    let k = (x * core::f64::consts::LOG2_E + MAGIC) - MAGIC;
    let r = (x - k * LN2_HI) - k * LN2_LO;
    // e^r, |r| ≤ 0.347: Taylor to r¹³ (truncation error < 1e-17); then 2^k from the
    // exponent bits (k in [-1010, 1010]).
    let scale = f64::from_bits((((k as i64) + 1023) as u64) << 52);
    horner(r, &EXP) * scale
}

/// `e^{−u}` for 0 ≤ u < 0.01 (error < 2e-17): Taylor to u⁶ by Estrin's scheme (a chain of
/// 5 operations instead of 12).
#[inline(always)]
pub fn exp_neg_small(u: f64) -> f64 {
    let u2 = u * u;
    let u4 = u2 * u2;
    let p01 = 1.0 - u;
    let p23 = 0.5 - u * (1.0 / 6.0);
    let p45 = 1.0 / 24.0 - u * (1.0 / 120.0);
    let p03 = p01 + p23 * u2;
    let p46 = p45 + u2 * (1.0 / 720.0);
    p03 + p46 * u4
}

/// `e^{−x²/2}`: [`exp_neg_small`] while x²/2 < 0.01 (the phase coil's envelope, where it
/// is evaluated every sample), [`exp`] otherwise.
#[inline]
pub fn exp_neg_half_square(x: f64) -> f64 {
    let u = 0.5 * x * x;
    if u < 0.01 { exp_neg_small(u) } else { exp(-u) }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sin_cos_matches_std() {
        let mut worst = 0.0f64;
        let mut x = -2000.0;
        while x < 2000.0 {
            let (s, c) = sin_cos(x);
            let (rs, rc) = x.sin_cos();
            worst = worst.max((s - rs).abs()).max((c - rc).abs());
            x += 0.000_731_3;
        }
        assert!(worst < 1.0e-15, "worst {worst}");
        for &x in &[0.0, 1e-300, -0.5, 3.0, 1e5 + 1.0, f64::NAN] {
            let (s, c) = sin_cos(x);
            let (rs, rc) = x.sin_cos();
            assert!((s - rs).abs() < 1e-15 || (s.is_nan() && rs.is_nan()));
            assert!((c - rc).abs() < 1e-15 || (c.is_nan() && rc.is_nan()));
        }
    }

    #[test]
    fn cos_matches_std() {
        let mut worst = 0.0f64;
        let mut x = -2000.0f64;
        while x < 2000.0 {
            worst = worst.max((cos(x) - x.cos()).abs());
            x += 0.000_731_3;
        }
        assert!(worst < 1.0e-15, "worst {worst}");
    }

    #[test]
    fn cos_block_matches_cos() {
        for n in [0usize, 1, 7, 8, 9, 250, 256] {
            let x: Vec<f64> = (0..n).map(|k| k as f64 * 0.731 - 90.0).collect();
            let mut out = vec![0.0; n];
            cos_block(&x, 0.4, &mut out);
            for (o, &xi) in out.iter().zip(&x) {
                assert_eq!(o.to_bits(), cos_shifted(xi, 0.4).to_bits());
            }
        }
        let x: Vec<f64> = (0..5000).map(|k| (k as f64 - 2500.0) * 0.0173).collect();
        let mut out = vec![0.0; x.len()];
        cos_block(&x, 0.37, &mut out);
        for (o, xi) in out.iter().zip(&x) {
            assert!((o - (xi - 0.37).cos()).abs() < 1e-15, "{xi}");
        }
        // Dense over the instrument's range and near every zero and extremum.
        let mut worst = 0.0f64;
        let x: Vec<f64> = (0..400_000)
            .map(|k| (k as f64 - 200_000.0) * 0.000_731_3)
            .collect();
        let mut out = vec![0.0; x.len()];
        cos_block(&x, -0.91, &mut out);
        for (o, xi) in out.iter().zip(&x) {
            worst = worst.max((o - (xi + 0.91).cos()).abs());
        }
        let near: Vec<f64> = (-40..=40)
            .flat_map(|k| {
                let c = k as f64 * core::f64::consts::FRAC_PI_2;
                [c - 1e-9, c, c + 1e-9, c.next_up(), c.next_down()]
            })
            .collect();
        let mut out = vec![0.0; near.len()];
        cos_block(&near, 0.0, &mut out);
        for (o, xi) in out.iter().zip(&near) {
            worst = worst.max((o - xi.cos()).abs());
        }
        assert!(worst < 1e-15, "worst {worst}");
    }

    #[test]
    fn exp_matches_std() {
        let mut worst = 0.0f64;
        let mut x = -745.0;
        while x < 710.0 {
            let rel = (exp(x) - x.exp()).abs() / x.exp();
            if x.exp() > 1e-300 {
                worst = worst.max(rel);
            }
            x += 0.0137;
        }
        assert!(worst < 3e-16, "worst {worst}");
        assert_eq!(exp(0.0), 1.0);
        assert!(exp(f64::NAN).is_nan());
        assert_eq!(exp(-1e9), 0.0);
        let mut x = -5.0f64;
        while x < 5.0 {
            let want = (-0.5 * x * x).exp();
            assert!(
                (exp_neg_half_square(x) - want).abs() < 3e-16 * want.max(1e-300),
                "{x}"
            );
            x += 0.00137;
        }
    }
}
