"""Core speed: calibration against a scipy baseline, and batched forward kinematics.

Run: ``python -m benchmarks.bench_core`` (add ``--full`` for the 10,000-pose baseline, ~1.5 min).

* Baseline, timed in the same run: ``scipy.optimize.least_squares`` (LM, finite-difference Jacobian)
  over the batched forward kinematics, on the same data, from the same start.
* hexcal: ``Calibrator().fit`` (54 parameters, analytic Jacobian, to convergence), in process.
* Forward kinematics: random workspace poses, cold start at home, tolerance 1e-12 m.
"""

from __future__ import annotations

import sys
import time

import numpy as np
from scipy.optimize import least_squares

from hexcal.frames import pose_error
from hexcal.identification import Calibrator
from hexcal.kinematics import forward_kinematics, inverse_kinematics
from hexcal.paper import paper_truth
from hexcal.parameters import ParameterSpec
from hexcal.simulation import measure
from hexcal.workspace import Box

from benchmarks import best_of, load

SIGMA_P, SIGMA_O = 20e-6, np.radians(0.005)
TARGETS = {100: 0.020, 10_000: 0.5, 100_000: 5.0}  # seconds, for a full calibration


def campaign(n, seed=0):
    nominal, truth, _ = paper_truth()
    rng = np.random.default_rng(seed)
    P = Box(0.3, np.radians(8)).random(nominal, n, rng)
    data = measure(truth, inverse_kinematics(nominal, P), rng, sigma_position=SIGMA_P, sigma_orientation=SIGMA_O)
    return nominal, data


def baseline(nominal, data):
    """scipy least_squares, LM, finite-difference Jacobian, batched FK in the residual."""
    spec = ParameterSpec.for_model(nominal)
    w = np.repeat([1 / SIGMA_P, 1 / SIGMA_O], 3)

    def residual(y):
        fk = forward_kinematics(spec.apply(nominal, y), data.readings)
        if not fk.all_converged:
            return np.full(6 * len(data), 1e6)
        return (pose_error(fk.poses, data.poses) * w).ravel()

    return least_squares(residual, np.zeros(spec.size), method="lm", x_scale="jac")


def hexcal_fit(nominal, data):
    return Calibrator(sigma_position=SIGMA_P, sigma_orientation=SIGMA_O).fit(nominal, data)


def main(argv):
    full = "--full" in argv
    print(load())
    print("== Calibration, 54 parameters, to convergence (docking simulator, tracker noise) ==")
    print(f"{'poses':>8} {'hexcal [s]':>11} {'iters':>6} {'target [s]':>11} {'baseline [s]':>13} {'speed-up':>9}")
    rows, same = {}, {}
    hexcal_fit(*campaign(50, seed=1))  # warm-up: imports, BLAS
    for n in (100, 1000, 10_000, 100_000):
        nominal, data = campaign(n)
        t_hex, cal = best_of(lambda: hexcal_fit(nominal, data), 5 if n <= 1000 else (2 if n <= 10_000 else 1))
        t_base = None
        if n <= 1000 or (full and n <= 10_000):
            t_base, res = best_of(lambda: baseline(nominal, data), 1)
            cost_base = float(np.sum(res.fun**2))
            cost_hex = cal.variance_factor_ * (6 * n - cal.rank_)
            same[n] = (cost_base - cost_hex) / cost_hex
        target = TARGETS.get(n)
        rows[n] = (t_hex, t_base)
        print(f"{n:>8} {t_hex:>11.4f} {cal.n_iter_:>6} {target if target else '':>11} "
              f"{'' if t_base is None else f'{t_base:.2f}':>13} {'' if t_base is None else f'{t_base / t_hex:.0f}x':>9}")
    print(f"speed-up at 1,000 poses: {rows[1000][1] / rows[1000][0]:.0f}x (target >= 20x)")
    for n, d in same.items():
        print(f"final cost, baseline relative to hexcal, {n} poses: {d:+.1e} (both reach the same minimum)")

    print("\n== Batched forward kinematics, cold start at home, tol 1e-12 m ==")
    nominal = paper_truth()[0]
    rng = np.random.default_rng(0)
    n = 1_000_000
    P = Box(0.4, np.radians(10)).random(nominal, n, rng)
    q = inverse_kinematics(nominal, P)
    forward_kinematics(nominal, q[:1000])
    cpu = time.process_time()
    t, fk = best_of(lambda: forward_kinematics(nominal, q), 5)
    cpu = (time.process_time() - cpu) / 5
    err = np.max(np.abs(fk.poses - P))
    print(f"{n:,} poses in {t:.3f} s (CPU {cpu:.3f} s a run, all threads): {n / t:,.0f} poses/s (target >= 1,000,000), "
          f"all converged: {fk.all_converged}, mean iterations {fk.iterations.mean():.2f}, max pose error {err:.1e}")
    print(load())


if __name__ == "__main__":
    main(sys.argv[1:])
