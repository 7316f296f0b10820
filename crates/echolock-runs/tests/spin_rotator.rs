//! Issue 3 acceptance: the spin-rotator closed loop against the simulated instrument, with
//! noise and fixed seeds (and without noise where the statement is about determinism).
//! Numbers printed with `cargo test -p echolock-cli --test spin_rotator -- --nocapture`.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use echolock_core::{Averaging, ErrorDetectorKind};
use echolock_runs::Config;
use echolock_runs::closed_loop::{Discard, LoopPeriod, LoopSummary, Observer, run_closed_loop};
use echolock_runs::controller::wide;
use std::path::PathBuf;

struct Periods(Vec<LoopPeriod>);
impl Observer for Periods {
    fn period(&mut self, p: &LoopPeriod) {
        self.0.push(*p);
    }
}

fn a0(energy_mev: f64) -> f64 {
    echolock_physics::perfect_amplitude_a(echolock_physics::precession_constant_rad_per_a(
        1.5e-5, energy_mev,
    ))
}

fn run(c: &Config) -> LoopSummary {
    run_closed_loop(c, None, &mut Discard).unwrap()
}

fn phase(k: usize) -> f64 {
    k as f64 * std::f64::consts::TAU / 16.0
}

/// 16 sample phases × (0.3 a0 at 8 meV, 0.3 a0 at 5 meV, 1.7 a0 at 5 meV), default detector,
/// default noise: every run locks (|a/a0 − 1| ≤ 1 % to the end) within 10 s.
/// 1.7 a0 at 8 meV (1.25 A) is beyond the paper driver's ±1 A, hence 5 meV (a0 = 0.58 A).
#[test]
fn default_detector_locks_for_every_phase_from_both_sides() {
    let mut worst: f64 = 0.0;
    let mut times = Vec::new();
    for (energy, ratio) in [(8.0, 0.3), (5.0, 0.3), (5.0, 1.7)] {
        for k in 0..16 {
            let mut c = Config::default();
            c.beam.energy_mev = energy;
            c.sample.phase_rad = phase(k);
            c.controller.initial_amplitude_a = (ratio * a0(energy)) as f32;
            c.run.duration_s = 40.0;
            c.run.seed = 100 + k as u64;
            let s = run(&c);
            let t = s
                .lock_time_s
                .unwrap_or_else(|| panic!("E={energy} start {ratio} phase {k}: no lock"));
            assert!(
                t <= 10.0,
                "E={energy} start {ratio} phase {k}: lock after {t} s"
            );
            worst = worst.max(t);
            times.push(t);
        }
    }
    times.sort_by(f64::total_cmp);
    println!(
        "phase-referenced: 48 runs lock, median {:.1} s, worst {worst:.1} s",
        times[times.len() / 2]
    );
}

/// The paper's detector (`fig:modelfirstlevel`: the larger of the 2f sin and cos outputs)
/// as the acquisition's error: without noise (so that the outcome is deterministic), from
/// 0.3 a0 it fails for some sample phases (4 of 16: 4, 5, 6 and 7), where the phase-referenced
/// detector locks for all (`default_detector_locks_for_every_phase_from_both_sides`). From 1.7 a0 the
/// harmonic-dominance jump of the acquisition brings it in at every phase.
#[test]
fn paper_detector_fails_for_some_sample_phases() {
    let mut locked_from_below = Vec::new();
    let mut locked_from_above = Vec::new();
    for (ratio, list) in [(0.3, &mut locked_from_below), (1.7, &mut locked_from_above)] {
        for k in 0..16 {
            let mut c = Config::default();
            c.noise.enabled = false;
            c.beam.energy_mev = 5.0;
            c.sample.phase_rad = phase(k);
            c.controller.error_detector = ErrorDetectorKind::Paper;
            c.controller.initial_amplitude_a = (ratio * a0(5.0)) as f32;
            c.run.duration_s = 60.0;
            if run(&c).lock_time_s.is_some() {
                list.push(k);
            }
        }
    }
    println!(
        "paper detector locks from 0.3 a0 for phases {locked_from_below:?}, from 1.7 a0 for {locked_from_above:?} (of 0..16, δ = k·2π/16)"
    );
    // Noise-free, so deterministic: the phases themselves are asserted.
    assert_eq!(
        locked_from_below,
        [0, 1, 2, 3, 8, 9, 10, 11, 12, 13, 14, 15],
        "from 0.3 a0"
    );
    assert_eq!(
        locked_from_above,
        (0..16).collect::<Vec<_>>(),
        "from 1.7 a0"
    );
}

/// Lock time with the default tuning and the default (real-instrument) noise: ≤ 10 s for
/// every seed; the median is reported (aim: ≤ 3 s).
#[test]
fn lock_time_with_default_noise() {
    let mut t = Vec::new();
    for seed in 1..=24 {
        let mut c = Config::default();
        c.run.seed = seed;
        c.run.duration_s = 40.0;
        c.controller.initial_amplitude_a = (0.3 * a0(8.0)) as f32;
        let s = run(&c);
        let lt = s.lock_time_s.expect("locks");
        assert!(lt <= 10.0, "seed {seed}: {lt} s");
        t.push(lt);
    }
    t.sort_by(f64::total_cmp);
    let median = t[t.len() / 2];
    println!(
        "lock time from 0.3 a0, 24 seeds: median {median:.1} s, worst {:.1} s",
        t[23]
    );
    assert!(median <= 3.0, "median lock time {median} s");
}

/// Once tracking, each period's amplitude error x̂ scatters as the count model's bound for
/// one period's lock-in statistics says (`sawtooth_bounds`, harmonics 0–4, at the period's
/// centre phase ±π/4), less efficiently only by what the fixed white-noise weights and the
/// response correction's noise amplification cost; and the amplitude's jitter is what the
/// Kalman filter claims (its reported uncertainty).
#[test]
fn amplitude_jitter_is_at_the_noise_floor() {
    use echolock_analysis::sawtooth_bounds::{CentrePhase, Information, SawtoothMeasurement};
    let mut c = Config::default();
    c.run.duration_s = 1200.0;
    c.noise.intensity_drift_rel = 0.0;
    let mut p = Periods(Vec::new());
    run_closed_loop(&c, None, &mut p).unwrap();
    let locked: Vec<&LoopPeriod> = p.0.iter().filter(|q| q.t_s > 100.0 && q.tracking).collect();
    assert!(locked.len() > 5000);
    let sd = |v: &[f64]| {
        let m = v.iter().sum::<f64>() / v.len() as f64;
        (v.iter().map(|x| (x - m) * (x - m)).sum::<f64>() / (v.len() - 1) as f64).sqrt()
    };
    let xhat: Vec<f64> = locked.iter().map(|q| q.amplitude_error).collect();
    let x: Vec<f64> = locked
        .iter()
        .map(|q| q.amplitude_a / q.perfect_amplitude_a - 1.0)
        .collect();
    let claimed = locked
        .iter()
        .map(|q| q.amplitude_uncertainty_rel)
        .sum::<f64>()
        / locked.len() as f64;
    // The bound for one period's statistics, the mean of the two centre phases' variances.
    let counts = c.noise.count_rate_per_s / wide(c.controller.sawtooth_frequency_hz);
    let phi = std::f64::consts::PI * wide(c.controller.centre_offset_rel);
    let var_bound = [phi, -phi]
        .iter()
        .map(|&phase_rad| {
            let m = SawtoothMeasurement {
                centre_phases: vec![CentrePhase {
                    phase_rad,
                    weight: 1.0,
                }],
                information: Information::Harmonics(4),
                ..SawtoothMeasurement::new(0.6 * 0.597, 0.4)
            };
            m.bounds().unwrap().amplitude_error_var.unwrap() / counts
        })
        .sum::<f64>()
        / 2.0;
    let efficiency = var_bound / (sd(&xhat) * sd(&xhat));
    println!(
        "per-period x̂: sd {:.3} % (bound {:.3} %, efficiency {efficiency:.3}); amplitude jitter {:.4} %, claimed {:.4} %",
        100.0 * sd(&xhat),
        100.0 * var_bound.sqrt(),
        100.0 * sd(&x),
        100.0 * claimed
    );
    // 5500 periods: the efficiency is known to ±4 %; 0.809 when written (the README's 0.81),
    // asserted to 3 of those errors (±0.097).
    assert!(
        (efficiency - 0.809).abs() < 3.0 * 0.04 * 0.809,
        "{efficiency}"
    );
    // The filter's steady state: P⁻ from q and the information per period on θ, R_eff
    // (P⁻² − qP⁻ − qR_eff = 0, q = (g·1 %)², g the tracking gain per period), K = P⁻/(P⁻ +
    // R_eff). The level and polarisation shared by the periods give R_eff below the
    // variance of one period's own estimate (W free in it). The filter claims √P⁻, the
    // right figure for a beam whose a0 wanders by q per period; this beam's a0 is fixed, so
    // the amplitude's error is the filtered noise alone, var = K R_eff/(2 − K) (≈ P⁻/2).
    let g = std::f64::consts::TAU * wide(c.controller.tracking_bandwidth_hz)
        / wide(c.controller.sawtooth_frequency_hz);
    let q = (g * 0.01).powi(2);
    let r = sd(&xhat).powi(2);
    let p_prior = claimed * claimed;
    let r_eff = (p_prior * p_prior - q * p_prior) / q;
    let k = p_prior / (p_prior + r_eff);
    let expected = (k * r_eff / (2.0 - k)).sqrt();
    println!(
        "information per period on θ: R_eff = ({:.3} %)², {:.2} of one period's own; amplitude jitter expected from the filter {:.4} %",
        100.0 * r_eff.sqrt(),
        r_eff / r,
        100.0 * expected
    );
    // Shared, the nuisance gives back part of what each period spends on it (0.59 when
    // written), but no more than the bound with it known allows.
    assert!(r_eff < 0.8 * r && r_eff > 0.5 * var_bound, "{r_eff} vs {r}");
    // The jitter's correlation time is ~1/K ≈ 80 periods: ~60 independent values, ±10 %.
    assert!(
        (sd(&x) / expected - 1.0).abs() < 0.3,
        "{} vs {expected}",
        sd(&x)
    );
}

/// Without noise the loop settles within 0.05 % of a0, less the envelope's (computable) shift
/// of the 2f zero, for every sample phase (the worst of the 16 phases 0.028 % when written:
/// noise-free, so deterministic; the bound is the README's, not a rounding of it).
#[test]
fn settles_within_a_tenth_of_a_percent_without_noise() {
    // The envelope shift: the 2f zero of an otherwise ideal instrument.
    let mut ideal = Config::default();
    ideal.noise.enabled = false;
    ideal.coil_driver.ac_corner_hz = 0.0;
    ideal.phase_coil.time_constant_s = 0.0;
    ideal.instrument.flight_path_m = 0.0;
    ideal.detector.f1_hz = f64::INFINITY;
    ideal.detector.f2_hz = f64::INFINITY;
    let sweep =
        echolock_runs::open_loop::harmonic_sweep(&ideal, 0.9 * a0(8.0), 1.1 * a0(8.0), 11, |_| {})
            .unwrap();
    let shift = sweep.zero_crossing_2f_a.unwrap() / sweep.perfect_amplitude_a - 1.0;
    assert!(shift < 0.0 && shift > -3e-4, "envelope shift {shift}");
    let mut worst: f64 = 0.0;
    for k in 0..16 {
        let mut c = Config::default();
        c.noise.enabled = false;
        c.run.duration_s = 200.0;
        c.sample.phase_rad = phase(k);
        let s = run(&c);
        let x = s.final_amplitude_a / s.perfect_amplitude_a - 1.0;
        worst = worst.max((x - shift).abs());
        assert!((x - shift).abs() < 5e-4, "phase {k}: a/a0 − 1 = {x}");
    }
    println!(
        "noise-free settling: envelope shift {:.4} %, worst |a/a0 − 1 − shift| {:.4} %",
        100.0 * shift,
        100.0 * worst
    );
}

/// Steady state: the mean of the last-quarter read-outs over 8 seeds of 120 s, |P| and δ
/// after the response correction, unbiased within 3 of their own standard errors (the
/// window's σ of each run, combined: σ/√8 ≈ 0.05 % of |P| and 0.4 mrad); without the
/// correction the read-out is that of the apparatus response at f, |h(f)| and −arg h(f),
/// within the same 3 standard errors.
#[test]
fn steady_state_readout() {
    let runs = |correct: bool| {
        let (mut p, mut d, mut vp, mut vd) = (0.0, 0.0, 0.0, 0.0);
        for seed in 1..=8 {
            let mut c = Config::default();
            c.run.seed = seed;
            c.run.duration_s = 120.0;
            c.controller.correct_readout = correct;
            let s = run(&c);
            p += s.polarisation / 8.0;
            d += s.phase_rad / 8.0;
            vp += (s.polarisation_uncertainty / 8.0).powi(2);
            vd += (s.phase_uncertainty_rad / 8.0).powi(2);
        }
        (p, d, vp.sqrt(), vd.sqrt())
    };
    let (p, d, sp, sd) = runs(true);
    let truth = 0.6 * 0.597;
    println!(
        "corrected read-out: |P| = {p:.5} ({:+.3} %, {:+.2} SE), δ = {d:.5} rad ({:+.2} mrad, {:+.2} SE); SE {:.3} %, {:.2} mrad",
        100.0 * (p / truth - 1.0),
        (p - truth) / sp,
        1e3 * (d - 0.4),
        (d - 0.4) / sd,
        100.0 * sp / truth,
        1e3 * sd
    );
    assert!((p - truth).abs() < 3.0 * sp, "|P| {p} ± {sp}");
    assert!((d - 0.4).abs() < 3.0 * sd, "δ {d} ± {sd}");
    let (pu, du, spu, sdu) = runs(false);
    let h = echolock_runs::controller::configured_response(&Config::default()).eval(5.0);
    println!(
        "uncorrected read-out: |P| = {pu:.5} ({:+.2} %; |h(f)| − 1 = {:+.2} %), δ = {du:.4} rad ({:+.1} mrad; −arg h(f) = {:+.1} mrad)",
        100.0 * (pu / truth - 1.0),
        100.0 * (h.norm() as f64 - 1.0),
        1e3 * (du - 0.4),
        -1e3 * h.arg() as f64
    );
    assert!(
        (pu - truth * h.norm() as f64).abs() < 3.0 * spu,
        "|P| {pu} ± {spu}"
    );
    assert!(
        (du - 0.4 + h.arg() as f64).abs() < 3.0 * sdu,
        "δ {du} ± {sdu}"
    );
}

fn scenario(name: &str) -> Config {
    let path = PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../../configs")
        .join(name);
    echolock_runs::load(Some(&path), None).unwrap()
}

/// Tracking the nozzle ramp of `configs/nozzle-ramp.toml` (36 K → 44.1 K from 150 s over
/// 300 s): the amplitude stays within 0.5 % of the instantaneous a0 throughout (from 30 s,
/// once the acquisition has settled, to the end: before, during and after the ramp), and its
/// 10-second means within 0.2 %; the read-out stays unbiased because the time of flight is
/// followed.
#[test]
fn tracks_the_nozzle_ramp() {
    let c = scenario("nozzle-ramp.toml");
    let mut p = Periods(Vec::new());
    let s = run_closed_loop(&c, None, &mut p).unwrap();
    let lock = s.lock_time_s.expect("locks");
    assert!(lock < 10.0);
    let after: Vec<&LoopPeriod> = p.0.iter().filter(|q| q.t_s > 30.0).collect();
    let x: Vec<f64> = after
        .iter()
        .map(|q| q.amplitude_a / q.perfect_amplitude_a - 1.0)
        .collect();
    let worst = x.iter().fold(0.0f64, |m, v| m.max(v.abs()));
    let worst10 = x
        .chunks(50)
        .map(|w| (w.iter().sum::<f64>() / w.len() as f64).abs())
        .fold(0.0f64, f64::max);
    let first = p.0.first().unwrap().perfect_amplitude_a;
    let last = p.0.last().unwrap().perfect_amplitude_a;
    println!(
        "nozzle ramp: a0 {first:.4} → {last:.4} A; lock after {lock:.1} s; from 30 s on worst |a/a0 − 1| {:.3} %, worst 10-s mean {:.3} %; final δ {:.4} rad (true {:.4})",
        100.0 * worst,
        100.0 * worst10,
        s.phase_rad,
        s.true_phase_rad
    );
    assert!(last / first > 1.1);
    assert!(worst < 0.005);
    assert!(worst10 < 0.002);
    assert!((s.phase_rad - s.true_phase_rad).abs() < 0.005);
    assert!((s.polarisation / s.true_polarisation - 1.0).abs() < 0.005);
}

/// Hold (`configs/hold.toml`): while the polarisation is gone (30 s) the amplitude drifts
/// by less than 0.5 %, and when it returns the loop relocks within the lock time.
#[test]
fn holds_while_the_polarisation_is_gone() {
    let c = scenario("hold.toml");
    let (t0, t1) = (30.0, 60.0);
    let mut p = Periods(Vec::new());
    let s = run_closed_loop(&c, None, &mut p).unwrap();
    let during: Vec<&LoopPeriod> =
        p.0.iter()
            .filter(|q| q.t_s > t0 + 0.5 && q.t_s < t1)
            .collect();
    assert!(during.iter().filter(|q| q.holding).count() as f64 > 0.9 * during.len() as f64);
    let before = p.0.iter().rfind(|q| q.t_s < t0).unwrap().amplitude_a;
    let drift = during
        .iter()
        .map(|q| (q.amplitude_a / before - 1.0).abs())
        .fold(0.0f64, f64::max);
    // Relock: the last time after the return that |a/a0 − 1| exceeded 1 %.
    let relock =
        p.0.iter()
            .filter(|q| q.t_s > t1 && (q.amplitude_a / q.perfect_amplitude_a - 1.0).abs() > 0.01)
            .map(|q| q.t_s - t1)
            .fold(0.0f64, f64::max);
    println!(
        "hold: amplitude drift while |P| = 0: {:.3} %; back within 1 % after {relock:.1} s; final |P| {:.4}",
        100.0 * drift,
        s.polarisation
    );
    assert!(drift < 0.005);
    assert!(relock <= 10.0);
    assert!(s.lock_time_s.is_some());
}

/// Bad settings are refused with an error naming the setting.
#[test]
fn bad_settings_name_the_setting() {
    type Edit = Box<dyn Fn(&mut Config)>;
    let cases: Vec<(Edit, &str)> = vec![
        (
            Box::new(|c| {
                c.controller.averaging = Averaging::Lowpass;
                c.controller.lowpass_time_constant_s = 0.0
            }),
            "controller.lowpass_time_constant_s",
        ),
        (
            Box::new(|c| c.controller.centre_offset_rel = 1.5),
            "controller.centre_offset_rel",
        ),
        (
            Box::new(|c| c.controller.centre_offset_rel = -0.1),
            "controller.centre_offset_rel",
        ),
        (
            Box::new(|c| c.run.sample_rate_hz = 1003.0),
            "controller.sawtooth_frequency_hz",
        ),
        (
            Box::new(|c| c.controller.acquisition_bandwidth_hz = 2.0),
            "controller.acquisition_bandwidth_hz",
        ),
    ];
    for (set, key) in cases {
        let mut c = Config::default();
        set(&mut c);
        let e = run_closed_loop(&c, None, &mut Discard).unwrap_err();
        assert_eq!(e.key, key, "{e}");
    }
    // The stability limit is computed: f / (2π) at 5 Hz (the acquisition's gain per period
    // below 1, so that it never overshoots).
    let mut c = Config::default();
    c.controller.acquisition_bandwidth_hz = 0.8;
    let e = run_closed_loop(&c, None, &mut Discard).unwrap_err();
    assert!(e.allowed.contains("unstable"), "{e}");
    assert!(e.allowed.contains("0.795"), "{e}");
}

/// The paper's first-order low-pass lock-ins (`averaging = "lowpass"`) also lock with the
/// phase-referenced detector (at a bandwidth inside their lower stability limit), and read
/// out |P| and δ within 1 % and 10 mrad (0.3576 and 0.4033 for 0.3582 and 0.4). Not to
/// the window's standard errors: with low-pass lock-ins the window claims about half the
/// boxcar's σ (2.4e-4 against 4.9e-4 in |P| at 90 s), and over seeds 1–12 |P| reads
/// −5.5 of those σ low on average (≈ −0.37 %) and δ scatters by 2.5 of them (rms): the
/// low-pass lanes' correlation is not yet fully in the window's variance.
#[test]
fn lowpass_averaging_locks_and_reads_out() {
    let mut c = Config::default();
    c.controller.averaging = Averaging::Lowpass;
    c.controller.lowpass_time_constant_s = 0.5;
    c.controller.acquisition_bandwidth_hz = 0.3;
    c.run.duration_s = 90.0;
    let s = run(&c);
    let lock = s.lock_time_s.expect("locks");
    println!(
        "low-pass lock-ins: lock after {lock:.1} s, a/a0 − 1 = {:+.3} %, |P| {:.4}, δ {:.4}",
        100.0 * (s.final_amplitude_a / s.perfect_amplitude_a - 1.0),
        s.polarisation,
        s.phase_rad
    );
    assert!(lock < 15.0);
    assert!((s.polarisation / s.true_polarisation - 1.0).abs() < 0.01);
    assert!((s.phase_rad - s.true_phase_rad).abs() < 0.01);
    // The window's σ takes the low-pass outputs' correlation between periods: about the
    // boxcar's of the same run (over seeds 1–12, 2026-12-18: 0.154 % and 1.5 mrad against
    // the boxcar's 0.138 % and 1.4 mrad, and a scatter of the low-pass read-out of 0.12 %
    // and 1.5 mrad; without the correlation the window claimed half the boxcar's).
    let mut b = c.clone();
    b.controller.averaging = Averaging::Boxcar;
    let sb = run(&b);
    let ratio = [
        s.polarisation_uncertainty / sb.polarisation_uncertainty,
        s.phase_uncertainty_rad / sb.phase_uncertainty_rad,
    ];
    println!(
        "low-pass σ over the boxcar's: |P| {:.2}, δ {:.2}",
        ratio[0], ratio[1]
    );
    assert!(ratio.iter().all(|r| (0.8..1.6).contains(r)), "{ratio:?}");
}

/// Issue 14: beam-energy steps at 30 s from 8 meV to 2, 2.5, 5, 10, 12 and 14 meV (two
/// seeds each): 10 s after the step the amplitude is within 1 % of the new a0, |P| read from
/// then on (the mean of the periods from 40 to 50 s) is within 1 % of the truth, and no
/// period from a second after the step is marked locked with the amplitude more than 3 % off.
/// (The 10-s mean's own scatter is ≈ 0.3 %; a 2-s mean wanders by up to 0.8 % without any
/// step. What the same seed reads without the step is printed beside it.)
#[test]
fn energy_steps_relock_and_never_claim_a_false_lock() {
    use echolock_sim::config::ScheduleKind;
    let late_polarisation = |p: &Periods| {
        let late: Vec<f64> =
            p.0.iter()
                .filter(|q| q.t_s >= 40.0)
                .map(|q| q.polarisation)
                .collect();
        late.iter().sum::<f64>() / late.len() as f64
    };
    let mut worst_amplitude: f64 = 0.0;
    let mut worst_polarisation: f64 = 0.0;
    let mut worst_relock: f64 = 0.0;
    for seed in [1u64, 2] {
        let mut c = Config::default();
        c.run.seed = seed;
        c.run.duration_s = 50.0;
        let mut p = Periods(Vec::new());
        let s = run_closed_loop(&c, None, &mut p).unwrap();
        let unstepped = late_polarisation(&p) / s.true_polarisation;
        for energy in [2.0, 2.5, 5.0, 10.0, 12.0, 14.0] {
            c.beam.schedule.kind = ScheduleKind::Table;
            c.beam.schedule.times_s = vec![30.0, 30.001];
            c.beam.schedule.energies_mev = vec![8.0, energy];
            let mut p = Periods(Vec::new());
            let s = run_closed_loop(&c, None, &mut p).unwrap();
            let a0 = a0(energy);
            for q in p.0.iter().filter(|q| q.t_s > 31.0) {
                let off = q.amplitude_a / a0 - 1.0;
                assert!(
                    !(q.locked && off.abs() > 0.03),
                    "{energy} meV seed {seed}: locked at {:.1} s with a/a0 − 1 = {off:.3}",
                    q.t_s
                );
            }
            let at40 = p.0.iter().find(|q| q.t_s >= 40.0).unwrap();
            let off = at40.amplitude_a / a0 - 1.0;
            let pol = late_polarisation(&p) / s.true_polarisation;
            assert!(
                off.abs() <= 0.01 && (pol - 1.0).abs() <= 0.01,
                "{energy} meV seed {seed}: at 40 s a/a0 − 1 = {off:.4}, |P|/truth {pol:.4} (without the step {unstepped:.4})"
            );
            let relock = s.lock_time_s.unwrap() - 30.0;
            worst_amplitude = worst_amplitude.max(off.abs());
            worst_polarisation = worst_polarisation.max((pol - 1.0).abs());
            println!(
                "{energy} meV seed {seed}: relock {relock:.1} s after the step; at 40 s a/a0 − 1 = {off:+.4}; |P|/truth from 40 s {pol:.4} (without the step {unstepped:.4})"
            );
            worst_relock = worst_relock.max(relock);
        }
    }
    println!(
        "energy steps: 10 s after, worst |a/a0 − 1| {:.3} %, worst |P| error from 40 s {:.3} %; relocked within {worst_relock:.1} s",
        100.0 * worst_amplitude,
        100.0 * worst_polarisation
    );
}

/// Issue 14: at 11 meV and |P| 0.21, from 0.3 a0 and from 1.7 a0 at 16 sample phases, every
/// run locks within 10 s. 1.7 a0 is 1.47 A there, beyond the paper's ±1 A driver: the
/// simulated driver and the controller's limit are raised to 1.6 and 1.5 A for it (with
/// the 1-A driver the sawtooth clips, and the model the controller fits no longer holds).
/// Seeds 300–315 (`ECHOLOCK_11MEV_SEEDS=N` runs seeds N…N+15 and prints every lock time
/// instead of asserting). Over the seed sets 200, 300, 400 and 500 (128 runs) the slowest
/// lock is 9.8 s (seeds 300, 1.7 a0); the sets' medians are 2.4–2.8 s.
fn seed_base() -> u64 {
    std::env::var("ECHOLOCK_11MEV_SEEDS")
        .map_or(300, |v| v.parse().expect("ECHOLOCK_11MEV_SEEDS: a number"))
}

#[test]
fn locks_at_11_mev_from_both_sides_at_every_phase() {
    let mut times = Vec::new();
    for ratio in [0.3, 1.7] {
        for k in 0..16 {
            let mut c = Config::default();
            c.beam.energy_mev = 11.0;
            c.sample.polarisation = 0.21 / c.beam.polarisation;
            c.sample.phase_rad = phase(k);
            c.coil_driver.current_limit_a = 1.6;
            c.controller.max_amplitude_a = 1.5;
            c.controller.initial_amplitude_a = (ratio * a0(11.0)) as f32;
            c.run.duration_s = 40.0;
            c.run.seed = seed_base() + k as u64;
            let s = run(&c);
            let t = s
                .lock_time_s
                .unwrap_or_else(|| panic!("start {ratio} phase {k}: no lock"));
            if std::env::var_os("ECHOLOCK_11MEV_SEEDS").is_some() {
                println!("start {ratio} phase {k}: lock after {t:.1} s");
            } else {
                assert!(t <= 10.0, "start {ratio} phase {k}: lock after {t} s");
            }
            times.push(t);
        }
    }
    times.sort_by(f64::total_cmp);
    println!(
        "11 meV, |P| 0.21: 32 runs lock, median {:.1} s, worst {:.1} s",
        times[times.len() / 2],
        times[times.len() - 1]
    );
}

/// A hand-over from a noisy acquisition at |P| 0.03 (white-noise case, sample phase 6.0,
/// seed 29017) put the estimate at 1.44 a0, beyond the 1-A limit (1.36 a0): every period
/// then ran at the limit, 5.6 % from the estimate, none was taken as a measurement, and
/// the loop held there for good (found by the operating-range Monte Carlo). The estimate
/// is now kept within the amplitude limits: the loop recovers and tracks within 3 % of a0
/// by 60 s.
#[test]
fn an_estimate_beyond_the_amplitude_limit_does_not_stick() {
    use echolock_runs::compare::Case;
    let base = Config::default();
    let mut c = Case::White.apply(&base);
    c.sample.polarisation = 0.03 / c.beam.polarisation;
    c.sample.phase_rad = 6.0;
    c.run.seed = base.run.seed.wrapping_add(1000 * 29 + 17);
    c.run.duration_s = 60.0;
    let mut p = Periods(Vec::new());
    run_closed_loop(&c, None, &mut p).unwrap();
    let last = p.0.last().unwrap();
    let off = last.amplitude_a / last.perfect_amplitude_a - 1.0;
    println!(
        "|P| 0.03, seed 29017: at 60 s a/a0 − 1 = {off:+.4}, tracking {}",
        last.tracking
    );
    assert!(last.tracking && off.abs() < 0.03, "a/a0 − 1 = {off}");
}

/// A run whose polarisation is zero from the start (issue 14: "a run that never reaches
/// |P| > 0 stays within its amplitude limits"): 120 s of counting noise alone, every
/// period's amplitude within `[min_amplitude_a, max_amplitude_a]`, finite, and never marked
/// locked.
#[test]
fn a_run_without_polarisation_stays_within_its_amplitude_limits() {
    let mut c = Config::default();
    c.sample.polarisation = 0.0;
    c.run.duration_s = 120.0;
    let mut p = Periods(Vec::new());
    run_closed_loop(&c, None, &mut p).unwrap();
    let (lo, hi) = (
        f64::from(c.controller.min_amplitude_a),
        f64::from(c.controller.max_amplitude_a),
    );
    assert!(p.0.len() >= 590, "{} periods", p.0.len());
    let (mut min, mut max) = (f64::INFINITY, 0.0f64);
    for q in &p.0 {
        assert!(
            q.amplitude_a.is_finite() && q.amplitude_a >= lo && q.amplitude_a <= hi,
            "t {} s: amplitude {} A outside [{lo}, {hi}]",
            q.t_s,
            q.amplitude_a
        );
        assert!(!q.locked, "t {} s: locked without polarisation", q.t_s);
        min = min.min(q.amplitude_a);
        max = max.max(q.amplitude_a);
    }
    println!(
        "|P| = 0 for 120 s: amplitude {min:.4} … {max:.4} A within [{lo}, {hi}], never locked"
    );
}
