"""The report's files in an output folder: ``report.html`` and ``figures/NAME.png|svg``.

Light to import (no plotting): ``hexcal calibrate`` removes an earlier run's report without
loading the report builder.
"""

from __future__ import annotations

from pathlib import Path

from ..terms.registry import TERM_NAMES

__all__ = ["FIGURES", "term_figure", "remove_figures", "remove_report"]


def term_figure(term: str, n_terms: int) -> str:
    """The name of the figure of a model term's fitted curves: ``terms`` when the model has only
    that term, ``terms-NAME`` among ``n_terms`` > 1."""
    return "terms" if n_terms == 1 else f"terms-{term}"


# every figure a report may hold (figures/NAME.png and .svg): a new report removes the others
FIGURES = ("convergence", "residuals", "parameters", "singular_values", "accuracy_vs_poses", "accuracy_map",
           "hexapod", term_figure("", 1), *(term_figure(name, 2) for name in TERM_NAMES))


def remove_figures(folder: Path, keep=()) -> None:
    """Remove ``figures/NAME.png|svg`` of :data:`FIGURES` other than ``keep`` (other files stay),
    and the ``figures`` folder when that leaves it empty."""
    figs = Path(folder) / "figures"
    if not figs.is_dir():
        return
    for name in FIGURES:
        if name not in keep:
            for ext in ("png", "svg"):
                (figs / f"{name}.{ext}").unlink(missing_ok=True)
    if not any(figs.iterdir()):
        figs.rmdir()


def remove_report(folder) -> None:
    """Remove the report an earlier run wrote into ``folder`` (``report.html`` and its figures),
    so that the folder never mixes two runs."""
    (Path(folder) / "report.html").unlink(missing_ok=True)
    remove_figures(folder)
