"""Accuracy-analysis speed on the docking simulator with machining-class tolerances.

Run: ``python -m benchmarks.bench_accuracy``.

* ``linearised``: covariance propagation and statistics for 10^6 workspace poses
  (:func:`hexcal.accuracy.linearised`). Target: <= 5 s. The Sobol workspace sampling (box poses
  inside the stroke limits) is timed separately, and the sensitivity ranking on the same poses.
* ``monte carlo``: 10^4 Sobol machines x 10^2 workspace poses through the full nonlinear forward
  kinematics (:func:`hexcal.accuracy.monte_carlo`). Target: <= 30 s.

Best of a few runs after a warm-up run (imports, the operating system's file cache).
"""

from __future__ import annotations


import numpy as np

from hexcal import accuracy
from hexcal.model import docking_simulator
from hexcal.parameters import ParameterSpec
from hexcal.workspace import Box

from benchmarks import best_of

LINEAR_POSES, LINEAR_TARGET_S = 1_000_000, 5.0
MC_SAMPLES, MC_POSES, MC_TARGET_S = 10_000, 100, 30.0


def tolerances(spec) -> accuracy.Tolerances:
    """0.1 mm joints and offsets, 0.2 mm and 0.01 deg frames (1 sigma)."""
    sigma = np.array([(np.radians(0.01) if n.split(".")[1].startswith("r") else 2e-4)
                      if n.startswith(("world_base", "platform_tool")) else 1e-4 for n in spec.names])
    return accuracy.Tolerances(spec, sigma, np.zeros(spec.size, bool))


def main() -> None:
    model = docking_simulator()
    box = Box.default(model)
    tol = tolerances(ParameterSpec.for_model(model))
    # warm-up: imports, file cache
    small = box.sample(model, 256, seed=0)
    accuracy.linearised(model, tol, small)
    accuracy.monte_carlo(model, tol, small, 64)

    t_ws, ws = best_of(lambda: box.sample(model, LINEAR_POSES, seed=1), repeat=2)
    t_lin, lin = best_of(lambda: accuracy.linearised(model, tol, ws), 3)
    t_sens, _ = best_of(lambda: accuracy.sensitivity(model, tol, ws), repeat=2)
    print(f"linearised, {LINEAR_POSES:,} poses: {t_lin:.2f} s (target <= {LINEAR_TARGET_S:g} s) "
          f"-> {LINEAR_POSES / t_lin / 1e6:.2f} M poses/s; RMS position {lin.position.rms * 1e3:.4f} mm, "
          f"worst 95% {lin.position.worst_p95 * 1e3:.4f} mm at edge fraction {lin.position.worst_edge:.2f}")
    print(f"  workspace sampling (Sobol box, stroke check): {t_ws:.2f} s; sensitivity ranking: {t_sens:.2f} s; "
          f"sampling + analysis: {t_ws + t_lin:.2f} s")

    mc_ws = box.sample(model, MC_POSES, seed=2)
    t_mc, mc = best_of(lambda: accuracy.monte_carlo(model, tol, mc_ws, MC_SAMPLES, seed=3), repeat=2)
    lin_small = accuracy.linearised(model, tol, mc_ws)
    print(f"monte carlo, {MC_SAMPLES:,} machines x {MC_POSES} poses: {t_mc:.2f} s (target <= {MC_TARGET_S:g} s) "
          f"-> {MC_SAMPLES * MC_POSES / t_mc / 1e6:.2f} M forward solves/s; failed {mc.n_failed}")
    print(f"  Monte Carlo / linearised on the same poses: RMS position {mc.position.rms / lin_small.position.rms:.4f}, "
          f"95% {mc.position.p95 / lin_small.position.p95:.4f}, RMS orientation "
          f"{mc.orientation.rms / lin_small.orientation.rms:.4f}")


if __name__ == "__main__":
    main()
