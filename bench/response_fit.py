#!/usr/bin/env python3
"""Baseline for `bench/src/bin/response_fit.rs`: the same apparatus-response analysis and
fits as `echolock_analysis::response` (crates/echolock-analysis/src/response/), written with
numpy's FFT and scipy's `least_squares`, vectorised where numpy allows.

    python3 bench/response_fit.py TRACE.csv [--frequency-hz 10] [--repeats 20]

Prints JSON: the median and minimum wall time of analysing and fitting the trace (reading the
file excluded, as in the Rust benchmark) and the fitted parameters, so that the runner
(`bench/run-response-fit.sh`) can check that both implementations agree.

Steps, as in Rust: check the time column; find the square wave's edges (10th/90th
percentile levels of at most 4096 evenly spaced samples, hysteresis at 30 %/70 %, midpoint crossing by linear interpolation);
check the frequency; cut whole-cycle segments; rfft each segment of coil current and
detector signal, and of the half-cycle after the rising edge; ratios at the odd harmonics;
mean and covariance of the mean corrected for the lag-one autocorrelation; selection by predicted SNR
from the linear starting values; linearity (Hotelling T^2 per harmonic, Fisher combination);
the paper's fit (gain with least_squares, then tau in closed form) and the joint complex fit
(least_squares), both Levenberg-Marquardt (MINPACK) with analytic Jacobians.
"""

import argparse
import json
import sys
import time

import numpy as np
from scipy.optimize import least_squares
from scipy.stats import chi2 as chi2_dist

TAU = 2 * np.pi


def wrap(x):
    y = np.mod(x, TAU)
    return np.where(y > np.pi, y - TAU, y)


def deciles(v):
    k1 = int(np.floor(0.1 * (len(v) - 1) + 0.5))
    k2 = int(np.floor(0.9 * (len(v) - 1) + 0.5))
    return np.partition(v, [k1, k2])[[k1, k2]]


def find_edges(x):
    lo, hi = deciles(x[:: max(1, -(-len(x) // 4096))])
    if hi - lo < 0.5 * (x.max() - x.min()):
        lo, hi = deciles(x)
    span = hi - lo
    lower, upper, mid = lo + 0.3 * span, lo + 0.7 * span, 0.5 * (lo + hi)
    state = np.full(x.shape, -1, dtype=np.int8)
    state[x >= upper] = 1
    state[x <= lower] = 0
    known = np.flatnonzero(state >= 0)
    s = state[known]
    change = known[1:][s[1:] != s[:-1]]
    rising, falling = [], []
    for i in change:
        now = state[i] == 1
        j = i
        while j > 0 and ((x[j - 1] >= mid) == now):
            j -= 1
        t = (j - 1) + (mid - x[j - 1]) / (x[j] - x[j - 1]) if j > 0 else 0.0
        (rising if now else falling).append(t)
    return lo, hi, np.array(rising), np.array(falling)


def circular_mean(times, n):
    a = TAU * times / n
    return np.mod(np.arctan2(np.sin(a).sum(), np.cos(a).sum()) / TAU * n, n)


def complex_mean_series(r):
    """r: (M, K) complex. Mean, and covariance of the mean scaled by 1 + 2 rho_k (1 - 1/M),
    rho_k the lag-one autocorrelation (bias -1/M removed) averaged with the neighbouring
    harmonics (+-1)."""
    m, kh = r.shape
    mean, a, b, c = complex_mean_plain(r)
    d = r - mean
    num = (d[:-1] * np.conj(d[1:])).real.sum(0)
    den = (np.abs(d) ** 2).sum(0)
    raw = np.where(den > 0, num / np.where(den > 0, den, 1), 0.0) + 1.0 / m
    rho = np.array([raw[max(i - 1, 0) : min(i + 2, kh)].mean() for i in range(kh)])
    f = np.clip(1 + 2 * rho * (1 - 1 / m), 0.25, 4.0)
    return mean, a * f, b * f, c * f


def complex_mean_plain(r):
    m = r.shape[0]
    mean = r.mean(axis=0)
    d = r - mean
    k = 1.0 / ((m - 1) * m)
    a, b, c = (d.real**2).sum(0) * k, (d.real * d.imag).sum(0) * k, (d.imag**2).sum(0) * k
    floor = (1e-9 * np.abs(mean)) ** 2
    small = a + c < floor
    return mean, np.where(small, a + 0.5 * floor, a), b, np.where(small, c + 0.5 * floor, c)


def std_along(a, b, c, angle):
    s, co = np.sin(angle), np.cos(angle)
    return np.sqrt(np.maximum(co * co * a + 2 * s * co * b + s * s * c, 0))


def starting_values(f, gain, gain_err, phase, phase_err, F):
    fmax, fmin = f[-1], f[0]
    y = 1 / gain**2
    sy = 2 * gain_err / gain**3
    w = 1 / sy**2
    v = (f / fmax) ** 2
    A = np.stack([np.ones_like(v), v, v * v], axis=1)
    m = (A * w[:, None]).T @ A
    r = (A * w[:, None]).T @ y
    g, f1, f2 = gain[0], 3 * fmax, 10 * fmax
    try:
        c0, c1, c2 = np.linalg.solve(m, r)
        if c0 > 0:
            g = 1 / np.sqrt(c0)
            s = c1 / c0 / fmax**2
            pr = c2 / c0 / fmax**4
            if s > 0 and pr > 0:
                disc = s * s - 4 * pr
                if disc > 0:
                    z1 = 0.5 * (s + np.sqrt(disc))
                    z2 = pr / z1
                    f1, f2 = 1 / np.sqrt(z1), 1 / np.sqrt(z2)
                else:
                    z = 0.5 * s
                    f1, f2 = 0.9 / np.sqrt(z), 1.1 / np.sqrt(z)
            elif s > 0:
                f1 = 1 / np.sqrt(s)
    except np.linalg.LinAlgError:
        pass
    f1 = np.clip(f1, 0.01 * fmin, 100 * fmax)
    f2 = np.clip(f2, 0.01 * fmin, 100 * fmax)
    a = np.arctan(f / f1) + np.arctan(f / f2)
    psi = wrap(-(phase + a))
    psi = np.unwrap(psi)
    ws = 1 / phase_err**2
    om = TAU * f
    mw = (ws * om).sum() / ws.sum()
    mp = (ws * psi).sum() / ws.sum()
    slope = (ws * (om - mw) * (psi - mp)).sum() / (ws * (om - mw) ** 2).sum()
    intercept = mp - slope * mw
    sign = 1.0 if np.cos(intercept) >= 0 else -1.0
    c0 = np.pi * np.round(intercept / np.pi)
    tau = (ws * om * (psi - c0)).sum() / (ws * om * om).sum()
    g = sign * g
    g, tau = minimal_branch(g, tau, F)
    return np.array([g, f1, f2, tau])


def minimal_branch(g, tau, F):
    half = 0.5 / F
    shift = int(np.round(tau / half))
    tau -= shift * half
    if shift % 2:
        g = -g
    return g, tau


def model(f, p):
    g, f1, f2, tau = p[0], np.exp(p[1]), np.exp(p[2]), p[3]
    p1 = 1 + 1j * f / f1
    p2 = 1 + 1j * f / f2
    base = np.exp(-1j * TAU * f * tau) / (p1 * p2)
    h = g * base
    return h, [base, h * 1j * (f / f1) / p1, h * 1j * (f / f2) / p2, -1j * TAU * f * h]


def covariance(j):
    s = np.linalg.norm(j, axis=0)
    s[s == 0] = 1
    js = j / s
    inv = np.linalg.inv(js.T @ js)
    inv = 0.5 * (inv + inv.T)
    return inv / np.outer(s, s)


def assemble(p, cov, F):
    g, tau = minimal_branch(p[0], p[3], F)
    if np.sign(g) != np.sign(p[0]):
        cov = cov.copy()
        cov[0, 1:] *= -1
        cov[1:, 0] *= -1
    fr = np.array([1, np.exp(p[1]), np.exp(p[2]), 1])
    c = cov * np.outer(fr, fr)
    vals = np.array([g, fr[1], fr[2], tau])
    if vals[1] > vals[2]:
        o = [0, 2, 1, 3]
        vals, c = vals[o], c[np.ix_(o, o)]
    return vals, np.sqrt(np.diag(c))


def fit_paper(f, gain, gain_err, phase, phase_err, start, F):
    def res(q):
        r1, r2 = f / np.exp(q[1]), f / np.exp(q[2])
        return (gain - q[0] / np.sqrt((1 + r1 * r1) * (1 + r2 * r2))) / gain_err

    def jac(q):
        r1, r2 = f / np.exp(q[1]), f / np.exp(q[2])
        m = q[0] / np.sqrt((1 + r1 * r1) * (1 + r2 * r2))
        d = np.stack([m / q[0], m * r1 * r1 / (1 + r1 * r1), m * r2 * r2 / (1 + r2 * r2)], 1)
        return -d / gain_err[:, None]

    x0 = [abs(start[0]), np.log(start[1]), np.log(start[2])]
    sol = least_squares(res, x0, jac=jac, method="lm", xtol=1e-15, ftol=1e-15, gtol=1e-15)
    q = sol.x
    cov3 = covariance(sol.jac)
    chi2_gain = 2 * sol.cost
    f1, f2 = np.exp(q[1]), np.exp(q[2])
    om = TAU * f
    w = 1 / phase_err**2
    a = np.arctan(f / f1) + np.arctan(f / f2)
    sww = (w * om * om).sum()

    def fit_tau(arg_g):
        tau = start[3]
        for _ in range(20):
            psi = om * tau + wrap(arg_g - a - phase - om * tau)
            nxt = (w * om * psi).sum() / sww
            done = abs(nxt - tau) <= 1e-15 * max(abs(nxt), 1e-12)
            tau = nxt
            if done:
                break
        r = wrap(phase - (arg_g - om * tau - a))
        return tau, (w * r * r).sum()

    tp, cp = fit_tau(0.0)
    tn, cn = fit_tau(np.pi)
    sign, tau, chi2_phase = (1.0, tp, cp) if cp <= cn else (-1.0, tn, cn)
    r1, r2 = f / f1, f / f2
    g = np.array([0.0, (w * om * r1 / (1 + r1 * r1)).sum() / sww, (w * om * r2 / (1 + r2 * r2)).sum() / sww])
    cov = np.zeros((4, 4))
    sgn = np.array([[1, sign, sign], [sign, 1, 1], [sign, 1, 1]])
    cov[:3, :3] = sgn * cov3
    cross = g @ cov3
    cross[0] *= sign
    cov[3, :3] = cross
    cov[:3, 3] = cross
    cov[3, 3] = 1 / sww + g @ cov3 @ g
    vals, errs = assemble(np.array([sign * q[0], q[1], q[2], tau]), cov, F)
    return vals, errs, chi2_gain + chi2_phase


def whitening(a, b, c):
    l11 = np.sqrt(a)
    l21 = b / l11
    s = c - l21 * l21
    ok = s > 1e-12 * c
    l22 = np.sqrt(np.where(ok, s, 1.0))
    circ = 1 / np.sqrt(0.5 * (a + c))
    w11 = np.where(ok, 1 / l11, circ)
    w21 = np.where(ok, -l21 / (l11 * l22), 0.0)
    w22 = np.where(ok, 1 / l22, circ)
    return w11, w21, w22


def fit_joint(f, ratio, a, b, c, start, F):
    w11, w21, w22 = whitening(a, b, c)

    def res(p):
        e = ratio - model(f, p)[0]
        return np.concatenate([w11 * e.real, w21 * e.real + w22 * e.imag])

    def jac(p):
        _, d = model(f, p)
        d = np.stack(d, axis=1)
        return -np.concatenate([w11[:, None] * d.real, w21[:, None] * d.real + w22[:, None] * d.imag])

    x0 = [start[0], np.log(start[1]), np.log(start[2]), start[3]]
    sol = least_squares(res, x0, jac=jac, method="lm", xtol=1e-15, ftol=1e-15, gtol=1e-15)
    vals, errs = assemble(sol.x, covariance(sol.jac), F)
    return vals, errs, 2 * sol.cost


def analyse_and_fit(t, x, y, F, min_snr=5.0):
    n = len(t)
    if not (np.isfinite(t).all() and np.isfinite(x).all() and np.isfinite(y).all()):
        raise ValueError("non-finite value")
    steps = np.diff(t)
    if not (steps > 0).all():
        raise ValueError("t_s does not increase")
    dt = (t[-1] - t[0]) / (n - 1)
    if (np.abs(steps - dt) > 0.01 * dt).any():
        raise ValueError("not uniformly sampled")
    fs = 1 / dt
    ncyc = fs / F
    if n / ncyc < 2:
        raise ValueError("fewer than two cycles")
    lo, hi, rising, falling = find_edges(x)
    j = np.arange(len(rising))
    period = np.polyfit(j, rising, 1)[0]
    if abs(period / ncyc - 1) > 2e-3:
        raise ValueError("frequency does not match")
    q = next(q for q in range(1, 17) if abs(q * ncyc - round(q * ncyc)) <= 0.01)
    L = int(round(q * ncyc))
    M = n // L
    ks = np.arange(1, L, 2)
    ks = ks[(ks * F <= fs / 40 * (1 + 1e-9)) & (ks * q < L // 2)]
    start = circular_mean(rising, ncyc) - ncyc / 16
    mask = np.mod(np.arange(L) - start, ncyc) < 0.5 * ncyc
    xs = x[: M * L].reshape(M, L)
    ys = y[: M * L].reshape(M, L)
    xs = xs - xs.mean(axis=1, keepdims=True)
    ys = ys - ys.mean(axis=1, keepdims=True)
    bins = ks * q
    X = np.fft.rfft(xs, axis=1)[:, bins]
    Y = np.fft.rfft(ys, axis=1)[:, bins]
    Xa = np.fft.rfft(xs * mask, axis=1)[:, bins]
    Ya = np.fft.rfft(ys * mask, axis=1)[:, bins]
    R = Y / X
    up = Ya / Xa
    down = (Y - Ya) / (X - Xa)
    mean, a, b, c = complex_mean_series(R)
    sigma = np.sqrt(a + c)
    norm = np.abs(mean)
    snr = norm / sigma
    phase = np.angle(mean)
    gain = np.sqrt(np.maximum(norm**2 - (a + c), 0))
    gain = np.where(gain > 0, gain, norm)
    gain_err = std_along(a, b, c, phase)
    phase_err = std_along(a, b, c, phase + np.pi / 2) / norm
    f = ks * F
    used = np.cumprod(snr >= min_snr).astype(bool)
    s0 = starting_values(f[used], gain[used], gain_err[used], phase[used], phase_err[used], F)
    h0 = np.abs(s0[0]) / np.sqrt((1 + (f / s0[1]) ** 2) * (1 + (f / s0[2]) ** 2))
    used = np.cumprod(h0 / sigma >= min_snr).astype(bool)
    u = used
    start = starting_values(f[u], gain[u], gain_err[u], phase[u], phase_err[u], F)
    # Linearity.
    dm, da, db, dc = complex_mean_plain(up[:, u] - down[:, u])
    det = da * dc - db * db
    t2 = (dc * dm.real**2 - 2 * db * dm.real * dm.imag + da * dm.imag**2) / det
    nu = M - 2
    fisher = (nu * np.log1p(2 * (t2 * nu / (2 * (M - 1))) / nu)).sum()
    lin_p = chi2_dist.sf(fisher, 2 * u.sum())
    paper = fit_paper(f[u], gain[u], gain_err[u], phase[u], phase_err[u], start, F)
    jstart = paper[0]
    joint = fit_joint(f[u], mean[u], a[u], b[u], c[u], jstart, F)
    return joint, paper, int(u.sum()), float(lin_p)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("trace")
    ap.add_argument("--frequency-hz", type=float, default=10.0)
    ap.add_argument("--repeats", type=int, default=20)
    args = ap.parse_args()
    data = np.loadtxt(args.trace, delimiter=",", skiprows=1)
    t, x, y = data[:, 0].copy(), data[:, 1].copy(), data[:, 2].copy()
    times = []
    for _ in range(args.repeats):
        t0 = time.perf_counter()
        joint, paper, used, lin_p = analyse_and_fit(t, x, y, args.frequency_hz)
        times.append(time.perf_counter() - t0)
    keys = ["dc_gain", "f1_hz", "f2_hz", "tau_s"]
    out = {
        "implementation": "python (numpy %s FFT, scipy least_squares)" % np.__version__,
        "samples": len(t),
        "repeats": args.repeats,
        "median_s": float(np.median(times)),
        "min_s": float(np.min(times)),
        "harmonics_used": used,
        "linearity_p_value": lin_p,
        "joint": {k: float(v) for k, v in zip(keys, joint[0])},
        "joint_err": {k: float(v) for k, v in zip(keys, joint[1])},
        "paper": {k: float(v) for k, v in zip(keys, paper[0])},
        "paper_err": {k: float(v) for k, v in zip(keys, paper[1])},
    }
    json.dump(out, sys.stdout, indent=2)
    print()


if __name__ == "__main__":
    main()
