"""The first run after a fresh install: what a user meets before anything is cached.

Run: ``python -m benchmarks.bench_firstrun`` (``--poses N`` for another campaign size, ``--source
DIR`` to install another checkout, e.g. an older version for comparison). It creates a
new virtual environment in a temporary folder, ``pip install``s this checkout into it (not
editable, as a user would; pip takes the dependencies from its local wheel cache), and times, as
whole processes of that environment's ``hexcal``:

* the first ``hexcal calibrate`` of a 1,000-pose docking-simulator campaign, then a second one
  (target for the first: <= 3 s end to end);
* with any compiled-kernel cache emptied again (as after an install), the first ``hexcal accuracy``
  (linear, 10,000 poses) and a second one (target for the first: <= 5 s).

Each figure is the wall time and the CPU time (user + system, of the process and its threads) of
one run: a first run happens once, so it is not repeated. On a machine shared with other jobs the
wall time varies with the load; the CPU time is the steadier figure of the work done.

hexcal compiles nothing at run time (its batch computations are numpy), so a first run differs
from later ones only by the operating system's file cache, also in a read-only site-packages.
Versions before that compiled numba kernels on first use and cached them in the installed
package's ``__pycache__`` (``*.nbi`` / ``*.nbc``, or a user-wide folder where that one was not
writable); with ``--source`` such a version is measured as its users met it: the benchmark empties
that cache before each command and reports which folder received it.
"""

from __future__ import annotations

import argparse
import os
import resource
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from tests.tolerance_files import MACHINING

CALIBRATE_TARGET = 3.0  # s, first run
ACCURACY_TARGET = 5.0  # s, first run
ROOT = Path(__file__).resolve().parents[1]


def timed(cmd: list[str], cwd: Path, env: dict) -> tuple[float, float]:
    """Wall and CPU time (s) of one run of the process ``cmd`` (which must succeed)."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t = time.perf_counter()
    done = subprocess.run(cmd, capture_output=True, text=True, cwd=cwd, env=env)
    wall = time.perf_counter() - t
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    if done.returncode != 0:
        raise SystemExit(f"failed ({done.returncode}): {' '.join(cmd)}\n{done.stderr[-2000:]}")
    return wall, (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)


def cache_files(folder: Path) -> list[Path]:
    return sorted(p for p in folder.rglob("*") if p.suffix in (".nbi", ".nbc"))


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--poses", type=int, default=1000)
    ap.add_argument("--source", type=Path, default=ROOT, help="hexcal checkout to install (default: this one), to "
                                                               "compare versions")
    args = ap.parse_args(argv)
    from .bench_cli import setup

    with tempfile.TemporaryDirectory() as tmp:
        d = Path(tmp)
        t = time.perf_counter()
        subprocess.run([sys.executable, "-m", "venv", str(d / "venv")], check=True)
        subprocess.run([str(d / "venv/bin/pip"), "install", "--quiet", str(args.source)], check=True)
        print(f"new virtual environment with hexcal installed from {args.source}: {time.perf_counter() - t:.0f} s")
        package = Path(subprocess.run([str(d / "venv/bin/python"), "-c", "import hexcal, os; "
                                       "print(os.path.dirname(hexcal.__file__))"],
                                      capture_output=True, text=True, check=True).stdout.strip())
        model, meas = setup(d, args.poses)
        tol = d / "tol.toml"
        tol.write_text(MACHINING)
        env = {k: v for k, v in os.environ.items() if k != "NUMBA_CACHE_DIR"}
        env["HOME"] = str(d)  # a user-wide fallback cache, if any, lands here and not in the real home
        hexcal = str(d / "venv/bin/hexcal")
        calibrate = [hexcal, "calibrate", model, meas, "--out", d / "cal", "--force", "--quiet"]
        accuracy = [hexcal, "accuracy", model, "--tolerances", tol, "--poses", "10000", "--quiet"]
        rows = []
        for name, cmd, target in (("calibrate", calibrate, CALIBRATE_TARGET), ("accuracy", accuracy, ACCURACY_TARGET)):
            for f in cache_files(package) + cache_files(d / ".cache"):
                f.unlink()  # as after a fresh install
            first = timed([str(c) for c in cmd], d, env)
            second = timed([str(c) for c in cmd], d, env)
            rows.append((name, first, second, target))
        where = {str(f.parent) for f in cache_files(package) + cache_files(d / ".cache")}
        print(f"compiled-kernel cache: {', '.join(sorted(where)) or 'none written'}")
        print(f"{'command':<12}{'first: wall':>14}{'CPU':>9}{'second: wall':>15}{'CPU':>9}{'target (first)':>17}")
        for name, (w1, c1), (w2, c2), target in rows:
            verdict = "met" if w1 <= target else ("met in CPU time" if c1 <= target else "NOT met")
            print(f"{name:<12}{w1:>12.2f} s{c1:>7.2f} s{w2:>13.2f} s{c2:>7.2f} s{target:>9.1f} s {verdict}")
        shutil.rmtree(d / "venv")


if __name__ == "__main__":
    main()
