"""hexcal: kinematic calibration of Gough-Stewart platforms (6-DOF hexapods).

The numerical core is pure and works in SI units (m, rad) with rotation matrices:
:mod:`~hexcal.frames`, :mod:`~hexcal.model`, :mod:`~hexcal.parameters`,
:mod:`~hexcal.kinematics`, :mod:`~hexcal.jacobian`, :mod:`~hexcal.identification`.
File formats live in :mod:`hexcal.io` and the command line in :mod:`hexcal.cli`.
"""

import importlib

__version__ = "0.1.0"
__all__ = [
    "Calibrator",
    "Hexapod",
    "ParameterSpec",
    "PoseMeasurements",
    "docking_simulator",
    "precision_hexapod",
    "forward_kinematics",
    "inverse_kinematics",
]

_HOMES = {"Calibrator": "identification", "Hexapod": "model", "ParameterSpec": "parameters",
          "PoseMeasurements": "measurements", "docking_simulator": "model", "precision_hexapod": "model",
          "forward_kinematics": "kinematics", "inverse_kinematics": "kinematics"}


def __getattr__(name):
    """The public names load their modules on first use (the command line starts without them)."""
    if name in _HOMES:
        value = getattr(importlib.import_module(f".{_HOMES[name]}", __name__), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module 'hexcal' has no attribute {name!r}")


def __dir__():
    return sorted(list(globals()) + list(_HOMES))
