"""Golden values for the calibration-scan fit: a synthetic 151-point scan (fixed seed) and
scipy.optimize.curve_fit's fit of C + A exp(-I^2/(2 sigma^2)) cos(omega I + phi) to it.

Run from this folder: python3 calibration_scipy.py
Writes calibration_synthetic_scan.csv and calibration_synthetic_scipy.json (both committed).
"""
import json
import numpy as np
from scipy.optimize import curve_fit

rng = np.random.default_rng(20240601)
i = np.linspace(-0.02, 0.02, 151)
truth = dict(C=2.8e-10, A=1.79e-10, omega=2055.6, sigma=0.0468, phi=0.55)
y = truth["C"] + truth["A"] * np.exp(-i**2 / (2 * truth["sigma"]**2)) * np.cos(truth["omega"] * i + truth["phi"])
y = y + rng.normal(0.0, 2.0e-12, i.size)


def model(x, c, a, w, s, phi):
    return c + a * np.exp(-x**2 / (2 * s**2)) * np.cos(w * x + phi)


p0 = [truth["C"], truth["A"], truth["omega"], truth["sigma"], truth["phi"]]
p, cov = curve_fit(model, i, y, p0=p0, xtol=1e-14, ftol=1e-14, maxfev=20000)
err = np.sqrt(np.diag(cov))
with open("calibration_synthetic_scan.csv", "w") as f:
    f.write("I_A,detector_A\n")
    for a, b in zip(i, y):
        f.write(f"{float(a)!r},{float(b)!r}\n")
names = ["offset", "amplitude", "omega0_rad_per_a", "sigma_a", "phase_rad"]
out = {
    "generator": "calibration_scipy.py (numpy default_rng(20240601), noise 2e-12)",
    "scipy": __import__("scipy").__version__,
    "truth": truth,
    "fit": {n: float(v) for n, v in zip(names, p)},
    "err": {n: float(v) for n, v in zip(names, err)},
    "rss": float(np.sum((model(i, *p) - y) ** 2)),
}
with open("calibration_synthetic_scipy.json", "w") as f:
    json.dump(out, f, indent=1)
print(json.dumps(out, indent=1))
