#!/usr/bin/env python3
"""Golden values for `echolock_analysis::sawtooth_bounds`, computed without echolock.

The spin-rotator's count model: over one sawtooth period the lock-in phase psi is uniform
on (-pi, pi) and the counts arrive as a Poisson process of rate (per unit psi, relative to
the unpolarised signal rate C')

    lambda(psi) = b + C' [1 + |P| cos((1 + x)(psi + phi) - delta)]

with theta = (C', |P|, delta, x) at the true point (1, |P|, delta, 0); phi is the spin phase
of the ramp centre (a DC offset of the sawtooth), b the background relative to C'. A
measurement may mix periods of several centre phases (phi_j, weight_j).

Per expected signal count (N = C' * time):

* counts:      F = sum_j w_j  int g g^T / lambda  dpsi/2pi,   g = d lambda / d theta;
* harmonics n: the statistics s = int lambda B dpsi/2pi of each period, B = (1, 2 cos psi,
  2 sin psi, ..., 2 cos n psi, 2 sin n psi), in the Gaussian approximation:
  D = int B g^T dpsi/2pi, Sigma = int B B^T lambda dpsi/2pi, F = sum_j w_j D^T Sigma^-1 D.

The variances are the diagonal of F^-1: the leading 3x3 block (C', |P|, delta) when the
rotation is known, all four when x is estimated too.

Independent of the Rust code on purpose: the gradient g is the complex-step derivative of
lambda (no analytic derivative), the integrals are composite Gauss-Legendre quadrature
(the Rust code uses the midpoint rule), Sigma and D are integrated directly (the Rust code
goes through the Fourier coefficients of lambda), and numpy.linalg does the linear algebra.

    /work/venv/bin/python tools/sawtooth_bounds_reference.py \
        > crates/echolock-analysis/tests/data/sawtooth_bounds_reference.json

(numpy only). The output is committed; the Rust test `golden_values_of_the_python_reference`
in `crates/echolock-analysis/src/sawtooth_bounds.rs` reads it (the tests never run Python).
"""

import json
import sys

import numpy as np

COMMAND = (
    "/work/venv/bin/python tools/sawtooth_bounds_reference.py > "
    "crates/echolock-analysis/tests/data/sawtooth_bounds_reference.json"
)


def nodes(panels=96, order=40):
    """Composite Gauss-Legendre nodes and weights on (-pi, pi), weights summing to 1."""
    t, w = np.polynomial.legendre.leggauss(order)
    edges = np.linspace(-np.pi, np.pi, panels + 1)
    half = 0.5 * (edges[1:] - edges[:-1])
    mid = 0.5 * (edges[1:] + edges[:-1])
    psi = (mid[:, None] + half[:, None] * t[None, :]).ravel()
    wt = (half[:, None] * w[None, :]).ravel() / (2.0 * np.pi)
    return psi, wt


def rate(theta, psi, phi, background_rel):
    c, p, d, x = theta
    return background_rel + c * (1.0 + p * np.cos((1.0 + x) * (psi + phi) - d))


def gradient(p, d, psi, phi, background_rel):
    """Complex-step derivative of the rate with respect to (C', |P|, delta, x): 4 x len(psi)."""
    h = 1e-30
    theta0 = np.array([1.0, p, d, 0.0], dtype=complex)
    g = np.empty((4, psi.size))
    for k in range(4):
        t = theta0.copy()
        t[k] += 1j * h
        g[k] = rate(t, psi, phi, background_rel).imag / h
    return g


def basis(n, psi):
    rows = [np.ones_like(psi)]
    for k in range(1, n + 1):
        rows.append(2.0 * np.cos(k * psi))
        rows.append(2.0 * np.sin(k * psi))
    return np.array(rows)


def fisher(p, d, phases, background_rel, harmonics, quad):
    psi, wt = quad
    f = np.zeros((4, 4))
    for phi, weight in phases:
        lam = rate((1.0, p, d, 0.0), psi, phi, background_rel)
        g = gradient(p, d, psi, phi, background_rel)
        if harmonics is None:
            f += weight * (g * (wt / lam)) @ g.T
        else:
            b = basis(harmonics, psi)
            dm = (b * wt) @ g.T
            sigma = (b * (wt * lam)) @ b.T
            f += weight * dm.T @ np.linalg.solve(sigma, dm)
    return f


def variances(f, dim):
    """Diagonal of the inverse of the leading dim x dim block."""
    inv = np.linalg.inv(f[:dim, :dim])
    return [float(inv[k, k]) for k in range(dim)]


def case(p, d, phases, background_rel, harmonics, quad):
    f = fisher(p, d, phases, background_rel, harmonics, quad)
    known = variances(f, 3)
    # The mean and 1f (3 statistics) cannot determine 4 parameters: no bound with x unknown.
    unknown = variances(f, 4) if harmonics != 1 else None
    out = {
        "polarisation": p,
        "phase_rad": d,
        "centre_phases": [[phi, w] for phi, w in phases],
        "background_rel": background_rel,
        "harmonics": harmonics,
        "fisher": f.tolist(),
        "known": {
            "signal_rel_var": known[0],
            "polarisation_var": known[1],
            "phase_var_rad2": known[2],
        },
    }
    if unknown is not None:
        out["unknown"] = {
            "signal_rel_var": unknown[0],
            "polarisation_var": unknown[1],
            "phase_var_rad2": unknown[2],
            "amplitude_error_var": unknown[3],
        }
    return out


def cases():
    pol = [0.03, 0.06, 0.12, 0.358, 0.6]
    centre = [0.0, 0.4, 0.84, np.pi / 2, 2.0, 3.0]
    mixture = [(np.pi / 4, 0.5), (-np.pi / 4, 0.5)]
    out = []
    for harmonics in [None, 4]:
        for p in pol:
            for dc in centre:
                # One period type, no offset: delta - phi = delta.
                out.append((p, dc, [(0.0, 1.0)], 0.0, harmonics))
                # The mixture, the sample's phase given by delta - pi/4 = dc.
                out.append((p, dc + np.pi / 4, mixture, 0.0, harmonics))
        # An offset alone, a background, an uneven three-phase mixture.
        out.append((0.358, 0.4, [(0.7, 1.0)], 0.0, harmonics))
        out.append((0.358, -1.3, [(-2.2, 1.0)], 0.0, harmonics))
        out.append((0.12, 0.4, [(0.0, 1.0)], 0.25, harmonics))
        out.append((0.6, 2.5, [(1.1, 0.2), (-0.3, 0.5), (2.9, 0.3)], 0.1, harmonics))
    for harmonics in [1, 2, 8]:
        out.append((0.358, 0.4, [(0.0, 1.0)], 0.0, harmonics))
        out.append((0.12, 1.0, [(0.5, 1.0)], 0.05, harmonics))
    return out


def main():
    quad = nodes()
    fine = nodes(panels=192)
    results = []
    worst = 0.0
    for p, d, phases, b, h in cases():
        c = case(p, d, phases, b, h, quad)
        # The quadrature is converged: twice the panels change nothing that matters.
        c2 = case(p, d, phases, b, h, fine)
        for kind in ("known", "unknown"):
            for k, v in c.get(kind, {}).items():
                worst = max(worst, abs(c2[kind][k] / v - 1.0))
        results.append(c)
    if worst > 1e-11:
        sys.exit(f"quadrature not converged: {worst:.2e}")
    head = {
        "generated_by": COMMAND,
        "description": (
            "Fisher information per expected signal count of (C', |P|, delta, x) for the "
            "sawtooth count model and its Cramer-Rao variances (rotation known: leading "
            "3x3 block; unknown: all four). harmonics null = all the counts, n = the "
            "lock-in statistics 0..n in the Gaussian approximation. See the script."
        ),
        "quadrature_convergence": worst,
    }
    # One case a line, so that a change shows as a readable diff.
    text = json.dumps(head, indent=1)[:-2] + ',\n "cases": [\n'
    text += ",\n".join("  " + json.dumps(c) for c in results)
    sys.stdout.write(text + "\n ]\n}\n")


if __name__ == "__main__":
    main()
