//! The spin-rotator's estimator of the perfect amplitude once acquired: a Kalman filter of
//! `θ = ln a0` jointly with the periods' nuisance parameters — the level `C′` and the
//! sample-referred polarisation `W = C′ p`, once as the periods of positive centre phase see
//! it (`W₊`) and once as those of negative centre phase (`W₋`) — each a random walk, and a
//! two-sided CUSUM test of the amplitude's innovations that says when the model no longer
//! holds (a beam-energy step).
//!
//! Each period's least-squares fit ([`crate::amplitude_estimate`]) estimates
//! `β = (C′, Re W, Im W, x)` with the information `N/σ²` (`N` its normal matrix). With
//! `x = ln a − θ` (`a` the period's amplitude) and `W = W_± e^{−iφ}` (`φ` the centre phase),
//! `β = A s + c` for the period's entries `s = (C′, Re W_±, Im W_±, θ)` of the state, `A`
//! orthogonal; so the period measures them as `m = Aᵀ(β − c)` with the information
//! `Λ_m = AᵀNA/σ²`. The update in information form, with the prior `(ŝ⁻, P⁻)`:
//!
//! ```text
//! Λ = (P⁻)⁻¹ + Λ_m,   ŝ = Λ⁻¹ ((P⁻)⁻¹ ŝ⁻ + Λ_m m),   then P⁻ ← Λ⁻¹ + Q
//! ```
//!
//! `W₊` and `W₋` are kept apart although the model says they are one: whatever the model
//! misses of the signal (the envelope's shape, the response) shows differently at the two
//! centre phases, and one `W` for both would turn it into a bias of `θ` against the periods'
//! own estimates, which the innovation test would report as a step (it did, on the board's
//! test vector, whose instrument is simpler than the model). Within one sign only the
//! noise differs.
//!
//! Because the level and the polarisation are shared by the periods (within the memory
//! their process noise gives), the part of a period's information on `x` that its own fit
//! must spend on `W` comes back: the amplitude's variance falls towards the bound of all the
//! counts with `W` known, not the 1.7× larger one of periods fitted alone. The gain follows
//! the information: for the first precise periods nearly the period itself, then the
//! average of all of them, down to the steady state where the process noise `q` (the beam
//! energy's wander) balances the measurements; as |P| → 0 the period's information on `θ`
//! vanishes and the estimate is frozen, without any threshold. Every step is linear in the
//! measurements, so the estimate is unbiased whatever the noise.
//!
//! The nuisance's process noise is the period's own marginal variance over `M²`
//! (`M` = [`LEVEL_MEMORY_PERIODS`], [`POLARISATION_MEMORY_PERIODS`]): a steady-state gain of
//! about `1/M`, a memory of `M` periods, whatever the count rate.
//!
//! The amplitude's innovation `ν = (ln a − x̂) − θ̂⁻` of the period's own estimate, with
//! `S = P⁻_θθ + R` (`R` its variance with `W` free), gives `u = ν/√S`, N(0, 1) while the model
//! holds. A two-sided CUSUM, `g± ← max(0, g± ± u − κ)` with `κ = 0.5`, raises an alarm at
//! `g± > h = 10`: a false alarm about once in 7·10⁴ periods (Siegmund's approximation of the
//! average run length, `(e^{2κ(h+1.166)} − 2κ(h+1.166) − 1)/(2κ²)` for each side: four hours
//! at 5 Hz), while a shift of `μ` standard deviations is found after about
//! `(h + 1.17)/(μ − κ)` periods (one or two for a 10 % step at the default count rate).

use crate::amplitude_estimate::{PeriodFit, invert};
use crate::process::Process;

/// CUSUM reference value κ (standard deviations).
pub const CUSUM_DRIFT: f32 = 0.5;
/// CUSUM decision limit h.
pub const CUSUM_LIMIT: f32 = 10.0;
/// Memory of the level `C′` (periods).
pub const LEVEL_MEMORY_PERIODS: f32 = 16.0;
/// Memory of the polarisation `W_s` (periods).
pub const POLARISATION_MEMORY_PERIODS: f32 = 64.0;
/// Variance of a nuisance the tracker knows nothing about (detector units², far above any
/// level's: detector units are volts at the ADC).
const UNKNOWN_VARIANCE: f32 = 1e6;

/// Entries of the state.
pub const STATE: usize = 6;
/// Index of `θ = ln a0` in the state.
const THETA: usize = 5;

/// The state entries a period measures: `C′`, the `W_s` of its centre phase's sign, `θ`.
fn entries(centre_phase_rad: f32) -> [usize; 4] {
    if centre_phase_rad < 0.0 {
        [0, 3, 4, THETA]
    } else {
        [0, 1, 2, THETA]
    }
}

/// Tracker configuration: the process noise of `θ` per period.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct AmplitudeTracker {
    /// Variance `q` added to `θ` per period.
    pub process_noise: f32,
}

/// Tracker state.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct AmplitudeTrackerState {
    /// `ŝ = (C′, Re W₊, Im W₊, Re W₋, Im W₋, ln a0)` (detector units; ln A): `W₊`, `W₋` the
    /// sample-referred polarisation times `C′` as the periods of positive and of negative
    /// centre phase see it.
    pub state: [f32; STATE],
    /// `P⁻`, the covariance of `ŝ` as a prediction for the next period.
    pub covariance: [[f32; STATE]; STATE],
    /// The process noise of the nuisance (`C′`, each component of `W₊` and `W₋`) per period.
    pub nuisance_noise: [f32; 2],
    /// CUSUM sums `(g+, g−)`.
    pub cusum: (f32, f32),
}

/// One period's measurement of the state.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TrackerMeasurement {
    /// The period's fit.
    pub fit: PeriodFit,
    /// `ln a` of the period's amplitude.
    pub log_amplitude: f32,
    /// The period's centre phase `φ` (rad).
    pub centre_phase_rad: f32,
    /// `σ²`, the variance of a harmonic's component (with any correlation factor).
    pub noise_variance: f32,
}

impl TrackerMeasurement {
    /// `(m, Λ_m)`: the period's four state entries ([`entries`]) as it measures them, and
    /// the information it has on them.
    fn in_state_coordinates(&self) -> ([f32; 4], [[f32; 4]; 4]) {
        let f = &self.fit;
        let (sn, cs) = libm::sincosf(self.centre_phase_rad);
        // A: β = A s + c, rows (C′), (Re W), (Im W), (x).
        let a: [[f32; 4]; 4] = [
            [1.0, 0.0, 0.0, 0.0],
            [0.0, cs, sn, 0.0],
            [0.0, -sn, cs, 0.0],
            [0.0, 0.0, 0.0, -1.0],
        ];
        let beta = [
            f.c_prime,
            f.w.re,
            f.w.im,
            f.amplitude_error - self.log_amplitude,
        ];
        let m: [f32; 4] = core::array::from_fn(|i| (0..4).map(|k| a[k][i] * beta[k]).sum());
        let inv_s2 = 1.0 / self.noise_variance;
        let mut info = [[0.0f32; 4]; 4];
        for i in 0..4 {
            for j in 0..4 {
                let mut v = 0.0;
                for k in 0..4 {
                    for l in 0..4 {
                        v += a[k][i] * f.normal[k][l] * a[l][j];
                    }
                }
                info[i][j] = v * inv_s2;
            }
        }
        (m, info)
    }

    /// The period's marginal variances of `C′` and of a component of `W_s`.
    fn nuisance_variances(&self) -> [f32; 2] {
        let c = &self.fit.covariance_per_noise;
        [
            c[0][0] * self.noise_variance,
            0.5 * (c[1][1] + c[2][2]) * self.noise_variance,
        ]
    }

    /// The variance of the period's own amplitude estimate (`W` free).
    pub fn amplitude_variance(&self) -> f32 {
        self.fit.variance_per_noise * self.noise_variance
    }
}

/// The outcome of one measurement.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum TrackerOutcome {
    /// The estimate took the measurement; `normalised_innovation` is `u = ν/√S`.
    Updated {
        /// `u`.
        normalised_innovation: f32,
    },
    /// The CUSUM found the innovations inconsistent with the model; the state is unchanged.
    Inconsistent,
}

impl AmplitudeTrackerState {
    /// Start from `log_amplitude` with variance `variance`, the nuisance from the period
    /// `m` (its values and marginal variances, uncorrelated with `θ`), or unknown without one.
    pub fn start(log_amplitude: f32, variance: f32, m: Option<&TrackerMeasurement>) -> Self {
        let mut st = AmplitudeTrackerState {
            state: [0.0; STATE],
            covariance: [[0.0; STATE]; STATE],
            nuisance_noise: [0.0; 2],
            cusum: (0.0, 0.0),
        };
        st.state[THETA] = log_amplitude;
        st.covariance[THETA][THETA] = variance;
        for i in 0..THETA {
            st.covariance[i][i] = UNKNOWN_VARIANCE;
        }
        if let Some(m) = m {
            st.restart_nuisance(m);
        }
        st
    }

    /// `θ̂ = ln a0` (ln A).
    #[inline]
    pub fn log_amplitude(&self) -> f32 {
        self.state[THETA]
    }

    /// Keep `θ̂` within `[lo, hi]` (ln A, the amplitude limits): an estimate beyond them
    /// cannot be commanded, so every period would run at the limit, away from the estimate,
    /// and never be taken as a measurement of it (the estimate would stay where it is).
    pub fn clamp_log_amplitude(&mut self, lo: f32, hi: f32) {
        let t = self.state[THETA];
        if t > hi {
            self.state[THETA] = hi;
        } else if t < lo {
            self.state[THETA] = lo;
        }
    }

    /// `P⁻_θθ`, the variance of `θ̂` as a prediction for the next period.
    #[inline]
    pub fn variance(&self) -> f32 {
        self.covariance[THETA][THETA]
    }

    /// Take the nuisance from the period `m` alone (the sample or the intensity changed):
    /// `C′` and its sign's `W` from it, with its marginal variances, the other sign's `W`
    /// unknown, all uncorrelated with `θ`; `θ` is not updated.
    pub fn restart_nuisance(&mut self, m: &TrackerMeasurement) {
        let (v, _) = m.in_state_coordinates();
        let [vc, vw] = m.nuisance_variances();
        let e = entries(m.centre_phase_rad);
        for i in 0..THETA {
            for j in 0..STATE {
                self.covariance[i][j] = 0.0;
                self.covariance[j][i] = 0.0;
            }
            self.covariance[i][i] = UNKNOWN_VARIANCE;
            self.state[i] = 0.0;
        }
        for k in 0..3 {
            self.state[e[k]] = v[k];
        }
        self.covariance[0][0] = vc;
        self.covariance[e[1]][e[1]] = vw;
        self.covariance[e[2]][e[2]] = vw;
        self.nuisance_noise = [
            vc / (LEVEL_MEMORY_PERIODS * LEVEL_MEMORY_PERIODS),
            vw / (POLARISATION_MEMORY_PERIODS * POLARISATION_MEMORY_PERIODS),
        ];
    }

    /// A period without a measurement: the prediction only.
    #[inline]
    pub fn predict(&mut self, tracker: &AmplitudeTracker) {
        self.covariance[0][0] += self.nuisance_noise[0];
        for i in 1..THETA {
            self.covariance[i][i] += self.nuisance_noise[1];
        }
        self.covariance[THETA][THETA] += tracker.process_noise;
    }
}

impl Process<Option<&TrackerMeasurement>, TrackerOutcome, AmplitudeTrackerState>
    for AmplitudeTracker
{
    /// One period's measurement (`None`, or one that is not finite or has no information:
    /// the prediction only).
    #[inline]
    fn process(
        &self,
        st: &mut AmplitudeTrackerState,
        m: Option<&TrackerMeasurement>,
    ) -> TrackerOutcome {
        let none = TrackerOutcome::Updated {
            normalised_innovation: 0.0,
        };
        let Some(m) = m else {
            st.predict(self);
            return none;
        };
        let r = m.amplitude_variance();
        let z = m.log_amplitude - m.fit.amplitude_error;
        if !(r.is_finite() && r > 0.0 && z.is_finite() && m.noise_variance > 0.0) {
            st.predict(self);
            return none;
        }
        let nu = z - st.log_amplitude();
        let u = nu / libm::sqrtf(st.variance() + r);
        let gp = (st.cusum.0 + u - CUSUM_DRIFT).max(0.0);
        let gm = (st.cusum.1 - u - CUSUM_DRIFT).max(0.0);
        if gp > CUSUM_LIMIT || gm > CUSUM_LIMIT {
            return TrackerOutcome::Inconsistent;
        }
        let (v, info_m) = m.in_state_coordinates();
        let e = entries(m.centre_phase_rad);
        let Some(mut info) = invert(&st.covariance) else {
            st.predict(self);
            return none;
        };
        // ŝ = ŝ⁻ + Λ⁻¹ Λ_m (m − ŝ⁻), in the period's entries (the state taken relative to the
        // prior: no cancellation of the large ln a0 against itself).
        let d: [f32; 4] = core::array::from_fn(|i| v[i] - st.state[e[i]]);
        let mut g = [0.0f32; STATE];
        for i in 0..4 {
            g[e[i]] = (0..4).map(|k| info_m[i][k] * d[k]).sum();
            for j in 0..4 {
                info[e[i]][e[j]] += info_m[i][j];
            }
        }
        let Some(post) = invert(&info) else {
            st.predict(self);
            return none;
        };
        let step: [f32; STATE] =
            core::array::from_fn(|i| (0..STATE).map(|k| post[i][k] * g[k]).sum());
        if !step.iter().all(|s| s.is_finite()) {
            st.predict(self);
            return none;
        }
        for (s, d) in st.state.iter_mut().zip(step) {
            *s += d;
        }
        // The posterior covariance, symmetrised.
        st.covariance =
            core::array::from_fn(|i| core::array::from_fn(|j| 0.5 * (post[i][j] + post[j][i])));
        st.cusum = (gp, gm);
        let [vc, vw] = m.nuisance_variances();
        if vc.is_finite() && vw.is_finite() {
            st.nuisance_noise = [
                vc / (LEVEL_MEMORY_PERIODS * LEVEL_MEMORY_PERIODS),
                vw / (POLARISATION_MEMORY_PERIODS * POLARISATION_MEMORY_PERIODS),
            ];
        }
        st.predict(self);
        TrackerOutcome::Updated {
            normalised_innovation: u,
        }
    }
}

#[cfg(test)]
mod tests {
    // Index loops read as the matrix algebra they implement.
    #![allow(clippy::needless_range_loop)]
    use super::*;
    use crate::amplitude_estimate::{fit_period, level_columns};
    use crate::complex::Cf32;
    use crate::sawtooth_model::OffsetHistory;
    use crate::sawtooth_model::{STATISTICS, SawtoothModel, WHITE_WEIGHTS};

    fn gauss(state: &mut u64) -> f32 {
        let mut u = || {
            *state = state
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            ((*state >> 11) as f64 + 0.5) / (1u64 << 53) as f64
        };
        let (a, b) = (u(), u());
        (libm::sqrt(-2.0 * libm::log(a)) * libm::cos(core::f64::consts::TAU * b)) as f32
    }

    const C: f32 = 2.0;
    const PHI: f32 = 0.6;
    const SIGMA: f32 = 0.01;

    fn sample_polarisation() -> Cf32 {
        Cf32::from_polar(0.3, 0.7)
    }

    /// Period `k`'s measurement at `ln a = log_a`: centre phase ±0.6 alternating, the
    /// statistics of the model at the amplitude error `x` (taken as `ln(a/a0)`, as the
    /// tracker does) with white noise of σ per component (`noise` None: none).
    fn period(k: usize, log_a: f32, x: f32, noise: Option<&mut u64>) -> TrackerMeasurement {
        let phi = if k % 2 == 0 { PHI } else { -PHI };
        let model = SawtoothModel::new(200.0, 0.0105, PHI);
        let w = sample_polarisation() * Cf32::from_polar(1.0, -phi);
        let mean = model.mean(w, phi, &OffsetHistory::NONE);
        let col = model.x_column(w, phi);
        let mut z: [f32; STATISTICS] = core::array::from_fn(|j| C * (mean[j] + x * col[j]));
        if let Some(state) = noise {
            for j in 0..STATISTICS {
                z[j] += SIGMA * gauss(state) / libm::sqrtf(WHITE_WEIGHTS[j]);
            }
        }
        let level = level_columns(
            &model.mean(Cf32::new(0.0, 0.0), phi, &OffsetHistory::NONE),
            &model.mean(Cf32::new(1.0, 0.0), phi, &OffsetHistory::NONE),
            &model.mean(Cf32::new(0.0, 1.0), phi, &OffsetHistory::NONE),
        );
        TrackerMeasurement {
            fit: fit_period(&z, &level, &col, C).unwrap(),
            log_amplitude: log_a,
            centre_phase_rad: phi,
            noise_variance: SIGMA * SIGMA,
        }
    }

    /// Solve the symmetric positive-definite system `a y = b` (f64, Gaussian elimination).
    fn solve<const N: usize>(mut a: [[f64; N]; N], mut b: [f64; N]) -> ([f64; N], f64) {
        // Also the last unknown's variance: the (N−1, N−1) element of a⁻¹, from a second
        // right-hand side.
        let mut e = [0.0f64; N];
        e[N - 1] = 1.0;
        for c in 0..N {
            let piv = a[c][c];
            assert!(piv > 0.0);
            for r in c + 1..N {
                let f = a[r][c] / piv;
                for k in c..N {
                    a[r][k] -= f * a[c][k];
                }
                b[r] -= f * b[c];
                e[r] -= f * e[c];
            }
        }
        let mut y = [0.0f64; N];
        let mut v = [0.0f64; N];
        for r in (0..N).rev() {
            let mut s = b[r];
            let mut t = e[r];
            for k in r + 1..N {
                s -= a[r][k] * y[k];
                t -= a[r][k] * v[k];
            }
            y[r] = s / a[r][r];
            v[r] = t / a[r][r];
        }
        (y, v[N - 1])
    }

    /// The filter equals the batch solution of the same linear Gaussian model, written out
    /// independently: every period's state an unknown, the start's prior, the random walk
    /// between periods with the process noise the filter uses, each period's fit as a
    /// measurement of `(C′, Re(W_s e^{−iφ}), Im(W_s e^{−iφ}), ln a − θ)` with its normal
    /// matrix over σ², the positive centre phase's `W` apart from the negative's (the map
    /// taken numerically from that formula); the filter's last
    /// estimate is the batch's estimate of the last state.
    #[test]
    fn equals_the_batch_solution_of_its_model() {
        batch::<3, 18>();
        batch::<10, 60>();
    }

    fn batch<const N: usize, const U: usize>() {
        let q = 1e-6f32;
        let t = AmplitudeTracker { process_noise: q };
        let log_a0 = libm::logf(0.735);
        let (theta0, p0) = (log_a0 + 0.01, 4e-4f32);
        let mut seed = 7u64;
        let xs = [
            0.004f32, -0.003, 0.002, 0.006, -0.001, 0.0, 0.003, -0.004, 0.001, 0.002,
        ];
        let xs = &xs[..N];
        let ms: [TrackerMeasurement; N] =
            core::array::from_fn(|k| period(k, log_a0 + xs[k], xs[k], Some(&mut seed)));
        let mut st = AmplitudeTrackerState::start(theta0, p0, None);
        for m in &ms {
            assert!(matches!(
                t.process(&mut st, Some(m)),
                TrackerOutcome::Updated { .. }
            ));
        }
        let mut a = [[0.0f64; U]; U];
        let mut b = [0.0f64; U];
        // The start's prior (the nuisance unknown: variance 1e6).
        let prior = [1e6f64, 1e6, 1e6, 1e6, 1e6, p0 as f64];
        let prior_mean = [0.0, 0.0, 0.0, 0.0, 0.0, theta0 as f64];
        for i in 0..6 {
            a[i][i] += 1.0 / prior[i];
            b[i] += prior_mean[i] / prior[i];
        }
        let s2 = (SIGMA * SIGMA) as f64;
        for (k, m) in ms.iter().enumerate() {
            let phi = m.centre_phase_rad as f64;
            // The positive centre phase's W in entries 1–2, the negative's in 3–4.
            let h = |s: [f64; 6]| -> [f64; 4] {
                let (wr, wi) = if phi < 0.0 {
                    (s[3], s[4])
                } else {
                    (s[1], s[2])
                };
                let (re, im) = (
                    wr * libm::cos(phi) + wi * libm::sin(phi),
                    -wr * libm::sin(phi) + wi * libm::cos(phi),
                );
                [s[0], re, im, m.log_amplitude as f64 - s[5]]
            };
            let c0 = h([0.0; 6]);
            // cols[j][i] = ∂β_i/∂s_j.
            let cols: [[f64; 4]; 6] = core::array::from_fn(|j| {
                let mut e = [0.0; 6];
                e[j] = 1.0;
                let v = h(e);
                core::array::from_fn(|i| v[i] - c0[i])
            });
            let f = &m.fit;
            let beta = [
                f.c_prime as f64,
                f.w.re as f64,
                f.w.im as f64,
                f.amplitude_error as f64,
            ];
            let nn = |i: usize, j: usize| f.normal[i][j] as f64 / s2;
            for i in 0..6 {
                for j in 0..6 {
                    let mut v = 0.0;
                    for p in 0..4 {
                        for r in 0..4 {
                            v += cols[i][p] * nn(p, r) * cols[j][r];
                        }
                    }
                    a[6 * k + i][6 * k + j] += v;
                }
                let mut v = 0.0;
                for p in 0..4 {
                    for r in 0..4 {
                        v += cols[i][p] * nn(p, r) * (beta[r] - c0[r]);
                    }
                }
                b[6 * k + i] += v;
            }
            if k + 1 < N {
                let cv = &f.covariance_per_noise;
                let vc = cv[0][0] as f64 * s2 / 256.0;
                let vw = 0.5 * (cv[1][1] + cv[2][2]) as f64 * s2 / 4096.0;
                for (i, qi) in [vc, vw, vw, vw, vw, q as f64].into_iter().enumerate() {
                    let (u, v) = (6 * k + i, 6 * (k + 1) + i);
                    a[u][u] += 1.0 / qi;
                    a[v][v] += 1.0 / qi;
                    a[u][v] -= 1.0 / qi;
                    a[v][u] -= 1.0 / qi;
                }
            }
        }
        let (y, var_theta) = solve(a, b);
        let sd = libm::sqrt(var_theta);
        let theta = y[U - 1];
        assert!(
            ((st.log_amplitude() as f64 - theta) / sd).abs() < 0.01,
            "filter {} batch {theta} (σ {sd})",
            st.log_amplitude()
        );
        // The filter's variance is the prediction's: the batch's plus q.
        let v = st.variance() as f64 - q as f64;
        assert!(
            (v / var_theta - 1.0).abs() < 1e-3,
            "{N}: {v} vs {var_theta}"
        );
        for i in 0..5 {
            let want = y[U - 6 + i];
            assert!(
                (st.state[i] as f64 - want).abs() < 1e-4 * C as f64,
                "{i}: {want}"
            );
        }
        // Sharing the nuisance recovers information: the θ variance is below that of the
        // periods' own estimates averaged (W free in each): 0.96 of it here after ten
        // periods, five of each sign (the prior's share included), more as the nuisance's
        // memory fills.
        let alone = 1.0 / ms.iter().map(|m| 1.0 / m.amplitude_variance()).sum::<f32>();
        if N >= 10 {
            assert!(v < 0.98 * alone as f64, "{v} vs {alone}");
        }
    }

    /// Exact on noiseless data whatever the amplitude errors of the periods; unbiased with
    /// the variance it claims (fixed seed, 400 runs of 12 periods).
    #[test]
    fn is_unbiased_with_the_variance_it_claims() {
        let t = AmplitudeTracker { process_noise: 0.0 };
        let log_a0 = libm::logf(0.735);
        let mut st = AmplitudeTrackerState::start(log_a0 + 0.02, 1.0, None);
        for k in 0..12 {
            let x = 0.002 * k as f32;
            let m = period(k, log_a0 + x, x, None);
            let o = t.process(&mut st, Some(&m));
            assert!(matches!(o, TrackerOutcome::Updated { .. }));
        }
        // Noiseless periods and an uninformative prior: exact (to f32's rounding).
        assert!((st.log_amplitude() - log_a0).abs() < 2e-6, "{st:?}");
        assert!((st.state[0] - C).abs() < 2e-6 * C, "{st:?}");
        let runs = 400;
        let (mut sum, mut sum2, mut claimed) = (0.0f64, 0.0f64, 0.0f64);
        let mut seed = 99u64;
        for _ in 0..runs {
            let mut st = AmplitudeTrackerState::start(log_a0, 1.0, None);
            for k in 0..12 {
                let m = period(k, log_a0, 0.0, Some(&mut seed));
                t.process(&mut st, Some(&m));
            }
            let d = (st.log_amplitude() - log_a0) as f64;
            sum += d;
            sum2 += d * d;
            claimed += st.variance() as f64;
        }
        let (m, var, claimed) = (
            sum / runs as f64,
            sum2 / runs as f64 - (sum / runs as f64).powi(2),
            claimed / runs as f64,
        );
        // Monte Carlo errors: the mean ±σ/√400, the variance ±√(2/400) = ±7 %; 3 of each.
        assert!(
            m.abs() < 3.0 * libm::sqrt(claimed / runs as f64),
            "bias {m}"
        );
        assert!((var / claimed - 1.0).abs() < 0.21, "{var} vs {claimed}");
    }

    /// A step of 11 standard deviations is caught in one period and leaves the state as it
    /// was; 3000 periods of consistent noise give no alarm (fixed seed); a period without a
    /// measurement is the prediction only.
    #[test]
    fn finds_steps_and_tolerates_noise() {
        let t = AmplitudeTracker {
            process_noise: 1e-8,
        };
        let log_a0 = libm::logf(0.735);
        let mut st = AmplitudeTrackerState::start(log_a0, 1e-4, None);
        let mut seed = 42u64;
        for k in 0..3000 {
            let m = period(k, log_a0, 0.0, Some(&mut seed));
            assert!(
                matches!(t.process(&mut st, Some(&m)), TrackerOutcome::Updated { .. }),
                "period {k}: {st:?}"
            );
        }
        let before = st;
        let m = period(0, log_a0, 0.0, None);
        let shift = 11.0 * libm::sqrtf(m.amplitude_variance() + st.variance());
        // a0 stepped by `shift`: the period's amplitude error reads `shift`, its amplitude
        // the same.
        let stepped = period(0, log_a0, shift, Some(&mut seed));
        assert_eq!(
            t.process(&mut st, Some(&stepped)),
            TrackerOutcome::Inconsistent,
            "{st:?}"
        );
        assert_eq!(st, before);
        // The test is two-sided: a step of a0 the other way is caught as well.
        let stepped = period(0, log_a0, -shift, Some(&mut seed));
        assert_eq!(
            t.process(&mut st, Some(&stepped)),
            TrackerOutcome::Inconsistent,
            "{st:?}"
        );
        assert_eq!(st, before);
        let mut s2 = st;
        t.process(&mut s2, None);
        assert_eq!(s2.state, st.state);
        assert!(s2.variance() > st.variance());
    }

    /// A measurement that claims no information on the amplitude (infinite variance) or an
    /// impossible one (zero variance, zero noise) is the prediction only: the state, its
    /// covariance and the CUSUM sums exactly as `predict` leaves them.
    #[test]
    fn a_measurement_without_information_is_the_prediction_only() {
        let t = AmplitudeTracker {
            process_noise: 1e-8,
        };
        let log_a0 = libm::logf(0.735);
        let mut st = AmplitudeTrackerState::start(log_a0, 1e-4, None);
        let mut seed = 5u64;
        for k in 0..40 {
            t.process(&mut st, Some(&period(k, log_a0, 0.0, Some(&mut seed))));
        }
        // Some CUSUM sum is away from 0, so that a taken measurement would move it.
        assert!(st.cusum.0 > 0.0 || st.cusum.1 > 0.0, "{st:?}");
        let good = period(40, log_a0, 0.003, Some(&mut seed));
        let mut predicted = st;
        predicted.predict(&t);
        let mut no_info = good;
        no_info.fit.variance_per_noise = f32::INFINITY;
        let mut zero_var = good;
        zero_var.fit.variance_per_noise = 0.0;
        let mut no_noise = good;
        no_noise.noise_variance = 0.0;
        for m in [no_info, zero_var, no_noise] {
            let mut s = st;
            assert_eq!(
                t.process(&mut s, Some(&m)),
                TrackerOutcome::Updated {
                    normalised_innovation: 0.0
                }
            );
            assert_eq!(s, predicted, "{m:?}");
        }
        // The good one is taken.
        let mut s = st;
        t.process(&mut s, Some(&good));
        assert_ne!(s.state, predicted.state);
        // One whose nuisance variances are not finite is taken, but leaves the nuisance's
        // process noise as it was: the covariance stays finite.
        let mut bad_nuisance = good;
        bad_nuisance.fit.covariance_per_noise[0][0] = f32::INFINITY;
        let mut s = st;
        t.process(&mut s, Some(&bad_nuisance));
        assert_eq!(s.nuisance_noise, st.nuisance_noise);
        assert!(
            s.covariance.iter().flatten().all(|v| v.is_finite()),
            "{s:?}"
        );
    }

    /// The nuisance's memory is the same whether it starts from a period
    /// (`restart_nuisance`) or follows the periods' updates: its process noise per period is
    /// the period's marginal variances over `M²` (16 periods for `C′`, 64 for `W`), and the
    /// start takes the period's values with those variances.
    #[test]
    fn the_nuisance_memory_is_the_same_after_a_restart() {
        let t = AmplitudeTracker { process_noise: 0.0 };
        let log_a0 = libm::logf(0.735);
        let m = period(0, log_a0, 0.0, None);
        let started = AmplitudeTrackerState::start(log_a0, 1e-4, Some(&m));
        let mut updated = AmplitudeTrackerState::start(log_a0, 1e-4, None);
        t.process(&mut updated, Some(&m));
        assert_eq!(started.nuisance_noise, updated.nuisance_noise);
        let [vc, vw] = m.nuisance_variances();
        assert_eq!(started.nuisance_noise, [vc / 256.0, vw / 4096.0]);
        assert_eq!(started.covariance[0][0], vc);
        assert_eq!(started.covariance[1][1], vw);
        assert_eq!(started.covariance[3][3], UNKNOWN_VARIANCE);
        assert!((started.state[0] - C).abs() < 1e-5 * C, "{started:?}");
    }
}
