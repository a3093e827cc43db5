"""Scale: ``hexcal compensate``, ``ik`` and ``fk`` on a 1,000,000-row trajectory, wall time and
peak memory of the whole process.

Run: ``python -m benchmarks.bench_scale`` (``--rows N`` for another size, ``--no-check`` to skip the
run with ``--check``). In a temporary folder it calibrates a simulated docking-simulator campaign,
writes a target file of random workspace poses (every 1,000th raised 2 m, out of reach), then runs
each command as a subprocess under ``/usr/bin/time -v`` (Debian package ``time``), which reports
the process's maximum resident set size: ``compensate`` on the targets, ``ik`` on the same poses
and ``fk`` on the legs ``ik`` wrote. Each runs once untimed first (the file cache), then is
timed. Targets for 10^6 rows: <= 5 s and <= 500 MiB each (``compensate --check`` is reported too).
"""

from __future__ import annotations

import argparse
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from hexcal.io.measurement_file import write_measurements, write_poses
from hexcal.io.model_file import read_model, write_model
from hexcal.io.units import Units
from hexcal.model import docking_simulator
from hexcal.simulation import simulate_campaign
from hexcal.workspace import Box

from benchmarks import load

TARGET_BYTES = 500 << 20
TARGET_SECONDS = 5.0
TIME = "/usr/bin/time"


def hexcal(*args) -> list[str]:
    return [sys.executable, "-m", "hexcal", *map(str, args)]


def measured(cmd: list[str]) -> tuple[float, int, float]:
    """Wall time (s), maximum resident set size (bytes) and CPU time (user + system, s) of ``cmd``
    under ``/usr/bin/time -v``."""
    done = subprocess.run([TIME, "-v", *cmd], capture_output=True, text=True)
    if done.returncode != 0:
        raise SystemExit(f"failed ({done.returncode}): {' '.join(cmd)}\n{done.stderr[-2000:]}")
    rss = int(re.search(r"Maximum resident set size \(kbytes\): (\d+)", done.stderr).group(1)) * 1024
    wall = re.search(r"Elapsed \(wall clock\) time \(h:mm:ss or m:ss\): (?:(\d+):)?(\d+):([\d.]+)", done.stderr)
    hours, minutes, seconds = int(wall.group(1) or 0), int(wall.group(2)), float(wall.group(3))
    cpu = sum(float(re.search(rf"{kind} time \(seconds\): ([\d.]+)", done.stderr).group(1)) for kind in ("User", "System"))
    return hours * 3600 + minutes * 60 + seconds, rss, cpu


def setup(d: Path, rows: int) -> Path:
    """A calibrated model in ``d/out`` and a target file of ``rows`` poses; returns the target file."""
    u = Units("mm", "deg", "xyz")
    camp = simulate_campaign(docking_simulator(), np.random.default_rng(11), n_poses=40, sigma_position=20e-6,
                             sigma_orientation=np.radians(0.005), box=Box(0.3, np.radians(8.0)))
    write_model(d / "nominal.toml", camp.nominal, u)
    write_model(d / "truth.toml", camp.truth, u)
    write_measurements(d / "measurements.csv", camp.measurements, u)
    subprocess.run(hexcal("calibrate", d / "nominal.toml", d / "measurements.csv", "--out", d / "out"), check=True,
                   capture_output=True)
    model = read_model(d / "out" / "calibrated.toml").model
    T = model.world_base @ Box(0.3, np.radians(8.0)).random(model, rows, np.random.default_rng(1)) @ model.platform_tool
    T[::1000, 2, 3] += 2.0
    write_poses(d / "targets.csv", T, [f"p{k:07d}" for k in range(rows)], u)
    return d / "targets.csv"


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(prog="python -m benchmarks.bench_scale")
    parser.add_argument("--rows", type=int, default=1_000_000)
    parser.add_argument("--no-check", action="store_true", help="skip the run with --check (round trip)")
    args = parser.parse_args(argv)
    if not Path(TIME).exists():
        raise SystemExit(f"{TIME} is missing: install the Debian package 'time' (apt-get install time)")
    with tempfile.TemporaryDirectory(prefix="hexcal-scale-") as tmp:
        d = Path(tmp)
        t = time.perf_counter()
        targets = setup(d, args.rows)
        size = targets.stat().st_size
        print(f"target file: {args.rows:,} rows, {size / 2**20:.0f} MiB (written in {time.perf_counter() - t:.1f} s)")
        model = d / "out" / "calibrated.toml"
        runs = [("compensate", ["compensate", model, targets, "-o", d / "commands.csv"], d / "commands.csv", True)]
        if not args.no_check:
            runs.append(("compensate --check", ["compensate", model, targets, "-o", d / "commands.csv", "--check",
                                                d / "truth.toml"], d / "commands.csv", False))
        runs += [("ik", ["ik", model, targets, "-o", d / "legs.csv"], d / "legs.csv", True),
                 ("fk", ["fk", model, d / "legs.csv", "-o", d / "poses.csv"], d / "poses.csv", True)]
        print(load())
        for name, cmd, out, targeted in runs:
            measured(hexcal(*cmd, "--force", "-q"))  # warm-up: the file cache
            wall, rss, cpu = measured(hexcal(*cmd, "--force", "-q"))
            with open(out, "rb") as f:
                written = sum(1 for line in f if not line.startswith(b"#")) - 1
            assert written == args.rows, (written, args.rows)
            verdict = ("ok" if wall <= TARGET_SECONDS and rss <= TARGET_BYTES else "ABOVE TARGET") if targeted else "-"
            print(f"{name}: {args.rows:,} rows in {wall:.1f} s wall, {cpu:.1f} s CPU ({args.rows / wall:,.0f} rows/s); "
                  f"peak RSS {rss / 2**20:.0f} MiB (targets <= {TARGET_SECONDS:.0f} s, <= {TARGET_BYTES >> 20} MiB: "
                  f"{verdict}); output {out.stat().st_size / 2**20:.0f} MiB; {load()}", flush=True)


if __name__ == "__main__":
    main()
