//! Sine and cosine of an angle given in turns, by short polynomials in `f32`.
//!
//! The lock-in references need `sin(2πx)` and `cos(2πx)` once per sample. `libm::sinf`
//! reduces its argument in `f64`, which costs hundreds of cycles on a Cortex-M0+ without an
//! FPU; here the argument is already in turns, so the reduction is exact (`x − round(x)` and a
//! quadrant), and Taylor polynomials of degree 7 (sin) and 8 (cos) on |θ| ≤ π/4 give an
//! absolute error below 4e-7 (tested against `f64` below).

/// `floor(x)` for |x| < 2³¹ by integer conversion (a function call in `libm` on targets
/// without a rounding instruction, which is most of them); NaN gives 0.
#[inline(always)]
pub fn floor_small(x: f32) -> f32 {
    let f = (x as i32) as f32;
    if f > x { f - 1.0 } else { f }
}

/// `(sin 2πx, cos 2πx)` for `x` in turns (|x| < 2³⁰).
#[inline]
pub fn sin_cos_turns(x: f32) -> (f32, f32) {
    // r in [-0.5, 0.5]
    let r = x - floor_small(x + 0.5);
    // quadrant q in {-2,..,2}, f in [-1/8, 1/8]
    let q4 = floor_small(4.0 * r + 0.5);
    let f = r - 0.25 * q4;
    let t = f * core::f32::consts::TAU;
    let t2 = t * t;
    let s = t * (1.0 - t2 * (1.0 / 6.0 - t2 * (1.0 / 120.0 - t2 * (1.0 / 5040.0))));
    let c = 1.0 - t2 * (0.5 - t2 * (1.0 / 24.0 - t2 * (1.0 / 720.0 - t2 * (1.0 / 40320.0))));
    // rotate by q·π/2
    match (q4 as i32).rem_euclid(4) {
        0 => (s, c),
        1 => (c, -s),
        2 => (-s, -c),
        _ => (-c, s),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn matches_f64_reference() {
        let mut worst = 0.0f64;
        for i in -20000..=20000 {
            let x = i as f32 * 1.0e-4 + 0.123_456;
            let (s, c) = sin_cos_turns(x);
            let xd = x as f64 * core::f64::consts::TAU;
            worst = worst.max((s as f64 - libm::sin(xd)).abs());
            worst = worst.max((c as f64 - libm::cos(xd)).abs());
        }
        assert!(worst < 4e-7, "worst error {worst}");
    }

    #[test]
    fn floor_small_is_floor() {
        for i in -4000..4000 {
            let x = i as f32 * 0.137 + 0.01;
            assert_eq!(floor_small(x), libm::floorf(x), "{x}");
        }
        for x in [0.0f32, -0.0, 1.0, -1.0, 2.5, -2.5, 1e9, -1e9] {
            assert_eq!(floor_small(x), libm::floorf(x), "{x}");
        }
        assert_eq!(floor_small(f32::NAN), 0.0);
    }

    #[test]
    fn exact_at_quarter_turns() {
        assert_eq!(sin_cos_turns(0.0), (0.0, 1.0));
        assert_eq!(sin_cos_turns(0.25), (1.0, 0.0));
        assert_eq!(sin_cos_turns(-0.5), (-0.0, -1.0));
    }
}
