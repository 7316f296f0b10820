//! The measured frequency response of a square-wave trace: the response at each odd
//! harmonic with its uncertainty ([`BodePoint`]), the whole set ([`BodeData`]) and the
//! linearity check of the measurement ([`Linearity`]). [`super::spectrum`] makes them;
//! [`super::fit`] fits H(s) to them.

use echolock_physics::Complex64;

/// Relative floor on the standard deviation of a ratio (noise-free traces).
pub(super) const RELATIVE_NOISE_FLOOR: f64 = 1e-9;

/// A complex mean with the covariance of the mean.
#[derive(Clone, Copy, Debug, PartialEq, Default)]
pub struct ComplexMean {
    /// The mean.
    pub mean: Complex64,
    /// Variance of the real part of the mean.
    pub var_re: f64,
    /// Covariance of the real and imaginary parts of the mean.
    pub cov_re_im: f64,
    /// Variance of the imaginary part of the mean.
    pub var_im: f64,
}

impl ComplexMean {
    /// Mean of `values` (at least two) and the covariance of the mean from their scatter;
    /// the total variance is floored at `(1e-9 |mean|)²` so that noise-free data keep finite
    /// weights.
    pub fn of(values: impl Iterator<Item = Complex64> + Clone) -> Self {
        let (mut n, mut sum) = (0usize, Complex64::new(0.0, 0.0));
        for v in values.clone() {
            n += 1;
            sum += v;
        }
        let mean = sum / n as f64;
        let (mut a, mut b, mut c) = (0.0, 0.0, 0.0);
        for v in values {
            let d = v - mean;
            a += d.re * d.re;
            b += d.re * d.im;
            c += d.im * d.im;
        }
        let k = 1.0 / ((n.max(2) - 1) as f64 * n as f64);
        let (mut var_re, cov_re_im, mut var_im) = (a * k, b * k, c * k);
        let floor = (RELATIVE_NOISE_FLOOR * mean.norm()).powi(2);
        if var_re + var_im < floor {
            var_re += 0.5 * floor;
            var_im += 0.5 * floor;
        }
        ComplexMean {
            mean,
            var_re,
            cov_re_im,
            var_im,
        }
    }

    /// The lag-one autocorrelation of a complex series about `mean`,
    /// `Re Σ d_j d̄_{j+1} / Σ |d_j|²` (0 with fewer than three values).
    pub fn lag_one_correlation(values: &[Complex64], mean: Complex64) -> f64 {
        if values.len() < 3 {
            return 0.0;
        }
        let (mut num, mut den) = (0.0, 0.0);
        for w in values.windows(2) {
            num += ((w[0] - mean) * (w[1] - mean).conj()).re;
        }
        for v in values {
            den += (v - mean).norm_sqr();
        }
        if den > 0.0 { num / den } else { 0.0 }
    }

    /// The covariance scaled by `factor`.
    pub fn scaled(&self, factor: f64) -> Self {
        ComplexMean {
            mean: self.mean,
            var_re: self.var_re * factor,
            cov_re_im: self.cov_re_im * factor,
            var_im: self.var_im * factor,
        }
    }

    /// Total variance `var_re + var_im`.
    pub fn variance(&self) -> f64 {
        self.var_re + self.var_im
    }

    /// Standard deviation of the mean along the direction of angle `angle_rad` in the complex
    /// plane.
    pub fn std_along(&self, angle_rad: f64) -> f64 {
        let (s, c) = angle_rad.sin_cos();
        (c * c * self.var_re + 2.0 * s * c * self.cov_re_im + s * s * self.var_im)
            .max(0.0)
            .sqrt()
    }

    /// `dᵀ C⁻¹ d` for a complex offset `d` (C the 2×2 covariance; circular if singular).
    pub fn mahalanobis2(&self, d: Complex64) -> f64 {
        let det = self.var_re * self.var_im - self.cov_re_im * self.cov_re_im;
        if det > 1e-12 * (self.var_re * self.var_im) && det > 0.0 {
            (self.var_im * d.re * d.re - 2.0 * self.cov_re_im * d.re * d.im
                + self.var_re * d.im * d.im)
                / det
        } else {
            d.norm_sqr() / (0.5 * self.variance())
        }
    }
}

/// The measured response at one odd harmonic.
#[derive(Clone, Debug, PartialEq)]
pub struct BodePoint {
    /// Harmonic number k (odd).
    pub harmonic: u32,
    /// `k f` (Hz).
    pub frequency_hz: f64,
    /// Mean ratio `Y/X` over segments, with the covariance of the mean.
    pub ratio: ComplexMean,
    /// Gain `|H|`, noise bias removed (detector unit per A).
    pub gain: f64,
    /// Its standard deviation.
    pub gain_err: f64,
    /// Phase `arg H` in (−π, π] (rad).
    pub phase_rad: f64,
    /// Its standard deviation (rad).
    pub phase_err_rad: f64,
    /// `|R̄|/σ`.
    pub snr: f64,
    /// Amplitude of the coil current's harmonic (A), `2|X|/L`.
    pub coil_amplitude_a: f64,
    /// Amplitude of the detector signal's harmonic (detector unit).
    pub detector_amplitude: f64,
    /// Response from the rising edges (mean over segments).
    pub rising: Complex64,
    /// Response from the falling edges.
    pub falling: Complex64,
    /// Rising minus falling, with the covariance of its mean.
    pub rising_minus_falling: ComplexMean,
    /// Selected for the fits.
    pub used: bool,
}

/// The linearity check over the harmonics used.
#[derive(Clone, Debug, PartialEq)]
pub struct Linearity {
    /// `Σ_k d̄_kᵀ C_k⁻¹ d̄_k` (Hotelling's T² summed over the harmonics).
    pub t2: f64,
    /// Fisher's combination `X = −2 Σ ln p_k` of the per-harmonic p-values.
    pub chi2: f64,
    /// Degrees of freedom of `chi2` (2 per harmonic).
    pub dof: usize,
    /// `P(χ²_dof ≥ chi2)` if the apparatus is linear (NaN with fewer than four segments).
    pub p_value: f64,
    /// Largest `| |R↑|/|R↓| − 1 |`.
    pub max_gain_difference_rel: f64,
    /// Largest `|arg R↑ − arg R↓|` (rad).
    pub max_phase_difference_rad: f64,
    /// `p_value ≥ 0.001`, or the two agree to 1e-4 (indistinguishable in practice; a
    /// noise-free trace gives a huge χ² for any difference at all), or too few segments to
    /// tell.
    pub consistent: bool,
}

/// The measured frequency response of a trace.
#[derive(Clone, Debug, PartialEq)]
pub struct BodeData {
    /// Every odd harmonic up to `max_frequency_hz`; `used` marks those fitted.
    pub points: Vec<BodePoint>,
    /// Stated square-wave frequency (Hz).
    pub frequency_hz: f64,
    /// Frequency of the coil current's rising edges (Hz).
    pub edge_frequency_hz: f64,
    /// Sample interval (s).
    pub sample_interval_s: f64,
    /// Samples per cycle, `1/(f Δt)`.
    pub samples_per_cycle: f64,
    /// Cycles per segment.
    pub cycles_per_segment: usize,
    /// Segments averaged.
    pub segments: usize,
    /// Highest frequency considered (Hz).
    pub max_frequency_hz: f64,
    /// Smallest SNR used.
    pub min_snr: f64,
    /// Mean coil current over the analysed samples (A).
    pub operating_point_a: f64,
    /// High minus low level of the coil current (A).
    pub coil_step_a: f64,
    /// Fraction of a cycle at the high level.
    pub duty_cycle: f64,
    /// Lag-one autocorrelation of the segments' ratios, averaged over the harmonics.
    pub segment_correlation: f64,
    /// Rising against falling edges.
    pub linearity: Linearity,
}

impl BodeData {
    /// The points used by the fits.
    pub fn used(&self) -> impl Iterator<Item = &BodePoint> {
        self.points.iter().filter(|p| p.used)
    }

    /// Number of points used.
    pub fn used_count(&self) -> usize {
        self.used().count()
    }
}
