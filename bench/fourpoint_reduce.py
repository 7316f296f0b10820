"""Baseline for bench/src/bin/fourpoint_reduce.rs: the same facility four-point reduction
of dy018713 (3604 sets), vectorised with numpy: I0 from the sepoint polynomial, the design
matrices of all sets at once, batched normal equations (einsum, linalg.inv), pooled residual
noise, the full covariance of (A, B, C), P = (A + iB)/(C - bkg) with its uncertainties, loop
means with their propagated errors and loop-scatter standard errors.

python3 bench/fourpoint_reduce.py [DATA_DIR] [REPEATS]   -> one JSON line
"""
import json
import os
import sys
import time

import numpy as np

here = os.path.dirname(os.path.abspath(__file__))
data = sys.argv[1] if len(sys.argv) > 1 else os.path.join(here, "..", "..", "shared", "data", "cambridge")
repeats = int(sys.argv[2]) if len(sys.argv) > 2 else 50


def load():
    meta = json.load(open(os.path.join(data, "dy", "ASSA_dy018713.json")))
    raw = np.loadtxt(os.path.join(data, "dy", "ASSA_dy018713_raw.csv"), delimiter=",", skiprows=1)
    return meta, raw


def reduce(meta, raw):
    loop = raw[:, 0].astype(int)
    point = raw[:, 1].astype(int)
    ibase = raw[:, 2]
    cur = raw[:, 4:8]
    n = raw[:, 8:12]
    bkg = raw[:, 12]
    omegap = meta["beam"]["omega0_rad_per_A"] / meta["phasecoil"]["wratio"]
    sigmap = meta["beam"]["sigma_A"] * meta["phasecoil"]["wratio"]
    i0 = np.polyval(meta["four_point"]["poly_coeff_highest_first"], ibase * np.cos(np.deg2rad(meta["tilt_deg"])))
    x = cur - i0[:, None]
    w = np.exp(-x**2 / (2 * sigmap**2))
    X = np.stack([w * np.cos(omegap * x), w * np.sin(omegap * x), np.ones_like(x)], axis=2)  # (sets, 4, 3)
    G = np.einsum("smi,smj->sij", X, X)
    h = np.einsum("smi,sm->si", X, n)
    Ginv = np.linalg.inv(G)
    beta = np.einsum("sij,sj->si", Ginv, h)
    r = n - np.einsum("smi,si->sm", X, beta)
    rss = np.sum(r**2, axis=1)
    sigma_n = np.sqrt(rss.sum() / (rss.size * (4 - 3)))
    cov = sigma_n**2 * Ginv
    a, b, c = beta[:, 0], beta[:, 1], beta[:, 2]
    cp = c - bkg
    pre, pim = a / cp, b / cp
    pmag = np.hypot(pre, pim)
    J = np.zeros((len(a), 2, 3))
    J[:, 0, 0] = 1 / cp
    J[:, 1, 1] = 1 / cp
    J[:, 0, 2] = -a / cp**2
    J[:, 1, 2] = -b / cp**2
    covp = np.einsum("sij,sjk,slk->sil", J, cov, J)
    g = np.stack([pre / pmag, pim / pmag], axis=1)
    pmag_err = np.sqrt(np.einsum("si,sij,sj->s", g, covp, g))
    delta = np.arctan2(b, a)
    r2 = a**2 + b**2
    hd = np.stack([-b / r2, a / r2], axis=1)
    delta_err = np.sqrt(np.einsum("si,sij,sj->s", hd, cov[:, :2, :2], hd))
    errs = np.sqrt(np.stack([cov[:, 0, 0], cov[:, 1, 1], cov[:, 2, 2], covp[:, 0, 0], covp[:, 1, 1]], axis=1))
    # Loop means per point.
    npts = point.max()
    cnt = np.bincount(point - 1, minlength=npts)
    mean = {k: np.bincount(point - 1, weights=v, minlength=npts) / cnt for k, v in
            dict(A=a, B=b, C=c, Preal=pre, Pimag=pim).items()}
    mean["Pmag"] = np.hypot(mean["Preal"], mean["Pimag"])
    # Propagated errors of the means and the loop-scatter standard errors (as the Rust side).
    var = np.stack([cov[:, 0, 0], cov[:, 1, 1], cov[:, 2, 2], covp[:, 0, 0], covp[:, 1, 1]], axis=1)
    mean_err = np.stack([np.bincount(point - 1, weights=var[:, q], minlength=npts) for q in range(5)], axis=1)
    mean_err = np.sqrt(mean_err) / cnt[:, None]
    cp_sum = [np.bincount(point - 1, weights=covp[:, i, j], minlength=npts) / cnt**2 for i, j in ((0, 0), (0, 1), (1, 1))]
    g0, g1 = mean["Preal"] / mean["Pmag"], mean["Pimag"] / mean["Pmag"]
    mean_pmag_err = np.sqrt(g0**2 * cp_sum[0] + 2 * g0 * g1 * cp_sum[1] + g1**2 * cp_sum[2])
    sq = {k: np.bincount(point - 1, weights=v**2, minlength=npts) for k, v in dict(Preal=pre, Pimag=pim).items()}
    sem = {k: np.sqrt(np.maximum(sq[k] - cnt * mean[k]**2, 0) / (cnt - 1) / cnt) for k in sq}
    return dict(A=a, B=b, C=c, Preal=pre, Pimag=pim, Pmag=pmag, delta=delta, delta_err=delta_err,
                pmag_err=pmag_err, errs=errs, mean=mean, mean_err=mean_err, mean_pmag_err=mean_pmag_err,
                sem=sem, loop=loop, point=point)


t = []
for _ in range(20):
    t0 = time.perf_counter()
    meta, raw = load()
    t.append(time.perf_counter() - t0)
load_s = float(np.median(t))
t = []
for _ in range(repeats):
    t0 = time.perf_counter()
    res = reduce(meta, raw)
    t.append(time.perf_counter() - t0)
reduce_s = float(np.median(t))

fac = np.loadtxt(os.path.join(data, "dy", "ASSA_dy018713_facility.csv"), delimiter=",", skiprows=1)
ab = np.hypot(fac[:, 2], fac[:, 3])
diff = max(
    np.max(np.abs(res["A"] - fac[:, 2]) / ab),
    np.max(np.abs(res["B"] - fac[:, 3]) / ab),
    np.max(np.abs(res["C"] - fac[:, 4]) / np.abs(fac[:, 4])),
    np.max(np.abs(res["Preal"] - fac[:, 5]) / fac[:, 7]),
    np.max(np.abs(res["Pimag"] - fac[:, 6]) / fac[:, 7]),
    np.max(np.abs(res["Pmag"] - fac[:, 7]) / fac[:, 7]),
)
print(json.dumps(dict(bench="fourpoint_reduce", impl="numpy " + np.__version__, sets=int(len(raw)),
                      load_s=load_s, reduce_s=reduce_s, max_normalised_diff_vs_facility=float(diff))))
