"""The calibration report: one self-contained ``report.html`` (figures embedded, opens offline),
plus the figures as PNG and SVG under ``figures/``.

``CalibrationRun`` gathers a finished calibration (from a folder or a fitted calibrator),
``build_report`` computes and draws everything in memory, ``write_report`` writes it atomically.
"""

from .build import AccuracySpec, Report, build_report, remove_report, write_report
from .run import CalibrationRun, resolve_result

__all__ = ["AccuracySpec", "CalibrationRun", "Report", "build_report", "remove_report", "resolve_result",
           "write_report"]
