//! Shared helpers of the benchmark binaries in `src/bin/`.

/// Median of a list of timings (s); NaN for an empty list.
pub fn median(mut xs: Vec<f64>) -> f64 {
    if xs.is_empty() {
        return f64::NAN;
    }
    xs.sort_by(f64::total_cmp);
    xs[xs.len() / 2]
}
