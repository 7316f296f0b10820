//! Reading square-wave traces for the apparatus-response analysis: CSV with a header row
//! naming at least `t_s`, `coil_a` and one detector column (`detector`, or `detector_<unit>`
//! such as `detector_v` or `detector_a`, whose unit is then the unit of G's numerator).
//! Other columns are ignored, so `echolock simulate`'s `timeseries.csv` and
//! `echolock response measure`'s traces both read; lines starting with `#` are comments.
//! Problems are reported with the file, the line and the column.

use std::path::Path;

/// The three columns of a trace, as read.
#[derive(Clone, Debug, PartialEq)]
pub struct TraceColumns {
    /// `t_s` (s).
    pub t_s: Vec<f64>,
    /// `coil_a` (A).
    pub coil_a: Vec<f64>,
    /// The detector column.
    pub detector: Vec<f64>,
    /// Its name in the header.
    pub detector_column: String,
    /// Its unit from the name (`V` for `detector_v`, `A` for `detector_a`, …; empty for
    /// `detector`).
    pub detector_unit: String,
}

/// A trace file that cannot be read.
#[derive(Clone, Debug, PartialEq)]
pub struct TraceFileError {
    /// The file.
    pub source: String,
    /// One-line explanation.
    pub message: String,
}

impl std::fmt::Display for TraceFileError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}: {}", self.source, self.message)
    }
}

impl std::error::Error for TraceFileError {}

/// The unit of a detector column name: `detector_v` → `V`.
pub fn unit_of(column: &str) -> String {
    match column.strip_prefix("detector_") {
        None => String::new(),
        Some(u) => match u.to_ascii_lowercase().as_str() {
            "v" => "V".into(),
            "mv" => "mV".into(),
            "a" => "A".into(),
            "na" => "nA".into(),
            "pa" => "pA".into(),
            "hz" => "Hz".into(),
            "per_s" => "s⁻¹".into(),
            _ => u.to_string(),
        },
    }
}

/// Parse trace text (`source` names it in messages). `detector_column` chooses the detector
/// column; by default the one column named `detector` or `detector_*`.
pub fn parse_trace(
    text: &str,
    source: &str,
    detector_column: Option<&str>,
) -> Result<TraceColumns, TraceFileError> {
    let err = |message: String| TraceFileError {
        source: source.to_string(),
        message,
    };
    let mut reader = csv::ReaderBuilder::new()
        .has_headers(true)
        .trim(csv::Trim::All)
        .comment(Some(b'#'))
        .from_reader(text.as_bytes());
    let header: Vec<String> = reader
        .headers()
        .map_err(|e| err(format!("cannot read the header: {e}")))?
        .iter()
        .map(str::to_string)
        .collect();
    let find = |name: &str| header.iter().position(|h| h == name);
    let missing = |name: &str| {
        err(format!(
            "no `{name}` column; the header is `{}`, and a trace needs t_s, coil_a and a detector column",
            header.join(",")
        ))
    };
    let it = find("t_s").ok_or_else(|| missing("t_s"))?;
    let ic = find("coil_a").ok_or_else(|| missing("coil_a"))?;
    let id = match detector_column {
        Some(name) => find(name).ok_or_else(|| {
            err(format!(
                "no `{name}` column (`detector_column`); the header is `{}`",
                header.join(",")
            ))
        })?,
        None => {
            let candidates: Vec<usize> = header
                .iter()
                .enumerate()
                .filter(|(_, h)| *h == "detector" || h.starts_with("detector_"))
                .map(|(i, _)| i)
                .collect();
            match candidates.as_slice() {
                [one] => *one,
                [] => return Err(missing("detector")),
                many => {
                    return Err(err(format!(
                        "several detector columns ({}); choose one (`detector_column`)",
                        many.iter()
                            .map(|&i| header[i].as_str())
                            .collect::<Vec<_>>()
                            .join(", ")
                    )));
                }
            }
        }
    };
    let (mut t, mut c, mut d) = (Vec::new(), Vec::new(), Vec::new());
    let mut record = csv::StringRecord::new();
    loop {
        match reader.read_record(&mut record) {
            Ok(true) => {}
            Ok(false) => break,
            Err(e) => return Err(err(format!("not valid CSV: {e}"))),
        }
        let line = record.position().map(|p| p.line()).unwrap_or(0);
        for (i, out) in [(it, &mut t), (ic, &mut c), (id, &mut d)] {
            let cell = record.get(i).ok_or_else(|| {
                err(format!(
                    "line {line}: has {} fields, but `{}` is column {}",
                    record.len(),
                    header[i],
                    i + 1
                ))
            })?;
            let v: f64 = cell.parse().map_err(|_| {
                err(format!(
                    "line {line}: `{}` = \"{cell}\": not a number",
                    header[i]
                ))
            })?;
            if !v.is_finite() {
                return Err(err(format!(
                    "line {line}: `{}` = {cell}: every value must be a finite number",
                    header[i]
                )));
            }
            out.push(v);
        }
    }
    Ok(TraceColumns {
        t_s: t,
        coil_a: c,
        detector: d,
        detector_column: header[id].clone(),
        detector_unit: unit_of(&header[id]),
    })
}

/// Read a trace file.
pub fn read_trace(
    path: &Path,
    detector_column: Option<&str>,
) -> Result<TraceColumns, TraceFileError> {
    let source = path.display().to_string();
    let text = std::fs::read_to_string(path).map_err(|e| TraceFileError {
        source: source.clone(),
        message: format!("cannot read: {e}"),
    })?;
    parse_trace(&text, &source, detector_column)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn reads_columns_by_name() {
        let c = parse_trace(
            "# a comment\nx,t_s,detector_v,coil_a\n1,0,2.5,0.1\n2,0.001,2.6,0.2\n",
            "t.csv",
            None,
        )
        .unwrap();
        assert_eq!(c.t_s, vec![0.0, 0.001]);
        assert_eq!(c.coil_a, vec![0.1, 0.2]);
        assert_eq!(c.detector, vec![2.5, 2.6]);
        assert_eq!(
            (c.detector_column.as_str(), c.detector_unit.as_str()),
            ("detector_v", "V")
        );
        let c = parse_trace("t_s,coil_a,detector\n0,1,2\n", "t.csv", None).unwrap();
        assert_eq!(c.detector_unit, "");
    }

    #[test]
    fn problems_name_the_line_and_column() {
        for (text, fragment) in [
            (
                "t_s,coil_a,detector_v\n0,1,NaN\n",
                "line 2: `detector_v` = NaN: every value must be a finite number",
            ),
            (
                "t_s,coil_a,detector_v\n0,x,1\n",
                "line 2: `coil_a` = \"x\": not a number",
            ),
            ("t_s,detector_v\n0,1\n", "no `coil_a` column"),
            ("t_s,coil_a\n0,1\n", "no `detector` column"),
            (
                "t_s,coil_a,detector_a,detector_v\n0,1,2,3\n",
                "several detector columns",
            ),
            ("t_s,coil_a,detector_v\n0,1,2\n0.1,1\n", "not valid CSV"),
        ] {
            let e = parse_trace(text, "bad.csv", None).unwrap_err();
            let s = e.to_string();
            assert!(s.starts_with("bad.csv: ") && s.contains(fragment), "{s}");
        }
        let e = parse_trace("t_s,coil_a,detector_v\n", "bad.csv", Some("det")).unwrap_err();
        assert!(e.to_string().contains("no `det` column"));
    }
}
