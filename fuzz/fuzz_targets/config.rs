//! The run configuration loader: any text is a configuration or a one-line error.
#![no_main]

use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let Ok(text) = std::str::from_utf8(data) else {
        return;
    };
    if let Ok(c) = echolock_runs::config_file::parse(text, "fuzz.toml", "paper") {
        // A valid configuration prints and reads back.
        let again = echolock_runs::config_file::to_toml(&c);
        assert!(
            echolock_runs::config_file::parse(&again, "again.toml", "paper").is_ok(),
            "to_toml of a valid configuration does not load:\n{again}"
        );
    }
});
