"""Model terms: the cost of the reading nonlinearity in a fit.

Run: ``python -m benchmarks.bench_terms``. The docking simulator with the paper's frame errors,
seeded joint errors and a quadratic reading nonlinearity of about 1 mm per leg in the truth,
laser-tracker noise (20 um, 0.005 deg), 10,000 random workspace poses. Timed on the same data:
the geometric fit (54 parameters) and the extended fit (54 + 6), to convergence, in both
formulations; best of interleaved runs, so that both see the same machine load.
"""

from __future__ import annotations

import numpy as np

from hexcal.identification import Calibrator
from hexcal.kinematics import inverse_kinematics
from hexcal.paper import paper_truth
from hexcal.simulation import measure
from hexcal.workspace import Box
from hexcal.terms import reading_nonlinearity

from benchmarks import best_of

SIGMA_P, SIGMA_O = 20e-6, np.radians(0.005)
LIMIT = 1.5  # the extended fit may take at most this multiple of the geometric one


def campaign(n, seed=0):
    nominal, truth, _ = paper_truth()
    nl = reading_nonlinearity(nominal, 2)
    rng = np.random.default_rng(seed)
    truth = truth.with_term(nl.replace(rng.normal(0, 1e-3, (6, 1))))
    P = Box(0.3, np.radians(8)).random(nominal, n, rng)
    data = measure(truth, inverse_kinematics(nominal, P), rng, sigma_position=SIGMA_P, sigma_orientation=SIGMA_O)
    return nominal, nominal.with_term(nl), data


def main():
    print("== Extended fit (reading nonlinearity, 60 parameters) against the geometric fit (54), same data ==")
    print(f"{'formulation':>12} {'poses':>7} {'geometric [s]':>14} {'iters':>6} {'extended [s]':>13} {'iters':>6} "
          f"{'ratio':>6} {'limit':>6}")
    for formulation in ("forward", "implicit"):
        geometric, extended, data = campaign(10_000)
        fit = lambda m: Calibrator(sigma_position=SIGMA_P, sigma_orientation=SIGMA_O,  # noqa: E731
                                   formulation=formulation).fit(m, data)
        fit(campaign(50, seed=1)[1])  # warm-up: compiled kernels, BLAS
        times = {"geometric": [], "extended": []}
        for _ in range(3):  # interleaved
            for name, model in (("geometric", geometric), ("extended", extended)):
                t, cal = best_of(lambda: fit(model), 1)
                times[name].append((t, cal.n_iter_))
        (tg, ig), (te, ie) = min(times["geometric"]), min(times["extended"])
        print(f"{formulation:>12} {len(data):>7} {tg:>14.3f} {ig:>6} {te:>13.3f} {ie:>6} {te / tg:>6.2f} {LIMIT:>6}")


if __name__ == "__main__":
    main()
