//! The facility's CSV and JSON readers (the export's raw readings, its results, loop means,
//! calibration scans, the JSON sidecar, and the two combined): the first byte picks the
//! reader, the rest is the file.
#![no_main]

use libfuzzer_sys::fuzz_target;
use std::path::PathBuf;

fn scratch(name: &str) -> PathBuf {
    let dir = std::env::var_os("FUZZ_SCRATCH")
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from("/dev/shm"));
    dir.join(format!("echolock-fuzz-{}-{name}", std::process::id()))
}

fuzz_target!(|data: &[u8]| {
    use echolock_facility::export;
    let Some((&which, body)) = data.split_first() else {
        return;
    };
    let p = scratch("in");
    if std::fs::write(&p, body).is_err() {
        return;
    }
    match which % 6 {
        0 => drop(export::read_raw_csv(&p)),
        1 => drop(export::read_facility_csv(&p)),
        2 => drop(export::read_facility_mean_csv(&p)),
        3 => drop(export::read_scan_csv(&p)),
        4 => drop(export::read_dy_meta(&p)),
        _ => {
            // A raw file and a sidecar split at the first 0xff byte.
            let cut = body.iter().position(|&b| b == 0xff).unwrap_or(body.len());
            let (raw, meta) = body.split_at(cut);
            let pr = scratch("raw");
            let pm = scratch("meta");
            if std::fs::write(&pr, raw).is_ok()
                && std::fs::write(&pm, meta.get(1..).unwrap_or(&[])).is_ok()
            {
                if let Ok(m) = export::read_dy_export(&pr, &pm) {
                    let _ = echolock_facility::reduce(&m, echolock_facility::NoiseChoice::Pooled);
                }
            }
        }
    }
});
