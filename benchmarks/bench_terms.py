"""Model terms: the cost of each term in a fit.

Run: ``python -m benchmarks.bench_terms``. The docking simulator with the paper's frame errors and
seeded joint errors in the truth, laser-tracker noise (20 um, 0.005 deg), 10,000 random workspace
poses, and per term:

* reading nonlinearity: a quadratic of about 1 mm per leg in the truth (54 + 6 parameters);
* axial leg compliance: a 4 t payload, 3..8e-9 m/N per leg in the truth, and contact loads of up
  to 20 kN and 20 kN m on half the poses (columns fx..mz; 54 + 6 parameters);
* thermal growth: 10..25e-6 1/K per leg in the truth over a +/- 4 K cycle (column temperature;
  54 + 6 parameters);
* operating-condition pose correction: a quadratic in the elevation over 15..90 deg of about
  0.2 mm and 0.2 mrad per monomial in the truth (column elevation; 54 + 12 parameters).

Timed on the same data: the geometric fit (54 parameters) and the extended fit, to convergence, in
both formulations; best of three interleaved runs, so that both see the same machine load, in wall time
and in CPU time (the load average is printed at the start and the end).
"""

from __future__ import annotations

import time

import numpy as np

from hexcal.identification import Calibrator
from hexcal.kinematics import inverse_kinematics
from hexcal.paper import paper_truth
from hexcal.simulation import measure
from hexcal.terms import LOAD_COLUMNS, LegCompliance, PoseCorrection, ThermalGrowth, reading_nonlinearity
from hexcal.workspace import Box

from benchmarks import load

SIGMA_P, SIGMA_O = 20e-6, np.radians(0.005)
LIMIT = 1.5  # the extended fit may take at most this multiple of the geometric one


def nonlinearity(nominal, truth, rng, n):
    """Truth and extended nominal with the reading nonlinearity, and no operating conditions."""
    nl = reading_nonlinearity(nominal, 2)
    return truth.with_term(nl.replace(rng.normal(0, 1e-3, (6, 1)))), nominal.with_term(nl), None


def compliance(nominal, truth, rng, n):
    """Truth and extended nominal with a payload and leg compliance, and contact loads."""
    term = LegCompliance(np.zeros((6, 1)), 4000.0, [0.15, -0.1, 0.8])
    loads = rng.uniform(-2e4, 2e4, (n, 6))
    loads[: n // 2] = 0.0
    return (truth.with_term(term.replace(rng.uniform(3e-9, 8e-9, (6, 1)))), nominal.with_term(term),
            dict(zip(LOAD_COLUMNS, loads.T)))


def thermal(nominal, truth, rng, n):
    """Truth and extended nominal with thermal growth, and a thermal cycle."""
    term = ThermalGrowth(np.zeros((6, 1)), 20.0)
    temperature = 20.0 + 4.0 * np.sin(2 * np.pi * np.arange(n) / n) + rng.normal(0, 0.2, n)
    return (truth.with_term(term.replace(rng.uniform(10e-6, 25e-6, (6, 1)))), nominal.with_term(term),
            {"temperature": temperature})


def pose_correction(nominal, truth, rng, n):
    """Truth and extended nominal with a quadratic elevation correction of {D}, and elevations."""
    term = PoseCorrection.start(nominal, (("elevation",), 2))
    return (truth.with_term(term.replace(rng.normal(0, 2e-4, (6, 2)))), nominal.with_term(term),
            {"elevation": np.radians(rng.uniform(15.0, 90.0, n))})


TERMS = {"reading nonlinearity": nonlinearity, "axial leg compliance": compliance, "thermal growth": thermal,
         "pose correction": pose_correction}


def campaign(term, n, seed=0):
    nominal, truth, _ = paper_truth()
    rng = np.random.default_rng(seed)
    truth, extended, conditions = TERMS[term](nominal, truth, rng, n)
    P = Box(0.3, np.radians(8)).random(nominal, n, rng)
    data = measure(truth, inverse_kinematics(nominal, P), rng, sigma_position=SIGMA_P, sigma_orientation=SIGMA_O,
                   conditions=conditions)
    return nominal, extended, data


def timed(fn):
    """Wall and CPU time (s) of one call of ``fn``, and its result."""
    wall, cpu = time.perf_counter(), time.process_time()
    out = fn()
    return time.perf_counter() - wall, time.process_time() - cpu, out


def main():
    print("== Extended fit (54 + the term's parameters) against the geometric fit (54), same data ==")
    print(f"({load()} at the start; wall time, and the process's CPU time over its threads)")
    print(f"{'term':>21} {'formulation':>12} {'poses':>7} {'geometric [s]':>14} {'cpu [s]':>8} {'iters':>6} "
          f"{'extended [s]':>13} {'cpu [s]':>8} {'iters':>6} {'ratio':>6} {'cpu':>6} {'limit':>6}")
    for term in TERMS:
        for formulation in ("forward", "implicit"):
            geometric, extended, data = campaign(term, 10_000)
            fit = lambda m, d=data: Calibrator(sigma_position=SIGMA_P, sigma_orientation=SIGMA_O,  # noqa: E731
                                               formulation=formulation).fit(m, d)
            warm = campaign(term, 50, seed=1)
            fit(warm[1], warm[2])  # warm-up: imports, BLAS
            runs = {"geometric": [], "extended": []}
            for _ in range(3):  # interleaved
                for name, model in (("geometric", geometric), ("extended", extended)):
                    runs[name].append(timed(lambda: fit(model)))
            (tg, cg, ig), (te, ce, ie) = ((min(r[0] for r in runs[k]), min(r[1] for r in runs[k]),
                                           runs[k][-1][2].n_iter_) for k in ("geometric", "extended"))
            print(f"{term:>21} {formulation:>12} {len(data):>7} {tg:>14.3f} {cg:>8.3f} {ig:>6} {te:>13.3f} {ce:>8.3f} "
                  f"{ie:>6} {te / tg:>6.2f} {ce / cg:>6.2f} {LIMIT:>6}")
    print(f"({load()} at the end)")


if __name__ == "__main__":
    main()
