"""Measurement planning: speed of planning 30 poses from 5,000 candidates, and what the plan buys.

Run: ``python -m benchmarks.bench_planning`` (``--quick`` skips the calibration runs).

* Speed: ``plan_poses(model, 30, candidates=5000)`` end to end (stroke box, Sobol pool with
  boundary poses, Jacobians, greedy + exchange, indices, baseline and curve), per criterion, best
  of 3 after a warm-up. Target: <= 10 s.
* Predicted: RMS position / orientation error over 500 held-out workspace poses of the plan, of a
  plain greedy D-optimal pick from the same candidates, and of random feasible poses (mean square
  over 10 draws), sigma = 10 um / 0.01 deg.
* Calibrated: seeded truths (3 mm joint errors scaled to the machine), noisy campaigns on the plan
  and on random feasible poses, ``Calibrator().fit``, held-out error of the calibrated model
  against the truth (mean square over the seeds).
"""

from __future__ import annotations

import sys
import time

import numpy as np

from hexcal.frames import position_orientation_errors
from hexcal.identification import Calibrator
from hexcal.kinematics import forward_kinematics
from hexcal.model import docking_simulator, precision_hexapod
from hexcal.parameters import ParameterSpec
from hexcal.planning import CRITERIA, candidate_pool, orientation_floor, plan_poses, select_poses
from hexcal.prediction import commanded
from hexcal.simulation import measure, random_errors

from benchmarks import best_of

SP, SO = 1e-5, np.radians(0.01)
TARGET_S = 10.0
SEEDS = 32


def fmt(mse):
    return f"{np.sqrt(mse[0]) * 1e6:7.2f} um  {np.degrees(np.sqrt(mse[1])) * 1e3:6.2f} mdeg"


def predicted(plans, pool, test, draws=10):
    info = plans[30].info
    rows = info.rows(test, weighted=False)
    X = info.rows(pool.sample)
    rng = np.random.default_rng(11)
    out = {}
    Xpool = info.rows(pool.poses)
    for n, plan in plans.items():
        a = info.accuracy(info.information(info.rows(plan.poses)), rows)
        out[f"plan {n}"] = np.array([a.rms_position**2, a.rms_orientation**2])
        g = info.accuracy(info.information(Xpool[select_poses(Xpool, n, criterion="D", exchange=False)["index"]]), rows)
        out[f"greedy D {n}"] = np.array([g.rms_position**2, g.rms_orientation**2])
    for n in (15, 30, 60):
        acc = [info.accuracy(info.information(X[rng.choice(len(X), n, replace=False)]), rows) for _ in range(draws)]
        out[f"random {n}"] = np.mean([[a.rms_position**2, a.rms_orientation**2] for a in acc], axis=0)
    return out


def calibrated(model, plans, pool, test, seeds=SEEDS):
    spec = ParameterSpec.for_model(model)
    q_test = commanded(model, test)[1]
    scale = model.home[2, 3] / 4.0
    mse = {}
    for s in range(seeds):
        rng = np.random.default_rng([2026, s])
        truth = spec.apply(model, random_errors(model, rng, joint=0.003 * scale, offset=0.003 * scale,
                                                frame_position=0.01 * scale))
        true_poses = forward_kinematics(truth, q_test).poses
        sets = {f"plan {n}": p.readings for n, p in plans.items()}
        for n in (15, 30, 60):
            sets[f"random {n}"] = commanded(model, pool.sample[rng.choice(len(pool.sample), n, replace=False)])[1]
        for key, q in sets.items():
            cal = Calibrator(sigma_position=SP, sigma_orientation=SO).fit(
                model, measure(truth, q, rng, sigma_position=SP, sigma_orientation=SO))
            pe, oe = position_orientation_errors(forward_kinematics(cal.model_, q_test).poses, true_poses)
            mse.setdefault(key, []).append([np.mean(pe**2), np.mean(oe**2)])
    return {k: np.mean(v, axis=0) for k, v in mse.items()}


def main(argv):
    quick = "--quick" in argv
    for design in (docking_simulator, precision_hexapod):
        model = design()
        plan_poses(model, 30, candidates=500)  # warm-up (imports)
        print(f"\n== {model.name}: plan 30 poses from 5,000 candidates (target <= {TARGET_S:.0f} s)")
        plans = {}
        for criterion in CRITERIA:
            t, plan = best_of(lambda: plan_poses(model, 30, candidates=5000, criterion=criterion, seed=0), 3)
            print(f"  {criterion:9s} {t:6.2f} s   {plan.exchanges:4d} exchange steps   "
                  f"greedy {plan.greedy_loss:.5g} -> {plan.loss:.5g}   {'ok' if t <= TARGET_S else 'SLOW'}")
            if criterion == "accuracy":
                plans[30] = plan
        t0 = time.perf_counter()
        pool = candidate_pool(model, 5000, seed=0)
        print(f"  candidate pool alone: {time.perf_counter() - t0:.2f} s ({pool.feasibility.summary()})")
        plans = {15: plan_poses(model, 15, candidates=5000, seed=0), 30: plans[30]}
        test = candidate_pool(model, 500, box=pool.box, seed=99,
                              boundary=False).poses
        results = [("predicted", predicted(plans, pool, test))]
        if not quick:
            results.append((f"calibrated ({SEEDS} seeds)", calibrated(model, plans, pool, test)))
        for title, r in results:
            print(f"  {title}: held-out RMS position, orientation")
            for k in ("plan 15", "greedy D 15", "random 15", "plan 30", "greedy D 30", "random 30", "random 60"):
                if k in r:
                    print(f"    {k:11s} {fmt(r[k])}")
            for n in (15, 30):
                p, q = r[f"plan {n}"], r[f"random {n}"]
                print(f"    n={n}: random/plan RMS ratio position {np.sqrt(q[0] / p[0]):.2f}, orientation "
                      f"{np.sqrt(q[1] / p[1]):.2f} (target >= 1.5)")
                if f"greedy D {n}" in r:
                    g = r[f"greedy D {n}"]
                    print(f"    n={n}: random/greedy-D RMS ratio position {np.sqrt(q[0] / g[0]):.2f}, orientation "
                          f"{np.sqrt(q[1] / g[1]):.2f}")
            p, q = r["plan 30"], r["random 60"]
            total = lambda e: e[0] / SP**2 + e[1] / SO**2  # noqa: E731 - noise-weighted
            print(f"    plan 30 vs random 60: position {np.sqrt(q[0] / p[0]):.3f}x, orientation "
                  f"{np.sqrt(q[1] / p[1]):.3f}x, noise-weighted total {np.sqrt(total(q) / total(p)):.3f}x better "
                  "(target >= 1)")
            print("    orientation floor sigma*sqrt(3/n) of any n poses: " + ", ".join(
                f"n={n} {np.degrees(orientation_floor(n, SO)) * 1e3:.2f} mdeg" for n in (15, 30, 60)))


if __name__ == "__main__":
    main(sys.argv[1:])
