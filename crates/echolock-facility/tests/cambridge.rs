//! The Cambridge facility's real data (`../shared/data/cambridge`, GPL-3.0, read in place):
//! the four-point reduction must reproduce the facility's A, B, C, Preal, Pimag, Pmag for
//! every loop and point of both dy files, from the CSV export and from the `.mat` file.
//! Skips with a message when the folder is absent; fails then if
//! `ECHOLOCK_REQUIRE_FACILITY_DATA=1`.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use echolock_facility::dy_mat::{dy_from_bytes, read_dy_mat};
use echolock_facility::export::{self as facility, read_facility_csv, read_facility_mean_csv};
use echolock_facility::reduction::{self, DyMeasurement, NoiseChoice};
use echolock_testdata as facility_data;
use std::path::{Path, PathBuf};

fn data(test: &str) -> Option<PathBuf> {
    match facility_data::locate(env!("CARGO_MANIFEST_DIR")) {
        Ok(Some(d)) => Some(d),
        Ok(None) => {
            eprintln!(
                "{}",
                facility_data::skip_message(test, env!("CARGO_MANIFEST_DIR"))
            );
            None
        }
        Err(e) => panic!("{e}"),
    }
}

const FILES: [(&str, &str); 2] = [("ASSA_dy018713", "dy018713"), ("ASSA_dy019253", "dy019253")];

fn csv_export(dir: &Path, name: &str) -> DyMeasurement {
    facility::read_dy_export(
        &dir.join("dy").join(format!("{name}_raw.csv")),
        &dir.join("dy").join(format!("{name}.json")),
    )
    .unwrap()
}

/// Acceptance: ≤ 1e-9 (normalised as in the data README) for every loop and point, from
/// both the CSV export and the `.mat` file, against the facility's exported values and
/// (for the `.mat`) the values stored in the file itself.
#[test]
fn reduction_matches_the_facility_to_1e_9() {
    let Some(dir) = data("reduction_matches_the_facility_to_1e_9") else {
        return;
    };
    for (export, mat) in FILES {
        let facility_values =
            read_facility_csv(&dir.join("dy").join(format!("{export}_facility.csv"))).unwrap();
        let from_csv = csv_export(&dir, export);
        let from_mat = read_dy_mat(&dir.join("mat").join(format!("{mat}.mat"))).unwrap();
        for (label, m) in [("csv", &from_csv), ("mat", &from_mat)] {
            let r = reduction::reduce(m, NoiseChoice::Pooled).unwrap();
            let g = reduction::compare(&r, &facility_values).unwrap();
            eprintln!(
                "{export} ({label}): {} sets, max normalised differences: A {:.1e} B {:.1e} C {:.1e} Preal {:.1e} Pimag {:.1e} Pmag {:.1e}",
                g.compared,
                g.a.value,
                g.b.value,
                g.c.value,
                g.preal.value,
                g.pimag.value,
                g.pmag.value
            );
            assert!(g.max() <= 1e-9, "{export} {label}: {g:?}");
            // What the README states (worst 2.1e-15 and 1.3e-14, the facility's own rounding
            // against ours): deterministic, so asserted to within 2.5× of it, room for a
            // different summation order but not for a change of the algebra (≥ 1e-12).
            let stated = if export.ends_with("018713") {
                2.1e-15
            } else {
                1.3e-14
            };
            assert!(g.max() <= 2.5 * stated, "{export} {label}: {:.1e}", g.max());
            let sets: usize = m.loops.iter().map(|l| l.sets.len()).sum();
            assert_eq!(g.compared, sets);
            // The file's own stored results agree too.
            let stored = m.facility.as_ref().expect("stored results");
            assert!(reduction::compare(&r, stored).unwrap().max() <= 1e-9);
        }
        // The two readers see the same readings, bit for bit.
        assert_eq!(from_csv.ibase_a, from_mat.ibase_a);
        assert_eq!(from_csv.loops, from_mat.loops);
        assert_eq!(from_csv.psu, from_mat.psu);
        assert_eq!(from_csv.beam, from_mat.beam);
        assert_eq!(from_csv.wratio, from_mat.wratio);
        assert_eq!(from_csv.sepoint_poly_coeff, from_mat.sepoint_poly_coeff);
    }
}

/// dy018713 holds 4 × 901 = 3604 four-point sets, dy019253 3 × 130.
#[test]
fn file_sizes_are_as_documented() {
    let Some(dir) = data("file_sizes_are_as_documented") else {
        return;
    };
    let a = csv_export(&dir, "ASSA_dy018713");
    assert_eq!(a.loops.len(), 4);
    assert_eq!(a.loops.iter().map(|l| l.sets.len()).sum::<usize>(), 3604);
    assert_eq!(a.psu, "deltafine");
    let b = csv_export(&dir, "ASSA_dy019253");
    assert_eq!(b.loops.len(), 3);
    assert_eq!(b.ibase_a.len(), 130);
    assert_eq!(b.psu, "deltacoarse");
}

/// The loop means reproduce `meas.mean` (arithmetic means; |P| = |mean P|), and the phase
/// reference I0 and deltaPhase reproduce the reference export.
#[test]
fn means_and_phase_reference_match() {
    let Some(dir) = data("means_and_phase_reference_match") else {
        return;
    };
    for (export, _) in FILES {
        let m = csv_export(&dir, export);
        let r = reduction::reduce(&m, NoiseChoice::Pooled).unwrap();
        let means =
            read_facility_mean_csv(&dir.join("dy").join(format!("{export}_facility_mean.csv")))
                .unwrap();
        assert_eq!(means.len(), r.means.len());
        for (f, ours) in means.iter().zip(&r.means) {
            assert_eq!(f.point, ours.point);
            assert_eq!(f.ibase_a, ours.ibase_a);
            let v = &f.values;
            let ab = v.a.hypot(v.b);
            for (x, y, n) in [
                (ours.a, v.a, ab),
                (ours.b, v.b, ab),
                (ours.c, v.c, v.c.abs()),
                (ours.preal, v.preal, v.pmag),
                (ours.pimag, v.pimag, v.pmag),
                (ours.pmag, v.pmag, v.pmag),
            ] {
                assert!(
                    (x - y).abs() / n <= 1e-9,
                    "{export} point {}: {x} vs {y}",
                    f.point
                );
            }
        }
        // Reference export: I0 and deltaPhase = atan2(B, A).
        let text = std::fs::read_to_string(dir.join("dy").join(format!("{export}_reference.csv")))
            .unwrap();
        let mut rows = 0;
        for (line, s) in text.lines().skip(1).zip(&r.sets) {
            let c: Vec<f64> = line.split(',').map(|x| x.parse().unwrap()).collect();
            assert_eq!((c[0] as usize, c[1] as usize), (s.loop_number, s.point));
            assert!((c[2] - s.reference_a).abs() <= 1e-12 * c[2].abs(), "{line}");
            assert!((c[3] - s.estimate.phase_rad).abs() <= 1e-9, "{line}");
            assert!((c[4] - s.estimate.phase_rad / r.omegap_rad_per_a).abs() <= 1e-9);
            rows += 1;
        }
        assert_eq!(rows, r.sets.len());
    }
}

/// The stored spin-echo times follow from ibase, the tilt and E0 with the facility's
/// constants.
#[test]
fn spin_echo_times_follow_from_the_facility_constants() {
    let Some(dir) = data("spin_echo_times_follow_from_the_facility_constants") else {
        return;
    };
    for (export, _) in FILES {
        let raw =
            facility::read_raw_csv(&dir.join("dy").join(format!("{export}_raw.csv"))).unwrap();
        let meta = facility::read_dy_meta(&dir.join("dy").join(format!("{export}.json"))).unwrap();
        let e0 = meta.e0_mev.unwrap();
        for (ib, se) in raw.ibase_a.iter().zip(&raw.setime_ps) {
            let ours = echolock_facility::constants::setime_ps(*ib, meta.tilt_deg, e0);
            assert!(
                (ours - se).abs() <= 1e-12 * se.abs().max(1e-3),
                "{ib}: {ours} vs {se}"
            );
        }
    }
}

/// Noise: the pooled residual noise and the loop-to-loop scatter are of the size the data
/// README reports (σn ≈ 3.0e-13 A for dy018713, 1.3e-13 A for dy019253; the pooled rms is
/// larger because it keeps the small systematic alternating offset).
#[test]
fn noise_level_and_loop_scatter_are_plausible() {
    let Some(dir) = data("noise_level_and_loop_scatter_are_plausible") else {
        return;
    };
    for ((export, _), readme_sigma) in FILES.iter().zip([3.03e-13, 1.3e-13]) {
        let m = csv_export(&dir, export);
        let r = reduction::reduce(&m, NoiseChoice::Pooled).unwrap();
        let ratio = r.noise_a / readme_sigma;
        eprintln!(
            "{export}: pooled σn = {:.3e} A ({ratio:.2} × README's robust value)",
            r.noise_a
        );
        assert!((0.9..2.0).contains(&ratio), "{export}: {}", r.noise_a);
        // Loop-to-loop scatter of Im P against the white-noise prediction (README: R ≈ 1).
        let (mut obs, mut pred, mut n) = (0.0, 0.0, 0.0);
        for mean in &r.means {
            if let Some([_, im]) = mean.scatter_err {
                obs += im * im;
                pred += mean.err[4] * mean.err[4];
                n += 1.0;
            }
        }
        let rr = (obs / n).sqrt() / (pred / n).sqrt();
        eprintln!("{export}: loop scatter of Im P / white-noise prediction = {rr:.2}");
        assert!((0.4..2.0).contains(&rr), "{export}: {rr}");
    }
}

/// The `.mat` reader on mutated copies of the real files: truncations and byte flips, both
/// of the compressed file and of an uncompressed re-wrap of its inflated contents, give a
/// value or an error — never a panic.
#[test]
fn mutated_real_mat_files_never_panic() {
    let Some(dir) = data("mutated_real_mat_files_never_panic") else {
        return;
    };
    let bytes = std::fs::read(dir.join("mat").join("dy019253.mat")).unwrap();
    // Re-wrap: header + the inflated miMATRIX element.
    let n = u32::from_le_bytes([bytes[132], bytes[133], bytes[134], bytes[135]]) as usize;
    let inflated =
        echolock_facility::mat::inflate_zlib(&bytes[136..136 + n], usize::MAX).expect("inflates");
    let mut plain = bytes[..128].to_vec();
    plain.extend(&inflated);
    let p = Path::new("dy019253-plain.mat");
    let m = dy_from_bytes(p, &plain).unwrap();
    assert_eq!(m.loops.len(), 3);
    let mut state = 0x2545F4914F6CDD1Du64;
    let mut next = || {
        state ^= state << 13;
        state ^= state >> 7;
        state ^= state << 17;
        state
    };
    let mut errors = 0;
    for round in 0..600 {
        let src = if round % 2 == 0 { &bytes } else { &plain };
        let mut b = src.clone();
        match round % 3 {
            0 => b.truncate((next() as usize) % src.len()),
            1 => {
                for _ in 0..1 + next() % 8 {
                    let i = 128 + (next() as usize) % (src.len() - 128);
                    b[i] ^= 1 << (next() % 8);
                }
            }
            _ => {
                let i = 128 + (next() as usize) % (src.len() - 136);
                let v = (next() as u32).to_le_bytes();
                b[i..i + 4].copy_from_slice(&v);
            }
        }
        if let Err(e) = dy_from_bytes(p, &b) {
            let s = e.to_string();
            assert!(
                s.starts_with("dy019253-plain.mat: ") && !s.contains('\n'),
                "{s}"
            );
            errors += 1;
        }
    }
    assert!(errors > 100, "{errors}");
}

fn json(path: &Path) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap()
}

fn at(v: &serde_json::Value, dotted: &str) -> f64 {
    dotted
        .split('.')
        .fold(v, |v, k| &v[k])
        .as_f64()
        .unwrap_or_else(|| panic!("{dotted}"))
}

/// Acceptance: the calibration fits of the beam and phase-coil scans agree with the
/// facility's stored ω (and σ) within 2σ of the fit's own uncertainty; and the fit is the
/// same least-squares optimum scipy's `curve_fit` finds (the data README's refit), to a
/// hundredth of its uncertainty, with the same uncertainties to 1 %.
#[test]
fn calibration_fits_agree_with_the_stored_values() {
    use echolock_analysis::calibration::{Envelope, fit_scan};
    let Some(dir) = data("calibration_fits_agree_with_the_stored_values") else {
        return;
    };
    let calib = dir.join("calib");
    // (scan, json, stored ω, stored σ, scipy ω, ±, scipy σ, ±, envelope)
    let mut cases = Vec::new();
    for stem in ["beam_2021-06-23T10-22-19", "beam_2021-10-22T09-26-17"] {
        let j = json(&calib.join(format!("{stem}.json")));
        cases.push((
            format!("{stem}_scan.csv"),
            at(&j, "stored.omega0_rad_per_A"),
            Some(at(&j, "stored.sigma_A")),
            (
                at(&j, "refit_scipy_curve_fit.omega0"),
                at(&j, "refit_scipy_curve_fit.omega0_err"),
            ),
            Some((
                at(&j, "refit_scipy_curve_fit.sigma_A"),
                at(&j, "refit_scipy_curve_fit.sigma_err"),
            )),
            Envelope::Gaussian,
        ));
    }
    let pc = json(&calib.join("phasecoil.json"));
    cases.push((
        "phasecoil_smallpsu_scan.csv".to_string(),
        at(&pc, "smallpsu.stored.smpsufreq_rad_per_A"),
        Some(at(&pc, "smallpsu.stored.sigma_A")),
        (
            at(&pc, "smallpsu.refit_scipy_curve_fit.omega"),
            at(&pc, "smallpsu.refit_scipy_curve_fit.omega_err"),
        ),
        Some((
            at(&pc, "smallpsu.refit_scipy_curve_fit.sigma_A"),
            at(&pc, "smallpsu.refit_scipy_curve_fit.sigma_err"),
        )),
        Envelope::Gaussian,
    ));
    cases.push((
        "phasecoil_phase_scan.csv".to_string(),
        at(&pc, "phase.stored.PCfreq_rad_per_A"),
        None,
        (
            at(&pc, "phase.refit_plain_cos.omega"),
            at(&pc, "phase.refit_plain_cos.omega_err"),
        ),
        None,
        Envelope::None,
    ));
    cases.push((
        "phasecoil_phase_scan.csv".to_string(),
        at(&pc, "phase.stored.PCfreq_rad_per_A"),
        None,
        (
            at(&pc, "phase.refit_gauss_envelope.omega"),
            at(&pc, "phase.refit_gauss_envelope.omega_err"),
        ),
        Some((
            at(&pc, "phase.refit_gauss_envelope.sigma_A"),
            at(&pc, "phase.refit_gauss_envelope.sigma_err"),
        )),
        Envelope::Gaussian,
    ));
    for (scan, stored_w, stored_s, (sw, swe), scipy_s, env) in cases {
        let s = facility::read_scan_csv(&calib.join(&scan)).unwrap();
        let f = fit_scan(&s.currents_a, &s.detector_a, env).unwrap();
        let w = f.omega0_rad_per_a;
        let z = (stored_w - w.value) / w.err;
        eprintln!(
            "{scan} ({env:?}): ω = {:.4} ± {:.4} rad/A (scipy {sw:.4} ± {swe:.4}; stored {stored_w:.4}, z = {z:+.2}); σ = {:.5} ± {:.5} A",
            w.value, w.err, f.sigma_a.value, f.sigma_a.err
        );
        assert!(z.abs() < 2.0, "{scan}: stored ω is {z:.2}σ away");
        assert!(
            (w.value - sw).abs() < 0.01 * swe,
            "{scan}: {} vs scipy {sw}",
            w.value
        );
        assert!(
            (w.err / swe - 1.0).abs() < 0.01,
            "{scan}: err {} vs {swe}",
            w.err
        );
        if let Some((ss, sse)) = scipy_s {
            assert!(
                (f.sigma_a.value - ss).abs() < 0.01 * sse,
                "{scan}: σ {} vs {ss}",
                f.sigma_a.value
            );
            assert!((f.sigma_a.err / sse - 1.0).abs() < 0.01);
        }
        if let Some(st) = stored_s {
            let zs = (st - f.sigma_a.value) / f.sigma_a.err;
            eprintln!("    stored σ {st:.5}: z = {zs:+.2}");
            assert!(zs.abs() < 2.0, "{scan}: stored σ is {zs:.2}σ away");
        }
    }
    // E0 and FWHM of the first beam scan against the README's refit.
    let j = json(&calib.join("beam_2021-06-23T10-22-19.json"));
    let s = facility::read_scan_csv(&calib.join("beam_2021-06-23T10-22-19_scan.csv")).unwrap();
    let f = fit_scan(&s.currents_a, &s.detector_a, Envelope::Gaussian).unwrap();
    let e = f
        .beam_energy(
            echolock_facility::constants::BEFF1_T_M_PER_A,
            &echolock_facility::constants::Assa,
        )
        .unwrap();
    let (e0, e0e) = (
        at(&j, "refit_scipy_curve_fit.E0_meV"),
        at(&j, "refit_scipy_curve_fit.E0_err"),
    );
    let (fw, fwe) = (
        at(&j, "refit_scipy_curve_fit.FWHM_meV"),
        at(&j, "refit_scipy_curve_fit.FWHM_err"),
    );
    assert!((e.e0_mev.value - e0).abs() < 0.01 * e0e && (e.e0_mev.err / e0e - 1.0).abs() < 0.01);
    assert!(
        (e.fwhm_mev.value - fw).abs() < 0.01 * fwe && (e.fwhm_mev.err / fwe - 1.0).abs() < 0.02
    );
}
