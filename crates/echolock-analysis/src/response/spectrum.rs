//! From a square-wave trace to the measured frequency response (the Bode data).
//!
//! The trace is cut into segments of whole cycles (one cycle when `1/(fΔt)` is a whole
//! number of samples, otherwise the fewest cycles, up to 16, that are). Each segment's coil
//! current `x` and detector signal `y`, less their means, are Fourier-transformed (realfft,
//! sign e^{−iωt}); at the square wave's odd harmonics `f_k = k f` the ratio
//!
//! `R_k = Y(f_k) / X(f_k)`
//!
//! estimates `H(f_k)` (paper eq. `transferfunction`). The segments' ratios are averaged; the
//! covariance of the mean (real and imaginary parts, 2×2) comes from their scatter, divided
//! by the number of segments. The gain is `|R̄|` less its noise bias (`√(|R̄|² − σ²)`, σ² the
//! total variance of the mean), the phase `arg R̄`.
//!
//! **Which harmonics.** Odd harmonics up to `max_frequency_hz` (default `fs/40`, where a
//! sharp square-wave edge sampled at fs biases the gain by at most ≈ (π/40)²/3 = 0.2 %; see
//! the simulator's `square_wave` module), and of those the run from the fundamental upward
//! whose signal-to-noise ratio is at least `min_snr` (default 5). The ratio used is
//! `|H₀(f_k)|/σ_k`, with `H₀` the starting-value model fitted to the harmonics whose measured
//! `|R̄|/σ` passes: selecting on each harmonic's own noisy gain would keep those that
//! fluctuate up.
//!
//! **Uncertainties.** The covariance of the mean is the segments' scatter over M, times
//! `1 + 2ρ_k(1 − 1/M)` with ρ_k the lag-one autocorrelation of the segments' ratios at that
//! harmonic, averaged with its neighbours (±1 harmonic) and with its estimator's bias
//! (−1/M) removed: a noise impulse near a segment boundary spreads its detector response
//! over both neighbours, which anti-correlates them (ρ from +0.03 at the fundamental to
//! −0.1 above 100 Hz for the simulated instrument at 10 Hz). With M segments the uncertainties are themselves uncertain by ≈ `1/√M`, so record
//! at least 20 cycles.
//!
//! **Linearity (rising against falling edges).** Each cycle is split into the half that
//! starts just before a rising edge (1/16 of a cycle before it) and the half that starts just
//! before the falling edge. Transforming each half alone gives the response "from the upward
//! transition" `R↑_k = Y↑/X↑` and "from the downward transition" `R↓_k`. For a linear,
//! time-invariant apparatus driven by a symmetric square wave the second half is the mirror
//! image of the first, so `R↑ = R↓` exactly, however long the response takes to settle; a
//! dynamic non-linearity (e.g. a detector that responds faster to rising than to falling
//! intensity) breaks the equality. The statistic is `χ² = Σ_k d̄_kᵀ C_k⁻¹ d̄_k` over the
//! harmonics used, with `d = R↑ − R↓` averaged over segments (2 degrees of freedom per
//! harmonic). Because `C_k` is itself estimated from M segments, each harmonic's statistic is
//! Hotelling's `T²`, for which `T² (M − 2)/(2(M − 1))` follows an F(2, M − 2) distribution
//! exactly (Gaussian noise), with survival `p_k = (1 + 2F/(M − 2))^{−(M−2)/2}`; the harmonics'
//! p-values are combined by Fisher's method, `X = −2 Σ ln p_k ~ χ²(2K)`. A static
//! non-linearity cannot be seen this way (nor by the paper's check): a two-level signal stays
//! two-level.

use super::bode::{BodeData, BodePoint, ComplexMean, Linearity, RELATIVE_NOISE_FLOOR};
use super::chi2::chi2_survival;
use super::edges::{Edges, find_edges_in_range};
use super::error::ResponseError;
use super::fit::starting_values;
use super::segments::{segment_spectra, worker_threads};
use super::trace::Trace;
use echolock_physics::Complex64;

/// Default smallest signal-to-noise ratio of a harmonic used in the fit.
pub const DEFAULT_MIN_SNR: f64 = 5.0;

/// Default highest frequency analysed, as a fraction of the sampling rate.
pub const DEFAULT_MAX_FREQUENCY_PER_SAMPLE_RATE: f64 = 1.0 / 40.0;

/// Largest relative difference between the stated frequency and the coil current's.
pub const FREQUENCY_TOLERANCE: f64 = 2e-3;

/// Most cycles per segment tried when a cycle is not a whole number of samples.
pub const MAX_CYCLES_PER_SEGMENT: usize = 16;

/// Fewest harmonics the fits need (four parameters).
pub const MIN_HARMONICS: usize = 4;

/// Options of [`analyse`].
#[derive(Clone, Debug, PartialEq)]
pub struct AnalysisOptions {
    /// Square-wave frequency (Hz).
    pub frequency_hz: f64,
    /// Highest harmonic frequency considered (Hz); default `fs/40`.
    pub max_frequency_hz: Option<f64>,
    /// Smallest signal-to-noise ratio of a harmonic used in the fit.
    pub min_snr: f64,
    /// Worker threads for the per-segment spectra (`None`: every core, but one thread per
    /// [`MIN_SAMPLES_PER_THREAD`](super::segments::MIN_SAMPLES_PER_THREAD) samples at
    /// most; `Some(n)`: `n`). The result does not depend on it, bit for bit.
    pub threads: Option<usize>,
}

impl AnalysisOptions {
    /// Defaults for a square wave of `frequency_hz`.
    pub fn new(frequency_hz: f64) -> Self {
        AnalysisOptions {
            frequency_hz,
            max_frequency_hz: None,
            min_snr: DEFAULT_MIN_SNR,
            threads: None,
        }
    }
}

fn segment_length(n_cycle: f64) -> Option<(usize, usize)> {
    (1..=MAX_CYCLES_PER_SEGMENT).find_map(|q| {
        let l = q as f64 * n_cycle;
        ((l - l.round()).abs() <= 0.01).then_some((q, l.round() as usize))
    })
}

fn check_frequency(
    edges: &Edges,
    n_cycle: f64,
    fs: f64,
    f: f64,
    cycles: f64,
) -> Result<f64, ResponseError> {
    let mismatch = |estimated_hz| ResponseError::FrequencyMismatch {
        frequency_hz: f,
        estimated_hz,
        rising_edges: edges.rising.len(),
        expected_cycles: cycles,
    };
    let p = edges.period_samples().ok_or_else(|| mismatch(None))?;
    if !(p > 0.0) || (p / n_cycle - 1.0).abs() > FREQUENCY_TOLERANCE {
        return Err(mismatch(Some(fs / p)));
    }
    // The right period but too few edges (a burst, then nothing) is also a mismatch.
    if (edges.rising.len() as f64) < cycles - 1.5 {
        return Err(mismatch(None));
    }
    Ok(fs / p)
}

/// Measure the frequency response of `trace` at the odd harmonics of its square wave.
pub fn analyse(trace: &Trace, options: &AnalysisOptions) -> Result<BodeData, ResponseError> {
    let dt = trace.sample_interval_s();
    let fs = 1.0 / dt;
    let f = options.frequency_hz;
    if !(f.is_finite() && f > 0.0) {
        return Err(ResponseError::InvalidOption {
            name: "frequency_hz",
            value: f,
            allowed: "must be > 0 (Hz)".into(),
        });
    }
    // A constant detector (to rounding) has no response: refuse it rather than fit noise of
    // zero (issue 18: f1 = 2.45e-244 Hz with null uncertainties).
    let det = trace.detector();
    let (lo, hi) = det
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), &x| {
            (a.min(x), b.max(x))
        });
    if !(hi - lo > 1e-12 * lo.abs().max(hi.abs())) {
        return Err(ResponseError::ConstantDetector {
            value: det.first().copied().unwrap_or(0.0),
        });
    }
    let n_cycle = fs / f;
    if n_cycle < 8.0 {
        return Err(ResponseError::InvalidOption {
            name: "frequency_hz",
            value: f,
            allowed: format!(
                "must be at most an eighth of the trace's sample rate, {} Hz (a square wave needs at least 8 samples per cycle)",
                fs / 8.0
            ),
        });
    }
    if !(options.min_snr.is_finite() && options.min_snr > 0.0) {
        return Err(ResponseError::InvalidOption {
            name: "min_snr",
            value: options.min_snr,
            allowed: "must be > 0".into(),
        });
    }
    let max_f = options
        .max_frequency_hz
        .unwrap_or(fs * DEFAULT_MAX_FREQUENCY_PER_SAMPLE_RATE);
    if options.max_frequency_hz.is_some() && !(max_f >= f && max_f < 0.5 * fs) {
        return Err(ResponseError::InvalidOption {
            name: "max_frequency_hz",
            value: max_f,
            allowed: format!("must lie in [f, fs/2) = [{f}, {}) Hz", 0.5 * fs),
        });
    }
    let n = trace.len();
    let cycles = n as f64 / n_cycle;
    if cycles < 2.0 {
        return Err(ResponseError::TooFewCycles {
            cycles,
            frequency_hz: f,
            duration_s: trace.duration_s(),
            detail: String::new(),
        });
    }
    let coil = trace.coil_a();
    let det = trace.detector();
    let (coil_min, coil_max) = trace.coil_range_a();
    let edges = find_edges_in_range(coil, coil_min, coil_max)?;
    let edge_frequency_hz = check_frequency(&edges, n_cycle, fs, f, cycles)?;
    let (q, seg_len) = segment_length(n_cycle).ok_or(ResponseError::NotWholeSamples {
        samples_per_cycle: n_cycle,
        tried_cycles: MAX_CYCLES_PER_SEGMENT,
    })?;
    let m = n / seg_len;
    if m < 2 {
        return Err(ResponseError::TooFewCycles {
            cycles,
            frequency_hz: f,
            duration_s: trace.duration_s(),
            detail: format!(
                "a cycle holds {n_cycle:.4} samples, so the analysis uses segments of {q} cycles ({seg_len} samples), and only {m} fits"
            ),
        });
    }

    // Harmonics: odd k, k f ≤ max_f, below the segment's Nyquist bin.
    let harmonics: Vec<u32> = (1..)
        .step_by(2)
        .take_while(|&k| (k as f64) * f <= max_f * (1.0 + 1e-9) && (k * q) < seg_len / 2)
        .map(|k| k as u32)
        .collect();

    // Rising-edge half of each cycle (starts 1/16 cycle before the rising edge).
    let rise = edges.rising_phase_samples(n_cycle).unwrap_or(0.0);
    let start = rise - n_cycle / 16.0;
    let kh = harmonics.len();
    if options.threads == Some(0) {
        return Err(ResponseError::InvalidOption {
            name: "threads",
            value: 0.0,
            allowed: "must be ≥ 1".into(),
        });
    }
    let threads = worker_threads(options.threads, n);
    let spectra = segment_spectra(
        coil, det, m, seg_len, q, &harmonics, start, n_cycle, threads,
    )?;
    let mut full = vec![Complex64::new(0.0, 0.0); m * kh];
    let mut up = full.clone();
    let mut down = full.clone();
    let mut coil_amp = vec![0.0; kh];
    let mut det_amp = vec![0.0; kh];
    let norm = 2.0 / seg_len as f64 / m as f64;
    for j in 0..m {
        for i in 0..kh {
            let at = j * kh + i;
            let (x, xa) = (spectra.x[at], spectra.x_up[at]);
            let (y, ya) = (spectra.y[at], spectra.y_up[at]);
            full[at] = y / x;
            up[at] = ya / xa;
            down[at] = (y - ya) / (x - xa);
            // |z| as √(re² + im²): no over- or underflow at these magnitudes, and several
            // times cheaper than `hypot`.
            coil_amp[i] += norm * x.norm_sqr().sqrt();
            det_amp[i] += norm * y.norm_sqr().sqrt();
        }
    }
    let coil_sum = spectra.coil_mean_sum;

    let column = |v: &[Complex64], i: usize| (0..m).map(|j| v[j * kh + i]).collect::<Vec<_>>();
    // Adjacent segments' ratios are correlated (a noise impulse near a boundary spreads its
    // detector response over both); the lag-one autocorrelation ρ_k corrects the variance of
    // the mean, Var = (γ0/M)(1 + 2ρ_k(1 − 1/M)). ρ_k varies slowly with the harmonic, so it
    // is averaged with the neighbouring harmonics (±1) to tame its noise (≈ 1/√M each); its
    // estimator's bias, −1/M for uncorrelated segments, is removed.
    let raw_rho: Vec<Option<f64>> = (0..kh)
        .map(|i| {
            let r = column(&full, i);
            (m >= 3 && r.iter().all(|z| z.re.is_finite() && z.im.is_finite())).then(|| {
                let mean = r.iter().sum::<Complex64>() / m as f64;
                ComplexMean::lag_one_correlation(&r, mean) + 1.0 / m as f64
            })
        })
        .collect();
    let rho: Vec<f64> = (0..kh)
        .map(|i| {
            let near: Vec<f64> = raw_rho[i.saturating_sub(1)..(i + 2).min(kh)]
                .iter()
                .flatten()
                .copied()
                .collect();
            if near.is_empty() {
                0.0
            } else {
                near.iter().sum::<f64>() / near.len() as f64
            }
        })
        .collect();
    let correlation_factor =
        |i: usize| (1.0 + 2.0 * rho[i] * (1.0 - 1.0 / m as f64)).clamp(0.25, 4.0);
    let segment_correlation = if kh > 0 {
        rho.iter().sum::<f64>() / kh as f64
    } else {
        0.0
    };
    let mut points = Vec::with_capacity(kh);
    let mut contiguous = true;
    for (i, &k) in harmonics.iter().enumerate() {
        let column = |v: &[Complex64]| column(v, i);
        let r = column(&full);
        let finite = r.iter().all(|z| z.re.is_finite() && z.im.is_finite());
        let ratio = ComplexMean::of(r.iter().copied()).scaled(correlation_factor(i));
        let u = column(&up);
        let d = column(&down);
        let diff = ComplexMean::of(u.iter().zip(&d).map(|(a, b)| a - b));
        let mean_u = u.iter().sum::<Complex64>() / m as f64;
        let mean_d = d.iter().sum::<Complex64>() / m as f64;
        let sigma = ratio.variance().sqrt();
        let norm = ratio.mean.norm();
        let snr = if finite { norm / sigma } else { 0.0 };
        let phase = ratio.mean.arg();
        let gain = (norm * norm - ratio.variance()).max(0.0).sqrt();
        let used = contiguous && finite && snr >= options.min_snr;
        contiguous = used;
        points.push(BodePoint {
            harmonic: k,
            frequency_hz: k as f64 * f,
            ratio,
            gain: if gain > 0.0 { gain } else { norm },
            gain_err: ratio
                .std_along(phase)
                .max(RELATIVE_NOISE_FLOOR * norm * core::f64::consts::FRAC_1_SQRT_2),
            phase_rad: phase,
            phase_err_rad: (ratio.std_along(phase + core::f64::consts::FRAC_PI_2) / norm)
                .max(RELATIVE_NOISE_FLOOR * core::f64::consts::FRAC_1_SQRT_2),
            snr,
            coil_amplitude_a: coil_amp[i],
            detector_amplitude: det_amp[i],
            rising: mean_u,
            falling: mean_d,
            rising_minus_falling: diff,
            used,
        });
    }
    let usable = points.iter().filter(|p| p.used).count();
    if usable < MIN_HARMONICS {
        return Err(ResponseError::TooFewHarmonics {
            usable,
            needed: MIN_HARMONICS,
            min_snr: options.min_snr,
            max_frequency_hz: max_f,
            fundamental_snr: points.first().map(|p| p.snr).unwrap_or(0.0),
        });
    }

    let mut bode = BodeData {
        points,
        frequency_hz: f,
        edge_frequency_hz,
        sample_interval_s: dt,
        samples_per_cycle: n_cycle,
        cycles_per_segment: q,
        segments: m,
        max_frequency_hz: max_f,
        min_snr: options.min_snr,
        operating_point_a: coil_sum / m as f64,
        coil_step_a: edges.high_a - edges.low_a,
        duty_cycle: edges.duty_cycle(n_cycle).unwrap_or(f64::NAN),
        segment_correlation,
        linearity: Linearity {
            t2: 0.0,
            chi2: 0.0,
            dof: 0,
            p_value: f64::NAN,
            max_gain_difference_rel: 0.0,
            max_phase_difference_rad: 0.0,
            consistent: true,
        },
    };
    // Second pass: select by the signal-to-noise ratio a smooth model predicts,
    // |H_start(f_k)|/σ_k, not by each harmonic's own noisy |R̄_k| (which would keep the
    // harmonics whose gain happens to fluctuate up, and bias the poles upward). For Gaussian
    // noise σ_k is independent of R̄_k.
    let model = starting_values(&bode);
    let mut contiguous = true;
    let mut usable = 0;
    for p in bode.points.iter_mut() {
        let predicted = model.gain(p.frequency_hz) / p.ratio.variance().sqrt();
        p.used = contiguous && p.snr.is_finite() && p.snr > 0.0 && predicted >= options.min_snr;
        contiguous = p.used;
        usable += p.used as usize;
    }
    if usable < MIN_HARMONICS {
        return Err(ResponseError::TooFewHarmonics {
            usable,
            needed: MIN_HARMONICS,
            min_snr: options.min_snr,
            max_frequency_hz: max_f,
            fundamental_snr: bode.points.first().map(|p| p.snr).unwrap_or(0.0),
        });
    }
    bode.linearity = linearity(&bode.points, m);
    Ok(bode)
}

fn linearity(points: &[BodePoint], segments: usize) -> Linearity {
    let (mut t2, mut chi2, mut dof) = (0.0, 0.0, 0usize);
    let (mut max_gain, mut max_phase) = (0.0f64, 0.0f64);
    let mut max_rel = 0.0f64;
    let m = segments as f64;
    let nu = m - 2.0;
    for p in points.iter().filter(|p| p.used) {
        let t = p
            .rising_minus_falling
            .mahalanobis2(p.rising_minus_falling.mean);
        t2 += t;
        // F(2, ν) survival in closed form; ln p_k directly (it may underflow as p).
        let f = t * nu / (2.0 * (m - 1.0));
        chi2 += nu * (2.0 * f / nu).ln_1p();
        dof += 2;
        let g = p.rising.norm() / p.falling.norm() - 1.0;
        let ph = (p.rising / p.falling).arg();
        max_gain = max_gain.max(g.abs());
        max_phase = max_phase.max(ph.abs());
        max_rel = max_rel.max((p.rising - p.falling).norm() / p.falling.norm());
    }
    let p_value = if segments >= 4 {
        chi2_survival(chi2, dof)
    } else {
        f64::NAN
    };
    Linearity {
        t2,
        chi2,
        dof,
        p_value,
        max_gain_difference_rel: max_gain,
        max_phase_difference_rad: max_phase,
        consistent: p_value.is_nan() || p_value >= 1e-3 || max_rel < 1e-4,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use echolock_physics::ApparatusResponse;
    use realfft::RealFftPlanner;

    /// A slow, obvious reference: the DFT sum at one frequency.
    fn dft(x: &[f64], k: usize) -> Complex64 {
        let n = x.len() as f64;
        x.iter()
            .enumerate()
            .map(|(i, v)| Complex64::from_polar(*v, -core::f64::consts::TAU * (k * i) as f64 / n))
            .sum()
    }

    /// A periodic trace synthesised harmonic by harmonic from a known H: coil = the Fourier
    /// series of a square wave truncated at fs/2, detector = H applied to each harmonic.
    fn synthetic(h: &ApparatusResponse, fs: f64, f: f64, cycles: usize) -> Trace {
        let n_cycle = (fs / f).round() as usize;
        let n = n_cycle * cycles;
        let t: Vec<f64> = (0..n).map(|i| i as f64 / fs).collect();
        let mut coil = vec![0.3; n];
        let mut det = vec![2.0; n];
        for k in (1..n_cycle / 2).step_by(2) {
            let fk = k as f64 * f;
            let c = Complex64::new(0.0, -2.0 * 0.05 / (core::f64::consts::PI * k as f64));
            let hk = h.eval(fk);
            for i in 0..n {
                let e = Complex64::from_polar(1.0, core::f64::consts::TAU * fk * t[i]);
                coil[i] += (c * e).re;
                det[i] += (hk * c * e).re;
            }
        }
        Trace::new(t, coil, det).unwrap()
    }

    #[test]
    fn realfft_agrees_with_the_naive_dft() {
        let x: Vec<f64> = (0..120).map(|i| ((i * 37) % 11) as f64 - 5.0).collect();
        let mut planner = RealFftPlanner::<f64>::new();
        let fft = planner.plan_fft_forward(x.len());
        let mut input = x.clone();
        let mut out = fft.make_output_vec();
        fft.process(&mut input, &mut out).unwrap();
        for k in [1, 3, 7, 59] {
            assert!((out[k] - dft(&x, k)).norm() < 1e-10);
        }
    }

    #[test]
    fn recovers_a_known_response_exactly() {
        let h = ApparatusResponse {
            dc_gain: -4.0,
            f1_hz: 20.0,
            f2_hz: 90.0,
            tau_s: 3.1e-3,
        };
        let tr = synthetic(&h, 2000.0, 10.0, 6);
        // The default fs/40 = 50 Hz leaves three harmonics, too few to fit.
        let e = analyse(&tr, &AnalysisOptions::new(10.0)).unwrap_err();
        assert!(
            matches!(e, ResponseError::TooFewHarmonics { usable: 3, .. }),
            "{e}"
        );
        let mut o = AnalysisOptions::new(10.0);
        o.max_frequency_hz = Some(90.0);
        let b = analyse(&tr, &o).unwrap();
        assert_eq!(b.segments, 6);
        assert_eq!(b.cycles_per_segment, 1);
        assert_eq!(b.points.len(), 5);
        for p in &b.points {
            let r = h.eval(p.frequency_hz);
            assert!(
                (p.ratio.mean / r - 1.0).norm() < 1e-9,
                "{} Hz",
                p.frequency_hz
            );
            assert!(p.used);
            assert!((p.rising / r - 1.0).norm() < 1e-9);
            assert!((p.falling / r - 1.0).norm() < 1e-9);
        }
        assert!(b.linearity.consistent);
        assert!((b.operating_point_a - 0.3).abs() < 1e-9);
        assert!((b.duty_cycle - 0.5).abs() < 1e-3);
        assert!((b.edge_frequency_hz - 10.0).abs() < 1e-6);
    }

    /// Segments with independent (white) detector noise: the lag-one correlation of their
    /// ratios, its −1/M bias removed, averages to 0 within its Monte Carlo error (≈ 1/√M =
    /// 0.16 per harmonic for M = 40, less averaged over harmonics; the bound is 3 of the
    /// per-harmonic one).
    #[test]
    fn independent_segments_show_no_correlation() {
        let h = ApparatusResponse {
            dc_gain: -4.0,
            f1_hz: 20.0,
            f2_hz: 90.0,
            tau_s: 3.1e-3,
        };
        let clean = synthetic(&h, 2000.0, 10.0, 40);
        let mut state = 0x2545_f491_4f6c_dd1du64;
        let det: Vec<f64> = clean
            .detector()
            .iter()
            .map(|d| {
                // xorshift64*: uniform on [−0.5, 0.5), independent from sample to sample
                state ^= state >> 12;
                state ^= state << 25;
                state ^= state >> 27;
                let u =
                    (state.wrapping_mul(0x2545_f491_4f6c_dd1d) >> 11) as f64 / (1u64 << 53) as f64;
                d + 0.002 * (u - 0.5)
            })
            .collect();
        let tr = Trace::new(clean.t_s().to_vec(), clean.coil_a().to_vec(), det).unwrap();
        let mut o = AnalysisOptions::new(10.0);
        o.max_frequency_hz = Some(90.0);
        let b = analyse(&tr, &o).unwrap();
        assert_eq!(b.segments, 40);
        let bound = 3.0 / (b.segments as f64).sqrt();
        assert!(
            b.segment_correlation.abs() < bound,
            "{} (bound {bound})",
            b.segment_correlation
        );
    }

    #[test]
    fn fractional_cycles_use_longer_segments() {
        let h = ApparatusResponse {
            dc_gain: 1.0,
            f1_hz: 30.0,
            f2_hz: 200.0,
            tau_s: 1e-3,
        };
        // 2000/3 samples per cycle: segments of 3 cycles (2000 samples).
        let fs = 2000.0;
        let f = 3.0;
        let n = 12_000;
        let t: Vec<f64> = (0..n).map(|i| i as f64 / fs).collect();
        let mut coil = vec![0.0; n];
        let mut det = vec![0.0; n];
        for k in (1..300).step_by(2) {
            let fk = k as f64 * f;
            let c = Complex64::new(0.0, -0.1 / (core::f64::consts::PI * k as f64));
            for i in 0..n {
                let e = Complex64::from_polar(1.0, core::f64::consts::TAU * fk * t[i]);
                coil[i] += (c * e).re;
                det[i] += (h.eval(fk) * c * e).re;
            }
        }
        let tr = Trace::new(t, coil, det).unwrap();
        let mut o = AnalysisOptions::new(f);
        o.max_frequency_hz = Some(60.0);
        let b = analyse(&tr, &o).unwrap();
        assert_eq!(b.cycles_per_segment, 3);
        assert_eq!(b.segments, 6);
        for p in &b.points {
            assert!((p.ratio.mean / h.eval(p.frequency_hz) - 1.0).norm() < 1e-9);
        }
    }

    #[test]
    fn bad_traces_say_what_is_wrong() {
        let h = ApparatusResponse {
            dc_gain: 2.0,
            f1_hz: 20.0,
            f2_hz: 90.0,
            tau_s: 3.1e-3,
        };
        let tr = synthetic(&h, 2000.0, 10.0, 6);
        // A frequency that does not match.
        for wrong in [5.0, 20.0, 10.5] {
            let e = analyse(&tr, &AnalysisOptions::new(wrong)).unwrap_err();
            assert!(
                matches!(e, ResponseError::FrequencyMismatch { .. }),
                "{wrong}: {e}"
            );
            assert!(e.to_string().contains("does not match"), "{e}");
        }
        // Fewer than two whole cycles.
        let short = Trace::new(
            tr.t_s()[..300].to_vec(),
            tr.coil_a()[..300].to_vec(),
            tr.detector()[..300].to_vec(),
        )
        .unwrap();
        let e = analyse(&short, &AnalysisOptions::new(10.0)).unwrap_err();
        assert!(matches!(e, ResponseError::TooFewCycles { .. }), "{e}");
        assert!(e.to_string().contains("1.500 cycles"), "{e}");
        // A coil current that never changes.
        let flat = Trace::new(
            tr.t_s().to_vec(),
            vec![0.1; tr.len()],
            tr.detector().to_vec(),
        )
        .unwrap();
        let e = analyse(&flat, &AnalysisOptions::new(10.0)).unwrap_err();
        assert!(matches!(e, ResponseError::ConstantCoil { .. }), "{e}");
        // A constant detector (issue 18).
        let flat = Trace::new(
            tr.t_s().to_vec(),
            tr.coil_a().to_vec(),
            vec![-1.25; tr.len()],
        )
        .unwrap();
        let e = analyse(&flat, &AnalysisOptions::new(10.0)).unwrap_err();
        assert!(matches!(e, ResponseError::ConstantDetector { .. }), "{e}");
        assert!(e.to_string().contains("never changes"), "{e}");
        assert!(e.to_string().contains("never changes"), "{e}");
        // Options.
        for (o, name) in [
            (AnalysisOptions::new(f64::NAN), "frequency_hz"),
            (AnalysisOptions::new(400.0), "frequency_hz"),
            (
                AnalysisOptions {
                    max_frequency_hz: Some(5.0),
                    ..AnalysisOptions::new(10.0)
                },
                "max_frequency_hz",
            ),
            (
                AnalysisOptions {
                    min_snr: -1.0,
                    ..AnalysisOptions::new(10.0)
                },
                "min_snr",
            ),
        ] {
            let e = analyse(&tr, &o).unwrap_err();
            assert!(e.to_string().starts_with(&format!("`{name}`")), "{e}");
        }
    }

    /// One thread or several: the same Bode data, bit for bit (a trace long enough to be
    /// split, with noise so that every segment differs; also with a non-integer number of
    /// samples per cycle, which takes the general path).
    #[test]
    fn threads_give_the_same_bode_data() {
        for fs in [1000.0, 1005.0] {
            let f = 10.0;
            let n = 60_000;
            let mut state = 12_345u64;
            let mut noise = || {
                state = state
                    .wrapping_mul(6_364_136_223_846_793_005)
                    .wrapping_add(1);
                (state >> 11) as f64 / (1u64 << 53) as f64 - 0.5
            };
            let t: Vec<f64> = (0..n).map(|i| i as f64 / fs).collect();
            let coil: Vec<f64> = t
                .iter()
                .map(|&t| if (t * f).fract() < 0.5 { 0.35 } else { 0.25 })
                .collect();
            let mut det = vec![0.0; n];
            let mut lag = 2.0;
            for i in 0..n {
                lag += 0.2 * (-10.0 * coil[i] + 5.0 - lag);
                det[i] = lag + 0.01 * noise();
            }
            let tr = Trace::new(t, coil, det).unwrap();
            let one = analyse(
                &tr,
                &AnalysisOptions {
                    threads: Some(1),
                    max_frequency_hz: Some(150.0),
                    ..AnalysisOptions::new(f)
                },
            )
            .unwrap();
            for threads in [Some(2), Some(3), None] {
                let many = analyse(
                    &tr,
                    &AnalysisOptions {
                        threads,
                        max_frequency_hz: Some(150.0),
                        ..AnalysisOptions::new(f)
                    },
                )
                .unwrap();
                assert_eq!(one, many, "{fs} {threads:?}");
            }
            let e = analyse(
                &tr,
                &AnalysisOptions {
                    threads: Some(0),
                    ..AnalysisOptions::new(f)
                },
            )
            .unwrap_err();
            assert!(e.to_string().starts_with("`threads`"), "{e}");
        }
    }
}
