//! `echolock calibrate`: fit a calibration scan (`I_A,detector_A`) with
//! `C + A e^{−I²/2σ²} cos(ωI + φ)` and derive the beam energy and energy spread.

use crate::error::CliError;
use crate::plots;
use crate::table::CsvStream;
use clap::Args;
use echolock_analysis::calibration::{BeamEnergy, CalibrationFit, Envelope, Measured, fit_scan};
use echolock_facility::constants::{Assa, BEFF1_T_M_PER_A};
use serde_json::json;
use std::path::PathBuf;

/// Options of `echolock calibrate`.
#[derive(Args, Debug)]
pub struct CalibrateArgs {
    /// The scan: CSV with the columns `I_A,detector_A` (the facility's `calib/*_scan.csv`).
    #[arg(long, value_name = "FILE_scan.csv")]
    scan: PathBuf,
    /// Print the results as JSON (and nothing else).
    #[arg(long)]
    json: bool,
    /// Write `calibration.json`, `calibration_fit.csv` and the figure `calibration` (PNG,
    /// SVG) into this folder.
    #[arg(long, value_name = "DIR")]
    out: Option<PathBuf>,
    /// Fit `C + A cos(ωI + φ)` without the Gaussian envelope (σ and the FWHM are then not
    /// determined).
    #[arg(long)]
    no_envelope: bool,
    /// Field integral per amp of the scanned coil (T·m/A), for E0 and the FWHM; default the
    /// facility's solenoid `Beff1` = 7.26e-3.
    #[arg(long, value_name = "T_M_PER_A", allow_negative_numbers = true)]
    field_integral_t_m_per_a: Option<f64>,
}

fn measured(v: &mut serde_json::Map<String, serde_json::Value>, key: &str, m: Measured) {
    // A value that is not determined (σ without an envelope) is null, with its error.
    let determined = m.value.is_finite();
    v.insert(key.into(), crate::format::num(Some(m.value)));
    v.insert(
        format!("{key}_err"),
        crate::format::num(determined.then_some(m.err)),
    );
}

/// The fit of a scan and its JSON (`--json`), the scan named `source` in messages and in
/// the JSON: what `echolock calibrate` computes, from the scan's columns.
pub fn calibration(
    source: &str,
    currents_a: &[f64],
    detector_a: &[f64],
    a: &CalibrateArgs,
) -> Result<(CalibrationFit, BeamEnergy, serde_json::Value), CliError> {
    let b = a.field_integral_t_m_per_a.unwrap_or(BEFF1_T_M_PER_A);
    if !(b.is_finite() && b != 0.0) {
        return Err(CliError::input(format!(
            "--field-integral-t-m-per-a = {b}: must be finite and non-zero (T·m/A)"
        )));
    }
    let envelope = if a.no_envelope {
        Envelope::None
    } else {
        Envelope::Gaussian
    };
    let fit = fit_scan(currents_a, detector_a, envelope)
        .map_err(|e| CliError::input(format!("{source}: {e}")))?;
    let beam = fit
        .beam_energy(b, &Assa)
        .map_err(|e| CliError::input(format!("--field-integral-t-m-per-a: {e}")))?;
    let mut m = serde_json::Map::new();
    m.insert("scan".into(), json!(source));
    m.insert("points".into(), json!(fit.points));
    m.insert(
        "model".into(),
        json!(match envelope {
            Envelope::Gaussian => "C + A exp(-I^2/(2 sigma^2)) cos(omega I + phi)",
            Envelope::None => "C + A cos(omega I + phi)",
        }),
    );
    measured(&mut m, "omega0_rad_per_a", fit.omega0_rad_per_a);
    // Without an envelope σ is infinite: written as null (never NaN).
    measured(&mut m, "sigma_a", fit.sigma_a);
    measured(&mut m, "amplitude", fit.amplitude);
    measured(&mut m, "offset", fit.offset);
    measured(&mut m, "phase_rad", fit.phase_rad);
    measured(&mut m, "e0_mev", beam.e0_mev);
    if envelope == Envelope::Gaussian {
        measured(&mut m, "fwhm_mev", beam.fwhm_mev);
    } else {
        m.insert("fwhm_mev".into(), serde_json::Value::Null);
        m.insert("fwhm_mev_err".into(), serde_json::Value::Null);
    }
    m.insert("field_integral_t_m_per_a".into(), json!(b));
    m.insert("rms_residual".into(), json!(fit.rms_residual));
    m.insert(
        "start_omega_rad_per_a".into(),
        json!(fit.start_omega_rad_per_a),
    );
    m.insert("evaluations".into(), json!(fit.evaluations));
    let v = serde_json::Value::Object(m);
    Ok((fit, beam, v))
}

/// Run `echolock calibrate`.
pub fn run(a: CalibrateArgs) -> Result<(), CliError> {
    let scan = echolock_facility::export::read_scan_csv(&a.scan).map_err(CliError::input)?;
    let source = a.scan.display().to_string();
    let (fit, beam, v) = calibration(&source, &scan.currents_a, &scan.detector_a, &a)?;
    let envelope = if a.no_envelope {
        Envelope::None
    } else {
        Envelope::Gaussian
    };
    let mut written = Vec::new();
    if let Some(dir) = &a.out {
        std::fs::create_dir_all(dir).map_err(|e| CliError::io(dir, e))?;
        let p = dir.join("calibration.json");
        let text = serde_json::to_string_pretty(&v).map_err(CliError::failure)?;
        crate::files::write(&p, text + "\n").map_err(|e| CliError::io(&p, e))?;
        written.push(p);
        let p = dir.join("calibration_fit.csv");
        let mut c = CsvStream::create(&p, &["I_A", "detector_A", "fit_A", "residual_A"])
            .map_err(|e| CliError::io(&p, e))?;
        for (&i, &y) in scan.currents_a.iter().zip(&scan.detector_a) {
            let f = fit.model(i);
            c.row(&[i, y, f, y - f]).map_err(|e| CliError::io(&p, e))?;
        }
        c.finish().map_err(|e| CliError::io(&p, e))?;
        written.push(p);
        let title = a
            .scan
            .file_name()
            .map(|s| s.to_string_lossy().into_owned())
            .unwrap_or_default();
        written.extend(plots::four_point::calibration(
            &scan.currents_a,
            &scan.detector_a,
            &fit,
            &title,
            dir,
        )?);
    }
    if a.json {
        say!("{}", serde_json::to_string_pretty(&v).unwrap_or_default());
    } else {
        let pm = |m: Measured| {
            if m.value.is_finite() {
                format!("{:.6e} ± {:.2e}", m.value, m.err)
            } else {
                "not determined".to_string()
            }
        };
        say!(
            "{} ({} points, rms residual {:.3e}):",
            a.scan.display(),
            fit.points,
            fit.rms_residual
        );
        say!("  omega0_rad_per_a  {}", pm(fit.omega0_rad_per_a));
        say!("  sigma_a           {}", pm(fit.sigma_a));
        say!("  amplitude         {}", pm(fit.amplitude));
        say!("  offset            {}", pm(fit.offset));
        say!("  phase_rad         {}", pm(fit.phase_rad));
        say!("  e0_mev            {}", pm(beam.e0_mev));
        if envelope == Envelope::Gaussian {
            say!("  fwhm_mev          {}", pm(beam.fwhm_mev));
        }
        for p in &written {
            say!("  wrote {}", p.display());
        }
    }
    Ok(())
}
