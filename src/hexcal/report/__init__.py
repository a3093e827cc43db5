"""The calibration report: one self-contained ``report.html`` (figures embedded, opens offline),
plus the figures as PNG and SVG under ``figures/``.

``CalibrationRun`` gathers a finished calibration (from a folder or a fitted calibrator),
``build_report`` computes and draws everything in memory, ``write_report`` writes it atomically.
The names load their modules on first use: the builder imports matplotlib, which a command that
only removes an old report (``hexcal calibrate``) does not need.
"""

import importlib

__all__ = ["AccuracySpec", "CalibrationRun", "Report", "build_report", "remove_report", "resolve_result",
           "write_report"]

_HOMES = {"AccuracySpec": "build", "Report": "build", "build_report": "build", "write_report": "build",
          "remove_report": "files", "CalibrationRun": "run", "resolve_result": "run"}


def __getattr__(name):
    if name in _HOMES:
        value = getattr(importlib.import_module(f".{_HOMES[name]}", __name__), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module 'hexcal.report' has no attribute {name!r}")


def __dir__():
    return sorted(list(globals()) + list(_HOMES))
