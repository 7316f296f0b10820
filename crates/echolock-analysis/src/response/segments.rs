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
        half_cycles(coil, det, m, seg_len, harmonics, start, threads, None)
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
    // First sample of the rising half: o ∈ [start, start + L/2) cyclically.
    let s = (start.ceil().rem_euclid(seg_len as f64) as usize) % seg_len;
    let mut planner = rustfft::FftPlanner::<f64>::new();
    let fft = planner.plan_fft_forward(p);
    // e^{−2πiu/L} = c − i s, as two real tables (so that the modulation vectorises).
    // Half of it by symmetry: the angle at h − u is π minus the angle at u.
    let (mut cos, mut sin) = (vec![0.0; h], vec![0.0; h]);
    for u in 0..=h / 2 {
        let a = core::f64::consts::TAU * u as f64 / seg_len as f64;
        (cos[u], sin[u]) = (a.cos(), a.sin());
        if u > 0 && h - u > h / 2 {
            (cos[h - u], sin[h - u]) = (-cos[u], sin[u]);
        }
    }
    // The bins: harmonic i at `jj` and its mirror `h − 1 − jj`, with their residues mod P.
    let kh = harmonics.len();
    let bins: Vec<usize> = harmonics
        .iter()
        .flat_map(|&k| {
            let jj = (k as usize - 1) / 2;
            [jj, h - 1 - jj]
        })
        .collect();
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
    let half_i = Complex64::new(0.0, -0.5);
    by_chunks(m, kh, threads, |chunk| {
        let mut scratch = vec![Complex64::new(0.0, 0.0); fft.get_inplace_scratch_len()];
        let mut rising = vec![Complex64::new(0.0, 0.0); h];
        let mut falling = rising.clone();
        let mut z = if q > 1 { rising.clone() } else { Vec::new() };
        let mut at_bins = vec![Complex64::new(0.0, 0.0); 2 * nb];
        for (jl, mean_out) in chunk.coil_means.iter_mut().enumerate() {
            let j = chunk.j0 + jl;
            let xs = &coil[j * seg_len..(j + 1) * seg_len];
            let ys = &det[j * seg_len..(j + 1) * seg_len];
            let (mx, my) = (mean(xs), mean(ys));
            *mean_out = mx;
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
