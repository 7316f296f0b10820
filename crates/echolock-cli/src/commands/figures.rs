//! `echolock figures --out DIR`: every figure of the paper that data can make, regenerated
//! from simulation (PNG and SVG), plus new ones, with an index (`DIR/index.md`) that gives
//! each figure a one-line caption. Figures are named by the paper's LaTeX labels.

use crate::config_args::ConfigArgs;
use crate::error::CliError;
use crate::files::save;
use crate::plots;
use crate::progress::Progress;
use clap::Args;
use echolock_analysis::cramer_rao::{poisson_even, poisson_sawtooth};
use echolock_analysis::response::{AnalysisOptions, FitMethod, Trace, analyse, fit};
use echolock_core::ErrorDetectorKind;
use echolock_plot::{Figure, Mark, Panel, Reference, Series};
use echolock_runs::Config;
use echolock_runs::closed_loop::wrap_rad;
use echolock_runs::closed_loop::{Discard, LoopPeriod, LoopSample, Observer, run_closed_loop};
use echolock_runs::controller::wide;
use echolock_runs::four_point::{
    Calibration, Discard as FpDiscard, FourPointObserver, SetRecord, run_four_point,
};
use echolock_runs::open_loop::{harmonic_sweep, run_open_loop};
use echolock_runs::response::run_square_wave;
use echolock_sim::config::ScheduleKind;
use std::path::{Path, PathBuf};

/// The response measurement that reproduces the paper's Table I.
const TABLE1: &str = include_str!("../../../../configs/response-table1.toml");

/// Keeps the last completed four-point set.
struct LastSet(Option<SetRecord>);

impl FourPointObserver for LastSet {
    fn set(&mut self, set: &SetRecord) {
        self.0 = Some(*set);
    }
}

/// Standard deviation of the means of consecutive windows of `window_s` over `(t, value)`
/// pairs; `None` with fewer than 3 whole windows.
fn window_spread(points: &[(f64, f64)], window_s: f64) -> Option<f64> {
    let t0 = points.first()?.0;
    let mut means = Vec::new();
    let (mut k, mut sum, mut n) = (0u64, 0.0, 0usize);
    for &(t, v) in points {
        let w = ((t - t0) / window_s).floor() as u64;
        if w != k {
            if n > 0 {
                means.push(sum / n as f64);
            }
            k = w;
            sum = 0.0;
            n = 0;
        }
        sum += v;
        n += 1;
    }
    // The last window is partial: left out.
    if means.len() < 3 {
        return None;
    }
    let m = means.iter().sum::<f64>() / means.len() as f64;
    let var = means.iter().map(|x| (x - m) * (x - m)).sum::<f64>() / (means.len() - 1) as f64;
    Some(var.sqrt())
}

/// `precision`: spread of window means of |P| and δ against the window length, for a
/// spin-rotator run and a four-point run of `config.run.duration_s` each, with the bounds.
fn precision_against_time(config: &Config, dir: &Path) -> Result<Vec<PathBuf>, CliError> {
    // Spin-rotator: the periods after lock.
    let (s, k) = closed(config)?;
    let lock = s.lock_time_s.unwrap_or(f64::INFINITY);
    let sr: Vec<&LoopPeriod> = k
        .periods
        .iter()
        .filter(|p| p.valid && p.locked && !p.holding && p.t_s > lock)
        .collect();
    let sr_p: Vec<(f64, f64)> = sr.iter().map(|p| (p.t_s, p.polarisation)).collect();
    let sr_d: Vec<(f64, f64)> = sr
        .iter()
        .map(|p| {
            (
                p.t_s,
                s.true_phase_rad + wrap_rad(p.phase_rad - s.true_phase_rad),
            )
        })
        .collect();
    // Four-point: its sets, with Ω_p known (the calibration is not part of this figure).
    let omega = config.new_instrument()?.omega_p_rad_per_a();
    let fp = run_four_point(
        config,
        Calibration::Known {
            omega_p_rad_per_a: omega,
            sigma_p_a: echolock_physics::envelope_width_a(omega, config.beam.wavelength_spread_rel),
        },
        &mut FpDiscard,
    )?;
    let mid = |r: &SetRecord| 0.5 * (r.t_start_s + r.t_end_s);
    let fp_p: Vec<(f64, f64)> = fp.sets.iter().map(|r| (mid(r), r.estimate.p_mag)).collect();
    let fp_d: Vec<(f64, f64)> = fp
        .sets
        .iter()
        .map(|r| {
            (
                mid(r),
                fp.true_phase_rad + wrap_rad(r.estimate.phase_rad - fp.true_phase_rad),
            )
        })
        .collect();
    let windows: Vec<f64> = [1.0, 2.0, 5.0, 10.0, 20.0, 50.0, 100.0, 200.0, 500.0]
        .into_iter()
        .filter(|&w| w * 4.0 <= config.run.duration_s)
        .collect();
    let curve = |pts: &[(f64, f64)], min_w: f64| -> Vec<(f64, f64)> {
        windows
            .iter()
            .filter(|&&w| w >= min_w)
            .filter_map(|&w| window_spread(pts, w).map(|sd| (w, sd)))
            .collect()
    };
    let rate = config.noise.count_rate_per_s;
    let (p_true, d_true) = (s.true_polarisation, s.true_phase_rad);
    let bound = |j: usize, known: bool| -> Vec<(f64, f64)> {
        let (lo, hi) = (0.5f64, 1000.0f64);
        (0..=40)
            .map(|i| {
                let t = lo * (hi / lo).powf(i as f64 / 40.0);
                let v = if known {
                    poisson_even(rate * t, p_true)[j]
                } else {
                    poisson_sawtooth(rate * t, p_true, d_true, false)[j]
                };
                (t, v.sqrt())
            })
            .collect()
    };
    let set_s = fp.set_duration_s;
    let panel = |y: &str, sr_pts: &[(f64, f64)], fp_pts: &[(f64, f64)], j: usize| Panel {
        x_label: "averaging time T (s)".into(),
        y_label: y.into(),
        series: vec![
            Series {
                label: "spin-rotator".into(),
                points: curve(sr_pts, 1.0),
                mark: Mark::Points,
                color: 0,
            },
            Series {
                label: "four-point (Ω0 known, no calibration)".into(),
                points: curve(fp_pts, 2.0 * set_s),
                mark: Mark::Points,
                color: 1,
            },
            Series::line("Cramér–Rao, Ω0 known", bound(j, true), 2),
            Series {
                label: "Cramér–Rao, Ω0 from the same counts".into(),
                points: bound(j, false),
                mark: Mark::Dashed,
                color: 2,
            },
        ],
        log_x: true,
        log_y: true,
        ..Default::default()
    };
    let fig = Figure::new(
        "Precision against measurement time (default noise, count rate at C)",
        vec![
            panel("spread of |P| over T", &sr_p, &fp_p, 0),
            panel("spread of δ over T (rad)", &sr_d, &fp_d, 1),
        ],
    );
    Ok(save(&fig, dir, "precision")?)
}

/// Options of `echolock figures`.
#[derive(Args, Debug)]
pub struct FiguresArgs {
    #[command(flatten)]
    config: ConfigArgs,
    /// Output folder.
    #[arg(long, value_name = "DIR", default_value = "out/figures")]
    out: PathBuf,
}

/// One written figure and its caption.
struct Entry {
    stem: String,
    caption: String,
}

/// The paper's idealised model: no coil dynamics, no delay, no detector response, no noise.
pub fn idealised(c: &Config) -> Config {
    let mut c = c.clone();
    c.noise.enabled = false;
    c.coil_driver.ac_corner_hz = 0.0;
    c.phase_coil.time_constant_s = 0.0;
    c.instrument.flight_path_m = 0.0;
    c.detector.f1_hz = f64::INFINITY;
    c.detector.f2_hz = f64::INFINITY;
    c
}

struct Keep {
    periods: Vec<LoopPeriod>,
    last: Vec<LoopSample>,
    keep: usize,
}

impl Observer for Keep {
    fn period(&mut self, p: &LoopPeriod) {
        self.periods.push(*p);
    }
    fn sample(&mut self, s: &LoopSample) {
        if self.last.len() == self.keep {
            self.last.remove(0);
        }
        self.last.push(*s);
    }
}

fn closed(c: &Config) -> Result<(echolock_runs::closed_loop::LoopSummary, Keep), CliError> {
    let keep = (3.0 * c.run.sample_rate_hz / wide(c.controller.sawtooth_frequency_hz)) as usize;
    let mut k = Keep {
        periods: Vec::new(),
        last: Vec::with_capacity(keep),
        keep,
    };
    let s = run_closed_loop(c, None, &mut k)?;
    Ok((s, k))
}

fn stem_of(paths: &[PathBuf]) -> String {
    paths
        .first()
        .and_then(|p| p.file_stem())
        .map(|s| s.to_string_lossy().to_string())
        .unwrap_or_default()
}

/// Run `echolock figures`.
pub fn run(a: FiguresArgs) -> Result<(), CliError> {
    let base = a.config.load()?;
    let dir = &a.out;
    std::fs::create_dir_all(dir).map_err(|e| CliError::io(dir, e))?;
    let progress = Progress::new("figures");
    let mut entries: Vec<Entry> = Vec::new();
    let steps = 8.0;
    let mut done = 0.0;
    let mut tick = |progress: &Progress| {
        done += 1.0;
        progress.set(done / steps);
    };

    // fig:figure3 — the idealised model under a sawtooth at the perfect amplitude.
    {
        let ideal = idealised(&base);
        let a0 = ideal.new_instrument()?.perfect_amplitude_a();
        let n = (3.0 * ideal.run.sample_rate_hz / wide(ideal.controller.sawtooth_frequency_hz))
            as usize;
        let mut window = Vec::with_capacity(n);
        run_open_loop(
            &ideal,
            a0,
            3.0 / wide(ideal.controller.sawtooth_frequency_hz),
            |s| {
                if window.len() < n {
                    window.push((s.t_s, s.coil_a, s.detector_a));
                }
            },
            |_| {},
        )?;
        let p = plots::closed_loop::figure3(&window, a0, a0, dir)?;
        entries.push(Entry {
            stem: stem_of(&p),
            caption: "Idealised model (no delay, no detector response): a sawtooth current at the perfect amplitude gives a sinusoidal detector signal.".into(),
        });
        tick(&progress);
    }

    // fig:perfectampcomponents — harmonic content against amplitude (idealised model).
    {
        let ideal = idealised(&base);
        let a0 = ideal.new_instrument()?.perfect_amplitude_a();
        let hi = (1.9 * a0).min(ideal.coil_driver.current_limit_a);
        let sweep = harmonic_sweep(&ideal, 0.1 * a0, hi, 91, |_| {})?;
        let p = crate::plots::harmonics::perfect_amp_components(&sweep, dir)?;
        entries.push(Entry {
            stem: stem_of(&p),
            caption: format!(
                "1f, 2f and 3f components against sawtooth amplitude (idealised model); the signed 2f component changes sign at {:.5} A, π/Ω0 = {:.5} A.",
                sweep.zero_crossing_2f_a.unwrap_or(f64::NAN),
                sweep.perfect_amplitude_a
            ),
        });
        tick(&progress);
    }

    // fig:imperfectresponse, fig:polandphasereal, fig:inputoutputreal — the realistic model,
    // closed loop from a small amplitude.
    {
        let mut c = base.clone();
        let a0 = c.new_instrument()?.perfect_amplitude_a();
        c.controller.initial_amplitude_a =
            (0.3 * a0).max(wide(c.controller.min_amplitude_a)) as f32;
        c.run.duration_s = c.run.duration_s.max(60.0);
        let (s, k) = closed(&c)?;
        // The same measurement on the virtual board (the firmware's logic, its telemetry
        // decoded from the wire bytes), another run (seed) of the same instrument: what the
        // paper shows as its real instrument beside the model.
        let mut cb = c.clone();
        cb.run.seed = c.run.seed.wrapping_add(1);
        let fs = cb.run.sample_rate_hz;
        let board: Vec<(f64, f64)> =
            crate::commands::board::run_in_process(&cb, cb.run.duration_s)?
                .iter()
                .map(|t| (t.sample_index as f64 / fs, t.amplitude_a as f64))
                .collect();
        let written = plots::closed_loop::closed_loop_figures(
            &k.periods,
            &k.last,
            &s,
            &c,
            Some(&board),
            dir,
        )?;
        for p in written
            .iter()
            .filter(|p| p.extension().is_some_and(|e| e == "png"))
        {
            let stem = p
                .file_stem()
                .map(|s| s.to_string_lossy().to_string())
                .unwrap_or_default();
            let caption = match stem.as_str() {
                "imperfectresponse" => format!(
                    "Closed-loop response of the realistic model from 0.3 a0: the sawtooth amplitude against time, with the perfect amplitude, beside the same measurement on the virtual board (the firmware's logic, another seed); the model is within 1 % after {} s.",
                    s.lock_time_s.map(|t| format!("{t:.1}")).unwrap_or_else(|| "—".into())
                ),
                "polandphasereal" => format!(
                    "|P| and δ read out every period: {:.4} ± {:.4} (true {:.4}) and {:.4} ± {:.4} rad (true {:.4}) over the last quarter.",
                    s.polarisation, s.polarisation_std, s.true_polarisation, s.phase_rad, s.phase_std_rad, s.true_phase_rad
                ),
                "inputoutputreal" => "Phase-coil current and detector signal once locked, with a 5 Hz sine fit to the detector signal.".into(),
                _ => continue,
            };
            entries.push(Entry { stem, caption });
        }
        tick(&progress);
    }

    // fig:changepol — tracking the nozzle ramp.
    {
        let mut c = base.clone();
        c.beam.energy_mev = echolock_physics::energy_mev_from_nozzle_k(36.0);
        c.beam.schedule.kind = ScheduleKind::NozzleRamp;
        c.beam.schedule.start_s = 150.0;
        c.beam.schedule.duration_s = 300.0;
        c.beam.schedule.nozzle_end_k = 44.1;
        c.run.duration_s = 600.0;
        let a0 = c.new_instrument()?.perfect_amplitude_a();
        c.controller.initial_amplitude_a =
            (0.6 * a0).max(wide(c.controller.min_amplitude_a)) as f32;
        let sub = dir.join(".changepol");
        let (s, k) = closed(&c)?;
        let written =
            plots::closed_loop::closed_loop_figures(&k.periods, &k.last, &s, &c, None, &sub)?;
        for p in written {
            let name = p
                .file_name()
                .map(|n| n.to_string_lossy().to_string())
                .unwrap_or_default();
            if name.starts_with("changepol.") {
                crate::files::retarget(&p, &dir.join(&name))?;
            } else {
                crate::files::unstage(&p);
            }
        }
        let _ = std::fs::remove_dir_all(&sub);
        entries.push(Entry {
            stem: "changepol".into(),
            caption: "The sawtooth amplitude follows the beam energy as the nozzle warms from 36 K to 44.1 K (default noise), with the nozzle temperature and a/a0 against it.".into(),
        });
        tick(&progress);
    }

    // New: lock behaviour against sample phase for both error detectors.
    {
        let mut rows: Vec<(f64, [f64; 4])> = Vec::new();
        for k in 0..32 {
            let phase = k as f64 * std::f64::consts::TAU / 32.0;
            let mut out = [0.0; 4];
            for (j, (det, ratio)) in [
                (ErrorDetectorKind::PhaseReferenced, 0.3),
                (ErrorDetectorKind::PhaseReferenced, 1.3),
                (ErrorDetectorKind::Paper, 0.3),
                (ErrorDetectorKind::Paper, 1.3),
            ]
            .iter()
            .enumerate()
            {
                let mut c = base.clone();
                c.sample.phase_rad = phase;
                c.controller.error_detector = *det;
                let a0 = c.new_instrument()?.perfect_amplitude_a();
                c.controller.initial_amplitude_a = (ratio * a0).clamp(
                    wide(c.controller.min_amplitude_a),
                    wide(c.controller.max_amplitude_a),
                ) as f32;
                c.run.duration_s = 60.0;
                let s = run_closed_loop(&c, None, &mut Discard)?;
                out[j] = s.final_amplitude_a / s.perfect_amplitude_a;
            }
            rows.push((phase, out));
        }
        let series = |j: usize, label: &str, color: usize| Series {
            label: label.into(),
            points: rows.iter().map(|(p, o)| (*p, o[j])).collect(),
            mark: Mark::Points,
            color,
        };
        let fig = Figure::new(
            "Lock against sample phase: amplitude after 60 s, from 0.3 a0 and 1.3 a0",
            vec![
                Panel {
                    x_label: "sample phase δ (rad)".into(),
                    y_label: "final a / a0 (phase-referenced, default)".into(),
                    series: vec![series(0, "from 0.3 a0", 0), series(1, "from 1.3 a0", 1)],
                    hlines: vec![Reference {
                        value: 1.0,
                        label: "perfect amplitude".into(),
                    }],
                    y_range: Some((0.0, 1.8)),
                    ..Default::default()
                },
                Panel {
                    x_label: "sample phase δ (rad)".into(),
                    y_label: "final a / a0 (paper's detector)".into(),
                    series: vec![series(2, "from 0.3 a0", 0), series(3, "from 1.3 a0", 1)],
                    hlines: vec![Reference {
                        value: 1.0,
                        label: "perfect amplitude".into(),
                    }],
                    y_range: Some((0.0, 1.8)),
                    ..Default::default()
                },
            ],
        );
        let p = save(&fig, dir, "lockvsphase")?;
        let fail = |j: usize| {
            rows.iter()
                .filter(|(_, o)| (o[j] - 1.0).abs() > 0.01)
                .count()
        };
        entries.push(Entry {
            stem: stem_of(&p),
            caption: format!(
                "Lock behaviour against the sample phase (32 phases, default noise): the phase-referenced detector ends within 1 % of a0 from 0.3 a0 for {} and from 1.3 a0 for {} of 32 phases; the paper's detector for {} and {}.",
                32 - fail(0),
                32 - fail(1),
                32 - fail(2),
                32 - fail(3)
            ),
        });
        tick(&progress);
    }

    // fig:bodeplot — the square-wave response measurement of Table I, analysed and fitted.
    {
        let c = echolock_runs::parse(TABLE1, "configs/response-table1.toml", "paper")
            .map_err(CliError::input)?;
        let mut t = Vec::new();
        let mut coil = Vec::new();
        let mut det = Vec::new();
        let sw = run_square_wave(
            &c,
            |s| {
                t.push(s.t_s);
                coil.push(s.coil_a);
                det.push(s.detector_v);
            },
            |_| {},
        )?;
        let trace = Trace::new(t, coil, det).map_err(CliError::failure)?;
        let bode =
            analyse(&trace, &AnalysisOptions::new(sw.frequency_hz)).map_err(CliError::failure)?;
        let f = fit(&bode, FitMethod::Joint).map_err(CliError::failure)?;
        let p = plots::bode::bode_plot(&bode, &f, "V", dir)?;
        let r = &f.response;
        entries.push(Entry {
            stem: stem_of(&p),
            caption: format!(
                "Apparatus response from a 10 Hz square wave (configs/response-table1.toml, {} odd harmonics): fitted G = {} V/A, f1 = {} Hz, f2 = {} Hz, τ = {} ms (paper's Table I: −11.66 V/A, 14.61 Hz, 84.6 Hz, 6.328 ms).",
                bode.used_count(),
                crate::format::pm(r.dc_gain, f.dc_gain_err),
                crate::format::pm(r.f1_hz, f.f1_hz_err),
                crate::format::pm(r.f2_hz, f.f2_hz_err),
                crate::format::pm(r.tau_s * 1e3, f.tau_s_err * 1e3),
            ),
        });
        tick(&progress);
    }

    // fig:FourPoint — the four points of a set on the echo curve.
    {
        let c = {
            let mut c = base.clone();
            c.run.duration_s = 10.0;
            c
        };
        let omega = c.new_instrument()?.omega_p_rad_per_a();
        let mut last = LastSet(None);
        let s = run_four_point(
            &c,
            Calibration::Known {
                omega_p_rad_per_a: omega,
                sigma_p_a: echolock_physics::envelope_width_a(omega, c.beam.wavelength_spread_rel),
            },
            &mut last,
        )?;
        let set = last
            .0
            .ok_or_else(|| CliError::failure("the four-point run completed no set"))?;
        let inst = c.new_instrument()?;
        let p = plots::four_point::echo_points(&inst, &set, &s, dir)?;
        entries.push(Entry {
            stem: stem_of(&p),
            caption: format!(
                "The four points of one set (phase-coil currents a quarter period apart, settled means) on the noiseless echo curve, with the set's least-squares sinusoid: |P| = {:.4}, δ = {:.4} rad (true {:.4}, {:.4}).",
                set.estimate.p_mag, set.estimate.phase_rad, s.true_polarisation, s.true_phase_rad
            ),
        });
        tick(&progress);
    }

    // New: precision against measurement time, both methods, with the Cramér–Rao bounds.
    {
        let mut c = base.clone();
        c.run.duration_s = 1800.0;
        let p = precision_against_time(&c, dir)?;
        entries.push(Entry {
            stem: stem_of(&p),
            caption: "Spread of |P| and δ averaged over a window of length T, against T (one 1800-s run of each method, default noise), with the Cramér–Rao bounds for the beam time T: Ω0 known (PHYSICS.md §7) and Ω0 found from the same counts.".into(),
        });
        tick(&progress);
    }

    write_index(dir, &entries)?;
    progress.finish();
    say!(
        "wrote {} figures to {} (index: {})",
        entries.len(),
        dir.display(),
        dir.join("index.md").display()
    );
    Ok(())
}

fn write_index(dir: &Path, entries: &[Entry]) -> Result<(), CliError> {
    let mut text = String::from(
        "# echolock figures\n\nRegenerated by `echolock figures`; PNG and SVG of each. Figures named `fig:…` in the paper keep its label.\n\n| figure | caption |\n|---|---|\n",
    );
    for e in entries {
        text.push_str(&format!(
            "| [{0}]({0}.png) ([svg]({0}.svg)) | {1} |\n",
            e.stem,
            e.caption.replace('|', "\\|")
        ));
    }
    let p = dir.join("index.md");
    crate::files::write(&p, text).map_err(|e| CliError::io(&p, e))
}
