"""``python -m benchmarks``: run every benchmark in turn (``make bench``)."""

import importlib
import inspect
import pkgutil
import sys
import time

from . import __path__ as here

for info in sorted(pkgutil.iter_modules(here), key=lambda m: m.name):
    if info.name.startswith("bench_"):
        print(f"\n######## {info.name} ########", flush=True)
        t = time.perf_counter()
        module = importlib.import_module(f"benchmarks.{info.name}")
        takes_args = bool(inspect.signature(module.main).parameters)
        module.main(sys.argv[1:]) if takes_args else module.main()
        print(f"({info.name}: {time.perf_counter() - t:.0f} s)", flush=True)
