"""The optional ``[limits]`` table of the model file: workspace limits for planning, in file units.

Keys (all optional; lengths in ``[units].length``, angles in ``[units].angle``)::

    [limits]
    base_joint_angle = 35         # largest angle between a leg and its base joint axis
    platform_joint_angle = 35     # the same at the platform joints
    base_axes = 6 x [x, y, z]     # base joint axes in {B} (default: leg directions at home)
    platform_axes = 6 x [x, y, z] # platform joint axes in {A} (default: leg directions at home)
    leg_diameter = 0.12           # leg cylinder diameter (joint centre to joint centre)
    clearance = 0.01              # smallest gap between two leg surfaces (default 0; needs leg_diameter)
    max_condition = 30            # largest kinematic Jacobian condition number (singularity margin)

    [limits.tracker]              # line of sight (optional)
    position = [x, y, z]          # tracker position in {W} (required in this table)
    target = [x, y, z]            # target point in {D} (default: origin of {D})
    axis = [x, y, z]              # target axis in {D} (default [0, 0, 1])
    cone = 60                     # half-angle of the cone around the axis the tracker must be in
    platform_radius = 0.4         # platform plate radius (default: outermost platform joint; 0: none)

Axes are directions (any length, not zero); they point along the leg from base to platform.
Values are converted to SI once, here (see :class:`hexcal.workspace.WorkspaceLimits`).
"""

from __future__ import annotations

import numpy as np

from ..errors import InputFileError
from ..workspace import WorkspaceLimits
from .model_file import ModelFile, _numbers, unknown_key

__all__ = ["read_limits", "LIMIT_KEYS", "TRACKER_KEYS"]

LIMIT_KEYS = ("base_joint_angle", "platform_joint_angle", "base_axes", "platform_axes", "leg_diameter", "clearance",
              "max_condition", "tracker")
TRACKER_KEYS = ("position", "target", "axis", "cone", "platform_radius")


def _scalar(path, key, value) -> float:
    return float(_numbers(path, key, [value], (1,))[0])


def _table(path, value, name: str, keys) -> dict:
    """``value`` checked to be the TOML table ``[name]`` with only the given ``keys``."""
    if not isinstance(value, dict):
        raise InputFileError(path, "expected a table", key=f"[{name}]")
    unknown = [k for k in value if k not in keys]
    if unknown:
        raise unknown_key(path, unknown[0], keys, f"[{name}].{unknown[0]}")
    return value


def read_limits(mf: ModelFile, path) -> WorkspaceLimits:
    """The workspace limits of a model file (its ``[limits]`` table), in SI."""
    raw = _table(path, mf.raw.get("limits", {}), "limits", LIMIT_KEYS)
    ls, angle = mf.units.length_scale, mf.units.angle_scale
    half_turn = f"{np.pi / angle:.6g} {mf.units.angle}"

    def half_angle(key, value):
        v = _scalar(path, key, value)
        if not 0 < v * angle <= np.pi:
            raise InputFileError(path, f"must be an angle above 0 and at most {half_turn}, got {v!r}", key=key)
        return v * angle

    kw = {}
    for key in ("base_joint_angle", "platform_joint_angle"):
        if key in raw:
            kw[key] = half_angle(f"[limits].{key}", raw[key])
    for key, scale in (("leg_diameter", ls), ("clearance", ls), ("max_condition", 1.0)):
        if key in raw:
            kw[key] = _scalar(path, f"[limits].{key}", raw[key]) * scale
    for key in ("base_axes", "platform_axes"):
        if key in raw:
            kw[key] = _numbers(path, f"[limits].{key}", raw[key], (6, 3))
            if np.any(np.linalg.norm(kw[key], axis=1) == 0):
                raise InputFileError(path, "an axis is the zero vector", key=f"[limits].{key}")
    if "tracker" in raw:
        tr = _table(path, raw["tracker"], "limits.tracker", TRACKER_KEYS)
        if "position" not in tr:
            raise InputFileError(path, "missing (the tracker position in {W})", key="[limits.tracker].position")
        kw["tracker_position"] = _numbers(path, "[limits.tracker].position", tr["position"], (3,)) * ls
        if "target" in tr:
            kw["target"] = _numbers(path, "[limits.tracker].target", tr["target"], (3,)) * ls
        if "axis" in tr:
            kw["target_axis"] = _numbers(path, "[limits.tracker].axis", tr["axis"], (3,))
        if "cone" in tr:
            kw["tracker_cone"] = half_angle("[limits.tracker].cone", tr["cone"])
        if "platform_radius" in tr:
            kw["platform_radius"] = _scalar(path, "[limits.tracker].platform_radius", tr["platform_radius"]) * ls
    try:
        return WorkspaceLimits(**kw)
    except ValueError as exc:
        name = str(exc).split(":")[0]
        keys = {"target_axis": "[limits.tracker].axis", "tracker_cone": "[limits.tracker].cone",
                "platform_radius": "[limits.tracker].platform_radius"}
        key = keys.get(name, f"[limits].{name}")
        raise InputFileError(path, str(exc).split(": ", 1)[-1], key=key) from None
