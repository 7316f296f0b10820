//! The square wave's edges in the coil current: its two levels, the rising and falling
//! transitions (to a fraction of a sample), hence its period and duty cycle.
//!
//! Levels are the 10th and 90th percentiles of the coil current (robust to the edges
//! themselves, to spikes, and to the droop of an AC-coupled driver), taken over at most
//! 4096 evenly spaced samples (every ⌈n/4096⌉-th; the levels only set the thresholds, and a
//! square wave's levels hold for many samples), or over all samples if that subsample does
//! not span at least half the current's range (a stride in step with the square wave).
//! A transition is counted
//! with hysteresis (it must cross from below 30 % to above 70 % of the way between the levels,
//! or back), and timed where the linearly interpolated current crosses the middle.

use super::error::ResponseError;

/// The edges of a square-wave coil current.
#[derive(Clone, Debug, PartialEq)]
pub struct Edges {
    /// Low level (A): 10th percentile.
    pub low_a: f64,
    /// High level (A): 90th percentile.
    pub high_a: f64,
    /// Rising transitions, in samples from the start (fractional).
    pub rising: Vec<f64>,
    /// Falling transitions, in samples from the start (fractional).
    pub falling: Vec<f64>,
}

impl Edges {
    /// Period in samples from a least-squares line through the rising edges (None with fewer
    /// than two).
    pub fn period_samples(&self) -> Option<f64> {
        let r = &self.rising;
        let m = r.len();
        if m < 2 {
            return None;
        }
        let mean_j = (m - 1) as f64 / 2.0;
        let mean_t = r.iter().sum::<f64>() / m as f64;
        let (mut sxy, mut sxx) = (0.0, 0.0);
        for (j, t) in r.iter().enumerate() {
            let dj = j as f64 - mean_j;
            sxy += dj * (t - mean_t);
            sxx += dj * dj;
        }
        Some(sxy / sxx)
    }

    /// Phase of the rising edges within a cycle of `n` samples, in samples `[0, n)`
    /// (circular mean; None without rising edges).
    pub fn rising_phase_samples(&self, n: f64) -> Option<f64> {
        circular_mean(&self.rising, n)
    }

    /// Fraction of the cycle spent at the high level (None without both kinds of edge).
    pub fn duty_cycle(&self, n: f64) -> Option<f64> {
        let r = circular_mean(&self.rising, n)?;
        let f = circular_mean(&self.falling, n)?;
        Some((f - r).rem_euclid(n) / n)
    }
}

fn circular_mean(times: &[f64], n: f64) -> Option<f64> {
    if times.is_empty() {
        return None;
    }
    let (mut c, mut s) = (0.0, 0.0);
    for t in times {
        let a = core::f64::consts::TAU * t / n;
        c += a.cos();
        s += a.sin();
    }
    Some((s.atan2(c) / core::f64::consts::TAU * n).rem_euclid(n))
}

/// Smallest and largest value, or None if any value is not finite (one pass, eight lanes,
/// so that it vectorises; `v − v` is NaN exactly for non-finite `v`).
#[allow(clippy::eq_op)] // `v − v` is deliberate.
pub fn finite_min_max(x: &[f64]) -> Option<(f64, f64)> {
    let mut lo = [f64::INFINITY; 8];
    let mut hi = [f64::NEG_INFINITY; 8];
    let mut nan = [0.0f64; 8];
    let chunks = x.chunks_exact(8);
    let rest = chunks.remainder();
    for c in chunks {
        for i in 0..8 {
            lo[i] = if c[i] < lo[i] { c[i] } else { lo[i] };
            hi[i] = if c[i] > hi[i] { c[i] } else { hi[i] };
            nan[i] += c[i] - c[i];
        }
    }
    let mut tail = 0.0;
    for &v in rest {
        lo[0] = if v < lo[0] { v } else { lo[0] };
        hi[0] = if v > hi[0] { v } else { hi[0] };
        tail += v - v;
    }
    (nan.iter().sum::<f64>() + tail == 0.0).then(|| {
        (
            lo.iter().copied().fold(f64::INFINITY, f64::min),
            hi.iter().copied().fold(f64::NEG_INFINITY, f64::max),
        )
    })
}

/// Most samples the levels are taken from.
pub const LEVEL_SAMPLES: usize = 4096;

/// The 10th and 90th percentiles of every `stride`-th sample of `x` (by selection, O(n)):
/// the samples of rank `round(0.1 (n' − 1))` and `round(0.9 (n' − 1))`.
fn deciles(x: &[f64], stride: usize) -> (f64, f64) {
    let mut v: Vec<f64> = x.iter().step_by(stride.max(1)).copied().collect();
    let n = v.len();
    let k1 = ((n - 1) as f64 * 0.1).round() as usize;
    let k2 = ((n - 1) as f64 * 0.9).round() as usize;
    let (_, lo, upper) = v.select_nth_unstable_by(k1, f64::total_cmp);
    let lo = *lo;
    let hi = if k2 > k1 {
        *upper.select_nth_unstable_by(k2 - k1 - 1, f64::total_cmp).1
    } else {
        lo
    };
    (lo, hi)
}

/// The first index where `test` holds (as `position`), testing eight values at a time
/// without a branch between them (a vectorisable block test), then the block element by
/// element.
#[inline]
fn first_where(x: &[f64], test: impl Fn(f64) -> bool) -> Option<usize> {
    let blocks = x.chunks_exact(8);
    let rest = blocks.remainder();
    for (b, block) in blocks.enumerate() {
        if block.iter().fold(false, |any, &v| any | test(v)) {
            return block.iter().position(|&v| test(v)).map(|i| 8 * b + i);
        }
    }
    rest.iter()
        .position(|&v| test(v))
        .map(|i| x.len() - rest.len() + i)
}

/// Find the edges of the square wave in `coil_a` (finite values, at least two samples).
pub fn find_edges(coil_a: &[f64]) -> Result<Edges, ResponseError> {
    let (min, max) = finite_min_max(coil_a).unwrap_or((f64::NAN, f64::NAN));
    find_edges_in_range(coil_a, min, max)
}

/// [`find_edges`] with the current's range already known.
pub fn find_edges_in_range(coil_a: &[f64], min: f64, max: f64) -> Result<Edges, ResponseError> {
    let scale = min.abs().max(max.abs());
    if !(max - min > 1e-12 * scale) || max == min {
        return Err(ResponseError::ConstantCoil { value_a: coil_a[0] });
    }
    let (mut low, mut high) = deciles(coil_a, coil_a.len().div_ceil(LEVEL_SAMPLES));
    if high - low < 0.5 * (max - min) {
        (low, high) = deciles(coil_a, 1);
    }
    let span = high - low;
    if !(span > 1e-6 * (max - min)) {
        return Err(ResponseError::NoSquareWave {
            detail: format!(
                "80 % of its samples lie within {span:e} A of each other, although it ranges over {:e} A (spikes, not two levels)",
                max - min
            ),
        });
    }
    let lower = low + 0.3 * span;
    let upper = low + 0.7 * span;
    let mid = 0.5 * (low + high);
    let mut rising = Vec::new();
    let mut falling = Vec::new();
    // Alternate between scanning for the next sample beyond the opposite threshold (tight
    // loops) and walking back to the crossing of the middle level.
    if let Some(i0) = coil_a.iter().position(|&x| x >= upper || x <= lower) {
        let mut high = coil_a[i0] >= upper;
        let mut i = i0;
        loop {
            let rest = &coil_a[i..];
            let next = if high {
                first_where(rest, |x| x <= lower)
            } else {
                first_where(rest, |x| x >= upper)
            };
            let Some(d) = next else { break };
            i += d;
            let now = !high;
            let mut j = i;
            while j > 0 && ((coil_a[j - 1] >= mid) == now) {
                j -= 1;
            }
            let t = if j == 0 {
                0.0
            } else {
                let (a, b) = (coil_a[j - 1], coil_a[j]);
                (j - 1) as f64 + (mid - a) / (b - a)
            };
            if now {
                rising.push(t);
            } else {
                falling.push(t);
            }
            high = now;
        }
    }
    if rising.is_empty() && falling.is_empty() {
        return Err(ResponseError::NoSquareWave {
            detail: format!(
                "it never switches between its low level {low:e} A and its high level {high:e} A"
            ),
        });
    }
    Ok(Edges {
        low_a: low,
        high_a: high,
        rising,
        falling,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn square(n: usize, period: f64, offset: f64) -> Vec<f64> {
        (0..n)
            .map(|i| {
                let ph = ((i as f64 - offset) / period).rem_euclid(1.0);
                if ph < 0.5 { 1.2 } else { 0.8 }
            })
            .collect()
    }

    #[test]
    fn first_where_is_position() {
        let x: Vec<f64> = (0..100).map(|i| ((i * 37) % 23) as f64).collect();
        for n in 0..x.len() {
            for thr in [-1.0, 0.0, 5.0, 21.0, 22.0, 30.0] {
                let v = &x[..n];
                assert_eq!(
                    first_where(v, |a| a >= thr),
                    v.iter().position(|&a| a >= thr)
                );
                assert_eq!(
                    first_where(v, |a| a <= thr),
                    v.iter().position(|&a| a <= thr)
                );
            }
        }
    }

    #[test]
    fn edges_period_and_duty() {
        let x = square(1000, 100.0, 30.3);
        let e = find_edges(&x).unwrap();
        assert_eq!((e.low_a, e.high_a), (0.8, 1.2));
        assert_eq!(e.rising.len(), 10);
        assert_eq!(e.falling.len(), 10);
        assert!((e.period_samples().unwrap() - 100.0).abs() < 1e-9);
        // A jump between samples 30 and 31 is timed at 30.5.
        assert!((e.rising[0] - 30.5).abs() < 1e-12, "{:?}", e.rising);
        assert!((e.rising_phase_samples(100.0).unwrap() - 30.5).abs() < 1e-9);
        assert!((e.duty_cycle(100.0).unwrap() - 0.5).abs() < 1e-9);
    }

    #[test]
    fn constant_and_spiky_currents_are_refused() {
        assert!(matches!(
            find_edges(&[0.25; 50]),
            Err(ResponseError::ConstantCoil { value_a: 0.25 })
        ));
        let mut x = vec![0.25; 50];
        x[10] = 1.0;
        assert!(matches!(
            find_edges(&x),
            Err(ResponseError::NoSquareWave { .. })
        ));
        let slow: Vec<f64> = (0..100).map(|i| i as f64).collect();
        // A ramp crosses once, upward: one rising edge.
        let e = find_edges(&slow).unwrap();
        assert!(e.rising.len() <= 1 && e.falling.is_empty());
    }
}
