//! From random words to deviates: a uniform from the bits of one word, and the way rare paths
//! run on a copy of their generator (so that the fast path's generator stays in registers).

use rand_xoshiro::Xoshiro256PlusPlus;

/// A uniform deviate on [0, 1) from the top 52 bits of a random word (an exponent-bits
/// construction, vectorisable, unlike a conversion from a 64-bit integer).
#[inline(always)]
pub fn uniform(bits: u64) -> f64 {
    f64::from_bits((bits >> 12) | 0x3FF0_0000_0000_0000) - 1.0
}

/// Runs a rare path on a copy of the generator and writes the copy back, so that the
/// generator of the (inlined) fast path never has its address taken and can stay in
/// registers across a caller's sample loop.
#[inline(always)]
pub(crate) fn out_of_line(
    rng: &mut Xoshiro256PlusPlus,
    f: impl FnOnce(&mut Xoshiro256PlusPlus) -> f64,
) -> f64 {
    let mut copy = rng.clone();
    let v = f(&mut copy);
    *rng = copy;
    v
}
