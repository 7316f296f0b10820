//! A minimal `f32` complex number for lock-in arithmetic.

use core::ops::{Add, Div, Mul, Neg, Sub};

/// Complex number `re + i·im` in `f32`.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Cf32 {
    /// Real part.
    pub re: f32,
    /// Imaginary part.
    pub im: f32,
}

impl Cf32 {
    /// `re + i·im`.
    pub const fn new(re: f32, im: f32) -> Self {
        Cf32 { re, im }
    }

    /// `1 + 0i`.
    pub const ONE: Cf32 = Cf32 { re: 1.0, im: 0.0 };

    /// `r·e^{iθ}`.
    pub fn from_polar(r: f32, theta_rad: f32) -> Self {
        Cf32::new(r * libm::cosf(theta_rad), r * libm::sinf(theta_rad))
    }

    /// Complex conjugate.
    pub fn conj(self) -> Self {
        Cf32::new(self.re, -self.im)
    }

    /// `|z|²`.
    pub fn norm_sqr(self) -> f32 {
        self.re * self.re + self.im * self.im
    }

    /// `|z|`.
    pub fn norm(self) -> f32 {
        libm::sqrtf(self.norm_sqr())
    }

    /// `arg z` in (−π, π].
    pub fn arg(self) -> f32 {
        libm::atan2f(self.im, self.re)
    }

    /// `z · s` for real `s`.
    pub fn scale(self, s: f32) -> Self {
        Cf32::new(self.re * s, self.im * s)
    }

    /// True if both parts are finite.
    pub fn is_finite(self) -> bool {
        self.re.is_finite() && self.im.is_finite()
    }
}

impl Add for Cf32 {
    type Output = Cf32;
    fn add(self, o: Cf32) -> Cf32 {
        Cf32::new(self.re + o.re, self.im + o.im)
    }
}

impl Sub for Cf32 {
    type Output = Cf32;
    fn sub(self, o: Cf32) -> Cf32 {
        Cf32::new(self.re - o.re, self.im - o.im)
    }
}

impl Neg for Cf32 {
    type Output = Cf32;
    fn neg(self) -> Cf32 {
        Cf32::new(-self.re, -self.im)
    }
}

impl Mul for Cf32 {
    type Output = Cf32;
    fn mul(self, o: Cf32) -> Cf32 {
        Cf32::new(
            self.re * o.re - self.im * o.im,
            self.re * o.im + self.im * o.re,
        )
    }
}

impl Div for Cf32 {
    type Output = Cf32;
    fn div(self, o: Cf32) -> Cf32 {
        let d = o.norm_sqr();
        Cf32::new(
            (self.re * o.re + self.im * o.im) / d,
            (self.im * o.re - self.re * o.im) / d,
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn arithmetic() {
        let a = Cf32::new(1.0, 2.0);
        let b = Cf32::new(-0.5, 0.25);
        let p = a * b;
        assert_eq!(p, Cf32::new(-1.0, -0.75));
        let q = p / b;
        assert!((q - a).norm() < 1e-6);
        assert_eq!(a.conj(), Cf32::new(1.0, -2.0));
        assert!((Cf32::from_polar(2.0, 0.5).arg() - 0.5).abs() < 1e-6);
    }
}
