"""The command line as a user meets it: start-up, and a 1,000-pose calibration end to end.

Run: ``python -m benchmarks.bench_cli`` (``--poses N`` for another campaign size). Every figure is
the wall time of a whole process (``python -m hexcal ...``: interpreter start, imports, file
reading, fit, files written), best of several runs after one warm-up run (the operating system's
file cache and Python's bytecode cache, as on a user's machine; the first run after an install is
measured by ``bench_firstrun``).

* ``hexcal --help`` and ``hexcal CMD --help`` for every command: target <= 0.3 s.
* ``hexcal calibrate`` of a 1,000-pose docking-simulator campaign (tracker noise): target <= 0.6 s.
* The baseline, run in the same session on the same files: a script that reads them with hexcal's
  readers and fits the same 54 parameters with ``scipy.optimize.least_squares`` (LM,
  finite-difference Jacobian) over hexcal's batched forward kinematics, as a process too
  (``python -m benchmarks.bench_cli --baseline MODEL MEASUREMENTS``). Target: >= 10x.
"""

from __future__ import annotations

import argparse
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

STARTUP_TARGET = 0.3  # s
CALIBRATE_TARGET = 0.6  # s
SPEEDUP_TARGET = 10.0
# the processes run as on a user's machine, where Python caches compiled modules: a development shell's
# PYTHONDONTWRITEBYTECODE would recompile every hexcal module in every process (0.17 s measured)
USER_ENV = {k: v for k, v in os.environ.items() if k != "PYTHONDONTWRITEBYTECODE"}


def wall(cmd: list[str], repeat: int) -> float:
    """Best wall time (s) of ``repeat`` runs of the process ``cmd`` (which must succeed)."""
    return timed(cmd, repeat)[0]


def timed(cmd: list[str], repeat: int) -> tuple[float, float]:
    """Best wall time and least CPU time (user + system), in s, of ``repeat`` runs of the process ``cmd``."""
    best, cpu = float("inf"), float("inf")
    for _ in range(repeat):
        before = resource.getrusage(resource.RUSAGE_CHILDREN)
        t = time.perf_counter()
        done = subprocess.run(cmd, capture_output=True, text=True, env=USER_ENV)
        best = min(best, time.perf_counter() - t)
        after = resource.getrusage(resource.RUSAGE_CHILDREN)
        cpu = min(cpu, after.ru_utime - before.ru_utime + after.ru_stime - before.ru_stime)
        if done.returncode != 0:
            raise SystemExit(f"failed ({done.returncode}): {' '.join(cmd)}\n{done.stderr[-2000:]}")
    return best, cpu


def hexcal(*args) -> list[str]:
    return [sys.executable, "-m", "hexcal", *map(str, args)]


def setup(d: Path, n: int) -> tuple[Path, Path]:
    """A nominal docking simulator and a simulated ``n``-pose tracker campaign (mm, deg)."""
    import numpy as np

    from hexcal.io.measurement_file import write_measurements
    from hexcal.io.model_file import write_model
    from hexcal.io.units import Units
    from hexcal.model import docking_simulator
    from hexcal.simulation import simulate_campaign
    from hexcal.workspace import Box

    u = Units("mm", "deg", "xyz")
    camp = simulate_campaign(docking_simulator(), np.random.default_rng(5), n_poses=n, sigma_position=20e-6,
                             sigma_orientation=np.radians(0.005), box=Box(0.3, np.radians(8.0)))
    write_model(d / "nominal.toml", camp.nominal, u)
    write_measurements(d / "measurements.csv", camp.measurements, u)
    return d / "nominal.toml", d / "measurements.csv"


def baseline(model_path: str, measurements_path: str) -> None:
    """The hand-written calibration script: hexcal's readers, scipy's least squares."""
    import numpy as np
    from scipy.optimize import least_squares

    from hexcal.frames import pose_error
    from hexcal.io.measurement_file import read_measurements
    from hexcal.io.model_file import read_model
    from hexcal.kinematics import forward_kinematics
    from hexcal.parameters import ParameterSpec

    mf = read_model(model_path)
    data = read_measurements(measurements_path, mf.units, mf.model.readings)
    spec = ParameterSpec.for_model(mf.model)
    w = np.repeat([1 / 1e-5, 1 / np.radians(0.01)], 3)

    def residual(y):
        fk = forward_kinematics(spec.apply(mf.model, y), data.readings)
        if not fk.all_converged:
            return np.full(6 * len(data), 1e6)
        return (pose_error(fk.poses, data.poses) * w).ravel()

    fit = least_squares(residual, np.zeros(spec.size), method="lm", x_scale="jac")
    print(f"cost {fit.cost:.6g}, {fit.nfev} evaluations")


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(prog="python -m benchmarks.bench_cli")
    parser.add_argument("--poses", type=int, default=1000)
    parser.add_argument("--repeat", type=int, default=5)
    parser.add_argument("--baseline", nargs=2, metavar=("MODEL", "MEASUREMENTS"), help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.baseline:
        baseline(*args.baseline)
        return
    from hexcal.cli import cli

    from benchmarks import load

    print(load())
    print("== Start-up: whole process, best of", args.repeat, "==")
    worst = 0.0
    for name in [None] + sorted(cli.commands):
        cmd = hexcal("--help") if name is None else hexcal(name, "--help")
        t = wall(cmd, args.repeat)
        worst = max(worst, t)
        print(f"  hexcal {name + ' ' if name else ''}--help: {t:.3f} s")
    print(f"slowest help: {worst:.3f} s (target <= {STARTUP_TARGET} s: {'ok' if worst <= STARTUP_TARGET else 'MISSED'})")

    with tempfile.TemporaryDirectory(prefix="hexcal-cli-") as tmp:
        d = Path(tmp)
        model, meas = setup(d, args.poses)
        cal = hexcal("calibrate", model, meas, "-o", d / "out", "--force", "-q")
        wall(cal, 1)  # warm-up: the file cache
        t_cal, cpu_cal = timed(cal, args.repeat)
        base = [sys.executable, "-m", "benchmarks.bench_cli", "--baseline", str(model), str(meas)]
        t_base, cpu_base = timed(base, 2)
    ok = t_cal <= CALIBRATE_TARGET
    print(f"\n== {args.poses}-pose calibration, end to end, whole process ==")
    print(f"  hexcal calibrate: {t_cal:.3f} s, CPU {cpu_cal:.3f} s (best of {args.repeat}; target <= "
          f"{CALIBRATE_TARGET} s: {'ok' if ok else 'MISSED'})")
    print(f"  baseline script (scipy least_squares, LM, FD Jacobian): {t_base:.2f} s, CPU {cpu_base:.2f} s (best of 2)")
    speedup = t_base / t_cal
    print(f"  speed-up: {speedup:.1f}x (target >= {SPEEDUP_TARGET:.0f}x: {'ok' if speedup >= SPEEDUP_TARGET else 'MISSED'})"
          f", in CPU time {cpu_base / cpu_cal:.1f}x")
    print(load())


if __name__ == "__main__":
    main()
