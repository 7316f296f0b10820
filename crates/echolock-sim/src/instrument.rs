//! The instrument: DAC → coil driver (gain, AC coupling, clipping) → coil (L/R) → spin
//! precession (phase coil and solenoids) → polarised intensity (beam polarisation, sample
//! factor, background, drift) → counting noise → time of flight → detector poles →
//! electrometer (+ white noise) → ADC.
//!
//! Two interfaces: [`Instrument::step_physical`] takes the commanded coil current (A) and
//! returns the detector current (A), unquantised; [`Instrument::step_raw`] takes a DAC code
//! and returns an ADC code, exactly what a microcontroller sees. Each call advances one
//! sample interval `1/fs`: the command is held over the interval (zero-order hold) and the
//! returned value is the detector sampled at the end of it, i.e. at the start of the next
//! interval, when the controller reads it.
//!
//! Signal model (crate `echolock-physics` conventions): with the total precession
//! `φ0 = Ω_p i_coil + Ω_in I_in − Ω_out I_out` at the mean wavelength, the polarised intensity
//! is `w = bkg + I_b · D(t) · [1 + Re(P · conj(χ(φ0)))]`, where `P = p_beam · S · e^{iδ_instr}`
//! and `χ` is the characteristic function of the wavelength distribution (Gaussian:
//! `e^{iφ0 − (sφ0)²/2}`, so `Re(P conj χ) = |P| e^{−(sφ0)²/2} cos(φ0 − δ)`).
//!
//! Simplifications, stated: within a (sub-)step the coil current enters the precession as
//! its average over the step (use `run.substeps` to resolve the flyback); all atoms share
//! one time of flight (the 1 % speed spread smears it by ≈ 66 µs, negligible at 5 Hz).

use crate::config::{ConfigError, InstrumentConfig, SampleModel};
use crate::detector::DelayedTwoPole;
use crate::noise::{NoiseSource, OrnsteinUhlenbeck};
use crate::normal::ziggurat_with_continuation;
use crate::schedule::EnergySchedule;
use echolock_physics::distribution::Tabulated;
use echolock_physics::{
    Complex64, SampleFactor, WavelengthDistribution, precession_constant_rad_per_a,
    speed_m_per_s_from_energy_mev,
};
use rand::Rng;

/// Characteristic function evaluation: closed form, or a table of the slowly varying
/// `g(φ) = χ(φ) e^{−iφ}` with linear interpolation (exact `e^{iφ}` restored).
#[derive(Clone, Debug)]
enum Characteristic {
    Gaussian {
        spread_rel: f64,
    },
    Table {
        phi0: f64,
        inv_dphi: f64,
        g: Vec<Complex64>,
    },
}

/// Largest precession phase a tabulated wavelength distribution is tabulated to (rad): 2e7
/// points, 320 MB.
const MAX_TABLE_PHASE_RAD: f64 = 1e5;

impl Characteristic {
    fn table(dist: &WavelengthDistribution, max_phase_rad: f64) -> Self {
        let dphi = 0.01;
        let n = (2.0 * max_phase_rad / dphi).ceil() as usize + 3;
        let phi0 = -max_phase_rad - dphi;
        let g = (0..n)
            .map(|k| {
                let phi = phi0 + k as f64 * dphi;
                dist.characteristic(phi) * Complex64::from_polar(1.0, -phi)
            })
            .collect();
        Characteristic::Table {
            phi0,
            inv_dphi: 1.0 / dphi,
            g,
        }
    }

    /// `Re(P · conj(χ(φ)))`; `p_polar` is `(|P|, arg P)`.
    #[inline]
    fn projection(&self, p: Complex64, p_polar: (f64, f64), phi: f64) -> f64 {
        match self {
            Characteristic::Gaussian { spread_rel } => {
                // Re(P e^{−iφ}) e^{−(sφ)²/2} = |P| cos(φ − arg P) e^{−(sφ)²/2}
                let sp = spread_rel * phi;
                // The cosine by the block interface's arithmetic where that applies, so
                // that the two interfaces agree bit for bit.
                let y = phi - p_polar.1;
                let c = if y.abs() < 1.0e6 {
                    crate::fastmath::cos_shifted(phi, p_polar.1)
                } else {
                    crate::fastmath::cos(y)
                };
                p_polar.0 * crate::fastmath::exp_neg_half_square(sp) * c
            }
            Characteristic::Table { phi0, inv_dphi, g } => {
                let (s, c) = crate::fastmath::sin_cos(phi);
                let x = ((phi - phi0) * inv_dphi).clamp(0.0, (g.len() - 2) as f64);
                let j = x as usize;
                let f = x - j as f64;
                let gi = g[j] * (1.0 - f) + g[j + 1] * f;
                let chi = gi * Complex64::new(c, s);
                p.re * chi.re + p.im * chi.im
            }
        }
    }

    fn chi(&self, phi: f64) -> Complex64 {
        match self {
            Characteristic::Gaussian { spread_rel } => {
                echolock_physics::polarisation_gaussian(phi, *spread_rel)
            }
            Characteristic::Table { .. } => {
                let re = self.projection(Complex64::new(1.0, 0.0), (1.0, 0.0), phi);
                let im = self.projection(
                    Complex64::new(0.0, 1.0),
                    (1.0, core::f64::consts::FRAC_PI_2),
                    phi,
                );
                Complex64::new(re, im)
            }
        }
    }
}

/// Samples per pass of the block interface ([`Instrument::run_block_physical`]).
const BLOCK: usize = 256;

/// Working arrays of the block interface, allocated once per instrument (zeroing a dozen
/// arrays on the stack for every block costs more than some of the passes).
#[derive(Clone, Debug)]
struct Scratch {
    coil: [f64; BLOCK],
    factor: [f64; BLOCK],
    phi: [f64; BLOCK],
    cos: [f64; BLOCK],
    w: [f64; BLOCK],
    lambda: [f64; BLOCK],
    sqrt_lambda: [f64; BLOCK],
    t: [f64; BLOCK],
    counts: [f64; BLOCK],
    detector_in: [f64; BLOCK],
    u_bits: [u64; BLOCK],
    z_bits: [u64; BLOCK],
}

impl Scratch {
    fn new() -> Box<Self> {
        Box::new(Scratch {
            coil: [0.0; BLOCK],
            factor: [0.0; BLOCK],
            phi: [0.0; BLOCK],
            cos: [0.0; BLOCK],
            w: [0.0; BLOCK],
            lambda: [0.0; BLOCK],
            sqrt_lambda: [0.0; BLOCK],
            t: [0.0; BLOCK],
            counts: [0.0; BLOCK],
            detector_in: [0.0; BLOCK],
            u_bits: [0; BLOCK],
            z_bits: [0; BLOCK],
        })
    }
}

/// Beam-energy dependent quantities, cached.
#[derive(Clone, Copy, Debug, PartialEq)]
struct Kinematics {
    energy_mev: f64,
    omega_p: f64,
    solenoid_phase_rad: f64,
    delay_s: f64,
}

/// A snapshot of the instrument's internal signals after a step (the time is
/// [`Instrument::time_s`], the beam energy [`Instrument::energy_mev`]).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Probe {
    /// Coil current averaged over the step (A).
    pub coil_current_a: f64,
    /// Polarised intensity leaving the coil, noiseless (A of detector current).
    pub intensity_a: f64,
    /// Detector current at the end of the step (A), with noise.
    pub detector_a: f64,
}

/// The simulated instrument.
#[derive(Clone, Debug)]
pub struct Instrument {
    dt_s: f64,
    h_s: f64,
    substeps: u32,
    inv_substeps: f64,
    step_index: u64,
    schedule: EnergySchedule,
    kin: Kinematics,
    b_p: f64,
    b_in: f64,
    b_out: f64,
    i_in: f64,
    i_out: f64,
    flight_path_m: f64,
    extra_delay_s: f64,
    chi: Characteristic,
    pol: Complex64,
    pol_polar: (f64, f64),
    /// Beam polarisation × the instrument's phase: `pol` = this × the sample factor.
    pol_scale: Complex64,
    /// Sample factors from given steps on (a spin-echo scan), the next first; see
    /// [`Instrument::set_sample_schedule`].
    sample_steps: Vec<(u64, Complex64)>,
    /// Step index of `sample_steps`' first entry (`u64::MAX` when none is left).
    next_sample_step: u64,
    vanish: Option<(f64, f64)>,
    beam_current_a: f64,
    background_a: f64,
    // coil chain
    dac_amps_per_code: f64,
    dac_mid: f64,
    hp_state: f64,
    /// No AC coupling and no L/R lag: the coil current is the clipped command.
    ideal_coil: bool,
    hp_decay: f64,
    hp_gain: f64,
    hp_avg: f64,
    current_limit_a: f64,
    coil_current_a: f64,
    lr_decay: f64,
    lr_gain: f64,
    lr_avg: f64,
    // detector
    detector: DelayedTwoPole,
    electrometer_v_per_a: f64,
    adc_codes_per_a: f64,
    adc_max: u16,
    // noise
    noise: NoiseSource,
    counting: bool,
    counts_per_a: f64,
    a_per_count: f64,
    white_a: f64,
    drift: Option<OrnsteinUhlenbeck>,
    drift_every: u32,
    drift_count: u32,
    drift_factor: f64,
    last: Probe,
    scratch: Option<Box<Scratch>>,
}

impl Instrument {
    /// Build the instrument a configuration describes (validated first).
    pub fn new(config: &InstrumentConfig) -> Result<Self, ConfigError> {
        config.validate()?;
        let c = config;
        let fs = c.sampling.sample_rate_hz;
        let dt = 1.0 / fs;
        let substeps = c.sampling.substeps;
        let h = dt / substeps as f64;
        let schedule = EnergySchedule::from_config(&c.beam);

        let sample = match c.sample.model {
            SampleModel::Static => SampleFactor::Static {
                polarisation: c.sample.polarisation,
                phase_rad: c.sample.phase_rad,
            },
            SampleModel::QuasiElastic => SampleFactor::QuasiElastic {
                amplitude: c.sample.polarisation,
                spin_echo_time_ps: c.sample.spin_echo_time_ps,
                lifetime_ps: c.sample.lifetime_ps,
                phase_rad: c.sample.phase_rad,
            },
        };
        let pol_scale =
            c.beam.polarisation * Complex64::from_polar(1.0, c.geometry.phase_offset_rad);
        let pol = pol_scale * sample.value();

        let drv = &c.coil_driver;
        let levels = (1u64 << drv.dac_bits) as f64;
        let dac_amps_per_code = drv.amps_per_volt * drv.dac_full_scale_v / levels;
        let hp_w = core::f64::consts::TAU * drv.ac_corner_hz * h;
        // decay e^{−w}, gain 1 − e^{−w}, step average (1 − e^{−w})/w
        let (hp_decay, hp_gain, hp_avg) = if hp_w > 0.0 {
            ((-hp_w).exp(), -(-hp_w).exp_m1(), -(-hp_w).exp_m1() / hp_w)
        } else {
            (1.0, 0.0, 1.0)
        };
        let tl = c.phase_coil.time_constant_s;
        let (lr_decay, lr_gain, lr_avg) = if tl > 0.0 {
            let x = h / tl;
            ((-x).exp(), -(-x).exp_m1(), -(-x).exp_m1() / x)
        } else {
            (0.0, 1.0, 0.0)
        };

        let chi = if c.beam.wavelength_table_rel.is_empty() {
            Characteristic::Gaussian {
                spread_rel: c.beam.wavelength_spread_rel,
            }
        } else {
            let t = Tabulated::new(
                c.beam.wavelength_table_rel.clone(),
                c.beam.wavelength_table_density.clone(),
            )
            .map_err(|e| ConfigError::new("beam.wavelength_table_rel", "[…]", e))?;
            let dist = WavelengthDistribution::Tabulated(t);
            // Largest precession reachable: the driver limit in the phase coil plus the
            // solenoids, at the lowest energy of the schedule.
            let e_min = schedule.min_energy_mev();
            let wp = precession_constant_rad_per_a(c.phase_coil.field_integral_t_m_per_a, e_min);
            let win =
                precession_constant_rad_per_a(c.solenoids.incoming_field_integral_t_m_per_a, e_min);
            let wout =
                precession_constant_rad_per_a(c.solenoids.outgoing_field_integral_t_m_per_a, e_min);
            let max = wp.abs() * drv.current_limit_a
                + win.abs() * c.solenoids.incoming_current_a.abs()
                + wout.abs() * c.solenoids.outgoing_current_a.abs()
                + 1.0;
            // The table holds a point per 0.01 rad: bounded, like every allocation.
            if !(max <= MAX_TABLE_PHASE_RAD) {
                return Err(ConfigError::new(
                    "beam.wavelength_table_rel",
                    "[…]",
                    format!(
                        "a tabulated distribution is tabulated up to the largest precession phase the run can reach, here {} rad (the phase coil at `[coil_driver] current_limit_a` and the solenoids at their currents, at the lowest energy); at most {MAX_TABLE_PHASE_RAD:e} rad: lower those, or use the Gaussian `[beam] wavelength_spread_rel`",
                        crate::config::show(max)
                    ),
                ));
            }
            Characteristic::table(&dist, max)
        };

        let de = &c.detector;
        let e_min = schedule.min_energy_mev();
        let max_delay =
            c.geometry.flight_path_m / speed_m_per_s_from_energy_mev(e_min) + de.extra_delay_s + h;

        let n = &c.noise;
        let mean_signal = c.beam.detector_current_a + de.background_a;
        let charge_per_count =
            (n.enabled && n.count_rate_per_s > 0.0).then(|| mean_signal / n.count_rate_per_s);
        let white_a = if n.enabled {
            n.electronic_noise_a_per_rt_hz * (0.5 * fs).sqrt()
        } else {
            0.0
        };
        let drift_every = 16u32;
        let drift = (n.enabled && n.intensity_drift_rel > 0.0).then(|| {
            OrnsteinUhlenbeck::new(
                n.intensity_drift_rel,
                n.intensity_drift_time_s,
                h * drift_every as f64,
            )
        });

        let mut inst = Instrument {
            dt_s: dt,
            h_s: h,
            substeps,
            inv_substeps: 1.0 / substeps as f64,
            step_index: 0,
            schedule,
            kin: Kinematics {
                energy_mev: f64::NAN,
                omega_p: 0.0,
                solenoid_phase_rad: 0.0,
                delay_s: 0.0,
            },
            b_p: c.phase_coil.field_integral_t_m_per_a,
            b_in: c.solenoids.incoming_field_integral_t_m_per_a,
            b_out: c.solenoids.outgoing_field_integral_t_m_per_a,
            i_in: c.solenoids.incoming_current_a,
            i_out: c.solenoids.outgoing_current_a,
            flight_path_m: c.geometry.flight_path_m,
            extra_delay_s: de.extra_delay_s,
            chi,
            pol,
            pol_polar: (pol.norm(), pol.arg()),
            pol_scale,
            sample_steps: Vec::new(),
            next_sample_step: u64::MAX,
            vanish: c
                .sample
                .vanish_start_s
                .zip(c.sample.vanish_duration_s)
                .map(|(t, d)| (t, t + d)),
            beam_current_a: c.beam.detector_current_a,
            background_a: de.background_a,
            dac_amps_per_code,
            dac_mid: (levels / 2.0),
            hp_state: 0.0,
            ideal_coil: hp_w <= 0.0 && tl <= 0.0,
            hp_decay,
            hp_gain,
            hp_avg,
            current_limit_a: drv.current_limit_a,
            coil_current_a: 0.0,
            lr_decay,
            lr_gain,
            lr_avg,
            detector: DelayedTwoPole::new(de.f1_hz, de.f2_hz, h, max_delay, 0.0, 0.0),
            electrometer_v_per_a: de.electrometer_v_per_a,
            adc_codes_per_a: de.electrometer_v_per_a / de.adc_full_scale_v
                * (1u64 << de.adc_bits) as f64,
            adc_max: ((1u64 << de.adc_bits) - 1) as u16,
            noise: NoiseSource::new(c.sampling.seed),
            counting: charge_per_count.is_some(),
            // expected counts in a step = w h / q; back to current: counts q / h
            counts_per_a: charge_per_count.map(|q| h / q).unwrap_or(0.0),
            a_per_count: charge_per_count.map(|q| q / h).unwrap_or(0.0),
            white_a,
            drift,
            drift_every,
            drift_count: 0,
            drift_factor: 1.0,
            last: Probe::default(),
            scratch: None,
        };
        inst.update_kinematics(0.0);
        if let Some(d) = inst.drift.as_mut() {
            d.start(inst.noise.drift_rng());
            inst.drift_factor = d.factor();
        }
        // Steady state at zero coil current (the DAC has sat at mid-scale for a long time).
        let w0 = inst.background_a
            + inst.beam_current_a * inst.drift_factor * inst.polarised_factor(0.0, 0);
        inst.detector = DelayedTwoPole::new(de.f1_hz, de.f2_hz, h, max_delay, inst.kin.delay_s, w0);
        inst.last = Probe {
            coil_current_a: 0.0,
            intensity_a: w0,
            detector_a: w0,
        };
        Ok(inst)
    }

    fn update_kinematics(&mut self, t_s: f64) {
        let e = self.schedule.energy_mev(t_s);
        if e != self.kin.energy_mev {
            self.update_kinematics_at_energy(e);
        }
    }

    /// `1 + Re(P conj χ(φ))` for a coil current during step `step_index` (0 inside a
    /// vanishing window).
    #[inline(always)]
    fn polarised_factor(&self, coil_current_a: f64, step_index: u64) -> f64 {
        if let Some((t0, t1)) = self.vanish {
            let t = (step_index as i64) as f64 * self.h_s;
            if t >= t0 && t < t1 {
                return 1.0;
            }
        }
        let phi = self.kin.omega_p * coil_current_a + self.kin.solenoid_phase_rad;
        1.0 + self.chi.projection(self.pol, self.pol_polar, phi)
    }

    /// The polarised factor of a block by vectorisable loops, when the signal model allows
    /// (Gaussian wavelength spread, no vanishing window, phases < 1e5 rad, envelope exponent
    /// < 0.01 everywhere); returns false otherwise. The arithmetic is that of
    /// [`Self::polarised_factor`] up to rounding (≲ 1e-16 relative).
    fn block_projection(
        &self,
        coil: &[f64],
        phi: &mut [f64; BLOCK],
        c: &mut [f64; BLOCK],
        factor: &mut [f64],
    ) -> bool {
        let Characteristic::Gaussian { spread_rel } = self.chi else {
            return false;
        };
        if self.vanish.is_some() || coil.len() > BLOCK {
            return false;
        }
        let n = coil.len();
        let (omega, phase) = (self.kin.omega_p, self.kin.solenoid_phase_rad);
        for (p, &i) in phi[..n].iter_mut().zip(coil) {
            *p = omega * i + phase;
        }
        // The largest |φ| by four running maxima (one would be a chain of dependent
        // steps); a NaN phase compares false and is skipped, as by `f64::max`.
        let mut maxima = [0.0f64; 4];
        let mut quads = phi[..n].chunks_exact(4);
        for q in &mut quads {
            for (m, &p) in maxima.iter_mut().zip(q) {
                let a = p.abs();
                *m = if a > *m { a } else { *m };
            }
        }
        for &p in quads.remainder() {
            let a = p.abs();
            maxima[0] = if a > maxima[0] { a } else { maxima[0] };
        }
        let max_abs = maxima
            .iter()
            .fold(0.0f64, |m, &a| if a > m { a } else { m });
        let sp = spread_rel * max_abs;
        if !(max_abs < 1.0e5 && 0.5 * sp * sp < 0.01) {
            return false;
        }
        crate::fastmath::cos_block(&phi[..n], self.pol_polar.1, &mut c[..n]);
        let mag = self.pol_polar.0;
        for ((f, &p), &ck) in factor.iter_mut().zip(&phi[..n]).zip(&c[..n]) {
            let x = spread_rel * p;
            let env = crate::fastmath::exp_neg_small(0.5 * x * x);
            *f = 1.0 + mag * env * ck;
        }
        true
    }

    /// Coil chain over one (sub-)step with the command held at `x`: AC coupling (exact
    /// first-order high-pass), current limit, L/R; returns the step's mean coil current.
    #[inline(always)]
    fn coil_substep(&mut self, x: f64) -> f64 {
        let mut state = (self.hp_state, self.coil_current_a);
        let i_avg = self.coil_step(&mut state, x);
        (self.hp_state, self.coil_current_a) = state;
        i_avg
    }

    /// [`Self::coil_substep`] on the state `(high-pass state, coil current)` passed in, so
    /// that a loop can keep it in registers. The two recurrences are written as
    /// `state·decay + input·(1 − decay)`: one multiply and one add on each dependency chain.
    #[inline(always)]
    fn coil_step(&self, state: &mut (f64, f64), x: f64) -> f64 {
        if self.ideal_coil {
            // The general update with decay 1 and gain 0 (high-pass), decay 0 and gain 1
            // (L/R) gives this, written out so that the block loop needs no recurrence.
            let u = x.clamp(-self.current_limit_a, self.current_limit_a);
            state.1 = u;
            return u;
        }
        let (hp_state, i0) = *state;
        let hp = (x - hp_state) * self.hp_avg;
        let u = hp.clamp(-self.current_limit_a, self.current_limit_a);
        *state = (
            hp_state * self.hp_decay + x * self.hp_gain,
            i0 * self.lr_decay + u * self.lr_gain,
        );
        u + (i0 - u) * self.lr_avg
    }

    /// The random part of a (sub-)step, in the fixed order of the run's random numbers:
    /// drift update, intensity, counting noise, detector. Returns (noiseless intensity,
    /// detector output).
    #[inline(always)]
    fn noisy_substep(&mut self, polarised_factor: f64) -> (f64, f64) {
        if let Some(d) = self.drift.as_mut() {
            self.drift_count += 1;
            if self.drift_count >= self.drift_every {
                self.drift_count = 0;
                self.drift_factor = d.advance(self.noise.drift_rng());
            }
        }
        let w = self.background_a + self.beam_current_a * self.drift_factor * polarised_factor;
        let w_noisy = if self.counting {
            self.noise.counts(w * self.counts_per_a) * self.a_per_count
        } else {
            w
        };
        let y = self.detector.advance(w_noisy);
        self.step_index += 1;
        (w, y)
    }

    /// [`Self::noisy_substep`] plus the white noise for each factor of a block of at most
    /// [`BLOCK`] samples (one sub-step per sample), in passes over the block: the noiseless
    /// intensity and the drift; the block's words of the main stream and the counting
    /// noise's normals; the Poisson sampler's fast path as one branch-free loop, then its
    /// slow steps for the few samples that need them; the delay line, the detector and the
    /// white noise. Bit-identical to the per-sample path ([`crate::noise`] says why the
    /// order of the random numbers allows it). Returns the last noiseless intensity.
    fn noisy_block(&mut self, sc: &mut Scratch, m: usize, out: &mut [f64]) -> f64 {
        let m = m.min(out.len()).min(BLOCK);
        if m == 0 {
            return self.last.intensity_a;
        }
        let Scratch {
            factor,
            w,
            lambda,
            sqrt_lambda,
            t,
            counts,
            detector_in,
            u_bits,
            z_bits,
            ..
        } = sc;
        let (factor, out) = (&factor[..m], &mut out[..m]);
        let (bkg, beam, white) = (self.background_a, self.beam_current_a, self.white_a);
        let zig = self.noise.zig;
        // Noiseless intensity, with the drift updated every `drift_every` samples.
        if let Some(mut d) = self.drift {
            let (every, mut count, mut factor_now) =
                (self.drift_every, self.drift_count, self.drift_factor);
            let mut rng = self.noise.drift.clone();
            for (wk, &f) in w.iter_mut().zip(factor) {
                count += 1;
                if count >= every {
                    count = 0;
                    factor_now = d.advance(&mut rng);
                }
                *wk = bkg + beam * factor_now * f;
            }
            self.noise.drift = rng;
            (self.drift, self.drift_count, self.drift_factor) = (Some(d), count, factor_now);
        } else {
            let bd = beam * self.drift_factor;
            for (wk, &f) in w.iter_mut().zip(factor) {
                *wk = bkg + bd * f;
            }
        }
        let w = &w[..m];
        if self.counting {
            let (counts_per_a, a_per_count) = (self.counts_per_a, self.a_per_count);
            for ((l, s), &wk) in lambda.iter_mut().zip(sqrt_lambda.iter_mut()).zip(w) {
                *l = wk * counts_per_a;
                *s = l.sqrt();
            }
            // The main stream's words in sample order (t, u[, z]); the normals t.
            let mut main = self.noise.main.clone();
            let mut rare_t = self.noise.rare_t.clone();
            if white > 0.0 {
                for ((tk, ub), zb) in t[..m]
                    .iter_mut()
                    .zip(u_bits.iter_mut())
                    .zip(z_bits.iter_mut())
                {
                    let tb = main.next_u64();
                    *ub = main.next_u64();
                    *zb = main.next_u64();
                    *tk = ziggurat_with_continuation(tb, &mut rare_t, zig);
                }
            } else {
                for (tk, ub) in t[..m].iter_mut().zip(u_bits.iter_mut()) {
                    let tb = main.next_u64();
                    *ub = main.next_u64();
                    *tk = ziggurat_with_continuation(tb, &mut rare_t, zig);
                }
            }
            (self.noise.main, self.noise.rare_t) = (main, rare_t);
            for ((c, &ub), ((&l, &s), &tk)) in counts[..m]
                .iter_mut()
                .zip(&u_bits[..m])
                .zip(lambda[..m].iter().zip(&sqrt_lambda[..m]).zip(&t[..m]))
            {
                *c = crate::poisson::fast(l, s, tk, crate::draws::uniform(ub));
            }
            // The few samples the fast path leaves (NaN), in order.
            for k in 0..m {
                if counts[k].is_nan() {
                    let u = crate::draws::uniform(u_bits[k]);
                    counts[k] = crate::poisson::finish(
                        &mut self.noise.rare_p,
                        lambda[k],
                        sqrt_lambda[k],
                        t[k],
                        u,
                    );
                }
            }
            for (d, &c) in detector_in.iter_mut().zip(&counts[..m]) {
                *d = c * a_per_count;
            }
        } else {
            detector_in[..m].copy_from_slice(w);
            if white > 0.0 {
                let mut main = self.noise.main.clone();
                for zb in &mut z_bits[..m] {
                    *zb = main.next_u64();
                }
                self.noise.main = main;
            }
        }
        if white > 0.0 {
            let mut rare_z = self.noise.rare_z.clone();
            self.detector.run_block(&detector_in[..m], out, |k, y| {
                y + white * ziggurat_with_continuation(z_bits[k], &mut rare_z, zig)
            });
            self.noise.rare_z = rare_z;
        } else {
            self.detector.run_block(&detector_in[..m], out, |_, y| y);
        }
        self.step_index += m as u64;
        w[m - 1]
    }

    /// Advance one sample interval with the coil commanded to `command_a` (A, relative to the
    /// DAC's mid-scale); returns the detector current at the end of the interval (A).
    pub fn step_physical(&mut self, command_a: f64) -> f64 {
        if self.substeps == 1 {
            if self.step_index >= self.next_sample_step {
                self.apply_sample_steps();
            }
            // The common case, without the sub-step bookkeeping.
            if !self.schedule.is_constant() {
                self.update_kinematics((self.step_index as i64) as f64 * self.h_s);
            }
            let i_avg = self.coil_substep(command_a);
            let f = self.polarised_factor(i_avg, self.step_index);
            let (w, mut y) = self.noisy_substep(f);
            if self.white_a > 0.0 {
                y += self.white_a * self.noise.white();
            }
            self.last = Probe {
                coil_current_a: i_avg,
                intensity_a: w,
                detector_a: y,
            };
            return y;
        }
        let mut y = 0.0;
        let mut coil_sum = 0.0;
        let mut w_sum = 0.0;
        for _ in 0..self.substeps {
            if self.step_index >= self.next_sample_step {
                self.apply_sample_steps();
            }
            if !self.schedule.is_constant() {
                self.update_kinematics((self.step_index as i64) as f64 * self.h_s);
            }
            let i_avg = self.coil_substep(command_a);
            let f = self.polarised_factor(i_avg, self.step_index);
            let (w, out) = self.noisy_substep(f);
            y = out;
            coil_sum += i_avg;
            w_sum += w;
        }
        if self.white_a > 0.0 {
            y += self.white_a * self.noise.white();
        }
        self.last = Probe {
            coil_current_a: coil_sum * self.inv_substeps,
            intensity_a: w_sum * self.inv_substeps,
            detector_a: y,
        };
        y
    }

    /// Open-loop block: `out[k]` is what [`Self::step_physical`]`(commands[k])` would return,
    /// bit for bit (same arithmetic, same order of random numbers), computed in passes over
    /// the block so that the independent per-sample work (the precession's trigonometry)
    /// overlaps across samples. Falls back to sample-by-sample stepping with sub-steps or a
    /// changing beam energy.
    pub fn run_block_physical(&mut self, commands: &[f64], out: &mut [f64]) {
        let n = commands.len().min(out.len());
        // A change of the sample inside the block: the parts before and after it.
        let due = self.next_sample_step.saturating_sub(self.step_index);
        if self.substeps == 1 && due > 0 && due < n as u64 {
            let k = due as usize;
            let (c0, c1) = commands[..n].split_at(k);
            let (o0, o1) = out[..n].split_at_mut(k);
            self.run_block_physical(c0, o0);
            self.run_block_physical(c1, o1);
            return;
        }
        if self.substeps == 1 && due == 0 {
            self.apply_sample_steps();
        }
        if self.substeps != 1 || !self.schedule.is_constant() {
            for (c, o) in commands[..n].iter().zip(out[..n].iter_mut()) {
                *o = self.step_physical(*c);
            }
            return;
        }
        let mut sc = self.scratch.take().unwrap_or_else(Scratch::new);
        for (cmds, outs) in commands[..n].chunks(BLOCK).zip(out[..n].chunks_mut(BLOCK)) {
            let m = cmds.len();
            let k0 = self.step_index;
            if self.ideal_coil {
                let limit = self.current_limit_a;
                for (i, &c) in sc.coil[..m].iter_mut().zip(cmds) {
                    *i = c.clamp(-limit, limit);
                }
                self.coil_current_a = sc.coil[m - 1];
            } else {
                let mut state = (self.hp_state, self.coil_current_a);
                for (i, &c) in sc.coil[..m].iter_mut().zip(cmds) {
                    *i = self.coil_step(&mut state, c);
                }
                (self.hp_state, self.coil_current_a) = state;
            }
            let Scratch {
                coil,
                phi,
                cos,
                factor,
                ..
            } = &mut *sc;
            if !self.block_projection(&coil[..m], phi, cos, &mut factor[..m]) {
                for (k, (f, &i)) in factor[..m].iter_mut().zip(&coil[..m]).enumerate() {
                    *f = self.polarised_factor(i, k0 + k as u64);
                }
            }
            let w_last = self.noisy_block(&mut sc, m, outs);
            self.last = Probe {
                coil_current_a: sc.coil[m - 1],
                intensity_a: w_last,
                detector_a: outs[m - 1],
            };
        }
        self.scratch = Some(sc);
    }

    /// Advance one sample interval with the DAC at `dac_code`; returns the ADC code of the
    /// detector sampled at the end of the interval.
    pub fn step_raw(&mut self, dac_code: u16) -> u16 {
        let y = self.step_physical(self.command_of_code(dac_code));
        self.adc_code(y)
    }

    /// The coil driver's command (A, relative to mid-scale) for a DAC code.
    #[inline]
    pub fn command_of_code(&self, dac_code: u16) -> f64 {
        (dac_code as f64 - self.dac_mid) * self.dac_amps_per_code
    }

    /// ADC code of a detector current (electrometer, then a saturating converter):
    /// `floor(V / V_fs · 2^bits)` clamped to the code range.
    #[inline]
    pub fn adc_code(&self, detector_a: f64) -> u16 {
        let x = detector_a * self.adc_codes_per_a;
        if x >= self.adc_max as f64 {
            self.adc_max
        } else if x >= 0.0 {
            // truncation is floor for x ≥ 0
            x as u16
        } else {
            0
        }
    }

    /// Set the solenoid currents (A), e.g. for a calibration scan.
    pub fn set_solenoid_currents(&mut self, incoming_a: f64, outgoing_a: f64) {
        self.i_in = incoming_a;
        self.i_out = outgoing_a;
        let e = self.kin.energy_mev;
        self.kin.energy_mev = f64::NAN;
        self.update_kinematics_at_energy(e);
    }

    fn update_kinematics_at_energy(&mut self, e: f64) {
        let v = speed_m_per_s_from_energy_mev(e);
        let g = echolock_physics::constants::HE3_GYROMAGNETIC_RAD_PER_S_T / v;
        self.kin = Kinematics {
            energy_mev: e,
            omega_p: g * self.b_p,
            solenoid_phase_rad: g * (self.b_in * self.i_in - self.b_out * self.i_out),
            delay_s: self.flight_path_m / v + self.extra_delay_s,
        };
        self.detector.set_delay_s(self.kin.delay_s);
    }

    /// Internal signals after the last step.
    pub fn probe(&self) -> &Probe {
        &self.last
    }

    /// Time at the end of the last step (s).
    pub fn time_s(&self) -> f64 {
        (self.step_index as i64) as f64 * self.h_s
    }

    /// Sample interval (s).
    pub fn sample_interval_s(&self) -> f64 {
        self.dt_s
    }

    /// Beam energy now (meV).
    pub fn energy_mev(&self) -> f64 {
        self.kin.energy_mev
    }

    /// Beam energy at time `t_s` (meV).
    pub fn energy_mev_at(&self, t_s: f64) -> f64 {
        self.schedule.energy_mev(t_s)
    }

    /// The energy schedule.
    pub fn schedule(&self) -> &EnergySchedule {
        &self.schedule
    }

    /// Phase-coil rotation constant now (rad/A).
    pub fn omega_p_rad_per_a(&self) -> f64 {
        self.kin.omega_p
    }

    /// Perfect sawtooth amplitude π/Ω_p now (A).
    pub fn perfect_amplitude_a(&self) -> f64 {
        core::f64::consts::PI / self.kin.omega_p
    }

    /// Time of flight plus extra delay now (s).
    pub fn delay_s(&self) -> f64 {
        self.kin.delay_s
    }

    /// A spin-echo scan's sample: from each `(t_s, S)` on (times from the start of the run,
    /// increasing, none before the instrument's present time) the sample factor is `S`
    /// (|S| ≤ 1), until the next; before the first, the configured one. The change takes
    /// effect at the start of the sample interval (sub-step) nearest `t_s`. Errors name the
    /// entry.
    pub fn set_sample_schedule(&mut self, steps: &[(f64, Complex64)]) -> Result<(), ConfigError> {
        let mut out = Vec::with_capacity(steps.len());
        let mut last = self.step_index;
        for (k, &(t_s, s)) in steps.iter().enumerate() {
            let step = t_s / self.h_s;
            if !(step.is_finite() && step.round() >= last as f64 && step < 9.0e15) {
                return Err(ConfigError::new(
                    "sample schedule time_s",
                    t_s,
                    format!(
                        "entry {k}: must be finite, increasing and not before the present ({} s)",
                        (last as f64) * self.h_s
                    ),
                ));
            }
            if !(s.re.is_finite() && s.im.is_finite() && s.norm() <= 1.0) {
                return Err(ConfigError::new(
                    "sample schedule factor",
                    s.norm(),
                    format!("entry {k}: |S| must be finite and in [0, 1]"),
                ));
            }
            last = step.round() as u64;
            out.push((last, s));
        }
        out.reverse();
        self.sample_steps = out;
        self.next_sample_step = self.sample_steps.last().map_or(u64::MAX, |e| e.0);
        self.apply_sample_steps();
        Ok(())
    }

    /// The schedule's entries that are due at the present step.
    fn apply_sample_steps(&mut self) {
        while let Some(&(step, s)) = self.sample_steps.last() {
            if step > self.step_index {
                break;
            }
            self.sample_steps.pop();
            self.pol = self.pol_scale * s;
            self.pol_polar = (self.pol.norm(), self.pol.arg());
        }
        self.next_sample_step = self.sample_steps.last().map_or(u64::MAX, |e| e.0);
    }

    /// The polarisation the read-out should give (see [`Self::true_polarisation`]) with the
    /// sample factor `sample` instead of the present one, at the present beam energy.
    pub fn true_polarisation_with(&self, sample: Complex64) -> Complex64 {
        let phi = self.kin.solenoid_phase_rad;
        let chi = self.chi.chi(phi);
        self.pol_scale * sample * chi.conj() * Complex64::from_polar(1.0, phi)
    }

    /// The polarisation the detector sees at zero phase-coil current, relative to the phase
    /// coil: `P · conj(χ(φ_sol)) · e^{iφ_sol}` — magnitude = |P| (times the solenoids'
    /// envelope), argument = the δ the read-out should give.
    pub fn true_polarisation(&self) -> Complex64 {
        let phi = self.kin.solenoid_phase_rad;
        let chi = self.chi.chi(phi);
        self.pol * chi.conj() * Complex64::from_polar(1.0, phi)
    }

    /// The noiseless signal model `w(I)` at the current energy (for analysis and tests).
    pub fn noiseless_intensity_a(&self, coil_current_a: f64) -> f64 {
        let phi = self.kin.omega_p * coil_current_a + self.kin.solenoid_phase_rad;
        self.background_a
            + self.beam_current_a * (1.0 + self.chi.projection(self.pol, self.pol_polar, phi))
    }

    /// Detector background (A).
    pub fn background_a(&self) -> f64 {
        self.background_a
    }

    /// Electrometer gain (V/A).
    pub fn electrometer_v_per_a(&self) -> f64 {
        self.electrometer_v_per_a
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn quiet() -> InstrumentConfig {
        let mut c = InstrumentConfig::default();
        c.noise.enabled = false;
        c
    }

    #[test]
    fn same_seed_same_run_bit_for_bit() {
        let c = InstrumentConfig::default();
        let run = |seed: u64| {
            let mut c = c.clone();
            c.sampling.seed = seed;
            let mut inst = Instrument::new(&c).unwrap();
            (0..5000)
                .map(|k| inst.step_raw(2048 + ((k % 200) * 7) as u16))
                .collect::<Vec<u16>>()
        };
        assert_eq!(run(5), run(5));
        assert_ne!(run(5), run(6));
        let phys = |seed: u64| {
            let mut c = c.clone();
            c.sampling.seed = seed;
            let mut inst = Instrument::new(&c).unwrap();
            (0..5000)
                .map(|k| inst.step_physical(0.001 * (k % 200) as f64).to_bits())
                .collect::<Vec<u64>>()
        };
        assert_eq!(phys(9), phys(9));
    }

    #[test]
    fn block_stepping_is_bit_identical() {
        let mut configs = vec![InstrumentConfig::default()];
        // The benchmark's chain: ideal coil, no drift.
        let mut c = InstrumentConfig::default();
        c.coil_driver.ac_corner_hz = 0.0;
        c.phase_coil.time_constant_s = 0.0;
        c.noise.intensity_drift_rel = 0.0;
        configs.push(c);
        // Counting noise alone; white noise alone; means below 12 (Knuth) and near it
        // (the slow steps often); a drift updated at odd places.
        let mut c = InstrumentConfig::default();
        c.noise.electronic_noise_a_per_rt_hz = 0.0;
        configs.push(c);
        let mut c = InstrumentConfig::default();
        c.noise.count_rate_per_s = 0.0;
        configs.push(c);
        for rate in [6.0e3, 1.6e4] {
            let mut c = InstrumentConfig::default();
            c.noise.count_rate_per_s = rate;
            configs.push(c);
        }
        for c in &configs {
            let mut a = Instrument::new(c).unwrap();
            let mut b = Instrument::new(c).unwrap();
            let cmds: Vec<f64> = (0..3000)
                .map(|k| 0.7 * (((k % 200) as f64 + 0.5) / 100.0 - 1.0))
                .collect();
            let one: Vec<u64> = cmds.iter().map(|&x| a.step_physical(x).to_bits()).collect();
            // Blocks of uneven lengths, with single steps between them: the streams, the
            // delay line and the drift carry over between the two interfaces.
            let mut out = vec![0.0; cmds.len()];
            let mut k = 0;
            for len in [1usize, 255, 256, 257, 3, 700].iter().cycle() {
                if k >= cmds.len() {
                    break;
                }
                let end = (k + len).min(cmds.len());
                b.run_block_physical(&cmds[k..end], &mut out[k..end]);
                k = end;
                if k < cmds.len() {
                    out[k] = b.step_physical(cmds[k]);
                    k += 1;
                }
            }
            let blk: Vec<u64> = out.iter().map(|y| y.to_bits()).collect();
            assert_eq!(one, blk, "{:?}", c.noise);
            assert_eq!(a.probe(), b.probe());
        }
    }

    #[test]
    fn block_stepping_without_noise_is_bit_identical() {
        let mut a = Instrument::new(&quiet()).unwrap();
        let mut b = Instrument::new(&quiet()).unwrap();
        let cmds: Vec<f64> = (0..3000)
            .map(|k| 0.7 * (((k % 200) as f64 + 0.5) / 100.0 - 1.0))
            .collect();
        let one: Vec<f64> = cmds.iter().map(|&x| a.step_physical(x)).collect();
        let mut out = vec![0.0; cmds.len()];
        b.run_block_physical(&cmds, &mut out);
        for (x, y) in one.iter().zip(&out) {
            assert_eq!(x.to_bits(), y.to_bits());
        }
    }

    /// Ω_p of the simulated coil against the formula written out, γ·B_p/v with
    /// v = √(2E/m) (PHYSICS.md §2), at the configured energy and after an energy change.
    #[test]
    fn the_precession_constant_is_gamma_b_over_v() {
        use echolock_physics::constants::{HE3_GYROMAGNETIC_RAD_PER_S_T, HE3_MASS_KG, J_PER_MEV};
        let c = quiet();
        let inst = Instrument::new(&c).unwrap();
        let omega = |e_mev: f64| {
            let v = (2.0 * e_mev * J_PER_MEV / HE3_MASS_KG).sqrt();
            HE3_GYROMAGNETIC_RAD_PER_S_T * c.phase_coil.field_integral_t_m_per_a / v
        };
        let want = omega(c.beam.energy_mev);
        assert!((inst.omega_p_rad_per_a() / want - 1.0).abs() < 1e-12);
        assert!((inst.perfect_amplitude_a() * want / core::f64::consts::PI - 1.0).abs() < 1e-12);
        // The paper's instrument: Ω ≈ 4.27 rad/A at 8 meV (a0 = 0.735 A).
        assert!((inst.perfect_amplitude_a() - 0.735).abs() < 0.001);
    }

    #[test]
    fn a_sample_schedule_changes_the_polarisation_at_its_steps() {
        // Noisy, so that the random streams must line up too: per sample against blocks
        // that cross the changes, bit for bit.
        let c = InstrumentConfig::default();
        let dt = 1.0 / c.sampling.sample_rate_hz;
        let s1 = Complex64::from_polar(0.3, 0.4);
        let s2 = Complex64::from_polar(0.05, 0.4);
        let steps = [(0.5 * 1000.0 * dt, s1), (1700.0 * dt, s2)];
        let mut a = Instrument::new(&c).unwrap();
        let mut b = Instrument::new(&c).unwrap();
        a.set_sample_schedule(&steps).unwrap();
        b.set_sample_schedule(&steps).unwrap();
        let cmds: Vec<f64> = (0..3000)
            .map(|k| 0.7 * (((k % 200) as f64 + 0.5) / 100.0 - 1.0))
            .collect();
        let mut truth = Vec::new();
        let one: Vec<u64> = cmds
            .iter()
            .map(|&x| {
                let y = a.step_physical(x).to_bits();
                truth.push(a.true_polarisation().norm());
                y
            })
            .collect();
        let mut out = vec![0.0; cmds.len()];
        b.run_block_physical(&cmds[..1234], &mut out[..1234]);
        b.run_block_physical(&cmds[1234..], &mut out[1234..]);
        let blk: Vec<u64> = out.iter().map(|y| y.to_bits()).collect();
        assert_eq!(one, blk);
        // The change is at the start of sample 500 (the first 500 samples have the
        // configured sample factor), and at sample 1700.
        let beam = c.beam.polarisation;
        assert!((truth[498] - beam * c.sample.polarisation).abs() < 1e-12);
        assert!((truth[500] - beam * 0.3).abs() < 1e-12);
        assert!((truth[1698] - beam * 0.3).abs() < 1e-12);
        assert!((truth[1700] - beam * 0.05).abs() < 1e-12);
        assert!((a.true_polarisation_with(s1).norm() - beam * 0.3).abs() < 1e-12);
        // Noiseless, the intensity after a change is that of the new factor.
        let mut q = Instrument::new(&quiet()).unwrap();
        q.set_sample_schedule(&[(10.0 * dt, s2)]).unwrap();
        for _ in 0..20 {
            q.step_physical(0.1);
        }
        let want = q.noiseless_intensity_a(q.probe().coil_current_a);
        assert!((q.probe().intensity_a / want - 1.0).abs() < 1e-12);
        // Refusals name the entry.
        for bad in [
            vec![(-1.0, s1)],
            vec![(0.2, s1), (0.1, s2)],
            vec![(f64::NAN, s1)],
            vec![(0.1, Complex64::new(1.5, 0.0))],
        ] {
            let e = a.set_sample_schedule(&bad).unwrap_err();
            assert!(e.to_string().contains("entry"), "{e}");
        }
    }

    #[test]
    fn steady_state_and_adc_scaling() {
        let mut inst = Instrument::new(&quiet()).unwrap();
        let y = inst.step_physical(0.0);
        // C' (1 + |P| cos δ) + bkg at I = 0
        let expect = 6e-13 + 1e-9 * (1.0 + 0.6 * 0.597 * 0.4f64.cos());
        assert!((y / expect - 1.0).abs() < 1e-12, "{y} vs {expect}");
        let code = inst.step_raw(2048);
        assert_eq!(code, (expect * 2.4e9 / 5.0 * 1024.0).floor() as u16);
        assert_eq!(inst.adc_code(1.0), 1023);
        assert_eq!(inst.adc_code(-1.0), 0);
        let p = inst.true_polarisation();
        assert!((p.norm() - 0.3582).abs() < 1e-12 && (p.arg() - 0.4).abs() < 1e-12);
    }

    #[test]
    fn counting_noise_has_the_configured_level() {
        // A 1-s average of a constant signal has relative spread 1/√rate.
        let mut c = InstrumentConfig::default();
        c.noise.electronic_noise_a_per_rt_hz = 0.0;
        c.noise.intensity_drift_rel = 0.0;
        let mut inst = Instrument::new(&c).unwrap();
        let mut means = Vec::new();
        for _ in 0..200 {
            let m: f64 = (0..1000).map(|_| inst.step_physical(0.0)).sum::<f64>() / 1000.0;
            means.push(m);
        }
        let mu = means.iter().sum::<f64>() / means.len() as f64;
        let var = means.iter().map(|m| (m - mu).powi(2)).sum::<f64>() / (means.len() - 1) as f64;
        let rel = var.sqrt() / mu;
        // The effective count rate scales with the signal: rate · w / C.
        let expect = 1.0 / (3.6e5 * mu / (1e-9 + 6e-13)).sqrt();
        assert!((rel / expect - 1.0).abs() < 0.15, "{rel} vs {expect}");
    }
}
