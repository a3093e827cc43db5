"""The tolerance file (TOML) of ``hexcal accuracy``: how precisely each parameter is built.

Schema (lengths in ``[units].length``, angles in ``[units].angle``; without a ``[units]`` table
the model file's units apply)::

    [units]                         # optional
    length = "mm"                   # m | mm | um
    angle = "deg"                   # rad | deg

    [defaults]                      # per group; a missing group is exact (0)
    joints = 0.05                   # every base/platform joint coordinate (base3.z, platform1.x, ...)
    offsets = 0.02                  # every leg offset (leg2.offset)
    frame_position = 0.1            # world_base.x/y/z and platform_tool.x/y/z
    frame_angle = 0.01              # world_base.rx/ry/rz and platform_tool.rx/ry/rz
    tool_position = 0.02            # platform_tool.x/y/z only (instead of frame_position)
    tool_angle = 0.005              # platform_tool.rx/ry/rz only (instead of frame_angle)
    base_position = 0.5             # world_base.x/y/z only
    base_angle = 0.02               # world_base.rx/ry/rz only
    gains = 1e-7                    # encoder gains leg{i}.gain (length per reading unit)

    [parameters]                    # overrides, by name or shell pattern, applied in file order
    "base3.z" = 0.01                # a number is a standard deviation (Gaussian error)
    "leg*.offset" = { bounds = 0.03 }   # symmetric bounds: uniform error in +/- 0.03
    "platform_tool.*" = { sigma = 0 }   # exact

Every value is either a number (a standard deviation), ``{ sigma = s }`` or ``{ bounds = b }``
(uniform in ``+/- b``, standard deviation ``b / sqrt(3)``). Bounds are symmetric: a known mean
error belongs in the model itself. A per-frame default (``tool_*``, ``base_*``) takes precedence
over ``frame_*`` wherever it stands in the table. Every problem is reported with the file and the key.
"""

from __future__ import annotations

import fnmatch
import math
from pathlib import Path

import numpy as np

from ..accuracy import Tolerances, parameter_group
from ..errors import InputFileError
from ..parameters import ParameterSpec
from .model_file import read_toml, unknown_key
from .units import ANGLE_UNITS, LENGTH_UNITS, Units

__all__ = ["read_tolerances", "GROUPS"]

GROUPS = ("joints", "offsets", "frame_position", "frame_angle", "base_position", "base_angle", "tool_position",
          "tool_angle", "gains")
FRAME_DEFAULTS = {"world_base": "base", "platform_tool": "tool"}  # per-frame defaults, over frame_*


def _groups(name: str) -> tuple[str, ...]:
    """The [defaults] keys that set parameter ``name``, general first (a later one wins); none for
    the parameters of model terms, point targets and sessions (set by name in [parameters])."""
    if name.startswith(("target.", "session.")) or ".nonlinearity." in name:
        return ()
    g = parameter_group(name)
    if g == "frames":
        frame, coordinate = name.split(".")
        kind = "angle" if coordinate.startswith("r") else "position"
        return f"frame_{kind}", f"{FRAME_DEFAULTS[frame]}_{kind}"
    return (g,)


def _value(path, key, value, with_value: bool = False) -> tuple[float, bool, float]:
    """``(sigma in file units, uniform, value in file units or NaN)`` of one entry; ``{ value = v,
    sigma = s }`` only ``with_value``."""
    if isinstance(value, dict):
        keys = set(value)
        if with_value and keys == {"value", "sigma"}:
            return _number(path, f"{key}.sigma", value["sigma"]), False, _number(path, f"{key}.value", value["value"],
                                                                                  signed=True)
        if len(keys) != 1 or not keys <= {"sigma", "bounds"}:
            forms = ("a number, { sigma = s }, { bounds = b } or { value = v, sigma = s }" if with_value
                     else "a number, { sigma = s } or { bounds = b }")
            raise InputFileError(path, f"expected {forms}", key=key)
        (kind, v), = value.items()
        if isinstance(v, list):
            raise InputFileError(path, "bounds must be one number b meaning +/- b (a known mean error belongs in "
                                       "the model)", key=f"{key}.{kind}")
        sigma, uniform = _number(path, f"{key}.{kind}", v), kind == "bounds"
        return (sigma / math.sqrt(3.0) if uniform else sigma), uniform, math.nan
    return _number(path, key, value), False, math.nan


def _number(path, key, v, signed: bool = False) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise InputFileError(path, f"expected a number, got {v!r}", key=key)
    if not math.isfinite(v) or (v < 0 and not signed):
        raise InputFileError(path, f"expected a finite number{'' if signed else ' >= 0'}, got {v!r}", key=key)
    return float(v)


def read_entries(path, names, kinds, model_units: Units, with_value: bool = False) -> tuple:
    """The per-parameter entries of a tolerance-format file for parameters ``names`` of unit
    ``kinds`` (``"length"``, ``"angle"``, ``"gain"``): ``(sigma, uniform, value, key)``, sigma and
    value SI (0 and NaN where the file says nothing), and the file key that set each (None)."""
    path = Path(path)
    raw = read_toml(path)
    for key in raw:
        if key not in ("units", "defaults", "parameters"):
            raise unknown_key(path, key, ("[units]", "[defaults]", "[parameters]"), key,
                              expected="[units], [defaults] or [parameters]")
    for key in raw:
        if not isinstance(raw[key], dict):
            raise InputFileError(path, "expected a table", key=f"[{key}]")

    u = raw.get("units", {})
    for key in u:
        if key not in ("length", "angle"):
            raise unknown_key(path, key, ("length", "angle"), f"units.{key}", expected="length or angle")
    length = u.get("length", model_units.length)
    angle = u.get("angle", model_units.angle)
    if not isinstance(length, str) or length not in LENGTH_UNITS:
        raise InputFileError(path, f"unknown length unit {length!r}; expected one of {', '.join(LENGTH_UNITS)}",
                             key="units.length")
    if not isinstance(angle, str) or angle not in ANGLE_UNITS:
        raise InputFileError(path, f"unknown angle unit {angle!r}; expected one of {', '.join(ANGLE_UNITS)}",
                             key="units.angle")
    to_si = {"length": LENGTH_UNITS[length], "angle": ANGLE_UNITS[angle], "gain": LENGTH_UNITS[length],
             "compliance": LENGTH_UNITS[length], "expansion": 1.0}

    n = len(names)
    sigma, uniform, value, keys = np.zeros(n), np.zeros(n, dtype=bool), np.full(n, np.nan), [None] * n
    defaults = raw.get("defaults", {})
    values = {}
    for key, entry in defaults.items():
        if key not in GROUPS:
            raise unknown_key(path, key, GROUPS, f"defaults.{key}", "group")
        values[key] = _value(path, f"defaults.{key}", entry)
    for k, name in enumerate(names):
        for key in _groups(name):
            if key in values:
                (sigma[k], uniform[k], value[k]), keys[k] = values[key], f"defaults.{key}"
    for key, entry in raw.get("parameters", {}).items():
        hits = [k for k, name in enumerate(names) if fnmatch.fnmatchcase(name, key)]
        if not hits:
            raise InputFileError(path, "no parameter matches; names look like 'world_base.rx', 'base3.z', "
                                       "'leg2.offset', 'platform1.x', 'leg1.nonlinearity.c2'", key=f"parameters.{key}")
        s_, un, v = _value(path, f"parameters.{key}", entry, with_value)
        sigma[hits], uniform[hits], value[hits] = s_, un, v
        for k in hits:
            keys[k] = f"parameters.{key}"
    scale = np.array([to_si[k] for k in kinds])
    return sigma * scale, uniform, value * scale, keys


def read_tolerances(path, spec: ParameterSpec, model_units: Units) -> Tolerances:
    """Read a tolerance file for the parameters of ``spec``; returns SI :class:`Tolerances`."""
    sigma, uniform, _, _ = read_entries(path, spec.names, spec.units, model_units)
    if not np.any(sigma > 0):
        raise InputFileError(Path(path), "every tolerance is zero; set [defaults] or [parameters]")
    return Tolerances(spec, sigma, uniform)
