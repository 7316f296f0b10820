//! Open-loop runs: a fixed-amplitude sawtooth drives the instrument (raw codes, as a board
//! would) and the detector signal is recorded; and the harmonic sweep of the paper's
//! `fig:perfectampcomponents`.

use crate::config::{Config, ConfigError};
use crate::controller::{configured_response, converters, spin_rotator_setting_error};
use crate::fourier::HarmonicAccumulator;
use echolock_core::Process;
use echolock_core::drive::{SawtoothDrive, SawtoothDriveState};
use echolock_physics::Complex64;

/// One sample of an open-loop run.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct OpenLoopSample {
    /// Time at the start of the interval (s).
    pub t_s: f64,
    /// Commanded current (A).
    pub command_a: f64,
    /// DAC code.
    pub dac_code: u16,
    /// Coil current averaged over the interval (A).
    pub coil_a: f64,
    /// Detector current sampled at the end of the interval (A).
    pub detector_a: f64,
    /// ADC code of that sample.
    pub adc_code: u16,
}

/// Summary of an open-loop run.
#[derive(Clone, Debug, PartialEq)]
pub struct OpenLoopSummary {
    /// Sawtooth amplitude (A).
    pub amplitude_a: f64,
    /// π/Ω0 at the end of the run (A).
    pub perfect_amplitude_a: f64,
    /// Harmonics 0…3 of the detector current over the last whole periods (A).
    pub harmonics: [Complex64; 4],
    /// Samples simulated.
    pub samples: u64,
    /// Simulated time (s).
    pub sim_seconds: f64,
}

fn drive_for(config: &Config) -> Result<SawtoothDrive, ConfigError> {
    let c = &config.controller;
    let ac = if c.ac_compensation {
        config.coil_driver.ac_corner_hz as f32
    } else {
        0.0
    };
    let lag = if c.coil_lag_compensation {
        config.phase_coil.time_constant_s as f32
    } else {
        0.0
    };
    SawtoothDrive::new(
        c.sawtooth_frequency_hz,
        config.run.sample_rate_hz as f32,
        true,
        ac,
    )
    .and_then(|d| d.with_coil_lag(lag, config.run.sample_rate_hz as f32))
    .map_err(spin_rotator_setting_error)
}

/// Run the configured instrument with a fixed sawtooth of `amplitude_a` for `duration_s`,
/// through DAC and ADC codes; every sample goes to `sink`.
pub fn run_open_loop(
    config: &Config,
    amplitude_a: f64,
    duration_s: f64,
    mut sink: impl FnMut(&OpenLoopSample),
    mut progress: impl FnMut(f64),
) -> Result<OpenLoopSummary, ConfigError> {
    let mut inst = config.new_instrument()?;
    let drive = drive_for(config)?;
    let (dac, _adc) =
        converters(config).map_err(|e| ConfigError::from_setting("coil_driver", e))?;
    if !(amplitude_a.is_finite() && amplitude_a > 0.0) {
        return Err(ConfigError::new(
            "amplitude_a",
            amplitude_a,
            "must be > 0 (A)",
        ));
    }
    if !(duration_s.is_finite() && duration_s > 0.0) {
        return Err(ConfigError::new(
            "duration_s",
            duration_s,
            "must be > 0 (s)",
        ));
    }
    let n = drive.sawtooth.samples_per_period() as usize;
    let samples = (duration_s * config.run.sample_rate_hz).round() as u64;
    // Harmonics over the second half of the whole periods (the first half settles).
    let periods = samples / n as u64;
    if periods == 0 {
        return Err(ConfigError::new(
            "run.duration_s",
            duration_s,
            format!(
                "must be ≥ one sawtooth period, {} s (`[controller] sawtooth_frequency_hz`): the harmonics are taken over whole periods",
                n as f64 / config.run.sample_rate_hz
            ),
        ));
    }
    let analysed_from = (periods / 2) * n as u64;
    let mut acc = HarmonicAccumulator::new(n, 4);
    let mut st = SawtoothDriveState::default();
    let dt = inst.sample_interval_s();
    let mut last_progress = 0u64;
    for j in 0..samples {
        let tick = drive.tick(&mut st);
        let cmd = drive.process(&mut st, (tick, amplitude_a as f32, 0.0));
        let code = dac.code(cmd);
        let adc_code = inst.step_raw(code);
        let p = *inst.probe();
        crate::finite::sample("open loop", j as f64 * dt, p.detector_a, p.coil_current_a)?;
        if j >= analysed_from && j < periods * n as u64 {
            acc.push(p.detector_a);
        }
        sink(&OpenLoopSample {
            t_s: j as f64 * dt,
            command_a: dac.current_a(code) as f64,
            dac_code: code,
            coil_a: p.coil_current_a,
            detector_a: p.detector_a,
            adc_code,
        });
        if j - last_progress >= 10_000 {
            last_progress = j;
            progress(j as f64 / samples as f64);
        }
    }
    progress(1.0);
    let h = acc.coefficients();
    crate::finite::estimates(
        "open loop",
        &[
            ("|c0|", h[0].norm()),
            ("|c1|", h[1].norm()),
            ("|c2|", h[2].norm()),
            ("|c3|", h[3].norm()),
        ],
    )?;
    Ok(OpenLoopSummary {
        amplitude_a,
        perfect_amplitude_a: inst.perfect_amplitude_a(),
        harmonics: [h[0], h[1], h[2], h[3]],
        samples,
        sim_seconds: samples as f64 * dt,
    })
}

/// One row of a harmonic sweep (detector current, A).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct HarmonicRow {
    /// Sawtooth amplitude (A).
    pub amplitude_a: f64,
    /// |c1|.
    pub h1: f64,
    /// Signed 2f component: `Re(c2 conj(c1) e^{−iΔ})/|c1|`, Δ the apparatus' 1f → 2f phase lag.
    pub h2: f64,
    /// |c3|.
    pub h3: f64,
}

/// Result of a harmonic sweep.
#[derive(Clone, Debug, PartialEq)]
pub struct HarmonicSweep {
    /// π/Ω0 (A).
    pub perfect_amplitude_a: f64,
    /// Amplitude where the signed 2f component changes sign (A), by root bracketing.
    pub zero_crossing_2f_a: Option<f64>,
    /// The sweep.
    pub rows: Vec<HarmonicRow>,
}

/// Steady-state harmonics at one amplitude: settle `settle_periods`, analyse
/// `analyse_periods`, physical interface (no DAC/ADC quantisation).
pub fn harmonics_at(
    config: &Config,
    amplitude_a: f64,
    settle_periods: usize,
    analyse_periods: usize,
) -> Result<HarmonicRow, ConfigError> {
    let mut inst = config.new_instrument()?;
    let drive = drive_for(config)?;
    let n = drive.sawtooth.samples_per_period() as usize;
    let mut st = SawtoothDriveState::default();
    let mut acc = HarmonicAccumulator::new(n, 4);
    for j in 0..(settle_periods + analyse_periods) * n {
        let tick = drive.tick(&mut st);
        let cmd = drive.process(&mut st, (tick, amplitude_a as f32, 0.0)) as f64;
        let y = inst.step_physical(cmd);
        if j >= settle_periods * n {
            acc.push(y);
        }
    }
    let c = acc.coefficients();
    let f = config.controller.sawtooth_frequency_hz;
    let r = configured_response(config);
    let lag = (r.eval(2.0 * f).arg() - r.eval(f).arg()) as f64;
    let c1 = c[1];
    let h1 = c1.norm();
    let h2 = if h1 > 0.0 {
        (c[2] * c1.conj() * Complex64::from_polar(1.0, -lag)).re / h1
    } else {
        0.0
    };
    Ok(HarmonicRow {
        amplitude_a,
        h1,
        h2,
        h3: c[3].norm(),
    })
}

/// Sweep the amplitude over `points` values in `[lo_a, hi_a]` and find the zero crossing of
/// the signed 2f component nearest π/Ω0 by bisection to 1e-7 of a0.
pub fn harmonic_sweep(
    config: &Config,
    lo_a: f64,
    hi_a: f64,
    points: usize,
    mut progress: impl FnMut(f64),
) -> Result<HarmonicSweep, ConfigError> {
    if !(lo_a > 0.0 && hi_a > lo_a && hi_a.is_finite()) {
        return Err(ConfigError::new(
            "amplitude range",
            format!("{lo_a} … {hi_a}"),
            "must satisfy 0 < from < to (A)",
        ));
    }
    if points < 3 {
        return Err(ConfigError::new("points", points, "must be ≥ 3"));
    }
    let inst = config.new_instrument()?;
    let a0 = inst.perfect_amplitude_a();
    let (settle, analyse) = (4, 2);
    let mut rows = Vec::with_capacity(points);
    for k in 0..points {
        let a = lo_a + (hi_a - lo_a) * k as f64 / (points - 1) as f64;
        rows.push(harmonics_at(config, a, settle, analyse)?);
        progress((k + 1) as f64 / (points + 20) as f64);
    }
    // Brackets where h2 changes sign; take the one nearest a0.
    let bracket = rows
        .windows(2)
        .filter(|w| w[0].h2.signum() != w[1].h2.signum())
        .min_by(|x, y| {
            let dx = (0.5 * (x[0].amplitude_a + x[1].amplitude_a) - a0).abs();
            let dy = (0.5 * (y[0].amplitude_a + y[1].amplitude_a) - a0).abs();
            dx.total_cmp(&dy)
        })
        .map(|w| (w[0], w[1]));
    let zero = match bracket {
        None => None,
        Some((mut lo, mut hi)) => {
            let mut it = 0;
            while (hi.amplitude_a - lo.amplitude_a) > 1e-7 * a0 && it < 60 {
                let mid = 0.5 * (lo.amplitude_a + hi.amplitude_a);
                let m = harmonics_at(config, mid, settle, analyse)?;
                if m.h2.signum() == lo.h2.signum() {
                    lo = m;
                } else {
                    hi = m;
                }
                it += 1;
                progress(((points + it.min(20)) as f64) / (points + 20) as f64);
            }
            // Final linear interpolation inside the tiny bracket.
            let f = lo.h2 / (lo.h2 - hi.h2);
            Some(lo.amplitude_a + f * (hi.amplitude_a - lo.amplitude_a))
        }
    };
    progress(1.0);
    Ok(HarmonicSweep {
        perfect_amplitude_a: a0,
        zero_crossing_2f_a: zero,
        rows,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// An ideal instrument: no AC coupling, no L/R, no delay, no poles, no noise, no
    /// envelope.
    fn ideal() -> Config {
        let mut c = Config::default();
        c.noise.enabled = false;
        c.coil_driver.ac_corner_hz = 0.0;
        c.phase_coil.time_constant_s = 0.0;
        c.instrument.flight_path_m = 0.0;
        c.detector.f1_hz = f64::INFINITY;
        c.detector.f2_hz = f64::INFINITY;
        c.beam.wavelength_spread_rel = 0.0;
        c
    }

    /// Σ_{k=0}^{N−1} e^{i(αk + γ)} in closed form.
    fn geometric(alpha: f64, gamma: f64, n: usize) -> Complex64 {
        let z = Complex64::from_polar(1.0, alpha);
        let s = if (z - 1.0).norm() < 1e-14 {
            Complex64::new(n as f64, 0.0)
        } else {
            (Complex64::new(1.0, 0.0) - z.powu(n as u32)) / (Complex64::new(1.0, 0.0) - z)
        };
        s * Complex64::from_polar(1.0, gamma)
    }

    /// Analytic DFT of the staircase signal: the sample after command k is
    /// `bkg + C'(1 + |P| cos(Ω a ((2k+1)/N − 1) − δ))`, paired with ψ_{k+1}.
    fn analytic(c: &Config, a: f64, harmonic: usize) -> Complex64 {
        let n = (c.run.sample_rate_hz / c.controller.sawtooth_frequency_hz as f64) as usize;
        let omega = echolock_physics::precession_constant_rad_per_a(
            c.phase_coil.field_integral_t_m_per_a,
            c.beam.energy_mev,
        );
        let p = c.beam.polarisation * c.sample.polarisation;
        let delta = c.sample.phase_rad;
        let cp = c.beam.detector_current_a;
        let bkg = c.detector.background_a;
        let pi = core::f64::consts::PI;
        let h = harmonic as f64;
        // e^{−ihψ_{k+1}} = e^{−ih π(2(k+1)/N − 1)}
        let ref_alpha = -h * 2.0 * pi / n as f64;
        let ref_gamma = -h * pi * (2.0 / n as f64 - 1.0);
        // β_k = Ω a (2k+1)/N − Ω a
        let b_alpha = omega * a * 2.0 / n as f64;
        let b_gamma = omega * a * (1.0 / n as f64 - 1.0) - delta;
        let dc = geometric(ref_alpha, ref_gamma, n) * (bkg + cp);
        let plus = geometric(ref_alpha + b_alpha, ref_gamma + b_gamma, n) * (0.5 * cp * p);
        let minus = geometric(ref_alpha - b_alpha, ref_gamma - b_gamma, n) * (0.5 * cp * p);
        (dc + plus + minus) * (2.0 / n as f64)
    }

    /// The relative 2f zero `a/a0 − 1` of the ideal staircase with the Gaussian envelope,
    /// from the DFT summed sample by sample (the sample after command k,
    /// `bkg + C′(1 + |P| e^{−s²θ_k²/2} cos(θ_k − δ))`, θ_k = Ω a ((2k+1)/N − 1), paired with
    /// ψ_{k+1}; the signed 2f component `Re(c2 c̄1)/|c1|`), by bisection.
    fn envelope_zero_reference(c: &Config) -> f64 {
        let n = (c.run.sample_rate_hz / c.controller.sawtooth_frequency_hz as f64) as usize;
        let omega = echolock_physics::precession_constant_rad_per_a(
            c.phase_coil.field_integral_t_m_per_a,
            c.beam.energy_mev,
        )
        .abs();
        let a0 = core::f64::consts::PI / omega;
        let p = c.beam.polarisation * c.sample.polarisation;
        let (delta, s) = (c.sample.phase_rad, c.beam.wavelength_spread_rel);
        let (cp, bkg) = (c.beam.detector_current_a, c.detector.background_a);
        let pi = core::f64::consts::PI;
        let h2 = |a: f64| {
            let mut coef = [Complex64::new(0.0, 0.0); 3];
            for k in 0..n {
                let theta = omega * a * ((2 * k + 1) as f64 / n as f64 - 1.0);
                let y = bkg
                    + cp * (1.0 + p * (-0.5 * s * s * theta * theta).exp() * (theta - delta).cos());
                let psi = pi * (2.0 * (k + 1) as f64 / n as f64 - 1.0);
                for (h, c) in coef.iter_mut().enumerate() {
                    *c += Complex64::from_polar(2.0 * y / n as f64, -(h as f64) * psi);
                }
            }
            (coef[2] * coef[1].conj()).re / coef[1].norm()
        };
        let (mut lo, mut hi) = (0.99 * a0, 1.01 * a0);
        assert!(h2(lo).signum() != h2(hi).signum(), "no 2f zero bracketed");
        while hi - lo > 1e-9 * a0 {
            let mid = 0.5 * (lo + hi);
            if h2(mid).signum() == h2(lo).signum() {
                lo = mid;
            } else {
                hi = mid;
            }
        }
        0.5 * (lo + hi) / a0 - 1.0
    }

    #[test]
    fn simulated_harmonics_match_the_analytic_ones() {
        let c = ideal();
        let a0 = c.new_instrument().unwrap().perfect_amplitude_a();
        for &ratio in &[0.4, 0.9, 1.0, 1.13, 1.3] {
            let a = ratio * a0;
            let mut inst = c.new_instrument().unwrap();
            let mut acc = HarmonicAccumulator::new(200, 4);
            for j in 0..400 {
                // An exact f64 staircase: the ramp at mid-interval.
                let k = (j % 200) as f64;
                let y = inst.step_physical(a * ((2.0 * k + 1.0) / 200.0 - 1.0));
                acc.push(y);
            }
            let got = acc.coefficients();
            for (h, g) in got.iter().enumerate() {
                let want = analytic(&c, a, h);
                let scale = c.beam.detector_current_a;
                assert!(
                    (g - want).norm() < 1e-12 * scale,
                    "a/a0={ratio} h={h}: {g} vs {want}"
                );
            }
            if ratio == 1.0 {
                // c2 vanishes at a0.
                assert!(
                    got[2].norm() < 1e-12 * c.beam.detector_current_a,
                    "{}",
                    got[2]
                );
            }
        }
    }

    #[test]
    fn zero_crossing_is_at_the_perfect_amplitude() {
        let zero = |c: &Config| {
            let sweep = harmonic_sweep(c, 0.3 * 0.735, 1.1, 21, |_| {}).unwrap();
            sweep.zero_crossing_2f_a.unwrap() / sweep.perfect_amplitude_a - 1.0
        };
        // Without the instrument's dynamics the zero sits at a0 (the analytic DFT: c2
        // vanishes there), shifted only by the Gaussian envelope: a0/σ = π × the wavelength
        // spread whatever the energy, so the shift is one number.
        let mut ideal_env = ideal();
        ideal_env.beam.wavelength_spread_rel = Config::default().beam.wavelength_spread_rel;
        let shift = zero(&ideal_env);
        let none = zero(&ideal());
        eprintln!("2f zero: ideal {none:.3e}, envelope shift {shift:.3e}");
        // The bisection stops at 1e-7 of a0 (measured 8.8e-9).
        assert!(none.abs() < 2e-7, "ideal instrument: {none}");
        // The README's −0.0156 % (measured −1.556e-4), against an independent reference:
        // the same staircase's DFT summed sample by sample with the Gaussian envelope of a
        // Gaussian wavelength spread written out, `⟨cos(θ(1 + ε) − δ)⟩ = e^{−s²θ²/2}
        // cos(θ − δ)` for ε ~ N(0, s²), and its 2f zero found by bisection to 1e-9 of a0.
        let reference = envelope_zero_reference(&ideal_env);
        eprintln!("2f zero with the envelope: reference {reference:.4e}");
        assert!(
            (shift - reference).abs() < 3e-7,
            "envelope shift {shift}, reference {reference}"
        );
        assert!(
            (-1.6e-4..-1.5e-4).contains(&shift),
            "envelope shift {shift}"
        );
        // The instrument's dynamics (AC coupling, L/R, flight time, detector poles) are
        // compensated in the 2f read-out: on top of the envelope they move the zero by
        // 9.1e-7 to 9.6e-7 of a0 (measured), checked to 2e-6 (the bound was 2e-3, 13× the
        // envelope shift itself).
        for &e in &[6.0, 8.0, 12.0] {
            let mut c = Config::default();
            c.noise.enabled = false;
            c.beam.energy_mev = e;
            let rel = zero(&c);
            assert!(
                (rel - shift).abs() < 2e-6,
                "E={e}: zero at a0 × (1 {rel:+.4e}), envelope shift {shift:.4e}"
            );
        }
    }
}
