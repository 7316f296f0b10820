#!/usr/bin/env python3
"""Baseline for `bench/src/bin/openloop.rs`: the open-loop signal chain of the default
(paper) instrument, vectorised with numpy/scipy, for N samples:

  sawtooth → envelope·cos (spin precession, Gaussian wavelength spread) → Poisson counting
  noise → time-of-flight delay (whole + fractional samples) → two-pole detector filter
  (exact ZOH discretisation, scipy.signal.lfilter) → white electronic noise.

Prints one JSON line: {"samples": N, "seconds": best-of-3 wall time, "mean_detector_a": …}.
Usage: python3 bench/openloop_numpy.py [N]
"""
import json
import sys
import time

import numpy as np
from scipy import signal

N = int(float(sys.argv[1])) if len(sys.argv) > 1 else 10_000_000

# Default instrument (echolock `config show`): 8 meV, 1 kHz sampling, 5 Hz sawtooth.
FS = 1000.0
F_SAW = 5.0
GAMMA = 2.037894569e8
M3 = 3.01603 * 1.66053906660e-27
E = 8.0e-3 * 1.602176634e-19
V = np.sqrt(2 * E / M3)
OMEGA = GAMMA * 1.5e-5 / V  # rad/A
A0 = np.pi / OMEGA
SPREAD = 0.0105
P = 0.6 * 0.597
DELTA = 0.4
C_PRIME = 1.0e-9
BKG = 6.0e-13
RATE = 3.6e5
TAU = 4.7 / V
F1, F2 = 14.61, 84.6
WHITE = 1.0e-13 * np.sqrt(FS / 2)


def chain(n, rng):
    spp = int(round(FS / F_SAW))
    k = np.arange(n) % spp
    current = A0 * ((2 * k + 1) / spp - 1.0)
    phi = OMEGA * current
    env = np.exp(-0.5 * (SPREAD * phi) ** 2)
    w = BKG + C_PRIME * (1.0 + P * env * np.cos(phi - DELTA))
    h = 1.0 / FS
    q = (C_PRIME + BKG) / RATE
    w = rng.poisson(w * h / q) * (q / h)
    # delay by TAU = (d + m) samples: linear interpolation between whole-sample shifts
    dm = TAU * FS
    d = int(np.floor(dm))
    m = dm - d
    delayed = np.empty_like(w)
    delayed[: d + 1] = w[0]
    delayed[d + 1 :] = (1 - m) * w[1 : n - d] + m * w[: n - d - 1]
    # two poles, exact ZOH discretisation
    num, den = signal.zpk2tf([], [-2 * np.pi * F1, -2 * np.pi * F2], (2 * np.pi) ** 2 * F1 * F2)
    bd, ad, _ = signal.cont2discrete((num, den), h, method="zoh")
    zi = signal.lfilter_zi(bd.ravel(), ad) * delayed[0]
    y, _ = signal.lfilter(bd.ravel(), ad, delayed, zi=zi)
    y += WHITE * rng.standard_normal(n)
    return y


def main():
    best = float("inf")
    mean = 0.0
    for rep in range(3):
        rng = np.random.default_rng(rep)
        t0 = time.perf_counter()
        y = chain(N, rng)
        best = min(best, time.perf_counter() - t0)
        mean = float(y.mean())
    print(json.dumps({"samples": N, "seconds": best, "mean_detector_a": mean}))


if __name__ == "__main__":
    main()
