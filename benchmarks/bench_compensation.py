"""Compensation speed: compensated inverse kinematics of a 100,000-pose trajectory, in process.

Run: ``python -m benchmarks.bench_compensation``.

* ``compensate``: the calibrated model's commands with stroke-limit flags and the correction against
  the nominal commands (two closed-form inverse kinematics), for random tool poses of the docking
  simulator. Target: <= 1 s for 100,000 poses.
* For scale: the same without the nominal correction, and the round trip (forward kinematics of the
  commands on the true model, warm-started at the target).
"""

from __future__ import annotations


import numpy as np

from hexcal.compensation import compensate, round_trip
from hexcal.identification import Calibrator
from hexcal.kinematics import inverse_kinematics
from hexcal.paper import paper_truth
from hexcal.simulation import measure
from hexcal.workspace import Box

from benchmarks import best_of

N = 100_000
TARGET_S = 1.0
SIGMA_P, SIGMA_O = 20e-6, np.radians(0.005)


def main() -> None:
    nominal, truth, _ = paper_truth()
    rng = np.random.default_rng(0)
    P = Box(0.3, np.radians(8.0)).random(nominal, 40, rng)
    data = measure(
        truth,
        inverse_kinematics(nominal, nominal.world_base @ P @ nominal.platform_tool),
        rng,
        sigma_position=SIGMA_P,
        sigma_orientation=SIGMA_O,
    )
    model = Calibrator(sigma_position=SIGMA_P, sigma_orientation=SIGMA_O).fit(nominal, data).model_
    targets = (
        model.world_base
        @ Box(0.3, np.radians(8.0)).random(model, N, rng)
        @ model.platform_tool
    )
    round_trip(truth, targets[:10], compensate(model, targets[:10]).readings)  # compile the forward kinematics

    t_full, comp = best_of(lambda: compensate(model, targets, nominal), 5)
    t_plain, _ = best_of(lambda: compensate(model, targets), 5)
    t_rt, rt = best_of(lambda: round_trip(truth, targets, comp.readings, comp.reachable), repeat=3)
    verdict = "ok" if t_full <= TARGET_S else "SLOWER THAN TARGET"
    print(
        f"compensate {N:,} poses (with nominal correction): {t_full:.3f} s  (target <= {TARGET_S:.1f} s: {verdict}); "
        f"{N / t_full:,.0f} poses/s"
    )
    print(f"compensate {N:,} poses (no correction):           {t_plain:.3f} s")
    print(f"round trip {N:,} poses (forward kinematics):      {t_rt:.3f} s  ({int(rt.executed.sum()):,} executed)")


if __name__ == "__main__":
    main()
