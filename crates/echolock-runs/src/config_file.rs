//! Loading configuration files.
//!
//! A file is TOML with the sections of [`echolock_sim::Config`]; it may give only some keys
//! (the rest come from the preset, by default `paper`) and may name its own base with a
//! top-level `preset = "cambridge-2021"`. Every problem is reported on one line naming the
//! file, the key, the value and what is allowed:
//!
//! ```text
//! bad.toml: `[beam] energy_mev` = -3: must be in [0.5, 200] (meV)
//! bad.toml: `[beam] energy`: unknown key; allowed keys: energy_mev, polarisation, …
//! bad.toml: `[run] seed` = "one": expected an unsigned integer
//! ```

use crate::config::{Config, ConfigError, PRESETS};
use std::path::Path;
use toml::Value;

/// A configuration problem, ready to print on one line.
#[derive(Clone, Debug, PartialEq)]
pub struct ConfigFileError {
    /// The file (or `<preset>`).
    pub source: String,
    /// The key, dotted (`beam.energy_mev`), if known.
    pub key: Option<String>,
    /// One-line explanation.
    pub message: String,
}

impl std::fmt::Display for ConfigFileError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}: {}", self.source, self.message)
    }
}

impl std::error::Error for ConfigFileError {}

fn toml_key(dotted: &str) -> String {
    match dotted.rsplit_once('.') {
        Some((section, field)) => format!("[{section}] {field}"),
        None => dotted.to_string(),
    }
}

fn one_line(s: &str) -> String {
    s.split_whitespace().collect::<Vec<_>>().join(" ")
}

/// Serde's wording, for people: `expected f64` → `expected a number`; drop the location
/// suffix toml adds (the key is already named).
fn tidy_serde_message(m: &str) -> String {
    let m = match m.rfind(" in `") {
        Some(i) if m.ends_with('`') => &m[..i],
        _ => m,
    };
    let m = match m.rfind(" in ") {
        Some(i) if !m[i + 4..].contains(' ') => &m[..i],
        _ => m,
    };
    m.replace("expected f64", "expected a number")
        .replace("expected u64", "expected a whole number ≥ 0")
        .replace("expected u32", "expected a whole number ≥ 0")
        .replace("expected a boolean", "expected true or false")
}

/// The value at a dotted path of a TOML table, rendered as TOML.
fn value_at<'a>(root: &'a Value, dotted: &str) -> Option<&'a Value> {
    let mut v = root;
    for part in dotted.split('.') {
        v = v.get(part)?;
    }
    Some(v)
}

fn from_validation(source: &str, e: ConfigError) -> ConfigFileError {
    ConfigFileError {
        source: source.to_string(),
        key: Some(e.key.clone()),
        message: e.to_string(),
    }
}

/// Merge `over` into `base` (tables recursively; everything else replaced).
fn merge(base: &mut Value, over: Value) {
    match (base, over) {
        (Value::Table(b), Value::Table(o)) => {
            for (k, v) in o {
                match b.get_mut(&k) {
                    Some(existing) if existing.is_table() && v.is_table() => merge(existing, v),
                    _ => {
                        b.insert(k, v);
                    }
                }
            }
        }
        (b, o) => *b = o,
    }
}

/// A preset by name, validated.
pub fn preset(name: &str) -> Result<Config, ConfigFileError> {
    Config::preset(name).map_err(|_| ConfigFileError {
        source: "--preset".to_string(),
        key: Some("preset".to_string()),
        message: format!(
            "\"{name}\" is not a preset; allowed: {}",
            PRESETS.join(", ")
        ),
    })
}

/// Parse configuration text (named `source` in messages) on top of the preset `base`
/// (which a top-level `preset = "…"` in the text overrides), then validate.
pub fn parse(text: &str, source: &str, base: &str) -> Result<Config, ConfigFileError> {
    let err = |key: Option<String>, message: String| ConfigFileError {
        source: source.to_string(),
        key,
        message,
    };
    let mut file: Value = toml::from_str(text).map_err(|e| {
        err(
            None,
            format!("not valid TOML: {}", one_line(&e.to_string())),
        )
    })?;
    let base_name = match file.as_table_mut().and_then(|t| t.remove("preset")) {
        None => base.to_string(),
        Some(Value::String(s)) => s,
        Some(other) => {
            return Err(err(
                Some("preset".into()),
                format!(
                    "`preset` = {other}: must be a string, one of {}",
                    PRESETS.join(", ")
                ),
            ));
        }
    };
    let base_config = Config::preset(&base_name).map_err(|_| {
        err(
            Some("preset".into()),
            format!(
                "`preset` = \"{base_name}\": must be one of {}",
                PRESETS.join(", ")
            ),
        )
    })?;
    let mut merged = Value::try_from(&base_config)
        .map_err(|e| err(None, format!("internal: preset does not serialise: {e}")))?;
    let file_copy = file.clone();
    merge(&mut merged, file);
    let config: Config = serde_path_to_error::deserialize(merged).map_err(|e| {
        let path = e.path().to_string();
        let inner = tidy_serde_message(&one_line(&e.inner().to_string()));
        if let Some(rest) = inner.strip_prefix("unknown field ") {
            // "unknown field `x`, expected one of `a`, `b`"
            let (field, expected) = rest.split_once(", expected").unwrap_or((rest, ""));
            let field = field.trim_matches('`');
            let full = if path == "." || path.is_empty() {
                field.to_string()
            } else if path.ends_with(field) {
                path.clone()
            } else {
                format!("{path}.{field}")
            };
            let expected = expected
                .trim()
                .trim_start_matches("one of")
                .replace('`', "")
                .trim()
                .to_string();
            err(
                Some(full.clone()),
                format!(
                    "`{}`: unknown key; allowed keys: {expected}",
                    toml_key(&full)
                ),
            )
        } else {
            let shown = value_at(&file_copy, &path)
                .map(|v| v.to_string())
                .unwrap_or_else(|| "?".into());
            err(
                Some(path.clone()),
                format!("`{}` = {shown}: {inner}", toml_key(&path)),
            )
        }
    })?;
    config.validate().map_err(|e| from_validation(source, e))?;
    crate::controller::check(&config).map_err(|e| from_validation(source, e))?;
    Ok(config)
}

/// Load a configuration: the preset `base` (default `paper`), then `file` if given.
pub fn load(file: Option<&Path>, base: Option<&str>) -> Result<Config, ConfigFileError> {
    let base = base.unwrap_or("paper");
    match file {
        None => {
            let c = preset(base)?;
            c.validate().map_err(|e| from_validation("<preset>", e))?;
            crate::controller::check(&c).map_err(|e| from_validation("<preset>", e))?;
            Ok(c)
        }
        Some(path) => {
            let source = path.display().to_string();
            let text = std::fs::read_to_string(path).map_err(|e| ConfigFileError {
                source: source.clone(),
                key: None,
                message: format!("cannot read: {e}"),
            })?;
            parse(&text, &source, base)
        }
    }
}

/// The fully resolved configuration as TOML.
pub fn to_toml(config: &Config) -> String {
    match toml::to_string(config) {
        Ok(s) => s,
        Err(e) => format!("# cannot serialise configuration: {e}\n"),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn partial_file_on_preset() {
        let c = parse("[beam]\nenergy_mev = 9.5\n", "t.toml", "paper").unwrap();
        assert_eq!(c.beam.energy_mev, 9.5);
        assert_eq!(c.beam.polarisation, 0.6);
        let c = parse(
            "preset = \"cambridge-2021\"\n[run]\nseed = 4\n",
            "t.toml",
            "paper",
        )
        .unwrap();
        assert_eq!(c.run.seed, 4);
        assert_eq!(c.beam.detector_current_a, 1.75e-10);
    }

    #[test]
    fn errors_are_one_line_and_name_the_key() {
        let cases = [
            (
                "[beam]\nenergy_mev = -3.0\n",
                "beam.energy_mev",
                "`[beam] energy_mev` = -3",
            ),
            ("[beam]\nenergy = 9.0\n", "beam.energy", "unknown key"),
            (
                "[run]\nseed = \"one\"\n",
                "run.seed",
                "`[run] seed` = \"one\"",
            ),
            (
                "[beam]\nenergy_mev = \"x\"\n",
                "beam.energy_mev",
                "`[beam] energy_mev` = \"x\"",
            ),
            (
                "[run]\nsample_rate_hz = 0.0\n",
                "run.sample_rate_hz",
                "must be > 0",
            ),
            ("[bogus]\nx = 1\n", "bogus", "unknown key"),
            ("preset = \"nope\"\n", "preset", "must be one of"),
        ];
        for (text, key, fragment) in cases {
            let e = parse(text, "bad.toml", "paper").unwrap_err();
            assert_eq!(e.key.as_deref(), Some(key), "{text}: {e}");
            let line = e.to_string();
            assert!(line.contains(fragment), "{line}");
            assert!(line.starts_with("bad.toml: "), "{line}");
            assert!(!line.contains('\n'), "{line}");
        }
        let e = parse("[beam\n", "bad.toml", "paper").unwrap_err();
        assert!(e.to_string().contains("not valid TOML"));
    }

    #[test]
    fn resolved_config_round_trips() {
        let c = preset("cambridge-2021").unwrap();
        let text = to_toml(&c);
        assert_eq!(parse(&text, "x", "paper").unwrap(), c);
    }
}
