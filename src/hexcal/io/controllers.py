"""Controller and exchange formats of a calibrated model, and the calibration record it carries.

Formats (every writer returns text; the CLI writes it atomically):

* **LinuxCNC genhexkins** (:func:`linuxcnc_hal`, :func:`linuxcnc_ini`). genhexkins computes each
  joint (strut length) as ``|R p_N + t - b_N|`` from base joints ``b_N`` in its world frame and
  platform joints ``p_N`` in its platform frame, for the pose ``x, y, z, a, b, c`` with
  ``R = Rz(c) Ry(b) Rx(a)`` (a, b, c in degrees; scipy ``"xyz"``). It has no pins for hexcal's
  ``T_B^W`` and ``T_D^A``, so they are folded into the joints: machine world = {W} and machine
  platform frame = {D}, i.e. ``base.N = T_B^W b_i`` and ``platform.N = (T_D^A)^-1 a_i`` (i = N + 1).
  Then genhexkins' pose *is* ``T_D^W`` and every strut length is unchanged. Leg offsets have no pin
  either: they become each joint's ``HOME_OFFSET`` in an INI snippet.
* **JSON** (:func:`json_document`): the full model, its parameter vector and the covariance of the
  identifiable parameters, in SI, with units and conventions spelled out in the document.
* **C header** (:func:`c_header`): ``static const double`` arrays of the folded joints, leg offsets,
  gains and stroke limits, and a reference inverse-kinematics function of ``T_D^W``.

The calibration record and ``result.json``, which the JSON export reads, are in
:mod:`hexcal.io.results`.
"""

from __future__ import annotations

import math
import re

import numpy as np

from ..compensation import nominal_from_correction
from ..frames import invert
from ..model import Hexapod
from .results import CalibrationRecord, ResultParameters, hexcal_version
from .units import LENGTH_UNITS

__all__ = [
    "folded_joints",
    "frames_folded",
    "linuxcnc_hal",
    "linuxcnc_ini",
    "c_header",
    "json_document",
    "GENHEXKINS_CONVENTION",
]

GENHEXKINS_CONVENTION = (
    "machine world = {{W}}, machine platform frame = {{D}} (T_B^W and T_D^A folded into the joints): "
    "the genhexkins pose x y z a b c is T_D^W in {unit} and degrees, R = Rz(c)*Ry(b)*Rx(a)"
)
C_HEADER_CONVENTION = (
    "machine world = {{W}}, machine platform frame = {{D}} (T_B^W and T_D^A folded into the joints): "
    "hexcal_inverse_kinematics takes T_D^W as a row-major 4x4 matrix in {unit}"
)


def _num(x: float) -> str:
    """A float as text that reads back to the same double (shortest repr)."""
    return repr(float(x))


def _length_scale(unit: str) -> float:
    if unit not in LENGTH_UNITS:
        raise ValueError(f"unknown length unit {unit!r}: expected one of {', '.join(LENGTH_UNITS)}")
    return LENGTH_UNITS[unit]


# -- folding the frames ---------------------------------------------------------------------------
def folded_joints(model: Hexapod) -> tuple[np.ndarray, np.ndarray]:
    """Base joints in {W} and platform joints in {D}, ``(6, 3)`` each, metres.

    ``b_i^W = T_B^W b_i`` and ``a_i^D = (T_D^A)^-1 a_i``; for a tool pose ``T_D^W = [R, t]`` the leg
    vectors ``R a_i^D + t - b_i^W = T_B^W (T_A^B a_i - b_i)`` have the model's lengths.
    """
    W, Vi = model.world_base, invert(model.platform_tool)
    return model.base_joints @ W[:3, :3].T + W[:3, 3], model.platform_joints @ Vi[:3, :3].T + Vi[:3, 3]


def frames_folded(model: Hexapod) -> bool:
    """Whether the exported joint coordinates differ from the model's own (a frame is not identity)."""
    return not (np.array_equal(model.world_base, np.eye(4)) and np.array_equal(model.platform_tool, np.eye(4)))


def _reading_text(model: Hexapod, unit: str) -> str:
    return unit if model.readings == "length" else "encoder units"


def _gains(model: Hexapod, scale: float) -> np.ndarray:
    """Machine length units per reading unit (1 for length readings)."""
    return np.ones(6) if model.readings == "length" else model.leg_gains / scale


# -- LinuxCNC -------------------------------------------------------------------------------------
def linuxcnc_hal(model: Hexapod, unit: str = "mm", ini_name: str | None = None) -> str:
    """HAL ``setp`` lines of the genhexkins geometry, joints in machine length ``unit``."""
    scale = _length_scale(unit)
    base, plat = folded_joints(model)
    lines = [
        f"# genhexkins geometry of the hexapod model {model.name!r}, written by hexcal {hexcal_version()}.",
        f"# Machine units: {unit}. Convention: {GENHEXKINS_CONVENTION.format(unit=unit)}.",
        "# base.N = T_B^W b_(N+1) (base joint in the world {W});",
        "# platform.N = (T_D^A)^-1 a_(N+1) (platform joint in the tool frame {D}).",
        "# Joint N of genhexkins is the joint-to-joint length of leg N+1 (hexcal's legs are numbered 1..6).",
        "# Leg offsets have no genhexkins pin: they are the joints' HOME_OFFSET"
        + (f", see {ini_name}." if ini_name else " (INI snippet)."),
        "",
    ]
    for kind, joints in (("base", base), ("platform", plat)):
        for n in range(6):
            for k, axis in enumerate("xyz"):
                lines.append(f"setp genhexkins.{kind}.{n}.{axis} {_num(joints[n, k] / scale)}")
        lines.append("")
    lines += [
        "# hexcal's model has spherical joints and no screw-lead term: switch genhexkins' strut-length",
        "# correction off (the base-n/platform-n joint axes are then unused).",
        "setp genhexkins.screw-lead 0",
        "# genhexkins adds spindle-offset + tool-offset to the z of every base and platform joint, which moves",
        "# {W} and {D}: keep both at 0 with this geometry (the tool frame {D} is already in the platform joints).",
        "setp genhexkins.spindle-offset 0",
        "",
    ]
    return "\n".join(lines)


def linuxcnc_ini(model: Hexapod, unit: str = "mm") -> str:
    """INI snippet with each joint's ``HOME_OFFSET`` (the leg offset) in machine length ``unit``."""
    scale = _length_scale(unit)
    gains = _gains(model, scale)
    lines = [
        f"# LinuxCNC joint settings of the hexapod model {model.name!r}, written by hexcal {hexcal_version()}.",
        f"# Machine units: {unit}. Merge each value into the existing [JOINT_N] section of your machine's INI",
        "# file (keep its other keys); joint N is leg N+1.",
        "# A leg reading l (as in hexcal's measurement files) gives the strut length L = "
        + ("l + offset." if model.readings == "length" else "gain * l + offset."),
        "# HOME_OFFSET is the joint position (strut length) LinuxCNC assigns at the home switch or index pulse:",
        "# with readings counted from the home switch (reading 0 there) it is the leg offset, as written below;",
        "# if the switch sits at reading l_s, use "
        + ("l_s + offset." if model.readings == "length" else "gain * l_s + offset."),
        "",
    ]
    for n in range(6):
        lines.append(f"[JOINT_{n}]")
        lines.append(f"# leg {n + 1}: offset {model.leg_offsets[n] / scale:.9g} {unit}")
        lines.append(f"HOME_OFFSET = {_num(model.leg_offsets[n] / scale)}")
        if model.readings == "encoder":
            lines.append(f"# leg {n + 1}: gain {gains[n]:.9g} {unit} per count -> counts per {unit} below; your HAL")
            lines.append(
                "# file reads them as [JOINT_N]INPUT_SCALE / OUTPUT_SCALE (rename if it uses SCALE or STEP_SCALE)"
            )
            lines.append(f"INPUT_SCALE = {_num(1.0 / gains[n])}")
            lines.append(f"OUTPUT_SCALE = {_num(1.0 / gains[n])}")
        if model.leg_min is not None and model.leg_max is not None:
            lines.append(f"# leg {n + 1}: stroke limits on the strut length")
            lines.append(f"MIN_LIMIT = {_num(model.leg_min[n] / scale)}")
            lines.append(f"MAX_LIMIT = {_num(model.leg_max[n] / scale)}")
        lines.append("")
    return "\n".join(lines)


# -- C header -------------------------------------------------------------------------------------
def _c_array(name: str, values: np.ndarray, comment: str) -> str:
    if values.ndim == 2:
        rows = ",\n".join("    {" + ", ".join(_c_double(v) for v in row) + "}" for row in values)
        return f"/* {comment} */\nstatic const double {name}[{values.shape[0]}][{values.shape[1]}] = {{\n{rows}\n}};\n"
    items = ", ".join(_c_double(v) for v in values)
    return f"/* {comment} */\nstatic const double {name}[{values.shape[0]}] = {{{items}}};\n"


def _c_double(v: float) -> str:
    if math.isinf(v):
        return "HUGE_VAL" if v > 0 else "-HUGE_VAL"
    text = _num(v)
    return text if any(c in text for c in ".e") else text + ".0"


def c_header(model: Hexapod, unit: str = "mm") -> str:
    """A self-contained C header: folded joints, offsets, gains, limits and a reference inverse
    kinematics, lengths in machine ``unit``."""
    scale = _length_scale(unit)
    base, plat = folded_joints(model)
    gains = _gains(model, scale)
    lmin = np.full(6, -np.inf) if model.leg_min is None else model.leg_min / scale
    lmax = np.full(6, np.inf) if model.leg_max is None else model.leg_max / scale
    guard = "HEXCAL_" + re.sub(r"[^A-Za-z0-9]", "_", model.name).upper() + "_H"
    reading = _reading_text(model, unit)
    parts = [
        f"/* Calibrated hexapod model {model.name!r}, written by hexcal {hexcal_version()}.".replace("*/", "* /"),
        f" * Lengths in {unit}. Convention: {C_HEADER_CONVENTION.format(unit=unit)}.",
        " * Leg i (0-based) joins hexcal_base_joints[i] (in the world {W}) to hexcal_platform_joints[i] (in the",
        " * tool frame {D}). For T_D^W = [R, t]: L_i = |R p_i + t - b_i| (joint-to-joint length) and the leg",
        f" * reading (the command, in {reading}) is (L_i - hexcal_leg_offsets[i]) / hexcal_leg_gains[i].",
        " * Values are written with 17 significant digits: they read back to the exact doubles of the model.",
        " */",
        f"#ifndef {guard}",
        f"#define {guard}",
        "",
        "#include <math.h>",
        "",
        f'#define HEXCAL_LENGTH_UNIT "{unit}"',
        "",
        _c_array("hexcal_base_joints", base / scale, f"b_i in {{W}} = T_B^W b_i, {unit}"),
        _c_array("hexcal_platform_joints", plat / scale, f"a_i in {{D}} = (T_D^A)^-1 a_i, {unit}"),
        _c_array("hexcal_leg_offsets", model.leg_offsets / scale, f"leg offsets: L = gain * reading + offset, {unit}"),
        _c_array("hexcal_leg_gains", gains, f"{unit} per reading unit (1 for length readings)"),
        _c_array("hexcal_leg_min", lmin, f"stroke limits on L, {unit} (HUGE_VAL: none)"),
        _c_array("hexcal_leg_max", lmax, ""),
        "/* Leg readings (commands) that put the tool frame {D} at T_world_tool = T_D^W (row-major 4x4, lengths",
        " * in HEXCAL_LENGTH_UNIT). All six readings are always computed, never clipped; the return value is the",
        " * number of legs outside their stroke limits (0: the pose is reachable). */",
        "static inline int hexcal_inverse_kinematics(const double T_world_tool[4][4], double readings[6])",
        "{",
        "    int outside = 0;",
        "    for (int i = 0; i < 6; i++) {",
        "        const double *p = hexcal_platform_joints[i], *b = hexcal_base_joints[i];",
        "        double l[3];",
        "        for (int r = 0; r < 3; r++)",
        "            l[r] = T_world_tool[r][0] * p[0] + T_world_tool[r][1] * p[1] + T_world_tool[r][2] * p[2]",
        "                   + T_world_tool[r][3] - b[r];",
        "        double L = sqrt(l[0] * l[0] + l[1] * l[1] + l[2] * l[2]);",
        "        readings[i] = (L - hexcal_leg_offsets[i]) / hexcal_leg_gains[i];",
        "        if (!(L >= hexcal_leg_min[i] && L <= hexcal_leg_max[i]))",
        "            outside++;",
        "    }",
        "    return outside;",
        "}",
        "",
        f"#endif /* {guard} */",
        "",
    ]
    return "\n".join(parts)


# -- JSON -----------------------------------------------------------------------------------------
JSON_CONVENTIONS = {
    "transforms": "4x4 homogeneous matrices as nested row lists; T_a_b maps coordinates in {b} to {a}: p_a = T_a_b p_b",
    "chain": "T_D^W = T_B^W . T_A^B . T_D^A with {W} the world (measuring instrument), {B} the base, {A} the "
    "moving platform and {D} the tool (docking) frame; world_base = T_B^W, platform_tool = T_D^A, home = T_A^B",
    "joints": "base_joints[i] = b_i in {B}, platform_joints[i] = a_i in {A}; leg i+1 joins b_i to a_i",
    "legs": "joint-to-joint length L_i = leg_gains[i] * reading_i + leg_offsets[i]; leg_min <= L_i <= leg_max",
    "inverse_kinematics": "[R, t] = T_A^B = (T_B^W)^-1 T_D^W (T_D^A)^-1; L_i = |R a_i + t - b_i|; "
    "reading_i = (L_i - leg_offsets[i]) / leg_gains[i]",
    "parameters": "the seed paper's error vector y in its order (world_base, per leg offset/platform/base, "
    "platform_tool, optional gains). Frame entries are twists [x, y, z, rx, ry, rz] (rx, ry, rz a "
    "rotation vector) in the frame's own axes, relative to the nominal frame: "
    "T = T_nominal . [Rot(rx, ry, rz), (x, y, z)], so their nominal value is 0. Other entries are "
    "absolute values. correction = estimate - nominal",
    "covariance": "covariance of the corrections of the identifiable parameters, rows and columns in the order "
    "of 'names', SI units, in the gauge of the calibrated model; unidentifiable parameters are left out",
}


def _matrix(T) -> list:
    return [[float(v) for v in row] for row in np.asarray(T)]


def _finite_or_none(x) -> float | None:
    return float(x) if np.isfinite(x) else None


def _plain(value):
    """A TOML value as JSON: dates and times as ISO 8601 strings, non-finite numbers as null."""
    if isinstance(value, dict):
        return {k: _plain(v) for k, v in value.items()}
    if isinstance(value, list):
        return [_plain(v) for v in value]
    if isinstance(value, float):
        return _finite_or_none(value)
    if hasattr(value, "isoformat"):
        return value.isoformat()
    return value


def json_document(
    model: Hexapod, result: ResultParameters | None = None, record: CalibrationRecord | None = None
) -> dict:
    """The generic JSON export: model, parameter vector and covariance, SI units.

    The parameter vector comes from ``result`` (with standard deviations and covariance), else from
    the calibration ``record`` (values only); without either, ``parameters`` and ``covariance`` are null.
    """
    doc = {
        "format": "hexcal-calibrated-model",
        "format_version": 1,
        "written_by": f"hexcal {hexcal_version()}",
        "name": model.name,
        "units": {
            "length": "m",
            "angle": "rad",
            "gain": "m per reading unit",
            "readings": "m (commanded length)" if model.readings == "length" else "encoder units",
        },
        "conventions": JSON_CONVENTIONS,
        "model": {
            "readings": model.readings,
            "base_joints": _matrix(model.base_joints),
            "platform_joints": _matrix(model.platform_joints),
            "leg_offsets": [float(v) for v in model.leg_offsets],
            "leg_gains": [float(v) for v in model.leg_gains],
            "leg_min": None if model.leg_min is None else [float(v) for v in model.leg_min],
            "leg_max": None if model.leg_max is None else [float(v) for v in model.leg_max],
            "world_base": _matrix(model.world_base),
            "platform_tool": _matrix(model.platform_tool),
            "home": _matrix(model.home),
        },
        "parameters": None,
        "covariance": None,
        "calibration": None if record is None else _plain(record.info),
    }
    if result is not None:
        doc["parameters"] = [
            {
                "name": n,
                "kind": k,
                "nominal": float(nv),
                "estimate": float(ev),
                "correction": float(ev - nv),
                "std": _finite_or_none(sd),
                "identifiable": bool(ok),
                "fixed": bool(fx),
            }
            for n, k, nv, ev, sd, ok, fx in zip(
                result.names,
                result.kinds,
                result.nominal,
                result.estimate,
                result.std,
                result.identifiable,
                result.fixed,
            )
        ]
        keep = np.flatnonzero(result.identifiable)
        doc["covariance"] = {
            "names": [result.names[k] for k in keep],
            "matrix": _matrix(result.covariance[np.ix_(keep, keep)]),
        }
    elif record is not None:
        nominal = record.spec.reference_values(nominal_from_correction(model, record.spec, record.correction))
        doc["parameters"] = [
            {
                "name": n,
                "kind": k,
                "nominal": float(nv),
                "estimate": float(nv + y),
                "correction": float(y),
                "std": None,
                "identifiable": None,
                "fixed": None,
            }
            for n, k, nv, y in zip(record.names, record.spec.units, nominal, record.correction)
        ]
    return doc
