//! Input guard: a detector sample that is not finite or sits at (or beyond) the converter's
//! rails carries no usable information. It is replaced by the current DC estimate so that it
//! cannot corrupt any accumulator, and the period it falls in is marked invalid.

/// Valid input range (exclusive), in detector units.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct InputGuard {
    /// Samples at or below this are saturated.
    pub min: f32,
    /// Samples at or above this are saturated.
    pub max: f32,
}

impl InputGuard {
    /// Every finite sample is valid.
    pub const UNBOUNDED: InputGuard = InputGuard {
        min: f32::NEG_INFINITY,
        max: f32::INFINITY,
    };

    /// True if `y` is finite and strictly inside `(min, max)`.
    #[inline]
    pub fn is_valid(&self, y: f32) -> bool {
        y > self.min && y < self.max
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rejects_nan_infinities_and_rails() {
        let g = InputGuard { min: 0.0, max: 5.0 };
        assert!(g.is_valid(2.5));
        for y in [
            f32::NAN,
            f32::INFINITY,
            f32::NEG_INFINITY,
            0.0,
            5.0,
            7.0,
            -1.0,
        ] {
            assert!(!g.is_valid(y), "{y}");
        }
    }
}
