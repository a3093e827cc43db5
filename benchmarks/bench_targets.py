"""Measurement types: speed of point-target calibration, and the point routes compared by simulation.

    .venv/bin/python -m benchmarks.bench_targets

* speed: 3 targets x 1,000 poses, direct route, in process (target: converged in <= 1 s);
* accuracy: direct route (target coordinates as parameters) against the two-step route (rigid
  registration per pose, then a pose calibration), held-out RMS error of the target positions on
  the true machine, over seeded repetitions; and the forward against the implicit formulation on
  the same full-pose data.
"""

from __future__ import annotations

import time

import numpy as np

from hexcal.identification import Calibrator, prediction_errors
from hexcal.simulation import measure
from hexcal.targets import measure_targets
from hexcal.validation import score

from tests.test_measurement_types import SIGMA, SIGMA_O, TARGETS, readings, truth_state


def speed(n_poses: int = 1000, repeats: int = 5) -> tuple[float, Calibrator]:
    nominal, truth, rng = truth_state(1, targets=TARGETS)
    data = measure_targets(truth, readings(nominal, n_poses, rng), rng, sigma=SIGMA)
    Calibrator().fit(nominal, data)  # warm-up (imports, BLAS)
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        cal = Calibrator().fit(nominal, data)
        times.append(time.perf_counter() - t)
    return float(np.median(times)), cal


def routes(n_poses: int, repeats: int, sigma: float = SIGMA):
    out = {"direct": [], "registration": []}
    for seed in range(repeats):
        nominal, truth, rng = truth_state(100 + seed, targets=TARGETS)
        data = measure_targets(truth, readings(nominal, n_poses, rng), rng, sigma=sigma)
        test = measure_targets(truth, readings(nominal, 100, rng), rng, sigma=0.0)
        for route in out:
            cal = Calibrator(targets_route=route, sigma_position=sigma).fit(nominal, data)
            out[route].append(np.mean(score(cal.state_, test).position ** 2))
    return {k: float(np.sqrt(np.mean(v))) for k, v in out.items()}


def formulations(n_poses: int, repeats: int):
    out = {"forward": [], "implicit": []}
    times = {"forward": 0.0, "implicit": 0.0}
    for seed in range(repeats):
        nominal, truth, rng = truth_state(300 + seed)
        data = measure(truth.model, readings(nominal, n_poses, rng), rng, sigma_position=SIGMA, sigma_orientation=SIGMA_O)
        test = measure(truth.model, readings(nominal, 100, rng), rng)
        for form in out:
            t = time.perf_counter()
            cal = Calibrator(formulation=form, sigma_position=SIGMA, sigma_orientation=SIGMA_O).fit(nominal, data)
            times[form] += time.perf_counter() - t
            out[form].append(prediction_errors(cal.model_, test)[0].rms_position ** 2)
    return {k: float(np.sqrt(np.mean(v))) for k, v in out.items()}, {k: v / repeats for k, v in times.items()}


def main() -> None:
    t, cal = speed()
    print(f"point targets, 3 targets x 1000 poses, direct route: {t:.3f} s in process "
          f"({cal.n_iter_} iterations, rank {cal.rank_}, converged {cal.converged_}); target <= 1 s")
    for n in (20, 40, 100):
        r = routes(n, 10)
        print(f"held-out target-position RMS, {n} poses x 3 targets, sigma 10 um, 10 seeds: "
              f"direct {r['direct'] * 1e6:.2f} um, registration {r['registration'] * 1e6:.2f} um "
              f"(registration/direct {r['registration'] / r['direct']:.3f})")
    f, ft = formulations(40, 10)
    print(f"held-out position RMS, full pose, 40 poses, 10 seeds: forward {f['forward'] * 1e6:.2f} um "
          f"({ft['forward'] * 1e3:.0f} ms per fit), implicit {f['implicit'] * 1e6:.2f} um ({ft['implicit'] * 1e3:.0f} ms per fit)")


if __name__ == "__main__":
    main()
