//! A series of ISF scans analysed together: a fit per scan, the scans grouped by
//! temperature (within a tolerance, 1 K by default), a Chudley–Elliott fit of α(ΔK) per
//! group, and the Arrhenius law at chosen ΔK across the groups.
//!
//! Scans without a temperature (processed files store none) join no group unless the
//! caller gives them one ([`SeriesOptions::assumed_temperature_k`]): a series of unknown
//! temperatures is not one temperature.

use super::arrhenius::{ArrheniusError, ArrheniusFit, ArrheniusPoint, fit_arrhenius};
use super::data::{IsfData, PointSelection};
use super::fit::{IsfError, IsfFit, IsfFitOptions, fit_isf};
use super::jump::{ChudleyElliottFit, JumpError, JumpGeometry, RatePoint, fit_chudley_elliott};

/// Options of a series analysis.
#[derive(Clone, Debug, PartialEq)]
pub struct SeriesOptions {
    /// The ISF fit.
    pub fit: IsfFitOptions,
    /// Which points of each scan.
    pub selection: PointSelection,
    /// Jump geometry of the Chudley–Elliott fit.
    pub geometry: JumpGeometry,
    /// Scans within this of a group's lowest temperature join it (K).
    pub temperature_tolerance_k: f64,
    /// Temperature given to scans that store none (K).
    pub assumed_temperature_k: Option<f64>,
    /// ΔK values (Å⁻¹) for the Arrhenius step.
    pub arrhenius_dk_per_angstrom: Vec<f64>,
    /// How far the chosen scan's |ΔK| may be from the Arrhenius |ΔK| (Å⁻¹).
    pub arrhenius_dk_tolerance_per_angstrom: f64,
}

impl SeriesOptions {
    /// Defaults: the fit's options as given, 1 K groups, the published jump geometry, the
    /// Arrhenius ΔK matched within 0.01 Å⁻¹.
    pub fn new(fit: IsfFitOptions) -> Self {
        SeriesOptions {
            fit,
            selection: PointSelection::default(),
            geometry: JumpGeometry::default(),
            temperature_tolerance_k: 1.0,
            assumed_temperature_k: None,
            arrhenius_dk_per_angstrom: Vec::new(),
            arrhenius_dk_tolerance_per_angstrom: 0.01,
        }
    }
}

/// The fit of one scan.
#[derive(Clone, Debug, PartialEq)]
pub struct ScanFit {
    /// The scan's name.
    pub name: String,
    /// ΔK (Å⁻¹), signed as stored.
    pub dk_per_angstrom: f64,
    /// Temperature (K): the stored one, or the assumed one.
    pub temperature_k: Option<f64>,
    /// Whether the temperature was assumed (not stored).
    pub temperature_assumed: bool,
    /// Indices of the points fitted.
    pub points: Vec<usize>,
    /// The fit.
    pub fit: IsfFit,
}

/// Fit one scan with the series' options.
pub fn fit_scan(data: &IsfData, options: &SeriesOptions) -> Result<ScanFit, IsfError> {
    let idx = data.selected(&options.selection);
    let t: Vec<f64> = idx.iter().map(|&i| data.times_ps[i]).collect();
    let p: Vec<f64> = idx.iter().map(|&i| data.polarisation[i]).collect();
    let sigma: Option<Vec<f64>> = data.sigma_counts.as_ref().map(|s| {
        idx.iter()
            .map(|&i| s.get(i).copied().unwrap_or(f64::NAN))
            .collect()
    });
    let numbers: Vec<usize> = idx.iter().map(|&i| i + 1).collect();
    let fit = fit_isf(&t, &p, sigma.as_deref(), Some(&numbers), &options.fit)?;
    let (temperature_k, assumed) = match (data.temperature_k, options.assumed_temperature_k) {
        (Some(t), _) => (Some(t), false),
        (None, Some(t)) => (Some(t), true),
        (None, None) => (None, false),
    };
    Ok(ScanFit {
        name: data.name.clone(),
        dk_per_angstrom: data.dk_per_angstrom,
        temperature_k,
        temperature_assumed: assumed,
        points: idx,
        fit,
    })
}

/// Scans of one temperature.
#[derive(Clone, Debug, PartialEq)]
pub struct TemperatureGroup {
    /// Mean temperature of the members (K).
    pub temperature_k: f64,
    /// Indices of the members in the fits given.
    pub members: Vec<usize>,
}

/// Group `fits` by temperature: sorted, a group takes every scan within `tolerance_k` of
/// its lowest. Scans without a temperature are returned apart.
pub fn group_by_temperature(
    fits: &[ScanFit],
    tolerance_k: f64,
) -> (Vec<TemperatureGroup>, Vec<usize>) {
    let mut with: Vec<(f64, usize)> = Vec::new();
    let mut without = Vec::new();
    for (i, f) in fits.iter().enumerate() {
        match f.temperature_k {
            Some(t) if t.is_finite() => with.push((t, i)),
            _ => without.push(i),
        }
    }
    with.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
    let mut groups: Vec<(f64, Vec<(f64, usize)>)> = Vec::new();
    for (t, i) in with {
        match groups.last_mut() {
            Some((lowest, members)) if t - *lowest <= tolerance_k => members.push((t, i)),
            _ => groups.push((t, vec![(t, i)])),
        }
    }
    let groups = groups
        .into_iter()
        .map(|(_, m)| {
            let mean = m.iter().map(|x| x.0).sum::<f64>() / m.len() as f64;
            let mut members: Vec<usize> = m.into_iter().map(|x| x.1).collect();
            members.sort_unstable();
            TemperatureGroup {
                temperature_k: mean,
                members,
            }
        })
        .collect();
    (groups, without)
}

/// The Chudley–Elliott fit of one temperature group.
#[derive(Clone, Debug, PartialEq)]
pub struct GroupJumpFit {
    /// The group's temperature (K).
    pub temperature_k: f64,
    /// Names of the scans fitted.
    pub files: Vec<String>,
    /// Scans left out, with why (their rate is on a bound: no uncertainty to weight by).
    pub excluded: Vec<(String, String)>,
    /// The fit, or why there is none.
    pub result: Result<ChudleyElliottFit, JumpError>,
}

/// The Chudley–Elliott fit of each group.
pub fn jump_fits(
    fits: &[ScanFit],
    groups: &[TemperatureGroup],
    options: &SeriesOptions,
) -> Vec<GroupJumpFit> {
    groups
        .iter()
        .map(|g| {
            let mut rates = Vec::new();
            let mut files = Vec::new();
            let mut excluded = Vec::new();
            for &i in &g.members {
                let f = &fits[i];
                let r = f.fit.rate();
                match r.half_width {
                    Some(e) if e > 0.0 && e.is_finite() => {
                        rates.push(RatePoint {
                            dk_per_angstrom: f.dk_per_angstrom,
                            alpha_per_ps: r.value,
                            alpha_err_per_ps: e,
                        });
                        files.push(f.name.clone());
                    }
                    _ => excluded.push((
                        f.name.clone(),
                        format!(
                            "`{}` = {} has no uncertainty ({:?}): not weighted into the jump fit",
                            r.name, r.value, r.state
                        ),
                    )),
                }
            }
            GroupJumpFit {
                temperature_k: g.temperature_k,
                files,
                excluded,
                result: fit_chudley_elliott(&rates, options.geometry, options.fit.level),
            }
        })
        .collect()
}

/// The scan chosen for the Arrhenius step in one group.
#[derive(Clone, Debug, PartialEq)]
pub struct ArrheniusChoice {
    /// The group's temperature (K).
    pub temperature_k: f64,
    /// The scan.
    pub name: String,
    /// Its ΔK (Å⁻¹).
    pub dk_per_angstrom: f64,
}

/// The Arrhenius step at one ΔK.
#[derive(Clone, Debug, PartialEq)]
pub struct ArrheniusStep {
    /// The ΔK asked for (Å⁻¹).
    pub dk_per_angstrom: f64,
    /// The scan used per temperature group.
    pub chosen: Vec<ArrheniusChoice>,
    /// Groups without a usable scan near that ΔK, with why.
    pub skipped: Vec<(f64, String)>,
    /// The fit, or why there is none.
    pub result: Result<ArrheniusFit, ArrheniusError>,
}

/// The Arrhenius law at `dk` across `groups`: in each group the scan whose |ΔK| is nearest
/// |dk|, if within the tolerance and its rate has an uncertainty.
pub fn arrhenius_step(
    fits: &[ScanFit],
    groups: &[TemperatureGroup],
    dk: f64,
    options: &SeriesOptions,
) -> ArrheniusStep {
    let mut chosen = Vec::new();
    let mut skipped = Vec::new();
    let mut points = Vec::new();
    for g in groups {
        let best = g.members.iter().copied().min_by(|&a, &b| {
            let d = |i: usize| (fits[i].dk_per_angstrom.abs() - dk.abs()).abs();
            d(a).total_cmp(&d(b))
        });
        let Some(i) = best else { continue };
        let f = &fits[i];
        let dist = (f.dk_per_angstrom.abs() - dk.abs()).abs();
        if !(dist <= options.arrhenius_dk_tolerance_per_angstrom) {
            skipped.push((
                g.temperature_k,
                format!(
                    "no scan within {} Å⁻¹ of |ΔK| = {} (nearest {}: {})",
                    options.arrhenius_dk_tolerance_per_angstrom,
                    dk.abs(),
                    f.name,
                    f.dk_per_angstrom
                ),
            ));
            continue;
        }
        let r = f.fit.rate();
        let Some(e) = r.half_width.filter(|e| *e > 0.0) else {
            skipped.push((
                g.temperature_k,
                format!(
                    "{}: `{}` has no uncertainty ({:?})",
                    f.name, r.name, r.state
                ),
            ));
            continue;
        };
        points.push(ArrheniusPoint {
            temperature_k: g.temperature_k,
            alpha_per_ps: r.value,
            alpha_err_per_ps: e,
        });
        chosen.push(ArrheniusChoice {
            temperature_k: g.temperature_k,
            name: f.name.clone(),
            dk_per_angstrom: f.dk_per_angstrom,
        });
    }
    ArrheniusStep {
        dk_per_angstrom: dk,
        chosen,
        skipped,
        result: fit_arrhenius(&points),
    }
}

/// Everything after the per-scan fits.
#[derive(Clone, Debug, PartialEq)]
pub struct SeriesResults {
    /// Temperature groups (indices into the fits).
    pub groups: Vec<TemperatureGroup>,
    /// Fits without a temperature (joined no group).
    pub without_temperature: Vec<usize>,
    /// One Chudley–Elliott fit per group.
    pub jump: Vec<GroupJumpFit>,
    /// One Arrhenius step per ΔK asked for.
    pub arrhenius: Vec<ArrheniusStep>,
}

/// Group, fit the jump model per group, and the Arrhenius law at each ΔK asked for.
pub fn analyse_series(fits: &[ScanFit], options: &SeriesOptions) -> SeriesResults {
    let (groups, without_temperature) = group_by_temperature(fits, options.temperature_tolerance_k);
    let jump = jump_fits(fits, &groups, options);
    let arrhenius = options
        .arrhenius_dk_per_angstrom
        .iter()
        .map(|&dk| arrhenius_step(fits, &groups, dk, options))
        .collect();
    SeriesResults {
        groups,
        without_temperature,
        jump,
        arrhenius,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::isf::data::IsfSource;
    use crate::isf::model::IsfModel;

    fn scan(name: &str, dk: f64, t: Option<f64>, alpha: f64) -> IsfData {
        let times: Vec<f64> = (0..50).map(|k| 2.0 * 1.1f64.powi(k)).collect();
        let polarisation = times
            .iter()
            .enumerate()
            .map(|(k, &x)| 0.3 * (-alpha * x).exp() + 0.2 + 0.002 * ((k % 3) as f64 - 1.0))
            .collect();
        IsfData {
            name: name.into(),
            source: IsfSource::Processed,
            dk_per_angstrom: dk,
            temperature_k: t,
            times_ps: times,
            polarisation,
            sigma_counts: None,
            sigma_scatter: None,
            cutoff_ps: None,
        }
    }

    #[test]
    fn groups_jump_fits_and_arrhenius_across_temperatures() {
        let mut o = SeriesOptions::new(IsfFitOptions::new(IsfModel::Exp));
        o.arrhenius_dk_per_angstrom = vec![1.0, 2.0];
        let data = [
            scan("a", 0.5, Some(125.0), 0.005),
            scan("b", -1.004, Some(125.6), 0.01),
            scan("c", 0.5, Some(140.0), 0.012),
            scan("d", 1.0, Some(139.4), 0.025),
            scan("e", 1.0, None, 0.02),
        ];
        let fits: Vec<ScanFit> = data.iter().map(|d| fit_scan(d, &o).unwrap()).collect();
        let s = analyse_series(&fits, &o);
        // 125.0 and 125.6 within 1 K; 139.4 and 140.0; "e" apart.
        assert_eq!(s.groups.len(), 2);
        assert_eq!(s.groups[0].members, vec![0, 1]);
        assert_eq!(s.groups[1].members, vec![2, 3]);
        assert!((s.groups[0].temperature_k - 125.3).abs() < 1e-12);
        assert_eq!(s.without_temperature, vec![4]);
        assert!(s.jump.iter().all(|j| j.result.is_ok()));
        // |ΔK| = 1.004 is within 0.01 of 1.0; nothing is near 2.0.
        let a = &s.arrhenius[0];
        assert_eq!(a.chosen.len(), 2);
        assert_eq!(a.chosen[0].name, "b");
        let f = a.result.as_ref().unwrap();
        assert!(f.activation_energy_mev > 0.0);
        assert!(s.arrhenius[1].result.is_err() && s.arrhenius[1].skipped.len() == 2);
        // A group of one file: no jump fit, a clear reason.
        let one = analyse_series(
            &fits[4..],
            &SeriesOptions {
                assumed_temperature_k: Some(100.0),
                ..o.clone()
            },
        );
        assert!(one.groups.is_empty());
        let mut o1 = o.clone();
        o1.assumed_temperature_k = Some(100.0);
        let f1 = vec![fit_scan(&data[4], &o1).unwrap()];
        let s1 = analyse_series(&f1, &o1);
        let e = s1.jump[0].result.as_ref().unwrap_err().to_string();
        assert!(e.contains("needs at least 2 files"), "{e}");
    }
}
