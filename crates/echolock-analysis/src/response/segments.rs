//! Per-segment spectra of the coil current and the detector signal at the odd harmonics:
//! over the whole segment, and over the half cycle that starts just before the rising edge.
//!
//! Each segment (length L, its mean removed) gives, at each harmonic bin b,
//! `X(b) = Σ_o x_o e^{−2πi b o/L}` (unnormalised, as realfft), `X↑(b)` the same sum over the
//! rising half `o ∈ [s, s + L/2)` (cyclically), and likewise Y, Y↑.
//!
//! Two implementations, which agree to rounding (tested):
//!
//! * **general**: real FFTs of the segment and of the segment masked to its rising half
//!   (four real FFTs of length L per segment);
//! * **half cycles** (one cycle per segment, L even — the usual case): at an odd bin
//!   `k = 2j + 1`, `e^{−2πiku/L} = e^{−2πi j u/(L/2)} e^{−2πiu/L}`, so the sum over a half
//!   cycle is a length-L/2 DFT of the half cycle modulated by `e^{−2πiu/L}`; coil and detector
//!   share one complex FFT as its real and imaginary parts, separated afterwards with
//!   `F_a(j) = (Z(j) + Z̄(L/2 − 1 − j))/2`, `F_b(j) = (Z(j) − Z̄(L/2 − 1 − j))/2i` (the odd-bin
//!   conjugate symmetry of real data). Two complex FFTs of length L/2 per segment (rising
//!   half, falling half) replace four real FFTs of length L: half the work. The whole-segment
//!   sum is the rising half minus the falling half's (`e^{−iπk} = −1`). A common phase
//!   `e^{−2πiks/L}` is left out; it cancels in every ratio.

use super::error::ResponseError;
use echolock_physics::Complex64;
use realfft::RealFftPlanner;

/// Spectra of `m` segments at `kh` harmonics, segment-major (`[j * kh + i]`).
#[derive(Clone, Debug, PartialEq)]
pub struct SegmentSpectra {
    /// Coil current, whole segment.
    pub x: Vec<Complex64>,
    /// Coil current, rising half.
    pub x_up: Vec<Complex64>,
    /// Detector signal, whole segment.
    pub y: Vec<Complex64>,
    /// Detector signal, rising half.
    pub y_up: Vec<Complex64>,
    /// Sum over segments of the coil current's segment mean (A).
    pub coil_mean_sum: f64,
}

fn fft_error(e: impl std::fmt::Display) -> ResponseError {
    ResponseError::FitFailed {
        detail: format!("FFT: {e}"),
    }
}

/// Mean (eight partial sums, so that it vectorises).
fn mean(s: &[f64]) -> f64 {
    let mut acc = [0.0f64; 8];
    let chunks = s.chunks_exact(8);
    let rest: f64 = chunks.remainder().iter().sum();
    for c in chunks {
        for i in 0..8 {
            acc[i] += c[i];
        }
    }
    (acc.iter().sum::<f64>() + rest) / s.len() as f64
}

/// The spectra of `m` segments of `seg_len` samples (`q` cycles each) at the bins `k q` of
/// `harmonics`; the rising half of each cycle starts at `start` samples (fractional) into
/// the cycle of `n_cycle` samples.
pub fn segment_spectra(
    coil: &[f64],
    det: &[f64],
    m: usize,
    seg_len: usize,
    q: usize,
    harmonics: &[u32],
    start: f64,
    n_cycle: f64,
) -> Result<SegmentSpectra, ResponseError> {
    if q == 1 && seg_len % 2 == 0 && harmonics.iter().all(|k| k % 2 == 1) {
        half_cycles(coil, det, m, seg_len, harmonics, start)
    } else {
        general(coil, det, m, seg_len, q, harmonics, start, n_cycle)
    }
}

/// Four real FFTs of length L per segment (any segment).
pub fn general(
    coil: &[f64],
    det: &[f64],
    m: usize,
    seg_len: usize,
    q: usize,
    harmonics: &[u32],
    start: f64,
    n_cycle: f64,
) -> Result<SegmentSpectra, ResponseError> {
    let half = 0.5 * n_cycle;
    let mask: Vec<bool> = (0..seg_len)
        .map(|o| (o as f64 - start).rem_euclid(n_cycle) < half)
        .collect();
    let mut planner = RealFftPlanner::<f64>::new();
    let fft = planner.plan_fft_forward(seg_len);
    let mut input = fft.make_input_vec();
    let mut scratch = fft.make_scratch_vec();
    let mut full = fft.make_output_vec();
    let mut masked = fft.make_output_vec();
    let kh = harmonics.len();
    let zero = Complex64::new(0.0, 0.0);
    let mut out = SegmentSpectra {
        x: vec![zero; m * kh],
        x_up: vec![zero; m * kh],
        y: vec![zero; m * kh],
        y_up: vec![zero; m * kh],
        coil_mean_sum: 0.0,
    };
    for j in 0..m {
        let range = j * seg_len..(j + 1) * seg_len;
        for (c, signal) in [coil, det].into_iter().enumerate() {
            let s = &signal[range.clone()];
            let mu = mean(s);
            if c == 0 {
                out.coil_mean_sum += mu;
            }
            for (dst, &v) in input.iter_mut().zip(s) {
                *dst = v - mu;
            }
            fft.process_with_scratch(&mut input, &mut full, &mut scratch)
                .map_err(fft_error)?;
            for ((dst, &v), &keep) in input.iter_mut().zip(s).zip(&mask) {
                *dst = if keep { v - mu } else { 0.0 };
            }
            fft.process_with_scratch(&mut input, &mut masked, &mut scratch)
                .map_err(fft_error)?;
            let (whole, up) = if c == 0 {
                (&mut out.x, &mut out.x_up)
            } else {
                (&mut out.y, &mut out.y_up)
            };
            for (i, &k) in harmonics.iter().enumerate() {
                let b = k as usize * q;
                whole[j * kh + i] = full[b];
                up[j * kh + i] = masked[b];
            }
        }
    }
    Ok(out)
}

/// Two complex FFTs of length L/2 per segment (one cycle per segment, L even, odd bins).
pub fn half_cycles(
    coil: &[f64],
    det: &[f64],
    m: usize,
    seg_len: usize,
    harmonics: &[u32],
    start: f64,
) -> Result<SegmentSpectra, ResponseError> {
    let h = seg_len / 2;
    // First sample of the rising half: o ∈ [start, start + L/2) cyclically.
    let s = (start.ceil().rem_euclid(seg_len as f64) as usize) % seg_len;
    let mut planner = rustfft::FftPlanner::<f64>::new();
    let fft = planner.plan_fft_forward(h);
    let mut scratch = vec![Complex64::new(0.0, 0.0); fft.get_inplace_scratch_len()];
    // e^{−2πiu/L} = c − i s, as two real tables (so that the modulation vectorises).
    let (cos, sin): (Vec<f64>, Vec<f64>) = (0..h)
        .map(|u| {
            let a = core::f64::consts::TAU * u as f64 / seg_len as f64;
            (a.cos(), a.sin())
        })
        .unzip();
    let mut rising = vec![Complex64::new(0.0, 0.0); h];
    let mut falling = rising.clone();
    let kh = harmonics.len();
    let zero = Complex64::new(0.0, 0.0);
    let mut out = SegmentSpectra {
        x: vec![zero; m * kh],
        x_up: vec![zero; m * kh],
        y: vec![zero; m * kh],
        y_up: vec![zero; m * kh],
        coil_mean_sum: 0.0,
    };
    let half_i = Complex64::new(0.0, -0.5);
    for j in 0..m {
        let xs = &coil[j * seg_len..(j + 1) * seg_len];
        let ys = &det[j * seg_len..(j + 1) * seg_len];
        let (mx, my) = (mean(xs), mean(ys));
        out.coil_mean_sum += mx;
        // Half cycle starting at offset `from`, cyclic within the segment: two contiguous
        // runs (so that the loops vectorise).
        let fill = |buf: &mut [Complex64], from: usize| {
            let first = (seg_len - from).min(h);
            let runs = [(0, from, first), (first, 0, h - first)];
            for (at, src, len) in runs {
                let dst = &mut buf[at..at + len];
                let (c, sn) = (&cos[at..at + len], &sin[at..at + len]);
                let (x, y) = (&xs[src..src + len], &ys[src..src + len]);
                for i in 0..len {
                    let (a, b) = (x[i] - mx, y[i] - my);
                    // (a + ib)(c − is)
                    dst[i] = Complex64::new(a * c[i] + b * sn[i], b * c[i] - a * sn[i]);
                }
            }
        };
        fill(&mut rising, s);
        fill(&mut falling, (s + h) % seg_len);
        fft.process_with_scratch(&mut rising, &mut scratch);
        fft.process_with_scratch(&mut falling, &mut scratch);
        for (i, &k) in harmonics.iter().enumerate() {
            let jj = (k as usize - 1) / 2;
            let mirror = h - 1 - jj;
            let (ra, rb) = (rising[jj], rising[mirror].conj());
            let (fa, fb) = (falling[jj], falling[mirror].conj());
            let (xu, yu) = (0.5 * (ra + rb), half_i * (ra - rb));
            let (xd, yd) = (0.5 * (fa + fb), half_i * (fa - fb));
            out.x[j * kh + i] = xu - xd;
            out.x_up[j * kh + i] = xu;
            out.y[j * kh + i] = yu - yd;
            out.y_up[j * kh + i] = yu;
        }
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The fast path against the slow, obvious one, on arbitrary data, for every offset of
    /// the rising half (including ones that wrap around the segment).
    #[test]
    fn half_cycles_agree_with_the_general_path() {
        let seg = 40;
        let m = 3;
        let n = seg * m;
        let coil: Vec<f64> = (0..n)
            .map(|i| ((i * 7919) % 23) as f64 * 0.1 - 1.0)
            .collect();
        let det: Vec<f64> = (0..n).map(|i| ((i * 104_729) % 31) as f64 - 15.0).collect();
        let harmonics = [1u32, 3, 5, 9, 19];
        for start in [-2.5, 0.0, 3.2, 17.0, 39.9] {
            let g = general(&coil, &det, m, seg, 1, &harmonics, start, seg as f64).unwrap();
            let h = half_cycles(&coil, &det, m, seg, &harmonics, start).unwrap();
            assert!((g.coil_mean_sum - h.coil_mean_sum).abs() < 1e-12);
            for i in 0..m * harmonics.len() {
                // The fast path omits a common phase; ratios and magnitudes agree.
                let close = |a: Complex64, b: Complex64| (a - b).norm() < 1e-9 * (1.0 + a.norm());
                assert!(close(g.y[i] / g.x[i], h.y[i] / h.x[i]), "{start} {i}");
                assert!(close(g.y_up[i] / g.x_up[i], h.y_up[i] / h.x_up[i]));
                let (gd, hd) = (
                    (g.y[i] - g.y_up[i]) / (g.x[i] - g.x_up[i]),
                    (h.y[i] - h.y_up[i]) / (h.x[i] - h.x_up[i]),
                );
                assert!(close(gd, hd));
                assert!((g.x[i].norm() - h.x[i].norm()).abs() < 1e-9);
                assert!((g.y_up[i].norm() - h.y_up[i].norm()).abs() < 1e-9);
            }
        }
    }
}
