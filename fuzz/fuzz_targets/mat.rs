//! The `.mat` reader and the dy/ISF readers on top of it: any bytes give a value or an
//! error, within the memory limit (64 MiB here, so that a bomb shows as an error, not as
//! libFuzzer's out-of-memory).
#![no_main]

use libfuzzer_sys::fuzz_target;
use std::path::Path;

fuzz_target!(|data: &[u8]| {
    if let Ok(file) = echolock_facility::mat::parse_with_limit(data, 64 << 20) {
        let p = Path::new("fuzz.mat");
        let _ = echolock_facility::dy_mat::dy_from_mat(p, &file).and_then(|m| {
            echolock_facility::reduce(&m, echolock_facility::NoiseChoice::Pooled)
                .map_err(|e| echolock_facility::FacilityError::new(p, e))
        });
        let _ = echolock_facility::isf_raw::isf_from_dy_mat(p, &file);
        let _ = echolock_facility::isf_processed::isf_from_processed_mat(p, &file);
    }
});
