"""Baseline for bench/src/bin/isf_pipeline.rs: the same pipeline in numpy/scipy, with the
functions of tools/isf_reference.py (the golden-value generator): 48 raw dy files read with
scipy.io.loadmat, the four-point reduction from the raw readings (numpy least squares per
set, pooled noise, the counting σ of |P|), the ISF fit by scipy.optimize.least_squares
(trf, bounds, ftol = xtol = gtol = 1e-15, then the "lm" polish) with the 68 % half-widths,
and the Chudley–Elliott fit of the 14 distinct files. The 48 are the 14 files in turn.

python3 bench/isf_pipeline.py [ISF_DIR] [FILES] [REPEATS]   -> one JSON line
"""
import glob
import json
import os
import sys
import time

import numpy as np
import scipy.io as sio

here = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.join(here, "..", "tools"))
import isf_reference as ref  # noqa: E402

root = sys.argv[1] if len(sys.argv) > 1 else os.path.join(here, "..", "..", "shared", "data", "cambridge", "isf")
count = int(sys.argv[2]) if len(sys.argv) > 2 else 48
repeats = int(sys.argv[3]) if len(sys.argv) > 3 else 3
files = sorted(glob.glob(os.path.join(root, "ir111_125K", "*.mat")))
times = []
for _ in range(repeats):
    t0 = time.perf_counter()
    rows = []
    for k in range(count):
        meas = sio.loadmat(files[k % len(files)], squeeze_me=True, struct_as_record=False)["meas"]
        pmag, err = ref.reduce_dy(meas)
        t = np.atleast_1d(meas.setime).astype(float)
        fit = ref.fit_isf(t[1:], pmag[1:])
        rows.append((float(meas.dK), fit))
    distinct = rows[: min(len(files), count)]
    ce = ref.chudley_elliott([r[0] for r in distinct], [r[1]["alpha_per_ps"] for r in distinct],
                             [r[1]["alpha_err_per_ps"] for r in distinct])
    times.append(time.perf_counter() - t0)
s = sorted(times)
print(json.dumps({
    "impl": "numpy/scipy (loadmat, lstsq per set, least_squares trf + lm polish)",
    "files": count, "best_s": s[0], "median_s": s[len(s) // 2], "times_s": times,
    "alpha_sum_per_ps": sum(r[1]["alpha_per_ps"] for r in rows), "tau_ps": ce["tau_ps"],
}))
