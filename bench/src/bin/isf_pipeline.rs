//! Benchmark (issue 15): 48 raw dy files read from disk (`.mat`), reduced from the raw
//! four-point readings (the facility's reduction with uncertainties), P(t) formed, and the
//! ISF a·exp(−αt) + c fitted (bounded, converged to the KKT point, 68 % half-widths), then
//! the Chudley–Elliott fit of the series, on one core; against `bench/isf_pipeline.py`
//! (scipy, the same pipeline as `tools/isf_reference.py`). The shared data hold 14 raw
//! files (`isf/ir111_125K/`): the 48 are those 14 in turn (each read and analysed anew).
//! Prints one JSON line: the best and median wall time of REPEATS passes.
//!
//! `cargo run --release -p echolock-bench --bin isf_pipeline [ISF_DIR] [FILES] [REPEATS]`

use echolock_analysis::isf::series::{SeriesOptions, analyse_series, fit_scan};
use echolock_analysis::isf::{IsfFitOptions, IsfModel};
use std::path::PathBuf;
use std::time::Instant;

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let dir = args.get(1).map(PathBuf::from).unwrap_or_else(|| {
        echolock_testdata::expected_dir(std::path::Path::new(env!("CARGO_MANIFEST_DIR")))
            .join("isf")
    });
    let count: usize = args.get(2).and_then(|s| s.parse().ok()).unwrap_or(48);
    let repeats: usize = args.get(3).and_then(|s| s.parse().ok()).unwrap_or(7);
    let raw_dir = dir.join("ir111_125K");
    let mut files: Vec<PathBuf> = match std::fs::read_dir(&raw_dir) {
        Ok(d) => d
            .filter_map(|e| e.ok().map(|e| e.path()))
            .filter(|p| p.extension().is_some_and(|e| e == "mat"))
            .collect(),
        Err(e) => {
            eprintln!("isf_pipeline: {}: {e}", raw_dir.display());
            std::process::exit(2);
        }
    };
    files.sort();
    if files.is_empty() {
        eprintln!("isf_pipeline: no .mat files in {}", raw_dir.display());
        std::process::exit(2);
    }
    let options = SeriesOptions::new(IsfFitOptions::new(IsfModel::Exp));
    let mut times = Vec::new();
    let mut alpha_sum = 0.0;
    let mut tau = f64::NAN;
    for _ in 0..repeats {
        let t0 = Instant::now();
        let mut fits = Vec::with_capacity(count);
        for k in 0..count {
            let d = match echolock_facility::isf_files::read_isf(&files[k % files.len()]) {
                Ok(d) => d,
                Err(e) => {
                    eprintln!("isf_pipeline: {e}");
                    std::process::exit(2);
                }
            };
            match fit_scan(&d, &options) {
                Ok(f) => fits.push(f),
                Err(e) => {
                    eprintln!("isf_pipeline: {}: {e}", d.name);
                    std::process::exit(2);
                }
            }
        }
        let s = analyse_series(&fits[..files.len().min(count)], &options);
        times.push(t0.elapsed().as_secs_f64());
        alpha_sum = fits.iter().map(|f| f.fit.rate().value).sum();
        if let Some(Ok(c)) = s.jump.first().map(|j| &j.result) {
            tau = c.tau_ps;
        }
    }
    let mut sorted = times.clone();
    sorted.sort_by(f64::total_cmp);
    println!(
        "{}",
        serde_json::json!({
            "impl": "rust",
            "files": count,
            "distinct_files": files.len(),
            "best_s": sorted[0],
            "median_s": sorted[sorted.len() / 2],
            "times_s": times,
            "alpha_sum_per_ps": alpha_sum,
            "tau_ps": tau,
        })
    );
}
