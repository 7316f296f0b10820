//! Any trace, however wrong, gives a response or an error — never a panic (STYLE.md §8).
#![allow(clippy::unwrap_used, missing_docs)]

use echolock_analysis::response::{AnalysisOptions, FitMethod, Trace, analyse, fit};
use proptest::prelude::*;

fn trace_strategy() -> impl Strategy<Value = (Vec<f64>, Vec<f64>, Vec<f64>, f64, Option<f64>)> {
    (
        8usize..300,
        1e-4f64..1e-2,
        prop::collection::vec(-1e3f64..1e3, 0..3),
        0.0f64..0.02,
        0.5f64..30.0,
        any::<u64>(),
        prop_oneof![Just(0.0), 1e-9f64..1e-2],
        prop_oneof![Just(1.0), 0.7f64..1.3],
        any::<bool>(),
    )
        .prop_map(
            |(period, dt, extra, noise, cycles, seed, jitter, factor, wide)| {
                // A square wave of `cycles` cycles (a whole number or not), with noise, an
                // arbitrary detector, and sometimes time jitter or junk values.
                let mut state = seed | 1;
                let mut rnd = move || {
                    state ^= state << 13;
                    state ^= state >> 7;
                    state ^= state << 17;
                    (state >> 11) as f64 / (1u64 << 53) as f64 - 0.5
                };
                // Whole samples per cycle (the usual case), any number of cycles.
                let n = ((period as f64 * cycles) as usize).max(16);
                let period = period as f64;
                let t: Vec<f64> = (0..n)
                    .map(|i| i as f64 * dt + jitter * dt * rnd())
                    .collect();
                let coil: Vec<f64> = (0..n)
                    .map(|i| {
                        let high = ((i as f64 / period).fract()) < 0.5;
                        (if high { 0.1 } else { -0.1 }) + noise * 0.1 * rnd()
                    })
                    .collect();
                let mut det: Vec<f64> = (0..n)
                    .map(|i| {
                        let c = coil[i.saturating_sub(3)];
                        2.0 * c + 1.0 + noise * rnd()
                    })
                    .collect();
                for (k, v) in extra.iter().enumerate() {
                    let i = (k * 7919) % n;
                    det[i] = *v;
                }
                let f = factor / (period * dt);
                // Up to 0.4 fs, so that short cycles still have harmonics to fit.
                (t, coil, det, f, wide.then_some(0.4 / dt))
            },
        )
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 256, ..ProptestConfig::default() })]
    #[test]
    fn never_panics((t, coil, det, f, max_f) in trace_strategy()) {
        if let Ok(trace) = Trace::new(t, coil, det) {
            let options = AnalysisOptions { max_frequency_hz: max_f, ..AnalysisOptions::new(f) };
            match analyse(&trace, &options) {
                Ok(b) => {
                    // Fits converge or say why; what they find is not the point here.
                    for m in [FitMethod::Joint, FitMethod::Paper] {
                        if let Err(e) = fit(&b, m) {
                            prop_assert!(!e.to_string().is_empty());
                        }
                    }
                }
                Err(e) => prop_assert!(!e.to_string().is_empty()),
            }
        }
    }
}
