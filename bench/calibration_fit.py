"""Baseline for bench/src/bin/calibration_fit.rs: fit the 151-point beam calibration scan
with scipy.optimize.curve_fit, C + A exp(-I^2/(2 sigma^2)) cos(omega I + phi), starting from
an automatic estimate (zero-padded FFT peak, as the Rust fit), with the covariance.

python3 bench/calibration_fit.py [DATA_DIR] [REPEATS]   -> one JSON line
"""
import json
import os
import sys
import time

import numpy as np
import scipy
from scipy.optimize import curve_fit

here = os.path.dirname(os.path.abspath(__file__))
data = sys.argv[1] if len(sys.argv) > 1 else os.path.join(here, "..", "..", "shared", "data", "cambridge")
repeats = int(sys.argv[2]) if len(sys.argv) > 2 else 200
i, y = np.loadtxt(os.path.join(data, "calib", "beam_2021-06-23T10-22-19_scan.csv"), delimiter=",", skiprows=1).T


def model(x, c, a, w, s, phi):
    return c + a * np.exp(-x**2 / (2 * s**2)) * np.cos(w * x + phi)


def start(i, y):
    m = 8192
    spec = np.abs(np.fft.rfft(y - y.mean(), m))
    k = int(np.argmax(spec[1:]) + 1)
    w = 2 * np.pi * k / (m * (i[1] - i[0]))
    # linear part at that frequency, no envelope
    X = np.stack([np.ones_like(i), np.cos(w * i), np.sin(w * i)], axis=1)
    c, a, b = np.linalg.lstsq(X, y, rcond=None)[0]
    return [c, np.hypot(a, b), w, i.max() - i.min(), np.arctan2(-b, a)]


def fit():
    p, cov = curve_fit(model, i, y, p0=start(i, y))
    return p, np.sqrt(np.diag(cov))


t = []
for _ in range(repeats):
    t0 = time.perf_counter()
    p, e = fit()
    t.append(time.perf_counter() - t0)
t_fit = []
p0 = start(i, y)
for _ in range(repeats):
    t0 = time.perf_counter()
    curve_fit(model, i, y, p0=p0)
    t_fit.append(time.perf_counter() - t0)
print(json.dumps(dict(bench="calibration_fit", impl="scipy " + scipy.__version__, points=int(len(i)),
                      fit_s=float(np.median(t)), curve_fit_only_s=float(np.median(t_fit)),
                      omega0_rad_per_a=float(p[2]), omega0_rad_per_a_err=float(e[2]), sigma_a=float(abs(p[3])))))
