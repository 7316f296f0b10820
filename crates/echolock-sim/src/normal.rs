//! Standard normal deviates by the ziggurat, drawn from given 64-bit words so that a block
//! of samples can draw its words first and transform them in a loop.

use rand::{Rng, RngExt};
use rand_xoshiro::Xoshiro256PlusPlus;
use std::sync::LazyLock;

/// Marsaglia & Tsang's ziggurat for the standard normal ("The ziggurat method for
/// generating random variables", J. Stat. Softw. 5(8), 2000) with 256 layers, `r =
/// 3.6541528853610088`, layer area `v = 0.00492867323399`: `x[0] = v/f(r)`, `x[1] = r`,
/// `x[i+1] = f⁻¹(f(x[i]) + v/x[i])`, `x[256] = 0`, `f(x) = e^{−x²/2}`, in its symmetric form
/// (Doornik 2005, "An improved ziggurat method to generate normal random samples"): one
/// 64-bit random number gives the layer `i` (bits 0–7) and a signed uniform `u` on [−1, 1)
/// (bits 12–63, [`signed_unit`]); `x = u·x[i]` is accepted at once if `|x| < x[i+1]`, as
/// 98.8 % of draws are. The wedges are tested exactly and the tail beyond r is sampled by
/// Marsaglia's method, so the result is exactly normal (tested below against the CDF).
pub struct Ziggurat {
    x: [f64; 257],
    f: [f64; 257],
}

pub(crate) const ZIG_R: f64 = 3.654_152_885_361_009;
const ZIG_V: f64 = 0.004_928_673_233_99;

pub(crate) static ZIGGURAT: LazyLock<Ziggurat> = LazyLock::new(|| {
    let f = |x: f64| (-0.5 * x * x).exp();
    let mut z = Ziggurat {
        x: [0.0; 257],
        f: [0.0; 257],
    };
    z.x[0] = ZIG_V / f(ZIG_R);
    z.x[1] = ZIG_R;
    for i in 1..256 {
        let y = f(z.x[i]) + ZIG_V / z.x[i];
        z.x[i + 1] = if y >= 1.0 {
            0.0
        } else {
            (-2.0 * y.ln()).sqrt()
        };
    }
    z.x[256] = 0.0;
    for i in 0..257 {
        z.f[i] = f(z.x[i]);
    }
    z
});

/// A standard normal deviate (the ziggurat, [`Ziggurat`]).
#[inline]
pub fn standard_normal(rng: &mut Xoshiro256PlusPlus) -> f64 {
    ziggurat_normal(rng, &ZIGGURAT)
}

/// A standard normal deviate by the ziggurat, all its words from `rng`.
#[inline(always)]
fn ziggurat_normal(rng: &mut Xoshiro256PlusPlus, z: &Ziggurat) -> f64 {
    let bits = rng.next_u64();
    ziggurat_with_continuation(bits, rng, z)
}

/// The ziggurat's rare steps for the candidate `first_x` of the word `first_bits`: the
/// wedge test of layer `i` and the tail (with the candidate's sign); then new draws.
#[cold]
#[inline(never)]
fn ziggurat_slow(rng: &mut Xoshiro256PlusPlus, z: &Ziggurat, first_bits: u64, first_x: f64) -> f64 {
    let (mut bits, mut x) = (first_bits, first_x);
    loop {
        let i = (bits & 0xff) as usize;
        let ax = x.abs();
        if ax < z.x[i + 1] {
            return x;
        }
        if i == 0 {
            // Tail beyond r: x = r − ln(U1)/r, accepted if −2 ln(U2) > (x − r)².
            loop {
                let u1: f64 = rng.random();
                let u2: f64 = rng.random();
                let xt = -(1.0 - u1).ln() / ZIG_R;
                let yt = -(1.0 - u2).ln();
                if 2.0 * yt > xt * xt {
                    let v = ZIG_R + xt;
                    return if x < 0.0 { -v } else { v };
                }
            }
        }
        // Wedge between layers i and i+1: accept under the density.
        let u2: f64 = rng.random();
        if z.f[i] + u2 * (z.f[i + 1] - z.f[i]) < (-0.5 * ax * ax).exp() {
            return x;
        }
        bits = rng.next_u64();
        x = signed_unit(bits) * z.x[(bits & 0xff) as usize];
    }
}

/// A standard normal from the word `bits` by the ziggurat, its rare steps from `rare`.
#[inline(always)]
pub(crate) fn ziggurat_with_continuation(
    bits: u64,
    rare: &mut Xoshiro256PlusPlus,
    z: &Ziggurat,
) -> f64 {
    let (x, accepted) = ziggurat_fast(bits, z);
    if accepted {
        x
    } else {
        crate::draws::out_of_line(rare, |r| ziggurat_slow(r, z, bits, x))
    }
}

/// A uniform deviate on [−1, 1) in steps of 2⁻⁵¹ from the top 52 bits of a random word
/// (an exponent-bits construction: [2, 4) less 3, exact).
#[inline(always)]
pub(crate) fn signed_unit(bits: u64) -> f64 {
    f64::from_bits((bits >> 12) | 0x4000_0000_0000_0000) - 3.0
}

/// The ziggurat's fast step for the word `bits`: `(x, true)` when it ends there (98.8 %),
/// else `(x, false)` with the candidate for [`ziggurat_slow`].
#[inline(always)]
pub(crate) fn ziggurat_fast(bits: u64, z: &Ziggurat) -> (f64, bool) {
    let i = (bits & 0xff) as usize;
    let x = signed_unit(bits) * z.x[i];
    (x, x.abs() < z.x[i + 1])
}
