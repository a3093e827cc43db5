"""The analytic identification Jacobian (paper Eq. 7-10, 25-27) against central differences."""

import numpy as np
import pytest

from hexcal.frames import transform_from_vector
from hexcal.jacobian import finite_difference_jacobian, pose_jacobian
from hexcal.kinematics import forward_kinematics, inverse_kinematics
from hexcal.model import docking_simulator, precision_hexapod
from hexcal.parameters import ParameterSpec
from hexcal.simulation import random_errors
from hexcal.workspace import Box


@pytest.mark.parametrize("design", [docking_simulator, precision_hexapod])
@pytest.mark.parametrize("gains", [False, True])
def test_analytic_matches_central_differences(design, gains, rng):
    nominal = design()
    h = float(nominal.home[2, 3])
    model = nominal.replace(
        world_base=transform_from_vector([0.1 * h, -0.05 * h, 0.02 * h, 0.1, -0.2, 0.3]),
        platform_tool=transform_from_vector([0.01 * h, 0.03 * h, 0.1 * h, 0.3, 0.2, -0.1]),
        readings="encoder" if gains else "length",
    )
    spec = ParameterSpec.for_model(model)
    model = spec.apply(model, random_errors(model, rng, joint=0.01 * h, offset=0.01 * h, spec=spec))
    P = Box(0.08 * h, 0.1).random(model, 8, rng)
    q = inverse_kinematics(model, model.world_base @ P @ model.platform_tool)
    fk = forward_kinematics(model, q)
    Ja = pose_jacobian(model, spec, fk.platform, q)
    Jf = finite_difference_jacobian(model, spec, q, step=1e-6 * h)
    assert Ja.shape == (8, 6, spec.size) == (8, 6, 60 if gains else 54)
    # relative to each column's size (columns mix metres and radians)
    scale = np.linalg.norm(Jf.reshape(-1, spec.size), axis=0)
    assert np.max(np.abs(Ja - Jf) / scale) <= 1e-6


def test_rank_of_full_pose_jacobian_is_42(rng):
    model = docking_simulator()
    spec = ParameterSpec.for_model(model)
    for n in (9, 40, 60):
        P = Box(0.3, 0.1).random(model, n, rng)
        q = inverse_kinematics(model, P)
        J = pose_jacobian(model, spec, forward_kinematics(model, q).platform, q).reshape(-1, 54)
        J = J / np.linalg.norm(J, axis=0)
        s = np.linalg.svd(J, compute_uv=False)
        assert int(np.sum(s > 1e-9 * s[0])) == 42
        assert s[41] / s[0] > 1e-6 and s[42] / s[0] < 1e-12  # a clean gap: the 12 losses are exact
