//! Every input the `config` fuzzer ever crashed on (`fuzz/regressions/config/`), replayed as
//! the fuzz target runs it: a configuration (that prints and loads again) or an error.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::path::Path;

#[test]
fn config_regressions() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../fuzz/regressions/config");
    for e in std::fs::read_dir(&dir).into_iter().flatten().flatten() {
        let p = e.path();
        if p.file_name()
            .is_some_and(|n| n.to_string_lossy().starts_with('.'))
        {
            continue;
        }
        let data = std::fs::read(&p).unwrap();
        let Ok(text) = std::str::from_utf8(&data) else {
            continue;
        };
        if let Ok(c) = echolock_runs::config_file::parse(text, "fuzz.toml", "paper") {
            let again = echolock_runs::config_file::to_toml(&c);
            assert!(
                echolock_runs::config_file::parse(&again, "again.toml", "paper").is_ok(),
                "{}",
                p.display()
            );
        }
    }
}
