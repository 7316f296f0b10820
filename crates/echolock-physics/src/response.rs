//! The apparatus response function (paper eq. `transferfunction`, `gainphase`):
//!
//! `H(s) = G e^{−sτ} / ((s/2πf1 + 1)(s/2πf2 + 1))`
//!
//! from the phase-coil current to the detector signal at an operating point. `G` is the slope
//! of the detector signal against coil current there (times the electronics' gain), τ the time
//! of flight, f1 and f2 the detector's poles (paper Table I: G = −11.66, f1 = 14.61 Hz,
//! f2 = 84.6 Hz, τ = 6.328 ms). With the Fourier sign e^{−iωt}, `H(f) = H(s = 2πif)`.

use num_complex::Complex64;

/// Parameters of the apparatus response.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ApparatusResponse {
    /// DC gain G (detector units per A of phase-coil current).
    pub dc_gain: f64,
    /// First (lower) pole f1 (Hz).
    pub f1_hz: f64,
    /// Second pole f2 (Hz).
    pub f2_hz: f64,
    /// Pure delay τ (s).
    pub tau_s: f64,
}

impl ApparatusResponse {
    /// `H(f)` at frequency `f_hz`.
    pub fn eval(&self, f_hz: f64) -> Complex64 {
        self.dc_gain * self.normalised(f_hz)
    }

    /// `H(f)/G`: the dynamic part (delay and poles) with unit gain at DC.
    pub fn normalised(&self, f_hz: f64) -> Complex64 {
        let delay = Complex64::from_polar(1.0, -2.0 * core::f64::consts::PI * f_hz * self.tau_s);
        let p1 = Complex64::new(1.0, f_hz / self.f1_hz);
        let p2 = Complex64::new(1.0, f_hz / self.f2_hz);
        delay / (p1 * p2)
    }

    /// Gain |H(f)|.
    pub fn gain(&self, f_hz: f64) -> f64 {
        self.eval(f_hz).norm()
    }

    /// Phase arg H(f) (rad), continuous in f (unwrapped): `arg G − 2πfτ − atan(f/f1) − atan(f/f2)`.
    pub fn phase_rad(&self, f_hz: f64) -> f64 {
        let g = if self.dc_gain < 0.0 {
            core::f64::consts::PI
        } else {
            0.0
        };
        g - 2.0 * core::f64::consts::PI * f_hz * self.tau_s
            - (f_hz / self.f1_hz).atan()
            - (f_hz / self.f2_hz).atan()
    }

    /// Step response of the normalised system at time `t_s` after a unit step:
    /// `s(t) = 1 − (ω2 e^{−ω1 t'} − ω1 e^{−ω2 t'})/(ω2 − ω1)` with `t' = t − τ` (0 before τ);
    /// `1 − (1 + ω t') e^{−ω t'}` for equal poles.
    pub fn normalised_step(&self, t_s: f64) -> f64 {
        let t = t_s - self.tau_s;
        if t <= 0.0 {
            return 0.0;
        }
        let w1 = 2.0 * core::f64::consts::PI * self.f1_hz;
        let w2 = 2.0 * core::f64::consts::PI * self.f2_hz;
        if ((w2 - w1) / w1).abs() < 1e-9 {
            1.0 - (1.0 + w1 * t) * (-w1 * t).exp()
        } else {
            1.0 - (w2 * (-w1 * t).exp() - w1 * (-w2 * t).exp()) / (w2 - w1)
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn table1() -> ApparatusResponse {
        ApparatusResponse {
            dc_gain: -11.66,
            f1_hz: 14.61,
            f2_hz: 84.6,
            tau_s: 6.328e-3,
        }
    }

    /// PHYSICS.md §4: |H(5 Hz)|/|H(0)| ≈ 0.945.
    #[test]
    fn attenuation_at_five_hz() {
        let h = table1();
        let r = h.normalised(5.0).norm();
        assert!((r - 0.945).abs() < 1e-3, "{r}");
        assert!((h.eval(0.0).re + 11.66).abs() < 1e-12);
    }

    #[test]
    fn unwrapped_phase_agrees_with_complex_argument() {
        let h = table1();
        for &f in &[0.5, 5.0, 10.0, 30.0] {
            let a = h.eval(f).arg();
            let b = h.phase_rad(f);
            let d = (a - b).rem_euclid(2.0 * core::f64::consts::PI);
            assert!(d < 1e-12 || (2.0 * core::f64::consts::PI - d) < 1e-12);
        }
    }

    #[test]
    fn step_response_limits() {
        let h = table1();
        assert_eq!(h.normalised_step(0.0), 0.0);
        assert_eq!(h.normalised_step(6.0e-3), 0.0);
        assert!((h.normalised_step(2.0) - 1.0).abs() < 1e-12);
        let eq = ApparatusResponse { f2_hz: 14.61, ..h };
        let near = ApparatusResponse {
            f2_hz: 14.61 * (1.0 + 1e-6),
            ..h
        };
        assert!((eq.normalised_step(0.03) - near.normalised_step(0.03)).abs() < 1e-6);
    }
}
