//! The sample's effect on the polarisation: a complex factor (its intermediate scattering
//! function at the spin-echo time), `S = |S| e^{iφ_s}`.

use num_complex::Complex64;

/// Complex sample factor multiplying the beam polarisation.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum SampleFactor {
    /// A fixed factor: `|S| = polarisation`, phase `phase_rad`.
    Static {
        /// |S| in [0, 1].
        polarisation: f64,
        /// arg S (rad).
        phase_rad: f64,
    },
    /// Quasi-elastic decay of the ISF: `|S| = amplitude · exp(−t_SE / τ)`, phase `phase_rad`.
    QuasiElastic {
        /// Static (elastic) amplitude at t_SE = 0, in [0, 1].
        amplitude: f64,
        /// Spin-echo time t_SE (ps).
        spin_echo_time_ps: f64,
        /// Relaxation time τ (ps), > 0.
        lifetime_ps: f64,
        /// arg S (rad).
        phase_rad: f64,
    },
}

impl SampleFactor {
    /// The complex factor `S`.
    pub fn value(&self) -> Complex64 {
        Complex64::from_polar(self.magnitude(), self.phase_rad())
    }

    /// |S|.
    pub fn magnitude(&self) -> f64 {
        match *self {
            SampleFactor::Static { polarisation, .. } => polarisation,
            SampleFactor::QuasiElastic {
                amplitude,
                spin_echo_time_ps,
                lifetime_ps,
                ..
            } => amplitude * (-spin_echo_time_ps / lifetime_ps).exp(),
        }
    }

    /// arg S (rad).
    pub fn phase_rad(&self) -> f64 {
        match *self {
            SampleFactor::Static { phase_rad, .. }
            | SampleFactor::QuasiElastic { phase_rad, .. } => phase_rad,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn quasi_elastic_decays_by_e_at_one_lifetime() {
        let s = SampleFactor::QuasiElastic {
            amplitude: 0.8,
            spin_echo_time_ps: 12.0,
            lifetime_ps: 12.0,
            phase_rad: 0.2,
        };
        assert!((s.magnitude() - 0.8 / core::f64::consts::E).abs() < 1e-15);
        assert!((s.value().arg() - 0.2).abs() < 1e-15);
    }

    #[test]
    fn static_factor() {
        let s = SampleFactor::Static {
            polarisation: 0.597,
            phase_rad: 0.4,
        };
        let v = s.value();
        assert!((v.norm() - 0.597).abs() < 1e-15 && (v.arg() - 0.4).abs() < 1e-15);
    }
}
