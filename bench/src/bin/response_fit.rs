//! Benchmark: analyse and fit a 100 000-sample square-wave trace (issue 5: under 50 ms, and at
//! least ten times faster than numpy FFT + scipy `least_squares`, `bench/response_fit.py`).
//!
//! ```sh
//! bench/run-response-fit.sh        # both, side by side
//! cargo run --release -p echolock-bench --bin response_fit -- \
//!     [--trace FILE.csv | --write-trace FILE.csv] [--frequency-hz 10] [--repeats 50] \
//!     [--threads N]
//! ```
//!
//! Without `--trace` the trace is simulated: `configs/response-table1.toml` with 100 cycles
//! at 10 Hz, sampled at 10 kHz (100 000 samples); `--write-trace` saves it for the baseline.
//! Timed: what `echolock response fit` computes after reading the file — checking the trace,
//! the spectra, both fits (the joint fit starts from the paper-way fit, which is therefore
//! run twice, as in the command). Prints JSON with the median and minimum wall time.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use echolock_analysis::response::{AnalysisOptions, FitMethod, Trace, analyse, fit};
use echolock_bench::median;
use serde_json::json;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::Instant;

fn main() {
    let mut trace_path: Option<PathBuf> = None;
    let mut write: Option<PathBuf> = None;
    let mut freq = 10.0;
    let mut repeats = 50usize;
    let mut threads: Option<usize> = None;
    let mut args = std::env::args().skip(1);
    while let Some(a) = args.next() {
        let mut value = || args.next().expect("missing value");
        match a.as_str() {
            "--trace" => trace_path = Some(PathBuf::from(value())),
            "--write-trace" => write = Some(PathBuf::from(value())),
            "--frequency-hz" => freq = value().parse().expect("--frequency-hz"),
            "--repeats" => repeats = value().parse().expect("--repeats"),
            "--threads" => threads = Some(value().parse().expect("--threads")),
            other => {
                eprintln!("response_fit: unknown argument {other}");
                std::process::exit(2);
            }
        }
    }
    let (t, x, y) = match &trace_path {
        Some(p) => {
            let c = echolock_analysis::response::trace_file::read_trace(p, None).expect("trace");
            (c.t_s, c.coil_a, c.detector)
        }
        None => {
            let cfg = Path::new(env!("CARGO_MANIFEST_DIR")).join("../configs/response-table1.toml");
            let mut c = echolock_runs::load(Some(&cfg), None).expect("config");
            c.response.cycles = 100;
            c.response.frequency_hz = freq;
            let (mut t, mut x, mut y) = (Vec::new(), Vec::new(), Vec::new());
            echolock_runs::response::run_square_wave(
                &c,
                |r| {
                    t.push(r.t_s);
                    x.push(r.coil_a);
                    y.push(r.detector_v);
                },
                |_| {},
            )
            .expect("simulation");
            (t, x, y)
        }
    };
    if let Some(p) = &write {
        if let Some(dir) = p.parent() {
            std::fs::create_dir_all(dir).expect("output folder");
        }
        let mut csv = std::io::BufWriter::new(std::fs::File::create(p).expect("create"));
        writeln!(csv, "t_s,coil_a,detector_v").expect("write");
        for i in 0..t.len() {
            writeln!(csv, "{:?},{:?},{:?}", t[i], x[i], y[i]).expect("write");
        }
        csv.flush().expect("finish");
    }
    let mut times = Vec::with_capacity(repeats);
    let mut last = None;
    for _ in 0..repeats {
        let (tc, xc, yc) = (t.clone(), x.clone(), y.clone());
        let started = Instant::now();
        let trace = Trace::new(tc, xc, yc).expect("trace");
        let options = AnalysisOptions {
            threads,
            ..AnalysisOptions::new(freq)
        };
        let bode = analyse(&trace, &options).expect("analysis");
        let joint = fit(&bode, FitMethod::Joint).expect("joint fit");
        let paper = fit(&bode, FitMethod::Paper).expect("paper fit");
        times.push(started.elapsed().as_secs_f64());
        last = Some((joint, paper, bode.used_count(), bode.linearity.p_value));
    }
    let (joint, paper, used, lin_p) = last.expect("at least one repeat");
    let p = |r: &echolock_physics::ApparatusResponse| json!({"dc_gain": r.dc_gain, "f1_hz": r.f1_hz, "f2_hz": r.f2_hz, "tau_s": r.tau_s});
    let e = |f: &echolock_analysis::response::ResponseFit| json!({"dc_gain": f.dc_gain_err, "f1_hz": f.f1_hz_err, "f2_hz": f.f2_hz_err, "tau_s": f.tau_s_err});
    let min = times.iter().copied().fold(f64::INFINITY, f64::min);
    let v = json!({
        "implementation": "rust (echolock-analysis, realfft, levenberg-marquardt)",
        "samples": t.len(),
        "threads": echolock_analysis::response::worker_threads(threads, t.len()),
        "repeats": repeats,
        "median_s": median(times),
        "min_s": min,
        "harmonics_used": used,
        "linearity_p_value": lin_p,
        "joint": p(&joint.response),
        "joint_err": e(&joint),
        "paper": p(&paper.response),
        "paper_err": e(&paper),
    });
    println!("{}", serde_json::to_string_pretty(&v).unwrap());
}
