//! Benchmark: fitting the 151-point beam calibration scan (automatic FFT start, then
//! Levenberg–Marquardt, with the covariance), against `bench/calibration_fit.py` (scipy
//! `curve_fit`). Prints one JSON line.
//!
//! `cargo run --release -p echolock-bench --bin calibration_fit [DATA_DIR] [REPEATS]`

use echolock_analysis::calibration::{Envelope, fit_scan};
use std::path::PathBuf;
use std::time::Instant;

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let dir = args.get(1).map(PathBuf::from).unwrap_or_else(|| {
        echolock_testdata::expected_dir(std::path::Path::new(env!("CARGO_MANIFEST_DIR")))
    });
    let repeats: usize = args.get(2).and_then(|s| s.parse().ok()).unwrap_or(2000);
    let path = dir.join("calib/beam_2021-06-23T10-22-19_scan.csv");
    let scan = match echolock_facility::export::read_scan_csv(&path) {
        Ok(s) => s,
        Err(e) => {
            eprintln!("calibration_fit: {e}");
            std::process::exit(2);
        }
    };
    let mut times = Vec::with_capacity(repeats);
    let mut last = None;
    for _ in 0..repeats {
        let t = Instant::now();
        let f = fit_scan(&scan.currents_a, &scan.detector_a, Envelope::Gaussian);
        times.push(t.elapsed().as_secs_f64());
        last = Some(std::hint::black_box(f));
    }
    let Some(Ok(f)) = last else {
        eprintln!("calibration_fit: the fit failed");
        std::process::exit(2);
    };
    println!(
        "{}",
        serde_json::json!({
            "bench": "calibration_fit",
            "impl": "rust",
            "points": scan.currents_a.len(),
            "fit_s": echolock_bench::median(times),
            "omega0_rad_per_a": f.omega0_rad_per_a.value,
            "omega0_rad_per_a_err": f.omega0_rad_per_a.err,
            "sigma_a": f.sigma_a.value,
        })
    );
}
