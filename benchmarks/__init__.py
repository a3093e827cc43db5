"""Benchmarks: ``python -m benchmarks`` runs every ``bench_*`` module (``make bench``)."""

import os
import time


def best_of(fn, repeat: int):
    """Smallest wall time of ``repeat`` calls of ``fn`` (seconds), and the last call's result."""
    times, out = [], None
    for _ in range(repeat):
        t = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t)
    return min(times), out


def load() -> str:
    """The machine's load average (1, 5, 15 minutes): figures from a shared machine need it."""
    return "load average " + ", ".join(f"{x:.2f}" for x in os.getloadavg())
