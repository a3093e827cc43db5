"""The seed paper's simulation case (Yu, docking-mechanism simulator), as data.

* :data:`TABLE1_WORLD_BASE`, :data:`TABLE1_PLATFORM_TOOL`: the predefined transformation errors
  of ``T_B^W`` and ``T_D^A`` in Table 1, ``[dx, dy, dz, delta_x, delta_y, delta_z]`` (m, rad);
* :data:`TABLE2`: the nine actuator sets of Table 2 (m), read as displacements of the legs from
  their home lengths;
* :func:`paper_case`: the docking simulator with those errors plus seeded joint errors.
"""

from __future__ import annotations

import numpy as np

from .model import Hexapod, docking_simulator
from .parameters import ParameterSpec
from .simulation import random_errors

__all__ = ["TABLE1_WORLD_BASE", "TABLE1_PLATFORM_TOOL", "TABLE2", "paper_truth", "paper_readings"]

TABLE1_WORLD_BASE = np.array([0.0120, 0.0170, -0.0090, 0.0300, 0.0200, 0.0080])
TABLE1_PLATFORM_TOOL = np.array([0.0180, 0.0150, -0.0050, 0.0400, 0.0500, 0.0020])

TABLE2 = np.array(
    [
        [0.8102, -0.0995, -0.1615, 0.1087, 0.3626, 0.0029],
        [-0.4840, 0.2078, 0.7086, -0.2386, 0.0263, 0.2194],
        [0.1923, 0.5255, -0.7958, -0.3154, -0.3114, -0.0745],
        [-0.0252, 0.7593, -0.2648, -0.5076, 0.1803, -0.2046],
        [0.7043, 0.4288, 0.5637, 0.2584, 0.3541, -0.3250],
        [0.4718, -0.5827, -0.8822, -0.0575, -0.5030, -0.3210],
        [-0.0784, -0.1697, -0.6500, 0.4522, 0.1898, 0.1908],
        [-0.8667, 0.7838, -0.5350, -0.0356, -0.1262, -0.2065],
        [0.5785, 0.7504, -0.5423, -0.0852, 0.3474, 0.0436],
    ]
)


def paper_truth(seed: int = 2018, joint_error: float = 0.003) -> tuple[Hexapod, Hexapod, np.ndarray]:
    """Nominal docking simulator, its 'true' counterpart and the true correction vector.

    The truth carries Table 1's frame errors and seeded Gaussian joint and leg-offset errors of
    standard deviation ``joint_error`` (m).
    """
    nominal = docking_simulator()
    spec = ParameterSpec.for_model(nominal)
    y = random_errors(nominal, np.random.default_rng(seed), joint=joint_error, offset=joint_error, spec=spec)
    sl = spec.slices()
    y[sl["world_base"]] = TABLE1_WORLD_BASE
    y[sl["platform_tool"]] = TABLE1_PLATFORM_TOOL
    return nominal, spec.apply(nominal, y), y


def paper_readings(model: Hexapod) -> np.ndarray:
    """Table 2's nine actuator sets as leg readings ``(9, 6)``: home lengths plus displacements."""
    return model.readings_for(model.home_lengths) + TABLE2
