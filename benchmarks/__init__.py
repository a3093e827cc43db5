"""Benchmarks: ``python -m benchmarks`` runs every ``bench_*`` module (``make bench``)."""

import time


def best_of(fn, repeat: int):
    """Smallest wall time of ``repeat`` calls of ``fn`` (seconds), and the last call's result."""
    times, out = [], None
    for _ in range(repeat):
        t = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t)
    return min(times), out
