//! Beam-energy schedules: constant, a nozzle-temperature ramp (paper `fig:changepol`), or a
//! piecewise-linear table.

use crate::config::{BeamConfig, RampShape, ScheduleKind};
use echolock_physics::{energy_mev_from_nozzle_k, nozzle_k_from_energy_mev};

/// Beam energy as a function of time.
#[derive(Clone, Debug, PartialEq)]
pub enum EnergySchedule {
    /// Constant energy (meV).
    Constant(f64),
    /// Nozzle ramp from `start_k` to `end_k` over `[start_s, start_s + duration_s]`.
    NozzleRamp {
        /// Ramp start (s).
        start_s: f64,
        /// Ramp duration (s).
        duration_s: f64,
        /// Nozzle temperature before the ramp (K).
        start_k: f64,
        /// Nozzle temperature after the ramp (K).
        end_k: f64,
        /// Ramp shape.
        shape: RampShape,
    },
    /// Linear interpolation in a table, constant outside it.
    Table {
        /// Times (s), increasing.
        times_s: Vec<f64>,
        /// Energies (meV).
        energies_mev: Vec<f64>,
    },
}

impl EnergySchedule {
    /// The schedule a validated beam configuration describes.
    pub fn from_config(beam: &BeamConfig) -> Self {
        let s = &beam.schedule;
        match s.kind {
            ScheduleKind::Constant => EnergySchedule::Constant(beam.energy_mev),
            ScheduleKind::NozzleRamp => EnergySchedule::NozzleRamp {
                start_s: s.start_s,
                duration_s: s.duration_s,
                start_k: nozzle_k_from_energy_mev(beam.energy_mev),
                end_k: s.nozzle_end_k,
                shape: s.shape,
            },
            ScheduleKind::Table => EnergySchedule::Table {
                times_s: s.times_s.clone(),
                energies_mev: s.energies_mev.clone(),
            },
        }
    }

    /// True for a constant schedule.
    pub fn is_constant(&self) -> bool {
        matches!(self, EnergySchedule::Constant(_))
    }

    /// Nozzle temperature (K) at `t_s` (from the energy, E0 = 5/2 k_B T).
    pub fn nozzle_k(&self, t_s: f64) -> f64 {
        nozzle_k_from_energy_mev(self.energy_mev(t_s))
    }

    /// Beam energy (meV) at `t_s`.
    pub fn energy_mev(&self, t_s: f64) -> f64 {
        match self {
            EnergySchedule::Constant(e) => *e,
            EnergySchedule::NozzleRamp {
                start_s,
                duration_s,
                start_k,
                end_k,
                shape,
            } => {
                let x = ((t_s - start_s) / duration_s).clamp(0.0, 1.0);
                let f = match shape {
                    RampShape::Linear => x,
                    RampShape::Smooth => 0.5 * (1.0 - (core::f64::consts::PI * x).cos()),
                };
                energy_mev_from_nozzle_k(start_k + (end_k - start_k) * f)
            }
            EnergySchedule::Table {
                times_s,
                energies_mev,
            } => {
                if t_s <= times_s[0] {
                    return energies_mev[0];
                }
                let last = times_s.len() - 1;
                if t_s >= times_s[last] {
                    return energies_mev[last];
                }
                let j = times_s.partition_point(|&t| t <= t_s) - 1;
                let f = (t_s - times_s[j]) / (times_s[j + 1] - times_s[j]);
                energies_mev[j] + f * (energies_mev[j + 1] - energies_mev[j])
            }
        }
    }

    /// Smallest energy the schedule reaches (meV).
    pub fn min_energy_mev(&self) -> f64 {
        match self {
            EnergySchedule::Constant(e) => *e,
            EnergySchedule::NozzleRamp { start_k, end_k, .. } => {
                energy_mev_from_nozzle_k(start_k.min(*end_k))
            }
            EnergySchedule::Table { energies_mev, .. } => {
                energies_mev.iter().copied().fold(f64::INFINITY, f64::min)
            }
        }
    }

    /// Largest energy the schedule reaches (meV).
    pub fn max_energy_mev(&self) -> f64 {
        match self {
            EnergySchedule::Constant(e) => *e,
            EnergySchedule::NozzleRamp { start_k, end_k, .. } => {
                energy_mev_from_nozzle_k(start_k.max(*end_k))
            }
            EnergySchedule::Table { energies_mev, .. } => energies_mev
                .iter()
                .copied()
                .fold(f64::NEG_INFINITY, f64::max),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ramp_and_table() {
        let r = EnergySchedule::NozzleRamp {
            start_s: 150.0,
            duration_s: 100.0,
            start_k: 36.0,
            end_k: 44.1,
            shape: RampShape::Smooth,
        };
        assert!((r.nozzle_k(0.0) - 36.0).abs() < 1e-9);
        assert!((r.nozzle_k(200.0) - 40.05).abs() < 1e-9);
        assert!((r.nozzle_k(1e4) - 44.1).abs() < 1e-9);
        assert!((r.energy_mev(1e4) - 9.5).abs() < 0.01);
        let t = EnergySchedule::Table {
            times_s: vec![0.0, 10.0, 20.0],
            energies_mev: vec![8.0, 9.0, 8.5],
        };
        assert_eq!(t.energy_mev(-1.0), 8.0);
        assert!((t.energy_mev(5.0) - 8.5).abs() < 1e-12);
        assert!((t.energy_mev(15.0) - 8.75).abs() < 1e-12);
        assert_eq!(t.energy_mev(30.0), 8.5);
        assert_eq!(t.min_energy_mev(), 8.0);
    }
}
