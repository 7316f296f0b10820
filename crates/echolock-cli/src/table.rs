//! Streaming CSV output for time series: rows are written as they come (memory does not
//! grow with the run), buffered, and flushed at least once a second and on finish.

use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

/// A CSV file being written.
pub struct CsvStream {
    out: BufWriter<File>,
    path: PathBuf,
    columns: usize,
    rows: u64,
    last_flush: Instant,
    line: String,
}

impl CsvStream {
    /// Create `path` with the given header: written to its temporary file, renamed into
    /// place with the command's other outputs when the command succeeds
    /// ([`crate::files`]).
    pub fn create(path: &Path, header: &[&str]) -> std::io::Result<Self> {
        let tmp = crate::files::staged(path).map_err(std::io::Error::other)?;
        let file = File::create(tmp)?;
        let mut out = BufWriter::with_capacity(1 << 16, file);
        writeln!(out, "{}", header.join(","))?;
        Ok(CsvStream {
            out,
            path: path.to_path_buf(),
            columns: header.len(),
            rows: 0,
            last_flush: Instant::now(),
            line: String::with_capacity(256),
        })
    }

    /// Write one row of numbers (shortest representation that round-trips).
    pub fn row(&mut self, values: &[f64]) -> std::io::Result<()> {
        debug_assert_eq!(values.len(), self.columns);
        use std::fmt::Write as _;
        self.line.clear();
        for (k, v) in values.iter().enumerate() {
            if k > 0 {
                self.line.push(',');
            }
            if v.fract() == 0.0 && v.abs() < 1e15 {
                let _ = write!(self.line, "{}", *v as i64);
            } else {
                // Debug: shortest round-trip form, scientific for very small or large values.
                let _ = write!(self.line, "{v:?}");
            }
        }
        self.line.push('\n');
        self.out.write_all(self.line.as_bytes())?;
        self.rows += 1;
        if self.rows % 4096 == 0 && self.last_flush.elapsed() >= Duration::from_secs(1) {
            self.out.flush()?;
            self.last_flush = Instant::now();
        }
        Ok(())
    }

    /// Flush and close; returns the path.
    pub fn finish(mut self) -> std::io::Result<PathBuf> {
        self.out.flush()?;
        Ok(self.path)
    }
}

/// The columns of `timeseries.csv`, one row per recorded sample.
pub const SAMPLE_COLUMNS: [&str; 6] = [
    "t_s",
    "coil_a",
    "detector_a",
    "command_a",
    "dac_code",
    "adc_code",
];

/// A row of `timeseries.csv` ([`SAMPLE_COLUMNS`]).
pub fn sample_row(s: &echolock_runs::closed_loop::LoopSample) -> [f64; SAMPLE_COLUMNS.len()] {
    [
        s.t_s,
        s.coil_a,
        s.detector_a,
        s.command_a,
        s.dac_code as f64,
        s.adc_code as f64,
    ]
}

/// The per-sample time series of a simulated run, `timeseries.csv`: one row per sample,
/// streamed.
pub fn series_csv(path: &Path) -> Result<CsvStream, crate::error::CliError> {
    CsvStream::create(path, &SAMPLE_COLUMNS).map_err(|e| crate::error::CliError::io(path, e))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn writes_header_and_rows() {
        let _serial = crate::files::test_lock();
        let dir = std::env::temp_dir().join(format!("echolock-io-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let p = dir.join("t.csv");
        let mut s = CsvStream::create(&p, &["a", "b"]).unwrap();
        s.row(&[1.0, 0.25]).unwrap();
        s.row(&[2.0, -1e-13]).unwrap();
        s.finish().unwrap();
        crate::files::commit().unwrap();
        let text = std::fs::read_to_string(&p).unwrap();
        assert_eq!(text, "a,b\n1,0.25\n2,-1e-13\n");
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
