#!/usr/bin/env python3
"""Square-wave response traces that echolock did not make, for its tests.

Each trace is a square wave of coil current through a known apparatus response

    H(s) = G exp(-s tau) / ((s/2 pi f1 + 1)(s/2 pi f2 + 1)),

computed independently of echolock: scipy.signal builds the transfer function and its
partial fractions (scipy.signal.zpk2tf, scipy.signal.residue), the detector signal is the
superposition of the exact step responses of every edge, delayed exactly by tau, evaluated
at the sampling instants. The edges fall between samples (a fraction `edge_offset` of a
sample after a sampling instant), so a sampled square wave defines them only to within a
sample. Both columns get white Gaussian noise from numpy's default generator with the seed
below. One trace has a coil with an L/R time constant: its current rises exponentially, and
the detector sees that current through H (so the coil pole is part of the input, not of H).

Parameters are deliberately unlike the paper's (Table I: G = -11.66, f1 = 14.61 Hz,
f2 = 84.6 Hz, tau = 6.328 ms).

    pip install numpy scipy
    python3 tools/response_traces.py            # writes tools/response_traces/*.csv, *.json

The outputs are committed; `crates/echolock-cli/tests/response.rs` reads them (the tests
never run Python).
"""

import json
import os

import numpy as np
import scipy.signal

SEED = 20240517

TRACES = [
    {
        "name": "fast_positive",
        "dc_gain": 3.2,  # V/A
        "f1_hz": 40.0,
        "f2_hz": 260.0,
        "tau_s": 2.1e-3,
        "frequency_hz": 20.0,
        "sample_rate_hz": 20000.0,
        "cycles": 40,
        "low_a": -0.05,
        "high_a": 0.05,
        "detector_offset": 1.5,
        "edge_offset": 0.37,
        "coil_time_constant_s": 0.0,
        "detector_noise": 2.0e-4,
        "coil_noise_a": 1.0e-6,
        "column": "detector_v",
    },
    {
        "name": "slow_negative",
        "dc_gain": -4.0e-10,  # A/A
        "f1_hz": 6.0,
        "f2_hz": 31.0,
        "tau_s": 15.7e-3,
        "frequency_hz": 2.0,
        "sample_rate_hz": 2000.0,
        "cycles": 20,
        "low_a": 0.10,
        "high_a": 0.30,
        "detector_offset": 2.0e-10,
        "edge_offset": 0.81,
        "coil_time_constant_s": 0.0,
        "detector_noise": 2.0e-14,
        "coil_noise_a": 2.0e-6,
        "column": "detector_a",
    },
    {
        "name": "lr_coil",
        "dc_gain": 12.0,  # detector units per A (column without a unit)
        "f1_hz": 25.0,
        "f2_hz": 90.0,
        "tau_s": 4.4e-3,
        "frequency_hz": 5.0,
        "sample_rate_hz": 10000.0,
        "cycles": 12,
        "low_a": 0.25,
        "high_a": 0.35,
        "detector_offset": 40.0,
        "edge_offset": 0.5,
        "coil_time_constant_s": 5.0e-4,
        "detector_noise": 4.0e-3,
        "coil_noise_a": 2.0e-6,
        "column": "detector",
    },
]


def step_response(poles, t):
    """Unit-DC-gain step response of a system with the given real poles (rad/s, < 0) at
    times t (0 before t = 0), from the partial fractions of 1/prod(s/|p| + 1)."""
    k = np.prod([-p for p in poles])
    b, a = scipy.signal.zpk2tf([], poles, k)
    r, p, _ = scipy.signal.residue(b, a)
    out = np.zeros_like(t)
    pos = t >= 0
    tp = t[pos]
    s = np.zeros_like(tp, dtype=complex)
    for ri, pi in zip(r, p):
        s += ri / pi * (np.exp(pi * tp) - 1.0)
    out[pos] = s.real
    return out


def make(spec, rng):
    fs = spec["sample_rate_hz"]
    f = spec["frequency_hz"]
    n = int(round(spec["cycles"] * fs / f))
    t = np.arange(n) / fs
    period = 1.0 / f
    w1, w2 = 2 * np.pi * spec["f1_hz"], 2 * np.pi * spec["f2_hz"]
    lr = spec["coil_time_constant_s"]
    # Edges: up at (m + offset/fs), down half a period later, from well before t = 0.
    pre = int(np.ceil((spec["tau_s"] + 20.0 / w1 + 20.0 * lr) / period)) + 2
    t0 = spec["edge_offset"] / fs
    edges = []
    for m in range(-pre, spec["cycles"] + 1):
        edges.append((m * period + t0, +1))
        edges.append((m * period + t0 + 0.5 * period, -1))
    step = spec["high_a"] - spec["low_a"]
    coil = np.full(n, spec["low_a"])
    det = np.full(n, spec["detector_offset"])
    coil_poles = [-1.0 / lr] if lr > 0 else []
    for te, sign in edges:
        d = t - te
        if lr > 0:
            coil += sign * step * step_response(coil_poles, d)
        else:
            coil += sign * step * (d >= 0)
        det += sign * step * spec["dc_gain"] * step_response(
            coil_poles + [-w1, -w2], d - spec["tau_s"]
        )
    coil += rng.normal(0.0, spec["coil_noise_a"], n)
    det += rng.normal(0.0, spec["detector_noise"], n)
    return t, coil, det


def main():
    here = os.path.join(os.path.dirname(os.path.abspath(__file__)), "response_traces")
    os.makedirs(here, exist_ok=True)
    rng = np.random.default_rng(SEED)
    for spec in TRACES:
        t, coil, det = make(spec, rng)
        base = os.path.join(here, spec["name"])
        with open(base + ".csv", "w") as fh:
            fh.write("t_s,coil_a,%s\n" % spec["column"])
            for row in zip(t, coil, det):
                fh.write("%.10g,%.10g,%.10g\n" % row)
        truth = dict(spec)
        truth["seed"] = SEED
        truth["samples"] = len(t)
        truth["generator"] = "tools/response_traces.py (numpy %s, scipy %s)" % (
            np.__version__,
            scipy.__version__,
        )
        with open(base + ".json", "w") as fh:
            json.dump(truth, fh, indent=2)
            fh.write("\n")
        print("wrote %s.csv (%d samples)" % (base, len(t)))


if __name__ == "__main__":
    main()
