"""The prior file (TOML) of ``calibrate --prior`` and ``select --prior``: what is known of some
parameters before the measurement, as independent Gaussians (a MAP fit,
:mod:`hexcal.identification.prior`).

The schema is the tolerance file's (:mod:`hexcal.io.tolerance_file`, ``docs/accuracy.md``), so a
tolerance file is a prior file: "built to nominal +/- sigma" is a prior centred on the model's
value. Three differences:

* a parameter the file does not mention has no prior (in a tolerance file it is exact);
* a parameter may take a prior value other than the model's, ``{ value = v, sigma = s }`` (in
  ``[parameters]``; a frame twist's value is its twist from the model's frame);
* a zero sigma is refused (it would hold the parameter: use ``--fix``); bounds ``{ bounds = b }``
  give the Gaussian of the same variance, ``sigma = b / sqrt(3)``.

The parameters of model terms (``leg1.nonlinearity.c2``), targets and sessions take no group
default; name them (or a shell pattern) in ``[parameters]``::

    [units]
    length = "mm"
    angle = "deg"

    [defaults]
    gains = 1e-5                                   # every encoder gain: model value +/- 1e-5 mm/reading

    [parameters]
    "leg*.nonlinearity.c3" = 0.02                  # weakly seen on short strokes: 0 +/- 20 um
    "leg2.gain" = { value = 0.0025, sigma = 1e-6 }  # measured on a bench
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..errors import InputFileError
from ..identification.prior import GaussianPrior
from .tolerance_file import read_entries
from .units import Units

__all__ = ["read_prior"]


def read_prior(path, specs, model_units: Units) -> GaussianPrior:
    """The prior of a prior file for the parameters of the fits ``specs`` (a
    :class:`~hexcal.parameters.ParameterSpec` or several, e.g. one per candidate term set: every
    key must match a parameter of one of them). SI."""
    path = Path(path)
    specs = [specs] if hasattr(specs, "names") else list(specs)
    names, kinds = [], []
    for spec in specs:
        for n, k in zip(spec.names, spec.units):
            if n not in names:
                names.append(n)
                kinds.append(k)
    sigma, uniform, value, keys = read_entries(path, names, kinds, model_units, with_value=True)
    given = np.array([k is not None for k in keys])
    zero = np.flatnonzero(given & (sigma == 0))
    if zero.size:
        raise InputFileError(path, f"a zero sigma ({names[zero[0]]}) would hold the parameter, not give it a prior: "
                                   "use --fix, or a positive sigma", key=keys[zero[0]])
    if not given.any():
        raise InputFileError(path, "no parameter takes a prior; set [defaults] or [parameters]")
    idx = np.flatnonzero(given)
    return GaussianPrior([names[k] for k in idx], sigma[idx], value[idx], str(path))
