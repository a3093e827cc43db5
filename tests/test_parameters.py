"""Named parameter vectors: names in the paper's order, apply/difference as exact inverses."""

import numpy as np
import pytest

from hexcal.frames import transform_from_vector
from hexcal.model import docking_simulator
from hexcal.parameters import ParameterSpec


def test_names_follow_the_paper_order():
    spec = ParameterSpec.for_model(docking_simulator())
    names = spec.names
    assert len(names) == 54
    assert names[:6] == tuple(f"world_base.{c}" for c in ("x", "y", "z", "rx", "ry", "rz"))
    assert names[6:13] == ("leg1.offset", "platform1.x", "platform1.y", "platform1.z", "base1.x", "base1.y", "base1.z")
    assert names[41:48] == ("leg6.offset", "platform6.x", "platform6.y", "platform6.z", "base6.x", "base6.y", "base6.z")
    assert names[48:] == tuple(f"platform_tool.{c}" for c in ("x", "y", "z", "rx", "ry", "rz"))
    assert spec.index("base3.z") == 6 + 2 * 7 + 6
    with pytest.raises(KeyError, match="unknown parameter"):
        spec.index("base7.x")


def test_gains_are_appended():
    spec = ParameterSpec.for_model(docking_simulator().replace(readings="encoder"))
    assert spec.size == 60 and spec.names[54:] == tuple(f"leg{i}.gain" for i in range(1, 7))


def test_apply_and_difference_are_inverse(rng):
    model = docking_simulator().replace(world_base=transform_from_vector([1, 2, 3, 0.1, 0.2, 0.3]))
    spec = ParameterSpec.for_model(model, gains=True)
    y = rng.normal(scale=0.05, size=spec.size)
    moved = spec.apply(model, y)
    assert np.allclose(spec.difference(model, moved), y, atol=1e-14)
    assert np.allclose(moved.base_joints[2], model.base_joints[2] + y[spec.index("base3.x"):][:3])
    assert moved.leg_offsets[3] == pytest.approx(y[spec.index("leg4.offset")])
    assert np.allclose(spec.reference_values(model)[:6], 0.0)
    with pytest.raises(ValueError, match="expected shape"):
        spec.apply(model, y[:-1])
