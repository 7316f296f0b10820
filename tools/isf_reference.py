#!/usr/bin/env python3
"""Independent scipy reference for `echolock isf` (issue 15): the golden values that
`crates/echolock-facility/tests/isf_golden.rs` asserts.

What it computes, without any echolock code:

* raw dy files (`meas`, ../shared/data/cambridge/isf/ir111_125K/): its OWN four-point
  reduction from the raw readings `meas.loop(k).rawdata(j).{Ip,counts}` (numpy least squares
  per set, the facility's formulas: I0 = polyval(poly, ibase·cos tilt), envelope about I0,
  P = (A + iB)/(C − bkg)), loop means of Re P and Im P, |P| = |mean P|; it checks its |P|
  against the facility's stored `meas.mean.Pmag` (printed, and written as
  `max_abs_diff_vs_stored_pmag`) but fits its own values. The counting uncertainty of |P|:
  the white noise per reading pooled over the file, σn² = ΣRSS/Σ(N − 3), propagated to
  (A, B, C) by σn²(XᵀX)⁻¹, to (Re P, Im P) to first order, the loop mean's covariance
  Σcov/K², and to |P| along P/|P|;
* processed ISF files (`data`, ../shared/data/cambridge/isf/grni/): `xdata`, `ydata`, the
  points with x > `cutoff`;
* the ISF fit a·exp(−α t) + c, bounds a ∈ [0, 1], α ∈ [0, 0.5] ps⁻¹, c ∈ [0, 0.6], start
  (0.4, 0.01, min P), by scipy.optimize.least_squares(method="trf") with ftol = xtol = gtol
  = 1e-15, then polished: parameters on a bound are held there and the others refitted by
  method "lm" at the same tolerances (the exact constrained minimum); unweighted (the
  published convention) and, for raw files, weighted by the counting σ of |P|. Each free
  parameter's 68 % half-width: t.ppf(0.84, n − p_free) · √diag((JᵀWJ)⁻¹ · χ²/(n − p_free))
  (MATLAB's `confint(fit, 0.68)`); a parameter on a bound is listed in `at_bound`;
* the Chudley–Elliott fit of the 125 K series: Γ(ΔK) = (2/τ)(1/N)Σ_n sin²(ΔK l cos φ_n / 2),
  hexagonal N = 6, φ_n = 30° + 60° n, l = 2.72 Å, fitted to the unweighted fits' α with
  weights 1/α_err² (scipy curve_fit, absolute_sigma=False), τ's 68 % half-width as above,
  D = l²/(4τ) in m²/s;
* the Arrhenius step on explicit inputs (the shared data hold one temperature):
  ln α = ln α0 − Ea/(k_B T), weighted least squares with weights (α/α_err)² and the
  unscaled covariance (exact for two temperatures);
* Student-t quantiles t.ppf(p, ν) for the Rust implementation's test.

Run it from a virtual environment (numpy, scipy), from the repository root:

    python3 -m venv /work/wt-isf-target/venv
    /work/wt-isf-target/venv/bin/pip install numpy scipy
    /work/wt-isf-target/venv/bin/python tools/isf_reference.py \
        ../shared/data/cambridge/isf > crates/echolock-facility/tests/golden/isf_reference.json

The data are GPL-3.0 and are read in place; only the fitted numbers are written.
"""

import glob
import json
import os
import sys

import numpy as np
import scipy
import scipy.io as sio
from scipy import constants, optimize, stats

LOWER = np.array([0.0, 0.0, 0.0])
UPPER = np.array([1.0, 0.5, 0.6])
LEVEL = 0.68
TOL = dict(ftol=1e-15, xtol=1e-15, gtol=1e-15)
K_B_MEV_PER_K = constants.k / constants.e * 1e3


def as_list(x):
    return list(np.atleast_1d(x))


def reduce_dy(meas):
    """The four-point reduction from the raw readings: |mean P| and its counting σ."""
    omega0, sigma = float(meas.beam.omega0), float(meas.beam.sigma)
    wratio = float(meas.phasecoil.wratio)
    omegap, sigmap = omega0 / wratio, sigma * wratio
    ibase = np.atleast_1d(meas.ibase).astype(float)
    tilt = np.cos(float(meas.tilt) * np.pi / 180.0)
    i0 = np.polyval(np.atleast_1d(meas.sepoint.poly_coeff).astype(float), ibase * tilt)
    loops = [lp for lp in as_list(meas.loop) if np.size(lp.rawdata) > 0]
    npts = len(ibase)
    fits = []  # per loop: arrays over points of (A, B, C), cov, bkg
    rss, dof = 0.0, 0
    for lp in loops:
        sets = as_list(lp.rawdata)
        bkg = float(lp.bkg)
        rows = []
        for j, s in enumerate(sets):
            ip = np.atleast_1d(s.Ip).astype(float)
            n = np.atleast_1d(s.counts).astype(float)
            x = ip - i0[j]
            w = np.exp(-x**2 / (2 * sigmap**2))
            X = np.column_stack([w * np.cos(omegap * x), w * np.sin(omegap * x), np.ones_like(x)])
            beta, res, rank, _ = np.linalg.lstsq(X, n, rcond=None)
            r = n - X @ beta
            rss += float(r @ r)
            dof += len(n) - 3
            rows.append((j, beta, np.linalg.inv(X.T @ X), bkg))
        fits.append(rows)
    sn2 = rss / dof
    sum_p = np.zeros((npts, 2))
    sum_cov = np.zeros((npts, 2, 2))
    count = np.zeros(npts)
    for rows in fits:
        for j, beta, unit, bkg in rows:
            a, b, c = beta
            cp = c - bkg
            pr, pi = a / cp, b / cp
            J = np.array([[1.0, 0.0, -pr], [0.0, 1.0, -pi]]) / cp
            sum_p[j] += (pr, pi)
            sum_cov[j] += J @ (sn2 * unit) @ J.T
            count[j] += 1
    mean = sum_p / count[:, None]
    cov = sum_cov / (count**2)[:, None, None]
    pmag = np.hypot(mean[:, 0], mean[:, 1])
    g = mean / pmag[:, None]
    err = np.sqrt(np.einsum("ki,kij,kj->k", g, cov, g))
    return pmag, err


def half_width(dof):
    return stats.t.ppf(0.5 + LEVEL / 2, dof)


def exp_model(p, t):
    return p[0] * np.exp(-p[1] * t) + p[2]


def exp_jac(p, t):
    e = np.exp(-p[1] * t)
    return np.column_stack([e, -p[0] * t * e, np.ones_like(t)])


def fit_isf(t, y, sigma=None):
    w = np.ones_like(y) if sigma is None else 1.0 / sigma

    def resid(p):
        return w * (exp_model(p, t) - y)

    def jac(p):
        return w[:, None] * exp_jac(p, t)

    x0 = np.array([0.4, 0.01, float(np.min(y))])
    x0 = np.clip(x0, LOWER, UPPER)
    r = optimize.least_squares(resid, x0, jac=jac, bounds=(LOWER, UPPER), method="trf", **TOL)
    p = r.x.copy()
    span = UPPER - LOWER
    active = [k for k in range(3) if min(p[k] - LOWER[k], UPPER[k] - p[k]) <= 1e-7 * span[k]]
    for k in active:
        p[k] = LOWER[k] if p[k] - LOWER[k] < UPPER[k] - p[k] else UPPER[k]
    free = [k for k in range(3) if k not in active]

    def sub(q):
        full = p.copy()
        full[free] = q
        return full

    if free:
        rr = optimize.least_squares(lambda q: resid(sub(q)), p[free],
                                    jac=lambda q: jac(sub(q))[:, free], method="lm", **TOL)
        if np.all(rr.x >= LOWER[free]) and np.all(rr.x <= UPPER[free]):
            p = sub(rr.x)
    # KKT at the active bounds: the gradient of ½χ² must point out of the box.
    g = jac(p).T @ resid(p)
    kkt = all((g[k] >= 0) if p[k] == LOWER[k] else (g[k] <= 0) for k in active)
    n, pf = len(y), len(free)
    chi2 = float(resid(p) @ resid(p))
    Jf = jac(p)[:, free]
    cov = np.linalg.inv(Jf.T @ Jf) * chi2 / (n - pf)
    q = half_width(n - pf)
    errs = [None] * 3
    for i, k in enumerate(free):
        errs[k] = float(q * np.sqrt(cov[i, i]))
    ss_tot = float(np.sum((y - np.mean(y)) ** 2))
    rss = float(np.sum((exp_model(p, t) - y) ** 2))
    names = ["a", "alpha", "c"]
    return {
        "points": int(n),
        "a": float(p[0]), "a_err": errs[0],
        "alpha_per_ps": float(p[1]), "alpha_err_per_ps": errs[1],
        "c": float(p[2]), "c_err": errs[2],
        "r_squared": 1.0 - rss / ss_tot,
        "at_bound": [names[k] for k in active],
        "kkt_ok": bool(kkt),
        "gradient_free": [float(g[k]) for k in free],
    }


def hex_structure(dk, l_angstrom=2.72, azimuth_deg=30.0, n=6):
    phis = np.deg2rad(azimuth_deg + 360.0 / n * np.arange(n))
    return np.mean(np.sin(np.outer(np.abs(dk), l_angstrom * np.cos(phis)) / 2) ** 2, axis=1)


def chudley_elliott(dk, alpha, err, l_angstrom=2.72, azimuth_deg=30.0):
    s = hex_structure(np.asarray(dk), l_angstrom, azimuth_deg)

    def model(_, tau):
        return 2.0 / tau * s

    popt, pcov = optimize.curve_fit(model, np.asarray(dk), np.asarray(alpha), p0=[10.0],
                                    sigma=np.asarray(err), absolute_sigma=False,
                                    ftol=1e-15, xtol=1e-15, gtol=1e-15)
    tau = float(popt[0])
    tau_err = float(half_width(len(dk) - 1) * np.sqrt(pcov[0, 0]))
    d = (l_angstrom * 1e-10) ** 2 / (4 * tau * 1e-12)
    return {
        "lattice": "hexagonal", "jump_length_angstrom": l_angstrom, "azimuth_deg": azimuth_deg,
        "files": len(dk), "tau_ps": tau, "tau_err_ps": tau_err,
        "diffusion_m2_per_s": d, "diffusion_err_m2_per_s": d * tau_err / tau,
        "published_tau_ps": tau * 6,
    }


def arrhenius(temps, alpha, err):
    temps, alpha, err = map(np.asarray, (temps, alpha, err))
    x = 1.0 / temps
    y = np.log(alpha)
    w = (alpha / err) ** 2
    X = np.column_stack([np.ones_like(x), x])
    cov = np.linalg.inv(X.T @ (w[:, None] * X))
    b = cov @ (X.T @ (w * y))
    ea = -b[1] * K_B_MEV_PER_K
    a0 = np.exp(b[0])
    return {
        "temperatures_k": temps.tolist(), "alpha_per_ps": alpha.tolist(),
        "alpha_err_per_ps": err.tolist(),
        "activation_energy_mev": float(ea),
        "activation_energy_err_mev": float(np.sqrt(cov[1, 1]) * K_B_MEV_PER_K),
        "prefactor_per_ps": float(a0), "prefactor_err_per_ps": float(a0 * np.sqrt(cov[0, 0])),
    }


def main():
    root = sys.argv[1] if len(sys.argv) > 1 else "../shared/data/cambridge/isf"
    out = {
        "generator": "tools/isf_reference.py",
        "numpy": np.__version__, "scipy": scipy.__version__,
        "level": LEVEL,
        "k_b_mev_per_k": K_B_MEV_PER_K,
        "raw": [], "processed": [],
    }
    for f in sorted(glob.glob(os.path.join(root, "ir111_125K", "*.mat"))):
        meas = sio.loadmat(f, squeeze_me=True, struct_as_record=False)["meas"]
        pmag, err = reduce_dy(meas)
        stored = np.atleast_1d(meas.mean.Pmag).astype(float)
        t = np.atleast_1d(meas.setime).astype(float)
        temp = float(str(meas.endStatus.tSample).strip().rstrip("."))
        entry = {
            "file": os.path.basename(f),
            "dk_per_angstrom": float(meas.dK),
            "temperature_k": temp,
            "max_abs_diff_vs_stored_pmag": float(np.max(np.abs(pmag - stored))),
            "unweighted": fit_isf(t[1:], pmag[1:]),
            "weighted": fit_isf(t[1:], pmag[1:], err[1:]),
            "pmag_err_first": [float(v) for v in err[:4]],
        }
        out["raw"].append(entry)
        print(f"{entry['file']} dK {entry['dk_per_angstrom']:+.4f}: alpha "
              f"{entry['unweighted']['alpha_per_ps']:.6g} ± {entry['unweighted']['alpha_err_per_ps']} "
              f"at_bound {entry['unweighted']['at_bound']} (|P| vs stored {entry['max_abs_diff_vs_stored_pmag']:.1e})",
              file=sys.stderr)
    for f in sorted(glob.glob(os.path.join(root, "grni", "*.mat"))):
        data = sio.loadmat(f, squeeze_me=True, struct_as_record=False)["data"]
        x = np.atleast_1d(data.xdata).astype(float)
        y = np.atleast_1d(data.ydata).astype(float)
        keep = x > float(data.cutoff)
        entry = {
            "file": os.path.basename(f),
            "dk_per_angstrom": float(data.dK),
            "cutoff_ps": float(data.cutoff),
            "unweighted": fit_isf(x[keep], y[keep]),
        }
        out["processed"].append(entry)
        print(f"{entry['file']} dK {entry['dk_per_angstrom']:+.4f}: alpha "
              f"{entry['unweighted']['alpha_per_ps']:.6g} at_bound {entry['unweighted']['at_bound']}",
              file=sys.stderr)
    usable = [e for e in out["raw"] if e["unweighted"]["alpha_err_per_ps"] is not None]
    out["chudley_elliott_125k"] = chudley_elliott(
        [e["dk_per_angstrom"] for e in usable],
        [e["unweighted"]["alpha_per_ps"] for e in usable],
        [e["unweighted"]["alpha_err_per_ps"] for e in usable])
    out["chudley_elliott_125k"]["file_names"] = [e["file"] for e in usable]
    print("Chudley-Elliott 125 K:", out["chudley_elliott_125k"], file=sys.stderr)
    # Arrhenius on explicit inputs (documented in the Rust test): two and three temperatures.
    out["arrhenius"] = [
        arrhenius([125.0, 135.0], [0.0213, 0.0312], [0.0011, 0.0017]),
        arrhenius([125.0, 135.0, 150.0], [0.0213, 0.0312, 0.0561], [0.0011, 0.0017, 0.0042]),
    ]
    print("Arrhenius:", out["arrhenius"], file=sys.stderr)
    ps = [0.84, 0.975, 0.995, 0.6, 0.999999]
    dofs = [1, 2, 3, 4, 5, 7, 10, 13, 20, 30, 40, 45, 59, 60, 100, 1000, 100000]
    out["student_t_ppf"] = [
        {"p": p, "dof": d, "t": float(stats.t.ppf(p, d))} for p in ps for d in dofs
    ]
    json.dump(out, sys.stdout, indent=1)
    sys.stdout.write("\n")


if __name__ == "__main__":
    main()
