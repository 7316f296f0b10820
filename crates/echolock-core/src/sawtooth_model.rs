//! The model of one period's lock-in statistics, to first order in the amplitude error: what
//! the spin-rotator's estimator ([`crate::amplitude_estimate`]) and its window read-out
//! ([`crate::window`]) fit.
//!
//! # The signal
//!
//! Over one period of a sawtooth of amplitude `a = a0 (1 + x)` whose centre is offset by the
//! current `c` (spin phase `φ = π c / a` in the controller's terms, `π c / a0 = φ (1 + x)`
//! in truth), the detector sample `i` (lock-in phase `ψ_i = π (2i/N − 1)`, crate
//! conventions) is, after the response correction,
//!
//! ```text
//! y_i = b + C′ [1 + e(ψ_i) Re(w̄ e^{i(1 + x)(ψ_i + φ)} e^{−iφ})·…],   w = p e^{−iφ}
//! ```
//!
//! precisely `y = b + C′ + C′ e(ψ) |P| cos((1 + x)(ψ + φ) − δ)` with `p = |P| e^{iδ}` the
//! sample's polarisation (sample-referred), `b` the background, `e(ψ) = exp(−s²(ψ + φ)²/2)`
//! the Gaussian envelope of a relative wavelength spread `s` (centred where the coil current
//! is zero), and `w = p e^{−iφ}` the polarisation as the lock-in frame sees it.
//!
//! # The statistics
//!
//! `Z_0 = ⟨y⟩ − b` and `Z_n = 2⟨y e^{inψ}⟩` (n = 1 … 4), the period's DC level above
//! background and its 1f–4f harmonics (`X_n + iY_n`), as nine reals
//! `[Z_0, Re Z_1, Im Z_1, …, Re Z_4, Im Z_4]`. With the discrete moments
//! `E_k = (1/N) Σ e(ψ_i) e^{ikψ_i}` and `m_k = (1/N) Σ ψ_i e^{ikψ_i}`, per unit `C′`:
//!
//! ```text
//! at x = 0:      Z_0 = 1 + Re(w̄ E_1),   Z_n = w̄ E_{n+1} + w E_{n−1}
//! ∂/∂x:          Z_0: Re(i w̄ m_1),      Z_n: i w̄ (m_{n+1} + φ δ_{n+1,0}) − i w (m_{n−1} + φ δ_{n−1,0})
//! ```
//!
//! (the derivative from `∂y/∂x = −C′(ψ + φ) Im(w̄ e^{iψ})`; the envelope's own first-order
//! dependence on `x`, of order `x s²`, is left out). The sums over the actual lock-in phases
//! make the model exact for the sampled lock-in: `m_0 = −π/N`, not 0. In the continuous
//! limit `m_k = i(−1)^{k+1}/k`, and the derivative is the familiar
//! `Z_1: w̄/2 − iφw`, `Z_n: (−1)^n [w/(n − 1) − w̄/(n + 1)]`, `Z_0: −Re w`.
//!
//! # The alternating centre offset
//!
//! The spin-rotator changes the offset's sign every few periods (`φ_k = ±φ`), so that the
//! signal is periodic over several periods, not one. The detector's memory (the delay
//! and the poles) carries the end of period `k − 1`, with the other offset, into the start
//! of period `k`: to the model of a one-period-periodic signal at `φ_k` it adds the
//! response to the difference of the levels of the earlier periods, `Δu_i = C′ Re(v̄ e^{iψ})`
//! with `v = w (e^{i(φ_k − φ_{k−1})} − 1)`, which is linear in `w`: the statistics get the
//! transient term `T(v)` ([`SawtoothModel::set_transient`], from the sampled response's
//! difference equation over the three periods before; the envelope and `x` are neglected
//! in it). Without an offset change `v = 0`.
//!
//! The model is linear in `w` (so in `p`), which the estimator and the window use.

use crate::complex::Cf32;
use crate::model_sums::{self, C64, MAX_MOMENT};
use crate::response::SampledFilter;

/// Number of reals in a period's statistics.
pub const STATISTICS: usize = 9;

/// One period's statistics: DC level above background and the 1f–4f harmonics
/// (response-corrected, lock-in frame).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Harmonics {
    /// `Z_0 = ⟨y⟩ − background` (detector units).
    pub dc: f32,
    /// `Z_1 … Z_4`, `X_n + iY_n` (detector units).
    pub z: [Cf32; 4],
}

impl Harmonics {
    /// As nine reals `[Z_0, Re Z_1, Im Z_1, …]`.
    #[inline]
    pub fn to_array(&self) -> [f32; STATISTICS] {
        let z = &self.z;
        [
            self.dc, z[0].re, z[0].im, z[1].re, z[1].im, z[2].re, z[2].im, z[3].re, z[3].im,
        ]
    }

    /// From nine reals.
    #[inline]
    pub fn from_array(v: &[f32; STATISTICS]) -> Self {
        Harmonics {
            dc: v[0],
            z: [
                Cf32::new(v[1], v[2]),
                Cf32::new(v[3], v[4]),
                Cf32::new(v[5], v[6]),
                Cf32::new(v[7], v[8]),
            ],
        }
    }

    /// Whether every number is finite.
    pub fn is_finite(&self) -> bool {
        self.dc.is_finite() && self.z.iter().all(|z| z.is_finite())
    }
}

/// Least-squares weights of the statistics for white noise: the DC level of a period has
/// half the variance of each component of a harmonic (`var Z_0 = v/N`, `var X_n = 2v/N`).
pub const WHITE_WEIGHTS: [f32; STATISTICS] = [2.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0];

/// The centre offsets before a period, as far as the detector's memory carries them into
/// it (see [`SawtoothModel::transient`]).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct OffsetHistory {
    /// The change of the centre phase at the period's start (rad), with the equivalent of
    /// the amplitude's change.
    pub change_rad: f32,
    /// The change of the centre phase at the last change of the offset's sign (rad): the
    /// periods of the other sign before differ from this one's by it (0: no such periods).
    pub flip_rad: f32,
    /// Periods since the sign last changed (0: at this period's start).
    pub periods_since_flip: u32,
}

impl OffsetHistory {
    /// Every period before at this one's centre phase: no transient.
    pub const NONE: OffsetHistory = OffsetHistory {
        change_rad: 0.0,
        flip_rad: 0.0,
        periods_since_flip: 0,
    };

    /// Whether there is nothing to model.
    pub fn is_none(&self) -> bool {
        self.change_rad == 0.0 && self.flip_rad == 0.0
    }
}

/// `Σ q^{l−2}` over the lags `l ≥ 2` of the periods of the other sign, for a sign held `m`
/// periods at a time and `since` periods after it changed: the periods `l ∈ [since + 1,
/// since + m] + 2 m r` (r = 0, 1, …).
fn far_weight(q: f32, m: u32, since: u32) -> f32 {
    if !(q > 0.0) {
        return 0.0;
    }
    let q = q as f64;
    let pow = |k: u32| model_sums::powi(q, k);
    // Σ_{i<n} q^{a+i}
    let geo = |a: u32, n: u32| pow(a) * (1.0 - pow(n)) / (1.0 - q);
    let (j, m) = (since, m.max(1));
    let lo = (j + 1).max(2);
    let hi = j + m;
    let near = if lo <= hi {
        geo(lo - 2, hi - lo + 1)
    } else {
        0.0
    };
    // r ≥ 1: Σ_r q^{j − 1 + 2mr} (1 − q^m)/(1 − q).
    let far = geo(2 * m + j - 1, m) / (1.0 - pow(2 * m));
    (near + far) as f32
}

/// The moments of the lock-in phases and of the envelope, and the transient of an offset
/// change, that the model needs.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SawtoothModel {
    /// `E_0 … E_5` at the centre phases `+φ` and `−φ` the model was made for.
    envelope: [[Cf32; 6]; 2],
    /// `m_0 … m_5`.
    ramp: [Cf32; 6],
    /// The phase moments `M_{j,k}` for `j = 2 …` ([`model_sums::phase_moments`]'s layout), for
    /// the envelope's series; rows beyond `2 series_terms` are zero.
    moments: [[f32; 6]; MAX_MOMENT + 1],
    /// Terms of the envelope's exponential series the moments allow (0 without envelope).
    series_terms: u8,
    /// The statistics of the transient per unit `C′` for `v = 1` and `v = i`: the response
    /// to the levels of the one period before (lag 1).
    transient: [[f32; STATISTICS]; 2],
    /// For each section of the response, the statistics of the response to the levels of
    /// the period two before (lag 2; lag `l` is `q^{l−2}` of it), `v = 1` and `v = i`.
    transient_far: [[[f32; STATISTICS]; 2]; 2],
    /// Each section's decay over a period, `q = p^N` (0 for an unused section).
    period_decay: [f32; 2],
    /// Periods the centre offset keeps its sign (`M`).
    sign_periods: u32,
    /// The centre phase magnitude `φ ≥ 0` the envelope moments are for (rad).
    envelope_phase_rad: f32,
    /// Samples per period and relative wavelength spread.
    samples: u32,
    spread_rel: f32,
}

impl SawtoothModel {
    /// The model for a period of `samples_per_period` samples (rounded; at least 10), a
    /// relative wavelength spread `spread_rel` (0: no envelope) and the centre phase
    /// `centre_phase_rad` (the envelope's centre). The ramp moments in closed form; with an
    /// envelope, the phase moments of its series (f64 over half a period, no sine per
    /// sample), so that a new centre phase costs a few dozen operations.
    pub fn new(samples_per_period: f32, spread_rel: f32, centre_phase_rad: f32) -> Self {
        let n = libm::roundf(samples_per_period).max(10.0) as u32;
        let series_terms = series_terms_for(envelope_a(spread_rel), MAX_CENTRE_PHASE_RAD)
            .unwrap_or(MAX_SERIES_TERMS);
        let moments = model_sums::phase_moments(n, 2 * series_terms as usize);
        let mut m = SawtoothModel {
            envelope: [[Cf32::default(); 6]; 2],
            ramp: model_sums::ramp_moments(n).map(|c| Cf32::new(c.re as f32, c.im as f32)),
            moments: moments.map(|row| row.map(|v| v as f32)),
            series_terms,
            transient: [[0.0; STATISTICS]; 2],
            transient_far: [[[0.0; STATISTICS]; 2]; 2],
            period_decay: [0.0; 2],
            sign_periods: 1,
            envelope_phase_rad: f32::NAN,
            samples: n,
            spread_rel,
        };
        m.set_centre_phase(centre_phase_rad);
        m
    }

    /// Recompute the envelope moments for the centre phases `±φ` (`φ` = the magnitude of
    /// `centre_phase_rad`); nothing to do if they are the ones the moments are for. From the
    /// series `E_k(φ) = Σ_j c_j(φ) M_{j,k}` (the exponential's series in `a (ψ + φ)²`,
    /// `a = s²/2`, truncated where its remainder is below 1e-9), or, for a spread too large
    /// for the stored terms, by the direct sum over the samples (costly on a board).
    pub fn set_centre_phase(&mut self, centre_phase_rad: f32) {
        let phi0 = centre_phase_rad.abs();
        if phi0 == self.envelope_phase_rad {
            return;
        }
        self.envelope_phase_rad = phi0;
        let a = envelope_a(self.spread_rel);
        match series_terms_for(a, phi0 as f64) {
            Some(k) if k <= self.series_terms => self.envelope_from_series(a, phi0 as f64, k),
            _ => self.envelope_direct(phi0),
        }
    }

    /// [`Self::set_centre_phase`] by the series of `k` terms.
    fn envelope_from_series(&mut self, a: f64, phi: f64, k: u8) {
        let k = k as usize;
        // c_j(φ) = Σ_{K ≥ j/2} (−a)^K / K! · C(2K, j) φ^{2K − j}.
        let mut c = [0.0f64; MAX_MOMENT + 1];
        let mut coef = 1.0f64; // (−a)^K / K!
        for big_k in 0..=k {
            if big_k > 0 {
                coef *= -a / big_k as f64;
            }
            let top = 2 * big_k;
            let mut binom = 1.0f64; // C(top, j), from j = 0
            for (j, cj) in c.iter_mut().enumerate().take(top + 1) {
                if j > 0 {
                    binom = binom * (top + 1 - j) as f64 / j as f64;
                }
                *cj += coef * binom * model_sums::powi(phi, (top - j) as u32);
            }
        }
        let nn = self.samples as f64;
        for (side, sign) in [(0usize, 1.0f64), (1, -1.0)] {
            let e: [Cf32; 6] = core::array::from_fn(|kk| {
                let alt = if kk % 2 == 0 { 1.0 } else { -1.0 };
                let mut sum = C64::new(if kk == 0 { c[0] } else { 0.0 }, 0.0);
                let ramp = self.ramp[kk];
                sum = sum + C64::new(ramp.re as f64, ramp.im as f64).scale(sign * c[1]);
                for (j, &cj) in c.iter().enumerate().take(2 * k + 1).skip(2) {
                    let w = if j % 2 == 0 { cj } else { sign * cj };
                    let stored = self.moments[j][kk] as f64;
                    let m = if j % 2 == 0 {
                        C64::new(stored, 0.0)
                    } else {
                        C64::new(
                            -model_sums::powi(core::f64::consts::PI, j as u32) * alt / nn,
                            stored,
                        )
                    };
                    sum = sum + m.scale(w);
                }
                Cf32::new(sum.re as f32, sum.im as f32)
            });
            self.envelope[side] = e;
        }
    }

    /// [`Self::set_centre_phase`] by the direct sum over the samples, in f64.
    fn envelope_direct(&mut self, phi0: f32) {
        let s2 = self.spread_rel as f64 * self.spread_rel as f64;
        let nn = self.samples as f64;
        for (side, phi) in [(0usize, phi0 as f64), (1, -(phi0 as f64))] {
            let mut e = [(0.0f64, 0.0f64); 6];
            for_each_phase(self.samples, |psi, powers| {
                let u = psi + phi;
                let env = if s2 > 0.0 {
                    libm::exp(-0.5 * s2 * u * u)
                } else {
                    1.0
                };
                for (k, v) in e.iter_mut().enumerate() {
                    v.0 += env * powers[k].0;
                    v.1 += env * powers[k].1;
                }
            });
            self.envelope[side] = e.map(|(re, im)| Cf32::new((re / nn) as f32, (im / nn) as f32));
        }
    }

    /// Whether this is the model [`Self::new`] makes for `samples_per_period` and
    /// `spread_rel` (whatever its centre phase and transient).
    pub fn is_for(&self, samples_per_period: f32, spread_rel: f32) -> bool {
        self.samples == libm::roundf(samples_per_period).max(10.0) as u32
            && self.spread_rel.to_bits() == spread_rel.to_bits()
    }

    /// The centre phase magnitude the envelope moments are for (rad).
    pub fn centre_phase_rad(&self) -> f32 {
        self.envelope_phase_rad
    }

    /// `E_k` (k = 0 … 5) at the centre phase `+φ` (`negative`: at `−φ`).
    pub fn envelope_moment(&self, k: usize, negative: bool) -> Cf32 {
        self.envelope[negative as usize][k]
    }

    /// `m_k` (k = 0 … 5).
    pub fn ramp_moment(&self, k: usize) -> Cf32 {
        self.ramp[k]
    }

    /// Compute the transient of an offset change for the response `filter` (the sampled
    /// response's difference equation) and the response corrections `1/conj(h(n f))` of the
    /// harmonics (`correction[n − 1]`; the DC gain is 1): the response in a period to the
    /// levels of the period before, and, section by section, to those of the period two
    /// before (the detector's memory reaching further). In closed form
    /// ([`model_sums::transient_sums`]: a few hundred f64 operations); for a delay of more
    /// than `N − 3` samples by running the filter, `4 N` steps, lag 1 only (such a response
    /// is refused with a sign held for more than a period, see [`Self::set_sign_periods`]).
    pub fn set_transient(&mut self, filter: &SampledFilter, correction: &[Cf32; 4]) {
        let nn = self.samples as f64;
        // v = 1: Σ y e^{ihψ} = (B_h + C_h)/2; v = i: i (C_h − B_h)/2; the lock-ins take 2/N
        // of it (1/N for the DC level).
        let columns = |b: &[C64; 5], c: &[C64; 5]| {
            let one: [C64; 5] = core::array::from_fn(|h| (b[h] + c[h]).scale(1.0 / nn));
            let i: [C64; 5] = core::array::from_fn(|h| {
                let d = c[h] - b[h];
                C64::new(-d.im, d.re).scale(1.0 / nn)
            });
            [(b[0].re / nn, one), (b[0].im / nn, i)]
        };
        let to_statistics = |cols: [(f64, [C64; 5]); 2]| {
            cols.map(|(dc, z)| {
                let mut t = [0.0f32; STATISTICS];
                t[0] = dc as f32;
                for h in 1..=4 {
                    let zc = Cf32::new(z[h].re as f32, z[h].im as f32) * correction[h - 1];
                    t[2 * h - 1] = zc.re;
                    t[2 * h] = zc.im;
                }
                t
            })
        };
        self.transient_far = [[[0.0; STATISTICS]; 2]; 2];
        self.period_decay = [0.0; 2];
        match model_sums::transient_sums(filter, self.samples) {
            Some(sums) => {
                self.transient = to_statistics(columns(&sums.near.0, &sums.near.1));
                // A memory below f32's resolution of the transient is left out (the paper's
                // detector at 5 Hz keeps 1e-8 of a period's state after a period).
                for (s, far) in sums.far.iter().enumerate().take(sums.sections) {
                    if sums.period_decay[s] >= 1e-7 {
                        self.transient_far[s] = to_statistics(columns(&far.0, &far.1));
                        self.period_decay[s] = sums.period_decay[s] as f32;
                    }
                }
            }
            None => self.transient = to_statistics(self.transient_direct(filter)),
        }
    }

    /// Set the periods `M` the centre offset keeps its sign (at least 1), for
    /// [`Self::transient`]'s history.
    pub fn set_sign_periods(&mut self, periods: u32) {
        self.sign_periods = periods.max(1);
    }

    /// The largest decay of the response over one period, `max p^N` over its sections: how
    /// far the detector's memory reaches beyond the period before.
    pub fn period_memory(&self) -> f32 {
        self.period_decay[0].max(self.period_decay[1])
    }

    /// The lag-1 transient's DC level and harmonics (`[1..=4]`; index 0 unused) for `v = 1`
    /// and `v = i`, uncorrected, by running `filter` over two periods sample by sample.
    fn transient_direct(&self, filter: &SampledFilter) -> [(f64, [C64; 5]); 2] {
        let n = self.samples as usize;
        // e^{iψ} by rotation (no trigonometry per sample: soft-float on the board).
        let step = (
            libm::cos(core::f64::consts::TAU / n as f64),
            libm::sin(core::f64::consts::TAU / n as f64),
        );
        let rotate = |a: (f64, f64), b: (f64, f64)| (a.0 * b.0 - a.1 * b.1, a.0 * b.1 + a.1 * b.0);
        let mid0 = core::f64::consts::PI * (1.0 / n as f64 - 1.0);
        let mid0 = (libm::cos(mid0), libm::sin(mid0));
        let mut out = [(0.0, [C64::ZERO; 5]); 2];
        for (b, v) in [(1.0f64, 0.0f64), (0.0, 1.0)].into_iter().enumerate() {
            // Levels of period k−1 (mid-interval phases): Re(v̄ e^{iψ}); the readings of
            // period k summed into its harmonics as they come.
            let mut mid = mid0;
            let level = |i: usize| {
                let e = mid;
                mid = if (i + 1) % n == 0 {
                    mid0
                } else {
                    rotate(mid, step)
                };
                if i < n { v.0 * e.0 + v.1 * e.1 } else { 0.0 }
            };
            let mut z = [(0.0f64, 0.0f64); 5];
            let mut at = (-1.0f64, 0.0f64);
            filter.run_with(2 * n, level, |m, yj| {
                if m < n {
                    return;
                }
                // ψ_j = π(2j/n − 1): e^{iψ_0} = −1, then one step per reading.
                let e1 = at;
                at = rotate(at, step);
                z[0].0 += yj;
                let mut e = e1;
                for zh in z.iter_mut().skip(1) {
                    zh.0 += 2.0 * yj * e.0;
                    zh.1 += 2.0 * yj * e.1;
                    e = rotate(e, e1);
                }
            });
            let nn = n as f64;
            out[b] = (z[0].0 / nn, z.map(|(re, im)| C64::new(re / nn, im / nn)));
        }
        out
    }

    /// The statistics per unit `C′` at `x = 0` for the lock-in-frame polarisation `w` in a
    /// period of centre phase `centre_phase_rad` (its sign picks the envelope moments) with
    /// the offsets before it as `history` says.
    #[inline]
    pub fn mean(
        &self,
        w: Cf32,
        centre_phase_rad: f32,
        history: &OffsetHistory,
    ) -> [f32; STATISTICS] {
        let e = &self.envelope[(centre_phase_rad < 0.0) as usize];
        let wc = w.conj();
        let z = |n: usize| wc * e[n + 1] + w * e[n - 1];
        let z1 = z(1);
        let z2 = z(2);
        let z3 = z(3);
        let z4 = z(4);
        let mut out = [
            1.0 + (wc * e[1]).re,
            z1.re,
            z1.im,
            z2.re,
            z2.im,
            z3.re,
            z3.im,
            z4.re,
            z4.im,
        ];
        if !history.is_none() {
            let t = self.transient(w, history);
            for (o, t) in out.iter_mut().zip(t) {
                *o += t;
            }
        }
        out
    }

    /// The transient statistics per unit `C′` (or per the unit of `w`) that the offsets
    /// before a period add for the lock-in-frame polarisation `w`: the change at its start
    /// through the response to the period before (`v = w (e^{iΔφ} − 1)`), and the periods of
    /// the other sign further back (the sign held `M` periods at a time, `periods_since_flip`
    /// since it last changed, by `flip_rad`) through the response's memory beyond a period,
    /// section by section `Σ_l q^{l−2}` over their lags `l ≥ 2`.
    #[inline]
    pub fn transient(&self, w: Cf32, history: &OffsetHistory) -> [f32; STATISTICS] {
        let v = w * (Cf32::from_polar(1.0, history.change_rad) - Cf32::ONE);
        let mut out: [f32; STATISTICS] =
            core::array::from_fn(|k| v.re * self.transient[0][k] + v.im * self.transient[1][k]);
        if history.flip_rad != 0.0 && self.period_memory() > 0.0 {
            let vf = w * (Cf32::from_polar(1.0, history.flip_rad) - Cf32::ONE);
            for (s, &q) in self.period_decay.iter().enumerate() {
                let weight = far_weight(q, self.sign_periods, history.periods_since_flip);
                if weight == 0.0 {
                    continue;
                }
                let t = &self.transient_far[s];
                for (k, o) in out.iter_mut().enumerate() {
                    *o += weight * (vf.re * t[0][k] + vf.im * t[1][k]);
                }
            }
        }
        out
    }

    /// `∂/∂x` of the statistics per unit `C′` at `x = 0`, for the lock-in-frame polarisation
    /// `w` and the controller's centre phase `φ = π c / a` (rad).
    #[inline]
    pub fn x_column(&self, w: Cf32, centre_phase_rad: f32) -> [f32; STATISTICS] {
        let m = &self.ramp;
        let i = Cf32::new(0.0, 1.0);
        let iwc = i * w.conj();
        let iw = i * w;
        let phi = centre_phase_rad;
        // n ≥ 1: i w̄ m_{n+1} − i w (m_{n−1} + φ δ_{n−1,0}).
        let z1 = iwc * m[2] - iw * (m[0] + Cf32::new(phi, 0.0));
        let z = |n: usize| iwc * m[n + 1] - iw * m[n - 1];
        let z2 = z(2);
        let z3 = z(3);
        let z4 = z(4);
        [
            (iwc * m[1]).re,
            z1.re,
            z1.im,
            z2.re,
            z2.im,
            z3.re,
            z3.im,
            z4.re,
            z4.im,
        ]
    }

    /// The lock-in-frame polarisation times `C′`, `W`, from a measured (response-corrected)
    /// 1f value `Z_1 = W E_0 + W̄ E_2` (the envelope removed; no transient) in a period of
    /// centre phase `centre_phase_rad`; `None` if singular.
    #[inline]
    pub fn solve_first_harmonic(&self, z1: Cf32, centre_phase_rad: f32) -> Option<Cf32> {
        // Z = W E0 + W̄ E2 in reals: [Re Z; Im Z] = [[a + c, d − b]; [b + d, a − c]] [Re W; Im W]
        // with E0 = a + ib, E2 = c + id.
        let e = &self.envelope[(centre_phase_rad < 0.0) as usize];
        let (a, b) = (e[0].re, e[0].im);
        let (c, d) = (e[2].re, e[2].im);
        let (m00, m01, m10, m11) = (a + c, d - b, b + d, a - c);
        let det = m00 * m11 - m01 * m10;
        if !(det.abs() > 1e-6) {
            return None;
        }
        Some(Cf32::new(
            (m11 * z1.re - m01 * z1.im) / det,
            (m00 * z1.im - m10 * z1.re) / det,
        ))
    }
}

/// Largest centre phase the spin-rotator uses (`centre_offset_rel ≤ 0.5`): the moments are
/// stored for the series up to it.
const MAX_CENTRE_PHASE_RAD: f64 = core::f64::consts::FRAC_PI_2;

/// Most terms of the envelope's series ([`MAX_MOMENT`] = 2 × this).
const MAX_SERIES_TERMS: u8 = (MAX_MOMENT / 2) as u8;

/// The envelope's exponent coefficient `a = s²/2` (`e(u) = e^{−a u²}`).
fn envelope_a(spread_rel: f32) -> f64 {
    0.5 * spread_rel as f64 * spread_rel as f64
}

/// Fewest terms `K` (at most [`MAX_SERIES_TERMS`]) after which the exponential series of
/// `e^{−X}`, `X = a (π + |φ|)²` (the largest exponent over a period), leaves a remainder of
/// at most `X^{K+1}/(K+1)! ≤ 1e-9`; `None` if more would be needed.
fn series_terms_for(a: f64, phi_rad: f64) -> Option<u8> {
    let u = core::f64::consts::PI + phi_rad.abs();
    let x = a * u * u;
    let mut bound = x; // X^{K+1}/(K+1)! for K = 0
    for k in 0..=MAX_SERIES_TERMS {
        if bound <= 1e-9 {
            return Some(k);
        }
        bound *= x / (k as f64 + 2.0);
    }
    None
}

/// For each lock-in phase `ψ_i = π(2i/N − 1)` of a period: `f(ψ_i, [e^{ikψ_i}, k = 0 … 5])`,
/// in f64 (the powers by repeated multiplication from one sine and cosine).
fn for_each_phase(n: u32, mut f: impl FnMut(f64, &[(f64, f64); 6])) {
    for i in 0..n {
        let psi = core::f64::consts::PI * (2.0 * i as f64 / n as f64 - 1.0);
        let (s, c) = (libm::sin(psi), libm::cos(psi));
        let mut p = [(1.0f64, 0.0f64); 6];
        for k in 1..6 {
            let (r, q) = p[k - 1];
            p[k] = (r * c - q * s, r * s + q * c);
        }
        f(psi, &p);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The statistics of one period of `y = b + C′ + C′ e(ψ) P cos((1+x)(ψ+φ) − δ)` computed
    /// sample by sample in f64, exactly as the lock-ins sum them.
    fn direct(
        n: u32,
        c_prime: f64,
        p: f64,
        delta: f64,
        x: f64,
        phi: f64,
        spread: f64,
    ) -> [f64; STATISTICS] {
        let mut s = [0.0f64; STATISTICS];
        for i in 0..n {
            let psi = core::f64::consts::PI * (2.0 * i as f64 / n as f64 - 1.0);
            let env = (-0.5 * spread * spread * (psi + phi).powi(2)).exp();
            let y = c_prime * (1.0 + env * p * ((1.0 + x) * (psi + phi) - delta).cos());
            s[0] += y / n as f64;
            for h in 1..=4 {
                s[2 * h - 1] += 2.0 * y * (h as f64 * psi).cos() / n as f64;
                s[2 * h] += 2.0 * y * (h as f64 * psi).sin() / n as f64;
            }
        }
        s
    }

    #[test]
    fn mean_and_x_column_match_direct_sums() {
        let spread = 0.0105f32;
        for &n in &[200u32, 37] {
            for &phi in &[0.0f32, 0.7, -1.1] {
                let model = SawtoothModel::new(n as f32, spread, phi);
                for k in 0..8 {
                    let delta = k as f64 * 0.8 - 2.5;
                    let (c, p) = (1.7, 0.358);
                    let w = Cf32::from_polar(p as f32, (delta - phi as f64) as f32);
                    let base = direct(n, c, p, delta, 0.0, phi as f64, spread as f64);
                    let mean = model.mean(w, phi, &OffsetHistory::NONE);
                    for j in 0..STATISTICS {
                        assert!(
                            (base[j] - c * mean[j] as f64).abs() < 2e-6,
                            "n {n} φ {phi} δ {delta} [{j}]: {} vs {}",
                            base[j],
                            c * mean[j] as f64
                        );
                    }
                    // The x column against a central difference (no envelope: the model
                    // leaves out its x dependence).
                    let model0 = SawtoothModel::new(n as f32, 0.0, phi);
                    let h = 1e-5;
                    let up = direct(n, c, p, delta, h, phi as f64, 0.0);
                    let dn = direct(n, c, p, delta, -h, phi as f64, 0.0);
                    let col = model0.x_column(w, phi);
                    for j in 0..STATISTICS {
                        let fd = (up[j] - dn[j]) / (2.0 * h);
                        assert!(
                            (fd - c * col[j] as f64).abs() < 1e-5,
                            "n {n} φ {phi} δ {delta} ∂[{j}]: {fd} vs {}",
                            c * col[j] as f64
                        );
                    }
                }
            }
        }
    }

    #[test]
    fn continuous_limits_of_the_moments() {
        let m = SawtoothModel::new(4000.0, 0.0, 0.0);
        // m_0 = −π/N, m_k → i(−1)^{k+1}/k.
        assert!((m.ramp_moment(0).re + core::f32::consts::PI / 4000.0).abs() < 1e-6);
        for k in 1..6 {
            let want = if k % 2 == 1 { 1.0 } else { -1.0 } / k as f32;
            let got = m.ramp_moment(k);
            assert!((got.im - want).abs() < 2e-3, "{k}: {got:?}");
        }
        // No envelope: E_0 = 1, E_k = 0.
        assert!((m.envelope_moment(0, false).re - 1.0).abs() < 1e-6);
        for k in 1..6 {
            assert!(m.envelope_moment(k, true).norm() < 1e-6);
        }
    }

    #[test]
    fn first_harmonic_inverts_the_envelope() {
        let model = SawtoothModel::new(200.0, 0.05, 0.9);
        let w = Cf32::from_polar(0.4, 2.1);
        let mean = model.mean(w, 0.9, &OffsetHistory::NONE);
        let back = model
            .solve_first_harmonic(Cf32::new(mean[1], mean[2]), 0.9)
            .unwrap();
        assert!((back - w).norm() < 1e-6, "{back:?}");
        let mean = model.mean(w, -0.9, &OffsetHistory::NONE);
        let back = model
            .solve_first_harmonic(Cf32::new(mean[1], mean[2]), -0.9)
            .unwrap();
        assert!((back - w).norm() < 1e-6, "{back:?}");
    }

    /// The model with its transient against the sampled system itself: a signal whose
    /// centre offset changes sign every `M` periods (the controller's pattern, half a block
    /// first), as mid-interval levels through the sampled response's difference equation,
    /// read at the interval ends; each period's lock-in statistics, response-corrected,
    /// equal the model's with the period's offset history. Cases: the paper's response at
    /// 5 Hz (its memory gone within a period) for M = 1 and 4, and a 50 Hz sawtooth (20
    /// samples a period) whose slow pole carries 16 % of a period's state into the next, for
    /// M = 1, 3 and 4.
    #[test]
    fn offset_patterns_match_the_sampled_system() {
        use crate::response::ResponseModel;
        const PERIODS: usize = 48;
        let r = ResponseModel {
            tau_s: 6.328e-3,
            f1_hz: 14.61,
            f2_hz: 84.6,
        };
        let fs = 1000.0f32;
        for (f, m) in [(5.0f32, 1u32), (5.0, 4), (50.0, 1), (50.0, 3), (50.0, 4)] {
            let n = (fs / f) as usize;
            let filter = r.sampled_filter(fs);
            let correction: [Cf32; 4] =
                core::array::from_fn(|k| Cf32::ONE / r.eval_sampled((k + 1) as f32 * f, fs).conj());
            let phi0 = core::f32::consts::FRAC_PI_4;
            let mut model = SawtoothModel::new(n as f32, 0.0, phi0);
            model.set_transient(&filter, &correction);
            model.set_sign_periods(m);
            let (c, p, delta) = (1.3f64, 0.358f64, 0.4f64);
            let sign = |k: usize| {
                let q = k as u32 + m - m / 2;
                (if (q / m) % 2 == 1 { phi0 } else { -phi0 }, q % m)
            };
            let mut u = [0.0f64; 200 * PERIODS];
            for k in 0..PERIODS {
                let phi = sign(k).0 as f64;
                for i in 0..n {
                    let psi = core::f64::consts::PI * (2.0 * (i as f64 + 0.5) / n as f64 - 1.0);
                    u[k * n + i] = c * (1.0 + p * libm::cos(psi + phi - delta));
                }
            }
            let mut y = [0.0f64; 200 * PERIODS];
            filter.run(&u[..n * PERIODS], &mut y[..n * PERIODS]);
            let mut transient = 0.0f32;
            let mut far = 0.0f32;
            for k in 24..PERIODS {
                let (phi, since) = sign(k);
                let before = sign(k - 1).0;
                let mut z = [(0.0f64, 0.0f64); 5];
                for j in 0..n {
                    let yj = y[k * n + j];
                    let psi = core::f64::consts::PI * (2.0 * j as f64 / n as f64 - 1.0);
                    z[0].0 += yj / n as f64;
                    for (h, zh) in z.iter_mut().enumerate().skip(1) {
                        zh.0 += 2.0 * yj * libm::cos(h as f64 * psi) / n as f64;
                        zh.1 += 2.0 * yj * libm::sin(h as f64 * psi) / n as f64;
                    }
                }
                let mut got = [0.0f32; STATISTICS];
                got[0] = z[0].0 as f32;
                for h in 1..=4 {
                    let zc = Cf32::new(z[h].0 as f32, z[h].1 as f32) * correction[h - 1];
                    got[2 * h - 1] = zc.re;
                    got[2 * h] = zc.im;
                }
                let w = Cf32::from_polar(p as f32, delta as f32 - phi);
                let history = OffsetHistory {
                    change_rad: phi - before,
                    flip_rad: 2.0 * phi,
                    periods_since_flip: since,
                };
                let want = model.mean(w, phi, &history);
                let plain = model.mean(w, phi, &OffsetHistory::NONE);
                let near_only = model.mean(
                    w,
                    phi,
                    &OffsetHistory {
                        flip_rad: 0.0,
                        ..history
                    },
                );
                let mut worst = 0.0f32;
                for j in 0..STATISTICS {
                    worst = worst.max(((got[j] as f64 / c) as f32 - want[j]).abs());
                    transient = transient.max((want[j] - plain[j]).abs());
                    far = far.max((want[j] - near_only[j]).abs());
                }
                assert!(
                    worst < 2e-5,
                    "f {f} M {m} period {k}: {worst} ({got:?} vs {want:?})"
                );
            }
            // Not a trivial check: the transient itself is large, and at 50 Hz so is the part
            // from beyond the period before.
            assert!(transient > 1e-2, "f {f} M {m}: {transient}");
            if f > 10.0 {
                assert!(far > 1e-3, "f {f} M {m}: {far}");
            } else {
                assert_eq!(model.period_memory(), 0.0);
            }
        }
    }

    /// The series of the envelope's moments against the direct sum, over the spreads and
    /// centre phases it serves; beyond its reach the direct sum is used.
    #[test]
    fn envelope_series_matches_the_direct_sum() {
        for &n in &[10u32, 37, 200, 400] {
            // 0.2 %: a series of one term (K = 1), whose c_2 M_2 ≈ a π²/3 is 7e-6.
            for &spread in &[0.0f32, 0.002, 0.0105, 0.03, 0.06] {
                let base = SawtoothModel::new(n as f32, spread, 0.0);
                assert!(base.series_terms <= MAX_SERIES_TERMS);
                for &phi in &[0.0f32, 0.3, core::f32::consts::FRAC_PI_4, -1.1, 1.55] {
                    let mut series = base;
                    series.set_centre_phase(phi);
                    let mut direct = base;
                    direct.envelope_phase_rad = phi.abs();
                    direct.envelope_direct(phi.abs());
                    for side in [false, true] {
                        for k in 0..6 {
                            let (a, b) = (
                                series.envelope_moment(k, side),
                                direct.envelope_moment(k, side),
                            );
                            assert!(
                                (a - b).norm() < 2e-7,
                                "N {n} s {spread} φ {phi} k {k}: {a:?} vs {b:?}"
                            );
                        }
                    }
                }
            }
        }
        // The stored terms serve every spread up to 6 % at every centre phase the controller
        // uses (the board never runs the direct sum there).
        for &spread in &[0.002f32, 0.0105, 0.03, 0.06] {
            assert!(series_terms_for(envelope_a(spread), MAX_CENTRE_PHASE_RAD).is_some());
        }
        // A spread too large for the stored terms falls back to the direct sum.
        assert!(series_terms_for(envelope_a(0.3), MAX_CENTRE_PHASE_RAD).is_none());
        let mut wide = SawtoothModel::new(200.0, 0.3, 0.0);
        wide.set_centre_phase(0.7);
        let mut direct = wide;
        direct.envelope_direct(0.7);
        assert_eq!(wide.envelope, direct.envelope);
    }

    /// The closed-form transient of the period before against the filter run sample by
    /// sample, for one- and two-pole responses, a pure delay, fractional delays and periods
    /// from 10 samples up (the part from further back is checked against the sampled
    /// system in `offset_patterns_match_the_sampled_system`).
    #[test]
    fn closed_form_transient_matches_the_filter_run() {
        use crate::response::ResponseModel;
        let responses = [
            (6.328e-3, 14.61, 84.6),
            (6.0e-3, 15.0, f32::INFINITY),
            (0.0, f32::INFINITY, f32::INFINITY),
            (2.5e-3, f32::INFINITY, f32::INFINITY),
            (0.4e-3, 3.0, 400.0),
            (1.7e-3, 0.5, f32::INFINITY),
        ];
        let correction = [
            Cf32::ONE,
            Cf32::new(0.0, 1.0),
            Cf32::new(0.6, -0.8),
            Cf32::new(-1.0, 0.0),
        ];
        for &(tau, f1, f2) in &responses {
            let filter = ResponseModel {
                tau_s: tau,
                f1_hz: f1,
                f2_hz: f2,
            }
            .sampled_filter(1000.0);
            for &n in &[10u32, 13, 37, 200, 401, 1200] {
                if filter.delay() + 3 > n as usize {
                    continue;
                }
                let mut model = SawtoothModel::new(n as f32, 0.0, 0.5);
                model.set_transient(&filter, &correction);
                let closed = model.transient;
                let mut slow = [[0.0f32; STATISTICS]; 2];
                for (t, (dc, z)) in slow.iter_mut().zip(model.transient_direct(&filter)) {
                    t[0] = dc as f32;
                    for h in 1..=4 {
                        let zc = Cf32::new(z[h].re as f32, z[h].im as f32) * correction[h - 1];
                        t[2 * h - 1] = zc.re;
                        t[2 * h] = zc.im;
                    }
                }
                let size = slow.iter().flatten().fold(0.0f32, |m, v| m.max(v.abs()));
                for (a, b) in closed.iter().flatten().zip(slow.iter().flatten()) {
                    assert!(
                        (a - b).abs() <= 2e-6 * size.max(1e-3),
                        "τ {tau} f1 {f1} f2 {f2} N {n}: {closed:?} vs {slow:?}"
                    );
                }
                // Not trivially zero where the response has memory.
                if tau > 1e-3 || f1.is_finite() {
                    assert!(size > 1e-4, "τ {tau} f1 {f1} N {n}: {size}");
                }
            }
        }
    }

    /// The series' length is the fewest terms whose remainder bound `X^{K+1}/(K+1)!`,
    /// `X = a (π + |φ|)²`, is at most 1e-9 (counted here term by term from the factorial).
    #[test]
    fn series_terms_are_the_fewest_that_reach_1e_9() {
        let mut seen = [false; MAX_SERIES_TERMS as usize + 1];
        for &spread in &[0.0f32, 1e-5, 3e-4, 0.002, 0.0105, 0.03, 0.06, 0.1] {
            for &phi in &[0.0f64, 0.5, -1.2, MAX_CENTRE_PHASE_RAD, 2.5] {
                let a = envelope_a(spread);
                let x = a * (core::f64::consts::PI + phi.abs()).powi(2);
                let remainder = |k: u32| {
                    let fact: f64 = (1..=k + 1).map(|i| i as f64).product();
                    x.powi(k as i32 + 1) / fact
                };
                let want = (0..=MAX_SERIES_TERMS as u32).find(|&k| remainder(k) <= 1e-9);
                let got = series_terms_for(a, phi);
                assert_eq!(got.map(u32::from), want, "s {spread} φ {phi}");
                if let Some(k) = got {
                    seen[k as usize] = true;
                }
            }
        }
        // Every length occurs in the grid.
        assert!(seen.iter().all(|&s| s), "{seen:?}");
    }

    /// `is_for` asks for both the period and the spread (the phase moments depend on both).
    #[test]
    fn is_for_needs_the_period_and_the_spread_and_the_phase_is_kept() {
        let mut m = SawtoothModel::new(200.0, 0.0105, 0.3);
        m.set_centre_phase(0.9);
        assert!(m.is_for(200.0, 0.0105));
        assert!(m.is_for(200.2, 0.0105));
        assert!(!m.is_for(100.0, 0.0105));
        assert!(!m.is_for(200.0, 0.02));
        assert!(!m.is_for(100.0, 0.02));
        // The centre phase is its magnitude, as last set.
        assert_eq!(m.centre_phase_rad(), 0.9);
        m.set_centre_phase(-0.4);
        assert_eq!(m.centre_phase_rad(), 0.4);
        assert_eq!(SawtoothModel::new(37.0, 0.0, -1.2).centre_phase_rad(), 1.2);
    }

    #[test]
    fn statistics_round_trip() {
        let h = Harmonics {
            dc: 1.0,
            z: [
                Cf32::new(2.0, 3.0),
                Cf32::new(4.0, 5.0),
                Cf32::new(6.0, 7.0),
                Cf32::new(8.0, 9.0),
            ],
        };
        assert_eq!(Harmonics::from_array(&h.to_array()), h);
        assert!(h.is_finite());
        // Any number not finite, the DC level or a harmonic's component.
        for k in 0..STATISTICS {
            for bad in [f32::NAN, f32::INFINITY] {
                let mut v = h.to_array();
                v[k] = bad;
                assert!(!Harmonics::from_array(&v).is_finite(), "[{k}] = {bad}");
            }
        }
    }
}
