//! Per-segment spectra of the coil current and the detector signal at the odd harmonics:
//! over the whole segment, and over the half cycle that starts just before the rising edge.
//!
//! Each segment (length L, its mean removed) gives, at each harmonic bin b,
//! `X(b) = Σ_o x_o e^{−2πi b o/L}` (unnormalised, as realfft), `X↑(b)` the same sum over the
//! rising half `o ∈ [s, s + L/2)` (cyclically), and likewise Y, Y↑.
//!
//! Three implementations, which agree to rounding (tested):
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
//!
//!   Only a few bins of each length-h (h = L/2) transform are needed (2·K of h: the K
//!   harmonics and their mirrors), so the transform is **pruned** (decimation in time):
//!   with h = P·Q and u = Q·n1 + n2, `Z(b) = Σ_{n2<Q} e^{−2πi n2 b/h} F_{n2}(b mod P)`, where
//!   `F_{n2}` is the length-P FFT of the row `z(Q·n1 + n2)`, n1 < P. That costs Q FFTs of
//!   length P (≈ h log P instead of h log h) and 2·K·Q complex multiply-adds; P is the
//!   divisor of h that minimises a cost model measured on rustfft (P = h, Q = 1 is the full
//!   FFT). The modulated half cycle is formed contiguously (vectorised), then copied into
//!   rows; the pruning sums take four bins at a time over all rows, with their
//!   accumulators in registers.
//! * **columns** (the half cycle a multiple of 25 samples, as for 10 Hz at 10 kHz): the
//!   same transforms decimated the other way, h = P·25, u = n1 + P·n2, so that the half
//!   cycle stays in its natural order as 25 rows of P: 25-point DFTs down the columns (two
//!   radix-5 stages, written out, running along whole rows and vectorised across them),
//!   then one dot product of length P per bin ([`half_cycles_by_columns`]). No
//!   transposition and no FFT library call; 1.3× faster than the pruned FFTs at L = 1000.
//!   Used whenever it applies.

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
    /// Sum over segments of the coil current's segment mean (A), in segment order.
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

/// Fewest samples per worker thread: below this, a thread costs more than it saves.
/// Measured on this project's 2-core machine: at 10⁵ samples one thread was faster (waking
/// the second core costs more than it saves), at 10⁶ two threads took 0.63 of the time.
pub const MIN_SAMPLES_PER_THREAD: usize = 200_000;

/// Threads to use for `samples` samples: `Some(n)` asks for exactly `n` (at least 1);
/// `None` chooses: every core the system offers, but no more than one per
/// [`MIN_SAMPLES_PER_THREAD`] samples.
pub fn worker_threads(requested: Option<usize>, samples: usize) -> usize {
    match requested {
        Some(n) => n.max(1),
        None => std::thread::available_parallelism()
            .map(std::num::NonZeroUsize::get)
            .unwrap_or(1)
            .clamp(1, (samples / MIN_SAMPLES_PER_THREAD).max(1)),
    }
}

/// The output of segments `j0 .. j0 + count`: `count * kh` values in each spectrum and one
/// coil mean per segment.
struct Chunk<'a> {
    j0: usize,
    x: &'a mut [Complex64],
    x_up: &'a mut [Complex64],
    y: &'a mut [Complex64],
    y_up: &'a mut [Complex64],
    coil_means: &'a mut [f64],
}

/// The first `n` values of `*v`, leaving the rest in `*v`.
fn take<'a, T>(v: &mut &'a mut [T], n: usize) -> &'a mut [T] {
    let (head, rest) = std::mem::take(v).split_at_mut(n);
    *v = rest;
    head
}

/// Split the `m` segments into `threads` contiguous chunks, run `work` on each (the first
/// on the calling thread, the others on scoped threads), and assemble the result. Every segment is computed by the
/// same code whatever the split, and the coil means are summed in segment order, so the
/// result does not depend on the number of threads, bit for bit.
fn by_chunks<F>(
    m: usize,
    kh: usize,
    threads: usize,
    work: F,
) -> Result<SegmentSpectra, ResponseError>
where
    F: Fn(Chunk<'_>) -> Result<(), ResponseError> + Sync,
{
    let zero = Complex64::new(0.0, 0.0);
    let mut out = SegmentSpectra {
        x: vec![zero; m * kh],
        x_up: vec![zero; m * kh],
        y: vec![zero; m * kh],
        y_up: vec![zero; m * kh],
        coil_mean_sum: 0.0,
    };
    let mut coil_means = vec![0.0; m];
    let per = m.div_ceil(threads.max(1)).max(1);
    let mut chunks = Vec::new();
    {
        let (mut x, mut x_up) = (&mut out.x[..], &mut out.x_up[..]);
        let (mut y, mut y_up) = (&mut out.y[..], &mut out.y_up[..]);
        let mut means = &mut coil_means[..];
        let mut j0 = 0;
        while j0 < m {
            let count = per.min(m - j0);
            let c = count * kh;
            let (cx, cxu) = (take(&mut x, c), take(&mut x_up, c));
            let (cy, cyu) = (take(&mut y, c), take(&mut y_up, c));
            let cm = take(&mut means, count);
            chunks.push(Chunk {
                j0,
                x: cx,
                x_up: cxu,
                y: cy,
                y_up: cyu,
                coil_means: cm,
            });
            j0 += count;
        }
    }
    // The first chunk on this thread, the others (if any) on new ones.
    let work = &work;
    let mut chunks = chunks.into_iter();
    let here = chunks.next();
    std::thread::scope(|scope| {
        let handles: Vec<_> = chunks
            .map(|chunk| scope.spawn(move || work(chunk)))
            .collect();
        let mine = here.map_or(Ok(()), work);
        handles.into_iter().try_for_each(|h| {
            h.join().unwrap_or_else(|_| {
                Err(ResponseError::FitFailed {
                    detail: "a spectrum worker thread failed".into(),
                })
            })
        })?;
        mine
    })?;
    out.coil_mean_sum = coil_means.iter().fold(0.0, |acc, &v| acc + v);
    Ok(out)
}

/// The spectra of `m` segments of `seg_len` samples (`q` cycles each) at the bins `k q` of
/// `harmonics`; the rising half of each cycle starts at `start` samples (fractional) into
/// the cycle of `n_cycle` samples. Work is split over `threads` threads by segment.
#[allow(clippy::too_many_arguments)]
pub fn segment_spectra(
    coil: &[f64],
    det: &[f64],
    m: usize,
    seg_len: usize,
    q: usize,
    harmonics: &[u32],
    start: f64,
    n_cycle: f64,
    threads: usize,
) -> Result<SegmentSpectra, ResponseError> {
    if q == 1 && seg_len % 2 == 0 && harmonics.iter().all(|k| k % 2 == 1) {
        if (seg_len / 2) % COLUMN_LENGTH == 0 {
            half_cycles_by_columns(coil, det, m, seg_len, harmonics, start, threads)
        } else {
            half_cycles(coil, det, m, seg_len, harmonics, start, threads, None)
        }
    } else {
        general(coil, det, m, seg_len, q, harmonics, start, n_cycle, threads)
    }
}

/// Four real FFTs of length L per segment (any segment).
#[allow(clippy::too_many_arguments)]
pub fn general(
    coil: &[f64],
    det: &[f64],
    m: usize,
    seg_len: usize,
    q: usize,
    harmonics: &[u32],
    start: f64,
    n_cycle: f64,
    threads: usize,
) -> Result<SegmentSpectra, ResponseError> {
    let half = 0.5 * n_cycle;
    let mask: Vec<bool> = (0..seg_len)
        .map(|o| (o as f64 - start).rem_euclid(n_cycle) < half)
        .collect();
    let mut planner = RealFftPlanner::<f64>::new();
    let fft = planner.plan_fft_forward(seg_len);
    let kh = harmonics.len();
    by_chunks(m, kh, threads, |chunk| {
        let mut input = fft.make_input_vec();
        let mut scratch = fft.make_scratch_vec();
        let mut full = fft.make_output_vec();
        let mut masked = fft.make_output_vec();
        for (jl, mean_out) in chunk.coil_means.iter_mut().enumerate() {
            let j = chunk.j0 + jl;
            let range = j * seg_len..(j + 1) * seg_len;
            if kh == 0 {
                *mean_out = mean(&coil[range]);
                continue;
            }
            for (c, signal) in [coil, det].into_iter().enumerate() {
                let s = &signal[range.clone()];
                let mu = mean(s);
                if c == 0 {
                    *mean_out = mu;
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
                    (&mut *chunk.x, &mut *chunk.x_up)
                } else {
                    (&mut *chunk.y, &mut *chunk.y_up)
                };
                for (i, &k) in harmonics.iter().enumerate() {
                    let b = k as usize * q;
                    whole[jl * kh + i] = full[b];
                    up[jl * kh + i] = masked[b];
                }
            }
        }
        Ok(())
    })
}

/// Largest prime factor of `n` (1 for `n ≤ 1`).
fn largest_prime_factor(mut n: usize) -> usize {
    let mut largest = 1;
    let mut d = 2;
    while d * d <= n {
        while n % d == 0 {
            largest = d;
            n /= d;
        }
        d += 1;
    }
    largest.max(if n > 1 { n } else { 1 })
}

/// Estimated cost (ns, on rustfft's AVX kernels: ≈ 1.07 ns per point and factor of two of
/// the FFT, ≈ 1.8 ns per complex multiply-add of the pruning sums) of one length-`h`
/// transform at `bins` bins with inner FFTs of length `p`. Lengths with a prime factor
/// beyond rustfft's hand-written butterflies (> 31) take a generic algorithm, ≈ 3× slower.
fn pruned_cost_ns(h: usize, p: usize, bins: usize) -> f64 {
    let fft = 1.07 * h as f64 * (p as f64).log2().max(1.0);
    let fft = if largest_prime_factor(p) > 31 {
        3.0 * fft
    } else {
        fft
    };
    let sums = if p == h {
        0.0
    } else {
        1.8 * (bins * (h / p)) as f64
    };
    fft + sums
}

/// The inner FFT length P (a divisor of `h`) that minimises [`pruned_cost_ns`].
pub fn pruned_length(h: usize, bins: usize) -> usize {
    (2..=h)
        .filter(|p| h % p == 0)
        .map(|p| (p, pruned_cost_ns(h, p, bins)))
        .fold(
            (h, f64::INFINITY),
            |best, c| if c.1 < best.1 { c } else { best },
        )
        .0
}

/// First sample of the rising half cycle: o ∈ [start, start + L/2) cyclically.
fn rising_offset(start: f64, seg_len: usize) -> usize {
    (start.ceil().rem_euclid(seg_len as f64) as usize) % seg_len
}

/// Segment `j` of `seg_len` samples of both signals, with their means.
fn segment<'a>(
    coil: &'a [f64],
    det: &'a [f64],
    j: usize,
    seg_len: usize,
) -> (&'a [f64], &'a [f64], f64, f64) {
    let xs = &coil[j * seg_len..(j + 1) * seg_len];
    let ys = &det[j * seg_len..(j + 1) * seg_len];
    (xs, ys, mean(xs), mean(ys))
}

/// `e^{−2πiu/L} = c − i s` for u < L/2, as two real tables (so that the modulation
/// vectorises). Half of it by symmetry: the angle at h − u is π minus the angle at u.
fn modulation(seg_len: usize) -> (Vec<f64>, Vec<f64>) {
    let h = seg_len / 2;
    let (mut cos, mut sin) = (vec![0.0; h], vec![0.0; h]);
    for u in 0..=h / 2 {
        if u >= h {
            break;
        }
        let a = core::f64::consts::TAU * u as f64 / seg_len as f64;
        (cos[u], sin[u]) = (a.cos(), a.sin());
        if u > 0 && h - u > h / 2 {
            (cos[h - u], sin[h - u]) = (-cos[u], sin[u]);
        }
    }
    (cos, sin)
}

/// The bins of the length-h transforms: harmonic i at `jj = (k − 1)/2` and its mirror
/// `h − 1 − jj` (`[2i]` and `[2i + 1]`).
fn half_cycle_bins(harmonics: &[u32], h: usize) -> Vec<usize> {
    harmonics
        .iter()
        .flat_map(|&k| {
            let jj = (k as usize - 1) / 2;
            [jj, h - 1 - jj]
        })
        .collect()
}

/// The rising- and falling-half transforms at the bins, in the order of
/// [`half_cycle_bins`], into the segment's spectra (`[jl * kh + i]` of the chunk): the coil
/// current is the real part and the detector the imaginary part of the transformed
/// sequence, separated by the conjugate symmetry of real data at the mirrored bins.
fn separate(up: &[Complex64], down: &[Complex64], kh: usize, jl: usize, chunk: &mut Chunk<'_>) {
    let half_i = Complex64::new(0.0, -0.5);
    for i in 0..kh {
        let (ra, rb) = (up[2 * i], up[2 * i + 1].conj());
        let (fa, fb) = (down[2 * i], down[2 * i + 1].conj());
        let (xu, yu) = (0.5 * (ra + rb), half_i * (ra - rb));
        let (xd, yd) = (0.5 * (fa + fb), half_i * (fa - fb));
        let at = jl * kh + i;
        chunk.x[at] = xu - xd;
        chunk.x_up[at] = xu;
        chunk.y[at] = yu - yd;
        chunk.y_up[at] = yu;
    }
}

/// Two pruned complex transforms of length L/2 per segment (one cycle per segment, L even,
/// odd bins), with inner FFTs of length `inner`, which must divide L/2 (`L/2`: the full
/// FFT); `None`: the length from [`pruned_length`].
#[allow(clippy::too_many_arguments)]
pub fn half_cycles(
    coil: &[f64],
    det: &[f64],
    m: usize,
    seg_len: usize,
    harmonics: &[u32],
    start: f64,
    threads: usize,
    inner: Option<usize>,
) -> Result<SegmentSpectra, ResponseError> {
    let p = inner.unwrap_or_else(|| pruned_length(seg_len / 2, 2 * harmonics.len()));
    let h = seg_len / 2;
    if p == 0 || h % p != 0 {
        return Err(ResponseError::FitFailed {
            detail: format!("pruned FFT: inner length {p} does not divide {h}"),
        });
    }
    let q = h / p;
    let s = rising_offset(start, seg_len);
    let mut planner = rustfft::FftPlanner::<f64>::new();
    let fft = planner.plan_fft_forward(p);
    let (cos, sin) = modulation(seg_len);
    let kh = harmonics.len();
    let bins = half_cycle_bins(harmonics, h);
    // Twiddles e^{−2πi n2 b/h}, row-major (`[n2 * bins + o]`), from the modulation table:
    // e^{−2πi r/h} = e^{−2πi (2r)/L}, and e^{−iπ} = −1.
    let twiddles: Vec<Complex64> = (0..q)
        .flat_map(|n2| {
            let (cos, sin) = (&cos, &sin);
            bins.iter().map(move |&b| {
                let r2 = 2 * ((n2 * b) % h);
                if r2 < h {
                    Complex64::new(cos[r2], -sin[r2])
                } else {
                    Complex64::new(-cos[r2 - h], sin[r2 - h])
                }
            })
        })
        .collect();
    // The bins padded to whole groups of four (zero twiddles: no contribution), so that
    // the pruning sums keep four bins' accumulators in registers.
    const GROUP: usize = 4;
    let nb = bins.len().div_ceil(GROUP) * GROUP;
    let mut residues: Vec<usize> = bins.iter().map(|&b| b % p).collect();
    residues.resize(nb, 0);
    let twiddles: Vec<Complex64> = twiddles
        .chunks_exact(bins.len().max(1))
        .flat_map(|row| {
            row.iter().copied().chain(std::iter::repeat_n(
                Complex64::new(0.0, 0.0),
                nb - bins.len(),
            ))
        })
        .collect();
    by_chunks(m, kh, threads, |mut chunk| {
        let mut scratch = vec![Complex64::new(0.0, 0.0); fft.get_inplace_scratch_len()];
        let mut rising = vec![Complex64::new(0.0, 0.0); h];
        let mut falling = rising.clone();
        let mut z = if q > 1 { rising.clone() } else { Vec::new() };
        let mut at_bins = vec![Complex64::new(0.0, 0.0); 2 * nb];
        for jl in 0..chunk.coil_means.len() {
            let (xs, ys, mx, my) = segment(coil, det, chunk.j0 + jl, seg_len);
            chunk.coil_means[jl] = mx;
            if kh == 0 {
                continue;
            }
            // The half cycle starting at offset `from` (cyclic within the segment), mean
            // removed and modulated, in two contiguous runs (so that the loops vectorise);
            // then, when pruning, rearranged into rows: row n2 holds u = Q·n1 + n2.
            let fill = |buf: &mut [Complex64], z: &mut [Complex64], from: usize| {
                let first = (seg_len - from).min(h);
                let runs = [(0, from, first), (first, 0, h - first)];
                let dst_all = if q == 1 { &mut *buf } else { &mut *z };
                for (at, src, len) in runs {
                    let dst = &mut dst_all[at..at + len];
                    let (c, sn) = (&cos[at..at + len], &sin[at..at + len]);
                    let (x, y) = (&xs[src..src + len], &ys[src..src + len]);
                    for ((d, (&c, &sn)), (&x, &y)) in
                        dst.iter_mut().zip(c.iter().zip(sn)).zip(x.iter().zip(y))
                    {
                        let (a, b) = (x - mx, y - my);
                        // (a + ib)(c − is)
                        *d = Complex64::new(a * c + b * sn, b * c - a * sn);
                    }
                }
                if q > 1 {
                    // Read in order, write with stride P: u = Q·n1 + n2 goes to n2·P + n1.
                    for (n1, run) in z.chunks_exact(q).enumerate() {
                        let mut at = n1;
                        for v in run {
                            buf[at] = *v;
                            at += p;
                        }
                    }
                }
            };
            fill(&mut rising, &mut z, s);
            fill(&mut falling, &mut z, (s + h) % seg_len);
            for (buf, out) in [&mut rising, &mut falling]
                .into_iter()
                .zip(at_bins.chunks_mut(nb))
            {
                // Q FFTs of length P, one per row (rustfft transforms each chunk of P).
                fft.process_with_scratch(buf, &mut scratch);
                // Four bins at a time over all rows, their sums in registers (in row order,
                // as a plain double loop would add them).
                for ((acc_out, res), o0) in out
                    .chunks_exact_mut(GROUP)
                    .zip(residues.chunks_exact(GROUP))
                    .zip((0..nb).step_by(GROUP))
                {
                    let mut acc = [Complex64::new(0.0, 0.0); GROUP];
                    for (row, w) in buf.chunks_exact(p).zip(twiddles.chunks_exact(nb)) {
                        let w = &w[o0..o0 + GROUP];
                        for t in 0..GROUP {
                            let v = row[res[t]];
                            let w = w[t];
                            acc[t] += Complex64::new(
                                w.re * v.re - w.im * v.im,
                                w.re * v.im + w.im * v.re,
                            );
                        }
                    }
                    acc_out.copy_from_slice(&acc);
                }
            }
            let (up, down) = at_bins.split_at(nb);
            separate(up, down, kh, jl, &mut chunk);
        }
        Ok(())
    })
}

/// Length of the column transforms of [`half_cycles_by_columns`].
pub const COLUMN_LENGTH: usize = 25;

/// One 5-point DFT, `X_k = Σ_j x_j e^{−2πi jk/5}`, of complex values given as real and
/// imaginary parts (the usual symmetric form: 16 multiplications, 34 additions).
#[inline(always)]
fn dft5(xr: [f64; 5], xi: [f64; 5]) -> ([f64; 5], [f64; 5]) {
    const C1: f64 = 0.309_016_994_374_947_45; // cos 2π/5
    const C2: f64 = -0.809_016_994_374_947_5; // cos 4π/5
    const S1: f64 = 0.951_056_516_295_153_5; // sin 2π/5
    const S2: f64 = 0.587_785_252_292_473_1; // sin 4π/5
    let (t1r, t1i) = (xr[1] + xr[4], xi[1] + xi[4]);
    let (t2r, t2i) = (xr[2] + xr[3], xi[2] + xi[3]);
    let (t3r, t3i) = (xr[1] - xr[4], xi[1] - xi[4]);
    let (t4r, t4i) = (xr[2] - xr[3], xi[2] - xi[3]);
    let (a1r, a1i) = (xr[0] + C1 * t1r + C2 * t2r, xi[0] + C1 * t1i + C2 * t2i);
    let (a2r, a2i) = (xr[0] + C2 * t1r + C1 * t2r, xi[0] + C2 * t1i + C1 * t2i);
    let (b1r, b1i) = (S1 * t3r + S2 * t4r, S1 * t3i + S2 * t4i);
    let (b2r, b2i) = (S2 * t3r - S1 * t4r, S2 * t3i - S1 * t4i);
    // X1 = a1 − i b1, X4 = a1 + i b1, X2 = a2 − i b2, X3 = a2 + i b2
    (
        [
            xr[0] + t1r + t2r,
            a1r + b1i,
            a2r + b2i,
            a2r - b2i,
            a1r - b1i,
        ],
        [
            xi[0] + t1i + t2i,
            a1i - b1r,
            a2i - b2r,
            a2i + b2r,
            a1i + b1r,
        ],
    )
}

/// `Σ (a + ib)(c + id)` over the elements, in four independent partial sums per part (so
/// that it vectorises; a single running sum is one chain of dependent additions).
#[inline]
fn dot(ar: &[f64], ai: &[f64], br: &[f64], bi: &[f64]) -> Complex64 {
    let (mut sr, mut si) = ([0.0f64; 4], [0.0f64; 4]);
    let blocks = (ar.chunks_exact(4).zip(ai.chunks_exact(4)))
        .zip(br.chunks_exact(4).zip(bi.chunks_exact(4)));
    for ((a, b), (c, d)) in blocks {
        for l in 0..4 {
            sr[l] += a[l] * c[l] - b[l] * d[l];
            si[l] += a[l] * d[l] + b[l] * c[l];
        }
    }
    let n = ar.len().min(ai.len()).min(br.len()).min(bi.len());
    for k in n / 4 * 4..n {
        let (a, b, c, d) = (ar[k], ai[k], br[k], bi[k]);
        sr[0] += a * c - b * d;
        si[0] += a * d + b * c;
    }
    Complex64::new(
        (sr[0] + sr[1]) + (sr[2] + sr[3]),
        (si[0] + si[1]) + (si[2] + si[3]),
    )
}

/// One radix-5 stage along rows of `p` values: inputs the five rows `first + stride·a`
/// (a < 5) of `(xr, xi)`, outputs their 5-point DFT times the twiddles `w`, as five
/// consecutive rows of `out`. Kept out of line so that the input and the output are
/// separate arguments (which the compiler knows not to overlap, so the loop vectorises
/// across the row).
#[inline(never)]
fn radix5_rows(
    xr: &[f64],
    xi: &[f64],
    p: usize,
    (first, stride): (usize, usize),
    (or, oi): (&mut [f64], &mut [f64]),
    w: [(f64, f64); 5],
) {
    let ([r0, r1, r2, r3, r4], [i0, i1, i2, i3, i4]) =
        (rows5(xr, p, first, stride), rows5(xi, p, first, stride));
    let [or0, or1, or2, or3, or4] = rows5_mut(or, p, 0);
    let [oi0, oi1, oi2, oi3, oi4] = rows5_mut(oi, p, 0);
    // Every row exactly p long, so that the loop needs no bounds checks.
    let (r0, r1, r2, r3, r4) = (&r0[..p], &r1[..p], &r2[..p], &r3[..p], &r4[..p]);
    let (i0, i1, i2, i3, i4) = (&i0[..p], &i1[..p], &i2[..p], &i3[..p], &i4[..p]);
    let (or0, or1, or2, or3, or4) = (
        &mut or0[..p],
        &mut or1[..p],
        &mut or2[..p],
        &mut or3[..p],
        &mut or4[..p],
    );
    let (oi0, oi1, oi2, oi3, oi4) = (
        &mut oi0[..p],
        &mut oi1[..p],
        &mut oi2[..p],
        &mut oi3[..p],
        &mut oi4[..p],
    );
    for n in 0..p {
        let (yr, yi) = dft5(
            [r0[n], r1[n], r2[n], r3[n], r4[n]],
            [i0[n], i1[n], i2[n], i3[n], i4[n]],
        );
        let tw = |k: usize| {
            (
                yr[k] * w[k].0 - yi[k] * w[k].1,
                yr[k] * w[k].1 + yi[k] * w[k].0,
            )
        };
        (or0[n], oi0[n]) = tw(0);
        (or1[n], oi1[n]) = tw(1);
        (or2[n], oi2[n]) = tw(2);
        (or3[n], oi3[n]) = tw(3);
        (or4[n], oi4[n]) = tw(4);
    }
}

/// Five rows of `p` values starting at row `first` with a stride of `stride` rows.
#[inline(always)]
fn rows5(v: &[f64], p: usize, first: usize, stride: usize) -> [&[f64]; 5] {
    core::array::from_fn(|a| &v[(first + stride * a) * p..(first + stride * a + 1) * p])
}

/// Five consecutive mutable rows of `p` values starting at row `first`.
#[inline(always)]
fn rows5_mut(v: &mut [f64], p: usize, first: usize) -> [&mut [f64]; 5] {
    let block = &mut v[first * p..(first + 5) * p];
    let (r0, rest) = block.split_at_mut(p);
    let (r1, rest) = rest.split_at_mut(p);
    let (r2, rest) = rest.split_at_mut(p);
    let (r3, r4) = rest.split_at_mut(p);
    [r0, r1, r2, r3, r4]
}

/// The half-cycle transforms of [`half_cycles`] for `L/2 = h` divisible by
/// [`COLUMN_LENGTH`] = 25, by a decimation that needs no transposition: with h = P·25 and
/// u = n1 + P·n2, `Z(b) = Σ_{n1<P} e^{−2πi n1 b/h} G_{n1}(b mod 25)`, where `G_{n1}` is the
/// 25-point DFT over n2 of the column `z(n1 + P·n2)`. The half cycle is laid out in its
/// natural order as 25 rows of P (real and imaginary parts apart), so the column DFTs (two
/// radix-5 stages with their twiddles, `n2 = 5a + c`, `b2 = k1 + 5 k2`) run along whole
/// rows, vectorised across the P columns; the final sums are dot products of length P at
/// the K harmonics and their mirrors. Agrees with the general path to rounding (tested).
pub fn half_cycles_by_columns(
    coil: &[f64],
    det: &[f64],
    m: usize,
    seg_len: usize,
    harmonics: &[u32],
    start: f64,
    threads: usize,
) -> Result<SegmentSpectra, ResponseError> {
    const Q: usize = COLUMN_LENGTH;
    let h = seg_len / 2;
    if seg_len % 2 != 0 || h == 0 || h % Q != 0 {
        return Err(ResponseError::FitFailed {
            detail: format!("column transforms: half cycle {h} is not a multiple of {Q}"),
        });
    }
    let p = h / Q;
    let s = rising_offset(start, seg_len);
    let (cos, sin) = modulation(seg_len);
    let kh = harmonics.len();
    let bins = half_cycle_bins(harmonics, h);
    // Twiddles between the two radix-5 stages, e^{−2πi c k1/25} (index c·5 + k1).
    let tw25: Vec<(f64, f64)> = (0..Q)
        .map(|ck| {
            let a = core::f64::consts::TAU * ((ck / 5) * (ck % 5)) as f64 / Q as f64;
            (a.cos(), -a.sin())
        })
        .collect();
    // The final sums' weights e^{−2πi n1 b/h}, per bin, real and imaginary parts apart, and
    // the row of G that holds b mod 25 (G is stored as rows k1·5 + k2 for b2 = k1 + 5 k2).
    let (wr, wi): (Vec<f64>, Vec<f64>) = bins
        .iter()
        .flat_map(|&b| {
            (0..p).map(move |n1| {
                let a = core::f64::consts::TAU * ((n1 * b) % h) as f64 / h as f64;
                (a.cos(), -a.sin())
            })
        })
        .unzip();
    let g_row: Vec<usize> = bins
        .iter()
        .map(|&b| {
            let b2 = b % Q;
            (b2 % 5) * 5 + b2 / 5
        })
        .collect();
    by_chunks(m, kh, threads, |mut chunk| {
        let (mut zr, mut zi) = (vec![0.0f64; h], vec![0.0f64; h]);
        let (mut tr, mut ti) = (vec![0.0f64; h], vec![0.0f64; h]);
        let (mut gr, mut gi) = (vec![0.0f64; h], vec![0.0f64; h]);
        let mut at_bins = vec![Complex64::new(0.0, 0.0); 2 * bins.len()];
        for jl in 0..chunk.coil_means.len() {
            let (xs, ys, mx, my) = segment(coil, det, chunk.j0 + jl, seg_len);
            chunk.coil_means[jl] = mx;
            if kh == 0 {
                continue;
            }
            for (half, from) in [s, (s + h) % seg_len].into_iter().enumerate() {
                // The half cycle in its natural order, mean removed and modulated (two runs:
                // it may wrap around the segment's end).
                let first = (seg_len - from).min(h);
                for (at, src, len) in [(0, from, first), (first, 0, h - first)] {
                    let (r, i) = (&mut zr[at..at + len], &mut zi[at..at + len]);
                    let (c, sn) = (&cos[at..at + len], &sin[at..at + len]);
                    let (x, y) = (&xs[src..src + len], &ys[src..src + len]);
                    for ((((r, i), (&c, &sn)), &x), &y) in r
                        .iter_mut()
                        .zip(i.iter_mut())
                        .zip(c.iter().zip(sn))
                        .zip(x)
                        .zip(y)
                    {
                        let (a, b) = (x - mx, y - my);
                        // (a + ib)(c − is)
                        *r = a * c + b * sn;
                        *i = b * c - a * sn;
                    }
                }
                // First radix-5 stage over a (rows 5a + c), times e^{−2πi c k1/25}, into
                // rows c·5 + k1 of T; the second over c (rows c·5 + k1 of T) into rows
                // k1·5 + k2 of G.
                for c in 0..5 {
                    let w: [(f64, f64); 5] = core::array::from_fn(|k1| tw25[5 * c + k1]);
                    let (or, oi) = (&mut tr[5 * c * p..], &mut ti[5 * c * p..]);
                    radix5_rows(&zr, &zi, p, (c, 5), (&mut or[..5 * p], &mut oi[..5 * p]), w);
                }
                for k1 in 0..5 {
                    let (or, oi) = (&mut gr[5 * k1 * p..], &mut gi[5 * k1 * p..]);
                    let one = [(1.0, 0.0); 5];
                    radix5_rows(
                        &tr,
                        &ti,
                        p,
                        (k1, 5),
                        (&mut or[..5 * p], &mut oi[..5 * p]),
                        one,
                    );
                }
                // Z(b) = Σ_{n1} G_{n1}(b mod 25) e^{−2πi n1 b/h}.
                let out = &mut at_bins[half * bins.len()..(half + 1) * bins.len()];
                for (o, (z, &row)) in out.iter_mut().zip(&g_row).enumerate() {
                    let (rr, ri) = (&gr[row * p..(row + 1) * p], &gi[row * p..(row + 1) * p]);
                    let (w_r, w_i) = (&wr[o * p..(o + 1) * p], &wi[o * p..(o + 1) * p]);
                    *z = dot(rr, ri, w_r, w_i);
                }
            }
            let (up, down) = at_bins.split_at(bins.len());
            separate(up, down, kh, jl, &mut chunk);
        }
        Ok(())
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Arbitrary coil and detector data of `n` samples.
    fn arbitrary(n: usize) -> (Vec<f64>, Vec<f64>) {
        let coil = (0..n)
            .map(|i| ((i * 7919) % 23) as f64 * 0.1 - 1.0)
            .collect();
        let det = (0..n).map(|i| ((i * 104_729) % 31) as f64 - 15.0).collect();
        (coil, det)
    }

    /// The fast path against the slow, obvious one, on arbitrary data, for every offset of
    /// the rising half (including ones that wrap around the segment) and every inner length
    /// P (every divisor of L/2, from the direct sum P = 1 to the full FFT P = L/2, and the
    /// cost model's choice).
    #[test]
    fn half_cycles_agree_with_the_general_path() {
        let cases: [(usize, usize, &[u32], &[f64]); 2] = [
            (40, 3, &[1, 3, 5, 9, 19], &[-2.5, 0.0, 3.2, 17.0, 39.9]),
            (60, 2, &[1, 3, 5, 11, 29], &[-2.5, 0.0, 7.7, 31.0, 59.9]),
        ];
        for (seg, m, harmonics, starts) in cases {
            let (coil, det) = arbitrary(seg * m);
            for &start in starts {
                let g = general(&coil, &det, m, seg, 1, harmonics, start, seg as f64, 1).unwrap();
                let divisors = (1..=seg / 2).filter(|p| (seg / 2) % p == 0);
                for p in divisors.map(Some).chain([None]) {
                    let h = half_cycles(&coil, &det, m, seg, harmonics, start, 1, p).unwrap();
                    assert!((g.coil_mean_sum - h.coil_mean_sum).abs() < 1e-12);
                    for i in 0..m * harmonics.len() {
                        // The fast path omits a common phase; ratios and magnitudes agree.
                        let close =
                            |a: Complex64, b: Complex64| (a - b).norm() < 1e-9 * (1.0 + a.norm());
                        assert!(close(g.y[i] / g.x[i], h.y[i] / h.x[i]), "{start} {p:?} {i}");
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
        let (coil, det) = arbitrary(120);
        let e = half_cycles(&coil, &det, 2, 60, &[1], 0.0, 1, Some(7)).unwrap_err();
        assert!(e.to_string().contains("does not divide"), "{e}");
    }

    /// The column transforms against the slow, obvious path, for half cycles of 25, 50 and
    /// 500 samples (P = 1, 2, 20), every kind of offset of the rising half, and the
    /// harmonics up to the mirror bins' meeting point; and their refusal of other lengths.
    #[test]
    fn column_transforms_agree_with_the_general_path() {
        let cases: [(usize, usize, &[u32], &[f64]); 3] = [
            (50, 3, &[1, 3, 5, 9, 23, 25], &[-2.5, 0.0, 3.2, 24.0, 49.9]),
            (100, 2, &[1, 3, 7, 11, 49], &[0.0, 7.7, 50.0, 99.9]),
            (
                1000,
                3,
                &[1, 3, 5, 13, 25, 101, 499],
                &[-0.4, 0.0, 62.5, 517.0, 999.9],
            ),
        ];
        for (seg, m, harmonics, starts) in cases {
            let (coil, det) = arbitrary(seg * m);
            for &start in starts {
                let g = general(&coil, &det, m, seg, 1, harmonics, start, seg as f64, 1).unwrap();
                let h = half_cycles_by_columns(&coil, &det, m, seg, harmonics, start, 1).unwrap();
                assert!((g.coil_mean_sum - h.coil_mean_sum).abs() < 1e-12);
                let close = |a: Complex64, b: Complex64| (a - b).norm() < 1e-9 * (1.0 + a.norm());
                for i in 0..m * harmonics.len() {
                    // A common phase is left out; ratios and magnitudes agree.
                    assert!(close(g.y[i] / g.x[i], h.y[i] / h.x[i]), "{seg} {start} {i}");
                    assert!(close(g.y_up[i] / g.x_up[i], h.y_up[i] / h.x_up[i]));
                    let (gd, hd) = (
                        (g.y[i] - g.y_up[i]) / (g.x[i] - g.x_up[i]),
                        (h.y[i] - h.y_up[i]) / (h.x[i] - h.x_up[i]),
                    );
                    assert!(close(gd, hd), "{seg} {start} {i}");
                    assert!((g.x[i].norm() - h.x[i].norm()).abs() < 1e-9 * (1.0 + g.x[i].norm()));
                    assert!(
                        (g.y_up[i].norm() - h.y_up[i].norm()).abs()
                            < 1e-9 * (1.0 + g.y_up[i].norm())
                    );
                }
                // The same as the pruned FFTs, to rounding, phase included.
                let f = half_cycles(&coil, &det, m, seg, harmonics, start, 1, None).unwrap();
                for i in 0..m * harmonics.len() {
                    assert!(
                        close(f.x[i], h.x[i]) && close(f.y_up[i], h.y_up[i]),
                        "{seg} {start} {i}"
                    );
                }
            }
        }
        // Threads change nothing, bit for bit.
        let (coil, det) = arbitrary(1000 * 7);
        let one = half_cycles_by_columns(&coil, &det, 7, 1000, &[1, 3, 9], 12.5, 1).unwrap();
        for threads in 2..5 {
            let more = half_cycles_by_columns(&coil, &det, 7, 1000, &[1, 3, 9], 12.5, threads);
            assert_eq!(more.unwrap(), one);
        }
        let (coil, det) = arbitrary(120);
        let e = half_cycles_by_columns(&coil, &det, 2, 60, &[1], 0.0, 1).unwrap_err();
        assert!(e.to_string().contains("multiple of 25"), "{e}");
    }

    /// The split over threads changes nothing, bit for bit, on either path.
    #[test]
    fn threads_do_not_change_the_result() {
        let (seg, m) = (40, 7);
        let (coil, det) = arbitrary(seg * m);
        let harmonics = [1u32, 3, 7];
        let one = half_cycles(&coil, &det, m, seg, &harmonics, 3.2, 1, None).unwrap();
        let gen_one = general(&coil, &det, m, seg, 1, &harmonics, 3.2, seg as f64, 1).unwrap();
        for threads in [2, 3, 7, 12] {
            let many = half_cycles(&coil, &det, m, seg, &harmonics, 3.2, threads, None).unwrap();
            assert_eq!(one, many, "{threads}");
            let g = general(&coil, &det, m, seg, 1, &harmonics, 3.2, seg as f64, threads).unwrap();
            assert_eq!(gen_one, g, "{threads}");
        }
        // No harmonics: the means alone.
        let none = half_cycles(&coil, &det, m, seg, &[], 0.0, 3, None).unwrap();
        assert!((none.coil_mean_sum - one.coil_mean_sum).abs() < 1e-12);
        assert!(none.x.is_empty());
    }

    #[test]
    fn worker_threads_respect_the_minimum_work() {
        assert_eq!(worker_threads(Some(8), 1000), 8);
        assert_eq!(worker_threads(Some(1), 10 * MIN_SAMPLES_PER_THREAD), 1);
        assert_eq!(worker_threads(None, MIN_SAMPLES_PER_THREAD - 1), 1);
        let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
        assert_eq!(worker_threads(None, 1000 * MIN_SAMPLES_PER_THREAD), cores);
    }

    #[test]
    fn the_cost_model_prunes_when_few_bins_are_needed() {
        // 13 harmonics of a 1000-sample cycle: 26 bins of 500.
        let p = pruned_length(500, 26);
        assert!(p < 500 && 500 % p == 0, "{p}");
        // Every bin needed: the full FFT.
        assert_eq!(pruned_length(64, 64), 64);
        assert_eq!(largest_prime_factor(500), 5);
        assert_eq!(largest_prime_factor(2 * 37), 37);
        assert_eq!(largest_prime_factor(1), 1);
    }
}
