"""The friction fit of `eha friction-id fit --model static` as a notebook would do it: pandas
reading the four columns it needs, scipy's Savitzky-Golay derivative, Eq 7 for the force,
and least_squares (its default method, one start) on the static map (Eq 16) per
direction. Prints its wall time.

    python bench/friction_scipy.py RUN_DIR [--mass 11] [--area 1.235e-3]
"""
import argparse
import glob
import time

import numpy as np
import pandas as pd
from scipy.optimize import least_squares
from scipy.signal import savgol_filter

t0 = time.perf_counter()
ap = argparse.ArgumentParser()
ap.add_argument("run")
ap.add_argument("--mass", type=float, default=11.0)
ap.add_argument("--area", type=float, default=1.235e-3)
ap.add_argument("--ts", type=float, default=2e-4)
a = ap.parse_args()
cols = ["sensor.x", "sensor.a", "sensor.p_t", "sensor.p_b"]
df = pd.concat(
    [pd.read_parquet(f, columns=cols) for f in sorted(glob.glob(a.run + "/log-*.parquet"))]
)
x, acc, pt, pb = (df[c].to_numpy() for c in cols)
v = savgol_filter(x, 31, 3, deriv=1, delta=a.ts)
f = a.area * (pb - pt) - a.mass * acc - a.mass * 9.81
# Moving faster than 1.5 mm/s (the command also leaves out the first 0.2 mm after each start;
# a notebook rarely does).
keep = np.abs(v) >= 1.5e-3
t_read = time.perf_counter()


def model(theta, vv):
    f_v, f_c, span, c_s = np.exp(theta)
    u = np.abs(vv)
    return f_v * vv + np.sign(vv) * (f_c + span * np.exp(-u / c_s))


for name, side in [("up", v > 0), ("down", v < 0)]:
    sel = keep & side
    vv, ff = v[sel], f[sel]
    th0 = np.log([1000.0, 200.0, 100.0, 0.03])
    best = least_squares(lambda th: model(th, vv) - ff, th0)
    f_v, f_c, span, c_s = np.exp(best.x)
    print(f"{name}: F_v = {f_v:.1f}, F_c = {f_c:.1f}, F_s = {f_c + span:.1f}, C_s = {c_s:.4f}, {sel.sum()} samples")
t_end = time.perf_counter()
print(f"scipy pipeline: {t_end - t0:.2f} s (reading and preparing {t_read - t0:.2f} s)")
