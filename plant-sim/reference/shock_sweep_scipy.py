#!/usr/bin/env python3
"""The shock-stage sweep of figs 3.6-3.8 with scipy, as a timing and accuracy reference for
`plant-sim sweep shock` (whose simple model is solved in closed form, rig-model closed_form.rs).

Same grid as the criterion bench `studies/shock_sweep_4x100_points`: tau/T in 0.25, 0.5, 1, 2;
sigma = 0, 0.0099, ..., 0.9801; undamped; coils off during the pulse (delays 0), each point
against the passive rig. solve_ivp(DOP853, rtol=1e-10, atol=1e-12) per piece, extrema located
by its event detection. Prints the wall time and writes the ratios as CSV to stdout when asked.

    python3 plant-sim/reference/shock_sweep_scipy.py [--csv]
"""
import math
import sys
import time

import numpy as np
from scipy.integrate import solve_ivp

W = 2.0 * np.pi  # T_on = 1 s, m = 1 kg


def run(sigma, tau, switched):
    """Maximax |v|, |z|, |v''| (normalised by xi_c = 1 and xi''_c) of one run."""
    a, w = 0.5, 2.0 * np.pi / tau
    k_on, k_off = W * W, W * W * (1.0 - sigma)
    # As plant-sim's engine: three of the longest period after the pulse (and after the
    # coils are on again).
    t_end = tau + 3.0 * max(1.0, 1.0 / math.sqrt(max(1.0 - sigma, 1e-12)))
    if switched:
        pieces = [(0.0, tau, k_off), (tau, t_end + tau, k_on)]
    else:
        pieces = [(0.0, tau, k_on), (tau, t_end, k_on)]

    def base(t):
        if t < tau:
            return a * (1 - math.cos(w * t)), a * w * math.sin(w * t), a * w * w * math.cos(w * t)
        return 0.0, 0.0, 0.0

    best = np.zeros(3)
    y = np.array([0.0, 0.0])  # relative displacement z, velocity z'
    for t0, t1, k in pieces:
        forced = t0 < tau

        def f(t, y, k=k, forced=forced):
            # Plain floats: numpy scalars would triple the time of every call.
            z, zd = y
            return [zd, -k * z - (a * w * w * math.cos(w * t) if forced else 0.0)]

        def obs(t, y, k=k):
            xi = base(t)[0]
            return np.array([abs(y[0] + xi), abs(y[0]), abs(k * y[0])])

        def vdot(t, y):
            return y[1] + base(t)[1]

        def zdot(t, y):
            return y[1]

        def jerk(t, y, k=k):
            return -k * y[1]

        sol = solve_ivp(f, (t0, t1), y, method="DOP853", rtol=1e-10, atol=1e-12,
                        events=[vdot, zdot, jerk])
        for tt, yy in zip(sol.t_events, sol.y_events):
            for t, s in zip(tt, yy):
                best = np.maximum(best, obs(t, s))
        best = np.maximum(best, obs(t0, y))
        y = sol.y[:, -1]
        best = np.maximum(best, obs(t1, y))
    return best / np.array([1.0, 1.0, a * w * w])


def main():
    csv = "--csv" in sys.argv
    rows = []
    start = time.perf_counter()
    for tau in [0.25, 0.5, 1.0, 2.0]:
        for i in range(100):
            sigma = i * 0.0099
            p = run(sigma, tau, False)
            s = run(sigma, tau, True)
            rows.append((tau, sigma, *(s / p)))
    took = time.perf_counter() - start
    if csv:
        print("tau_hat,sigma,abs_disp_ratio,rel_disp_ratio,abs_accel_ratio")
        for r in rows:
            print(",".join(f"{x:.10g}" for x in r))
    print(f"scipy {__import__('scipy').__version__} solve_ivp DOP853 rtol 1e-10: "
          f"4 x 100 points in {took:.2f} s", file=sys.stderr)


if __name__ == "__main__":
    main()
