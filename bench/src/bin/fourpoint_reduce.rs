//! Benchmark: the facility four-point reduction of dy018713 (4 loops × 901 points = 3604
//! sets: least squares, pooled noise, full uncertainties, loop means), against
//! `bench/fourpoint_reduce.py` (numpy, vectorised). Prints one JSON line.
//!
//! `cargo run --release -p echolock-bench --bin fourpoint_reduce [DATA_DIR] [REPEATS]`

use echolock_facility::reduction::{self, NoiseChoice};
use std::path::PathBuf;
use std::time::Instant;

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let dir = args.get(1).map(PathBuf::from).unwrap_or_else(|| {
        echolock_testdata::expected_dir(std::path::Path::new(env!("CARGO_MANIFEST_DIR")))
    });
    let repeats: usize = args.get(2).and_then(|s| s.parse().ok()).unwrap_or(200);
    let raw = dir.join("dy/ASSA_dy018713_raw.csv");
    let meta = dir.join("dy/ASSA_dy018713.json");
    if !raw.exists() {
        eprintln!(
            "fourpoint_reduce: {} not found (the Cambridge data folder)",
            raw.display()
        );
        std::process::exit(2);
    }
    let mut load = Vec::new();
    let mut m = None;
    for _ in 0..20 {
        let t = Instant::now();
        // What the reduction needs: the readings and the sidecar, checked against each other
        // (as the numpy baseline loads them; the facility's results are read separately).
        let loaded = echolock_facility::export::read_dy_meta(&meta).and_then(|md| {
            let r = echolock_facility::export::read_raw_csv(&raw)?;
            echolock_facility::export::combine(&meta, &md, &raw, r)
        });
        match loaded {
            Ok(d) => m = Some(d),
            Err(e) => {
                eprintln!("fourpoint_reduce: {e}");
                std::process::exit(2);
            }
        }
        load.push(t.elapsed().as_secs_f64());
    }
    let Some(m) = m else { std::process::exit(2) };
    let facility =
        echolock_facility::export::read_facility_csv(&dir.join("dy/ASSA_dy018713_facility.csv"))
            .ok();
    let mut reduce = Vec::new();
    let mut agreement = f64::NAN;
    for _ in 0..repeats {
        let t = Instant::now();
        let r = match reduction::reduce(&m, NoiseChoice::Pooled) {
            Ok(r) => r,
            Err(e) => {
                eprintln!("fourpoint_reduce: {e}");
                std::process::exit(2);
            }
        };
        reduce.push(t.elapsed().as_secs_f64());
        if agreement.is_nan() {
            if let Some(f) = &facility {
                if let Ok(g) = reduction::compare(&r, f) {
                    agreement = g.max();
                }
            }
        }
        std::hint::black_box(&r);
    }
    let sets: usize = m.loops.iter().map(|l| l.sets.len()).sum();
    println!(
        "{}",
        serde_json::json!({
            "bench": "fourpoint_reduce",
            "impl": "rust",
            "sets": sets,
            "load_s": echolock_bench::median(load),
            "reduce_s": echolock_bench::median(reduce),
            "max_normalised_diff_vs_facility": agreement,
        })
    );
}
