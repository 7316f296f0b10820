//! What can be wrong with a square-wave trace or a response file, said so that the user
//! knows what to fix.

use std::fmt;

/// A refused trace, option or file.
#[derive(Clone, Debug, PartialEq)]
pub enum ResponseError {
    /// The three columns differ in length.
    LengthMismatch {
        /// Samples in `t_s`.
        t_s: usize,
        /// Samples in `coil_a`.
        coil_a: usize,
        /// Samples in the detector column.
        detector: usize,
    },
    /// Too few samples to analyse at all.
    TooShort {
        /// Samples in the trace.
        samples: usize,
        /// Samples needed.
        needed: usize,
    },
    /// A NaN or infinite value.
    NotFinite {
        /// Column name.
        column: &'static str,
        /// Sample index (0-based; data row `row + 1`).
        row: usize,
        /// The value.
        value: f64,
    },
    /// Time does not increase.
    NotIncreasing {
        /// Sample index of the offending time.
        row: usize,
        /// Its time (s).
        t_s: f64,
        /// The time before it (s).
        previous_s: f64,
    },
    /// Time steps are not uniform (beyond 1 % of the mean step).
    NonUniform {
        /// Sample index at the end of the offending step.
        row: usize,
        /// That step (s).
        step_s: f64,
        /// The mean step of the trace (s).
        mean_step_s: f64,
    },
    /// An analysis or fit option out of range.
    InvalidOption {
        /// The option: its field in [`super::AnalysisOptions`] or [`super::trace_file`].
        name: &'static str,
        /// Its value.
        value: f64,
        /// What is allowed.
        allowed: String,
    },
    /// The coil current never changes.
    ConstantCoil {
        /// Its value (A).
        value_a: f64,
    },
    /// The detector never changes: the trace holds no response to fit.
    ConstantDetector {
        /// Its value.
        value: f64,
    },
    /// The coil current changes but does not switch between two levels.
    NoSquareWave {
        /// What was seen.
        detail: String,
    },
    /// The trace is shorter than two whole cycles.
    TooFewCycles {
        /// Cycles the trace holds.
        cycles: f64,
        /// Square-wave frequency (Hz).
        frequency_hz: f64,
        /// Trace duration (s).
        duration_s: f64,
        /// Extra explanation (may be empty).
        detail: String,
    },
    /// The stated frequency does not match the coil current's edges.
    FrequencyMismatch {
        /// The stated frequency (Hz).
        frequency_hz: f64,
        /// The frequency of the coil current's edges (Hz), if it could be estimated.
        estimated_hz: Option<f64>,
        /// Rising edges found.
        rising_edges: usize,
        /// Cycles the stated frequency implies.
        expected_cycles: f64,
    },
    /// Cycles do not hold a whole number of samples.
    NotWholeSamples {
        /// `1/(f Δt)`.
        samples_per_cycle: f64,
        /// Largest number of cycles tried.
        tried_cycles: usize,
    },
    /// Too few harmonics with signal above the noise.
    TooFewHarmonics {
        /// Harmonics usable.
        usable: usize,
        /// Harmonics needed.
        needed: usize,
        /// The signal-to-noise ratio required.
        min_snr: f64,
        /// Highest frequency considered (Hz).
        max_frequency_hz: f64,
        /// SNR of the fundamental.
        fundamental_snr: f64,
    },
    /// The least-squares fit did not converge.
    FitFailed {
        /// Which fit and why.
        detail: String,
    },
    /// A response file that cannot be used.
    BadFile {
        /// The field (JSON key), if one is to blame.
        field: Option<String>,
        /// What is wrong and what is allowed.
        detail: String,
    },
}

fn num(x: f64) -> String {
    if x != 0.0 && (x.abs() < 1e-3 || x.abs() >= 1e6) {
        format!("{x:.6e}")
    } else {
        format!("{}", (x * 1e9).round() / 1e9)
    }
}

impl fmt::Display for ResponseError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        use ResponseError::*;
        match self {
            LengthMismatch {
                t_s,
                coil_a,
                detector,
            } => write!(
                f,
                "the columns differ in length: t_s has {t_s} values, coil_a {coil_a}, the detector {detector}"
            ),
            TooShort { samples, needed } => write!(
                f,
                "the trace holds {samples} samples; at least {needed} are needed"
            ),
            NotFinite { column, row, value } => write!(
                f,
                "`{column}` is {value} in data row {} (sample {row}): every value must be a finite number",
                row + 1
            ),
            NotIncreasing {
                row,
                t_s,
                previous_s,
            } => write!(
                f,
                "`t_s` does not increase at data row {} (sample {row}): {} s after {} s",
                row + 1,
                num(*t_s),
                num(*previous_s)
            ),
            NonUniform {
                row,
                step_s,
                mean_step_s,
            } => write!(
                f,
                "`t_s` is not uniformly sampled: the step to data row {} (sample {row}) is {} s, but the mean step is {} s; the analysis needs uniform sampling (within 1 %)",
                row + 1,
                num(*step_s),
                num(*mean_step_s)
            ),
            InvalidOption {
                name,
                value,
                allowed,
            } => write!(f, "`{name}` = {value}: {allowed}"),
            ConstantCoil { value_a } => write!(
                f,
                "`coil_a` never changes (it is {} A throughout): a square-wave measurement needs the coil current to switch between two levels",
                num(*value_a)
            ),
            ConstantDetector { value } => write!(
                f,
                "the detector column never changes (it is {} throughout): the trace holds no response to the square wave; check that the detector was connected and recording",
                num(*value)
            ),
            NoSquareWave { detail } => {
                write!(f, "`coil_a` does not look like a square wave: {detail}")
            }
            TooFewCycles {
                cycles,
                frequency_hz,
                duration_s,
                detail,
            } => {
                write!(
                    f,
                    "the trace holds {:.3} cycles of {} Hz ({} s); at least two whole cycles are needed",
                    cycles,
                    num(*frequency_hz),
                    num(*duration_s)
                )?;
                if !detail.is_empty() {
                    write!(f, " ({detail})")?;
                }
                Ok(())
            }
            FrequencyMismatch {
                frequency_hz,
                estimated_hz,
                rising_edges,
                expected_cycles,
            } => match estimated_hz {
                Some(e) => write!(
                    f,
                    "`frequency_hz` = {}: does not match the trace, whose coil current repeats at {} Hz ({rising_edges} rising edges)",
                    num(*frequency_hz),
                    num(*e)
                ),
                None => write!(
                    f,
                    "`frequency_hz` = {}: does not match the trace: it implies {expected_cycles:.1} cycles, but the coil current has {rising_edges} rising edge(s)",
                    num(*frequency_hz)
                ),
            },
            NotWholeSamples {
                samples_per_cycle,
                tried_cycles,
            } => write!(
                f,
                "a cycle holds {samples_per_cycle:.6} samples (1/(f Δt)), not a whole number, and neither do up to {tried_cycles} cycles: give the square wave's exact frequency, or record at a rate that is a whole multiple of it"
            ),
            TooFewHarmonics {
                usable,
                needed,
                min_snr,
                max_frequency_hz,
                fundamental_snr,
            } => write!(
                f,
                "only {usable} odd harmonic(s) up to {} Hz have a signal-to-noise ratio ≥ {min_snr} (the fundamental's is {fundamental_snr:.1}); the fit needs {needed}: record more cycles, use a larger current step or a lower frequency, or raise `max_frequency_hz`",
                num(*max_frequency_hz)
            ),
            FitFailed { detail } => write!(f, "the fit failed: {detail}"),
            BadFile { field, detail } => match field {
                Some(k) if detail.starts_with('=') => write!(f, "`{k}` {detail}"),
                Some(k) => write!(f, "`{k}`: {detail}"),
                None => write!(f, "{detail}"),
            },
        }
    }
}

impl std::error::Error for ResponseError {}
