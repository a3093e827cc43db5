"""hexcal: kinematic calibration of Gough-Stewart platforms (6-DOF hexapods).

The numerical core is pure and works in SI units (m, rad) with rotation matrices:
:mod:`~hexcal.frames`, :mod:`~hexcal.model`, :mod:`~hexcal.parameters`,
:mod:`~hexcal.kinematics`, :mod:`~hexcal.jacobian`, :mod:`~hexcal.identification`.
File formats live in :mod:`hexcal.io` and the command line in :mod:`hexcal.cli`.
"""

from .identification import Calibrator
from .kinematics import forward_kinematics, inverse_kinematics
from .measurements import PoseMeasurements
from .model import Hexapod, docking_simulator, precision_hexapod
from .parameters import ParameterSpec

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
