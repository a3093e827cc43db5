"""Controller and exchange formats of a calibrated model, and the calibration record it carries.

Formats (every writer returns text; the CLI writes it atomically):

* **LinuxCNC genhexkins** (:func:`linuxcnc_hal`, :func:`linuxcnc_ini`). genhexkins computes each
  joint (strut length) as ``|R p_N + t - b_N|`` from base joints ``b_N`` in its world frame and
  platform joints ``p_N`` in its platform frame, for the pose ``x, y, z, a, b, c`` with
  ``R = Rz(c) Ry(b) Rx(a)`` (a, b, c in degrees; scipy ``"xyz"``). It has no pins for hexcal's
  ``T_B^W`` and ``T_D^A``, so they are folded into the joints: machine world = {W} and machine
  platform frame = {D}, i.e. ``base.N = T_B^W b_i`` and ``platform.N = (T_D^A)^-1 a_i`` (i = N + 1).
  Then genhexkins' pose *is* ``T_D^W`` and every strut length is unchanged. A joint position is a
  strut length; the INI settings home each joint at its strut length at the model's home pose, with
  ``[TRAJ]HOME`` that pose (:func:`merge_ini` puts them into the stock sample configuration).
* **LinuxCNC calibrated-kinematics component** (:func:`linuxcnc_component`): a ``halcompile`` source
  whose joints are leg readings, with hexcal's compensated inverse and Newton forward kinematics.
* **JSON** (:func:`json_document`): the full model, its parameter vector and the covariance of the
  identifiable parameters, in SI, with units and conventions spelled out in the document.
* **C header** (:func:`c_header`): the model's data and the reference inverse and forward kinematics
  of :mod:`hexcal.io.c_model`, the same C source the component is built from.

The calibration record and ``result.json``, which the JSON export reads, are in
:mod:`hexcal.io.results`.
"""

from __future__ import annotations

import itertools
import re

import numpy as np

from ..compensation import nominal_from_correction
from ..frames import invert, vector_from_transform
from ..model import Hexapod
from ..terms import TERM_CLASSES, ConditionRanges
from .c_model import c_inputs, c_model_source, condition_checks
from .results import CalibrationRecord, ResultParameters, hexcal_version
from .units import LENGTH_UNITS

__all__ = [
    "folded_joints",
    "frames_folded",
    "linuxcnc_hal",
    "linuxcnc_ini",
    "linuxcnc_component",
    "check_component_name",
    "genhexkins_max_error",
    "merge_ini",
    "c_header",
    "component_input_pins",
    "json_document",
    "GENHEXKINS_CONVENTION",
    "COMPONENT_CONVENTION",
]

GENHEXKINS_CONVENTION = (
    "machine world = {{W}}, machine platform frame = {{D}} (T_B^W and T_D^A folded into the joints): "
    "the genhexkins pose x y z a b c is T_D^W in {unit} and degrees, R = Rz(c)*Ry(b)*Rx(a)"
)
COMPONENT_CONVENTION = (
    "the pose x y z a b c is T_D^W (the tool frame {{D}} in the world {{W}}) in {unit} and degrees, "
    "R = Rz(c)*Ry(b)*Rx(a); joint N is the reading of leg N+1"
)
C_HEADER_CONVENTION = (
    "poses are the tool frame {{D}} in the world {{W}}: hexcal_inverse_kinematics takes T_D^W as a row-major "
    "4x4 matrix in {unit} (T_B^W and T_D^A are in the header)"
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


# -- LinuxCNC -------------------------------------------------------------------------------------
LINUXCNC_SAMPLE = "sim/axis/vismach/hexapod-sim"
LINUXCNC_SAMPLE_DIR = "/usr/share/doc/linuxcnc/examples/sample-configs/" + LINUXCNC_SAMPLE
LINUXCNC_TESTED = (
    f"LinuxCNC 2.9 (Debian's linuxcnc-uspace 2.9.0~pre1), sample configuration {LINUXCNC_SAMPLE} "
    "(hexapod.ini, kinematics.hal)"
)
TOOL_OFFSET_NET = "net tool-offset genhexkins.tool-offset motion.tooloffset.z"
GENHEXKINS_MAX_ERROR_INCH = 500.0  # genhexkins' default max-error, set for the inch sample machine


def genhexkins_max_error(model: Hexapod, unit: str) -> float:
    """genhexkins' ``max-error`` (summed strut error that ends its Newton iteration as divergent), in
    machine ``unit``: twice the summed strokes (from any reachable seed every strut is within its
    stroke of a reachable target), or its inch default converted when the model has no limits."""
    if model.leg_min is None or model.leg_max is None:
        return GENHEXKINS_MAX_ERROR_INCH * 0.0254 / _length_scale(unit)
    return 2.0 * float(np.sum(model.leg_max - model.leg_min)) / _length_scale(unit)


def linuxcnc_hal(model: Hexapod, unit: str = "mm", ini_name: str | None = None) -> str:
    """HAL file of the genhexkins geometry (replaces the sample's ``kinematics.hal``), joints in
    machine length ``unit``."""
    scale = _length_scale(unit)
    base, plat = folded_joints(model)
    lines = [
        f"# genhexkins geometry of the hexapod model {model.name!r}, written by hexcal {hexcal_version()}.",
        f"# Machine units: {unit}. Convention: {GENHEXKINS_CONVENTION.format(unit=unit)}.",
        "# base.N = T_B^W b_(N+1) (base joint in the world {W});",
        "# platform.N = (T_D^A)^-1 a_(N+1) (platform joint in the tool frame {D}).",
        "# Joint N of genhexkins is the joint-to-joint length of leg N+1 (hexcal's legs are numbered 1..6).",
        f"# Tested with {LINUXCNC_TESTED}: this file replaces its kinematics.hal. Do not keep that file's",
        f"# '{TOOL_OFFSET_NET}' line (or any net to genhexkins.tool-offset):",
        "# the calibrated tool frame {D} is in the platform joints, and a tool offset would move it.",
        "# The joints' homing keys and limits, [TRAJ]HOME and the units are in "
        + (f"{ini_name}." if ini_name else "the INI settings."),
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
        "setp genhexkins.tool-offset 0",
        "# Forward kinematics: Newton stops at a largest strut error of 1e-12 m, and gives up (divergence)",
        "# when the summed strut error exceeds twice the summed strokes; genhexkins' defaults (1e-9, 500)",
        "# were set for an inch machine.",
        f"setp genhexkins.convergence-criterion {_num(1e-12 / scale)}",
        f"setp genhexkins.max-error {_num(genhexkins_max_error(model, unit))}",
        "",
    ]
    return "\n".join(lines)


def _check_linuxcnc_unit(unit: str) -> float:
    scale = _length_scale(unit)
    if unit != "mm":
        raise ValueError(f"LinuxCNC's [TRAJ]LINEAR_UNITS has no {unit!r}: export the LinuxCNC settings in mm")
    return scale


def _joint_values(model: Hexapod, kinematics: str, scale: float):
    """Per joint: what a joint position is, home, lower and upper limit (machine units) and a function
    from the reading at the home switch (reading units) to the joint position."""
    if model.leg_min is None or model.leg_max is None:
        raise ValueError("the model has no stroke limits (leg_min, leg_max): LinuxCNC needs the joints' limits")
    reading_scale = scale if model.readings == "length" else 1.0
    if kinematics == "genhexkins":
        if model.terms:
            t = model.terms[0]
            why = ("genhexkins has no inputs for operating conditions" if t.acts_on_tool else
                   "genhexkins' joints are strut lengths linear in the leg readings (INPUT_SCALE, HOME_OFFSET)")
            raise ValueError(f"{why}, which cannot express the model's {t.title} ([terms.{t.name}]): export the "
                             "calibrated kinematics component instead (--format linuxcnc-kins), which carries it")
        lo, hi = model.leg_min / scale, model.leg_max / scale
        return (
            "strut length (joint to joint)",
            model.home_lengths / scale,
            lo,
            hi,
            lambda r: model.actual_lengths(np.asarray(r) * reading_scale) / scale,
        )
    # the readings of the stroke ends and of home, (3, 6), at the terms' reference conditions (thermal
    # growth at T_ref, no extra load) and, for the pose-dependent ones, at the home pose
    lengths = np.stack([model.leg_min, model.leg_max, model.home_lengths])
    q_lo, q_hi, q_home = model.readings_for(lengths, None, np.stack([model.home] * 3)) / reading_scale
    return (
        "leg reading (as in hexcal's measurement and command files)",
        q_home,
        np.minimum(q_lo, q_hi),
        np.maximum(q_lo, q_hi),
        lambda r: np.asarray(r, dtype=float),
    )


def _axis_limits(model: Hexapod, scale: float) -> tuple[np.ndarray, np.ndarray]:
    """A box (machine units) that holds every reachable position of {D} in {W}: with every leg within
    its stroke, ``|t - b_i^W| <= leg_max_i + |p_i^D|`` for each leg i."""
    base, plat = folded_joints(model)
    reach = model.leg_max + np.linalg.norm(plat, axis=1)
    return np.max(base - reach[:, None], axis=0) / scale, np.min(base + reach[:, None], axis=0) / scale


_GENHEXKINS_HAL_NOTE = (
    "# HAL: the sample's kinematics.hal is replaced by hexcal's genhexkins HAL file, which has no",
    f"# '{TOOL_OFFSET_NET}': remove that net (the calibrated tool frame is in the joints).",
    "# (hexcal export --ini-template does both, with a '# hexcal:' comment at each change.)",
)
_COMPONENT_HAL_NOTE = (
    "# HAL: remove the sample's HALFILE = kinematics.hal (genhexkins' pins), its",
    "# HALCMD = net :kinstype-select ... motion.switchkins-type (this kinematics is not switchable), and",
    "# name this component's status pins in its POSTGUI_HALFILE (it shows genhexkins' and kinstype pins).",
    "# (hexcal export --ini-template does all three, with a '# hexcal:' comment at each change.)",
)


def linuxcnc_ini(
    model: Hexapod,
    unit: str = "mm",
    *,
    kinematics: str = "genhexkins",
    home_switch=None,
) -> str:
    """INI settings that make a LinuxCNC 2.9 hexapod configuration home and run with ``model``.

    ``kinematics`` is ``"genhexkins"`` (joints are strut lengths) or the name of the component of
    :func:`linuxcnc_component` (joints are leg readings). Homing: ``HOME = HOME_OFFSET =`` the joint
    at the model's home pose, with ``[TRAJ]HOME`` = the tool pose there; ``home_switch`` (six leg
    readings at the home switch, machine units or encoder units) sets ``HOME_OFFSET`` instead.
    Everything is checked inside the stroke limits first (``ValueError`` naming the joint otherwise).
    """
    scale = _check_linuxcnc_unit(unit)
    what, home, lo, hi, joint_of_reading = _joint_values(model, kinematics, scale)
    offset = home
    if home_switch is not None:
        offset = joint_of_reading(np.asarray(home_switch, dtype=float).reshape(6))
    _check_homes(home, offset, lo, hi, unit)
    lines = [
        *_ini_header(model, unit, kinematics, what, home_switch is not None),
        *_ini_trajectory(model, unit, kinematics, scale),
        *_ini_joints(model, unit, kinematics, scale, home, offset, lo, hi),
        *_ini_axes(model, scale),
    ]
    return "\n".join(lines)


def _check_homes(home, offset, lo, hi, unit: str) -> None:
    """``ValueError`` naming the joint whose ``home`` or ``offset`` (machine units) is outside ``lo, hi``."""
    for n in range(6):
        for name, v in (("HOME (the model's home pose)", home[n]), ("HOME_OFFSET (the home switch)", offset[n])):
            if not (lo[n] <= v <= hi[n]):
                raise ValueError(
                    f"joint {n} (leg {n + 1}): {name} {v:.9g} {unit} is outside the stroke {lo[n]:.9g} to {hi[n]:.9g}"
                )


def _ini_header(model: Hexapod, unit: str, kinematics: str, what: str, switched: bool) -> list[str]:
    """The INI settings' leading comment: who wrote them, what a joint is, homing, and the HAL changes."""
    reading = "reading l" if model.readings == "length" else "reading l (encoder counts)"
    return [
        f"# LinuxCNC settings of the hexapod model {model.name!r}, written by hexcal {hexcal_version()}.",
        f"# Tested with {LINUXCNC_TESTED}:",
        "# merge them into its hexapod.ini (hexcal export --ini-template does it), keeping its other keys.",
        f"# Joint N is leg N+1; a joint position is the {what}, {unit}"
        + ("" if kinematics == "genhexkins" or model.readings == "length" else " or encoder units")
        + ".",
        f"# A leg {reading} gives the strut length L = "
        + ("l + offset." if model.readings == "length" else "gain * l + offset."),
        "# Homing: HOME_OFFSET is the joint position at the home switch, HOME the position the joint then",
        "# moves to (the model's home pose), and [TRAJ]HOME that pose, from which LinuxCNC starts its forward",
        "# kinematics." + ("" if switched else " Without a home-switch reading HOME_OFFSET = HOME."),
        "# The velocity and acceleration limits are the machine's, not the model's: set them in the same units.",
        *(_GENHEXKINS_HAL_NOTE if kinematics == "genhexkins" else _COMPONENT_HAL_NOTE),
        *([] if kinematics == "genhexkins" else _component_inputs_note(model, kinematics, unit)),
        "",
    ]


def _component_inputs_note(model: Hexapod, name: str, unit: str) -> list[str]:
    """The INI header's lines on the component's input pins (the operating conditions its terms read)."""
    rows = _input_pin_summary(model, name, unit)
    if not rows:
        return []
    return ["# Inputs: the model's terms read the operating conditions from the component's input pins, read",
            "# before every kinematics call and starting at the terms' reference conditions; net them to the",
            "# machine's sensors (or set them with halcmd setp):", *(f"#   {pins}" for pins, _ in rows)]


def _ini_trajectory(model: Hexapod, unit: str, kinematics: str, scale: float) -> list[str]:
    """The [KINS], [TRAJ] (units, the tool pose at the model's home pose) and [RS274NGC] sections."""
    home_tool = model.world_base @ model.home @ model.platform_tool
    pose = vector_from_transform(home_tool, "xyz")
    pose[:3] /= scale
    pose[3:] = np.degrees(pose[3:])
    return [
        "[KINS]",
        f"KINEMATICS = {kinematics}",
        "JOINTS = 6",
        "",
        "[TRAJ]",
        "COORDINATES = X Y Z A B C",
        f"LINEAR_UNITS = {unit}",
        "ANGULAR_UNITS = degree",
        "# the tool pose T_D^W at the model's home pose: x y z a b c, R = Rz(c) Ry(b) Rx(a)",
        "HOME = " + " ".join(_num(v) for v in pose),
        "",
        "[RS274NGC]",
        "# G21: programs and MDI in mm (the sample starts in G20, inch)",
        "RS274NGC_STARTUP_CODE = G21 G10 L2 P0 X0 Y0 Z0 A0 B0 C0",
        "",
    ]


def _ini_joints(model: Hexapod, unit: str, kinematics: str, scale: float, home, offset, lo, hi) -> list[str]:
    """The [JOINT_N] sections: homing, stroke limits and, for genhexkins on encoder readings, the scales."""
    lines = []
    for n in range(6):
        lines += [
            f"[JOINT_{n}]",
            "TYPE = LINEAR",
            f"HOME = {_num(home[n])}",
            f"HOME_OFFSET = {_num(offset[n])}",
            f"# leg {n + 1}: stroke limits",
            f"MIN_LIMIT = {_num(lo[n])}",
            f"MAX_LIMIT = {_num(hi[n])}",
        ]
        if model.readings == "encoder" and kinematics == "genhexkins":
            gain = model.leg_gains[n] / scale
            lines.append(f"# leg {n + 1}: gain {gain:.9g} {unit} per count -> counts per {unit} below; your HAL")
            lines.append("# file reads them as [JOINT_N]INPUT_SCALE / OUTPUT_SCALE (rename if it uses SCALE or STEP_SCALE)")
            lines.append(f"INPUT_SCALE = {_num(1.0 / gain)}")
            lines.append(f"OUTPUT_SCALE = {_num(1.0 / gain)}")
        lines.append("")
    return lines


def _ini_axes(model: Hexapod, scale: float) -> list[str]:
    """The [AXIS_X] ... [AXIS_C] sections: the reachable box of :func:`_axis_limits`, and +-360 degrees."""
    amin, amax = _axis_limits(model, scale)
    lines = ["# Cartesian limits: a box that holds every position the strokes allow (it never blocks a reachable pose)"]
    for k, axis in enumerate("XYZABC"):
        low, high = (amin[k], amax[k]) if k < 3 else (-360.0, 360.0)
        lines += [f"[AXIS_{axis}]", f"MIN_LIMIT = {_num(low)}", f"MAX_LIMIT = {_num(high)}", ""]
    return lines


_SECTION = re.compile(r"^\s*\[([^\]]+)\]\s*$")
_KEY = re.compile(r"^\s*([A-Za-z0-9_]+)\s*=")


def _ini_settings(text: str) -> dict[str, dict[str, str]]:
    """Sections -> {key: line} of an INI text (comments dropped)."""
    out: dict[str, dict[str, str]] = {}
    section = None
    for line in text.splitlines():
        if m := _SECTION.match(line):
            section = out.setdefault(m.group(1), {})
        elif (m := _KEY.match(line)) and section is not None:
            section[m.group(1)] = line.strip()
    return out


def merge_ini(template: str, settings: str) -> str:
    """``template`` (an INI file) with the keys of ``settings`` set: each one replaces the key's first
    line in its section (later lines of a key that occurs more than once are dropped), missing keys
    are added at the end of their section and missing sections at the end. Everything else is kept;
    the leading comment lines of ``settings`` (who wrote them, for which model) go on top."""
    todo = _ini_settings(settings)
    out: list[str] = []
    section = None
    done: set[tuple[str, str]] = set()

    def close(name):
        if name in todo:
            missing = [line for key, line in todo[name].items() if (name, key) not in done]
            while out and not out[-1].strip():
                out.pop()
            out.extend(missing + [""])

    for line in template.splitlines():
        if m := _SECTION.match(line):
            close(section)
            section = m.group(1)
            out.append(line)
            continue
        m = _KEY.match(line)
        if m and section in todo and m.group(1) in todo[section]:
            key = (section, m.group(1))
            if key not in done:
                out.append(todo[section][m.group(1)])
                done.add(key)
            continue
        out.append(line)
    close(section)
    seen = set(_ini_settings(template))
    for name, keys in todo.items():
        if name not in seen:
            out += [f"[{name}]", *keys.values(), ""]
    header = list(itertools.takewhile(lambda line: line.startswith("#"), settings.splitlines()))
    return "\n".join(header + [""] * bool(header) + out).rstrip("\n") + "\n"


# -- C header and the LinuxCNC component ----------------------------------------------------------
def c_header(model: Hexapod, unit: str = "mm", ranges: ConditionRanges | None = None) -> str:
    """A self-contained C header of the calibrated model, lengths in machine ``unit``: the data and
    the reference inverse and forward kinematics of :mod:`hexcal.io.c_model` (and, with the
    measured ``ranges`` of the conditions, ``hexcal_conditions_state``)."""
    scale = _length_scale(unit)
    guard = "HEXCAL_" + re.sub(r"[^A-Za-z0-9]", "_", model.name).upper() + "_H"
    reading = _reading_text(model, unit)
    inputs = c_inputs(model, unit)
    parts = [
        f"/* Calibrated hexapod model {model.name!r}, written by hexcal {hexcal_version()}.".replace("*/", "* /"),
        f" * Lengths in {unit}. Convention: {C_HEADER_CONVENTION.format(unit=unit)}.",
        " * Leg i (0-based) joins hexcal_base_joints[i] (in the base {B}) to hexcal_platform_joints[i] (in the",
        " * platform {A}). For T_D^W: T_A^B = (T_B^W)^-1 T_D^W E^-1 (T_D^A)^-1 = [R, t], L_i = |R a_i + t - b_i|",
        f" * (joint-to-joint length) and the leg reading (the command, in {reading}) is",
        " * (L_i - sum of the leg terms' corrections - hexcal_leg_offsets[i]) / hexcal_leg_gains[i] (hexcal_leg_reading);",
        " * E is the tool terms' offset of {D} (hexcal_tool_correction, the identity without one).",
        f" * Terms: {', '.join(t.title for t in model.terms) or 'none'}."
        + (" Their operating conditions are the inputs listed below, which the caller sets before each call,"
           if inputs else ""),
        *([f" * in these units: lengths in {unit}, angles in degrees, temperatures in degC, forces in N, moments in N*{unit}."]
          if inputs else []),
        *([" * hexcal_conditions_state() says where they lie against the ranges the calibration measured them over:",
           " * 0 inside, 1 outside (the terms extrapolated), 2 far outside (a unit or wiring mix-up: do not command)."]
          if ranges is not None and condition_checks(inputs, ranges, scale) else []),
        " * Values are written with 17 significant digits: they read back to the exact doubles of the model.",
        " */",
        f"#ifndef {guard}",
        f"#define {guard}",
        "",
        "#include <math.h>",
        "",
        c_model_source(model, scale, unit, ranges),
        f"#endif /* {guard} */",
        "",
    ]
    return "\n".join(parts)


def check_component_name(name: str) -> str:
    """A LinuxCNC component name: a C identifier (halcompile names the module after its file)."""
    if not re.fullmatch(r"[a-z_][a-z0-9_]*", name):
        raise ValueError(f"component name {name!r}: expected lower-case letters, digits and '_' (a C identifier)")
    return name


#: halcompile source of :func:`linuxcnc_component`, a :meth:`str.format` template (``{name}``, ``{title}``,
#: ``{version}``, ``{reading}``, ``{unit}``, ``{c_source}``, ``{input_doc}`` and the input pins' C;
#: literal braces doubled).
_COMPONENT_TEMPLATE = '''component {name} "{title}, written by hexcal {version}";

description """
Kinematics of a calibrated Gough-Stewart platform, generated by hexcal from its calibrated model.
Joint N is the reading of leg N+1 ({reading}), as in hexcal's measurement and command files:
its inverse kinematics is hexcal's compensated inverse kinematics (leg offsets, gains and the
model's terms applied) and its forward kinematics hexcal's Newton solver, started from the previous pose.
The pose is genhexkins' x y z a b c: the tool frame {{D}} in the world {{W}}, {unit} and degrees,
R = Rz(c) Ry(b) Rx(a). The model is compiled in: there are no geometry pins.
Input pins: the operating conditions the model's terms read, before every kinematics call
(angles in degrees, temperatures in degC, forces in N, moments in N*{unit}):{input_doc}{range_doc}
Build and install with halcompile --install {name}.comp, then [KINS]KINEMATICS = {name}.
""";
pin out bit fwd_kins_fail "1 when the last forward kinematics failed (as genhexkins.fwd-kins-fail)";{range_pins}
option period no;
option singleton yes;
option extra_setup;
license "GPL";
;;

#include "rtapi_math.h"
#include "kinematics.h"

{c_source}
static struct hexcal_haldata {{
    hal_float_t *conv_criterion;
    hal_u32_t *iter_limit;
    hal_float_t *max_error;
    hal_u32_t *last_iter;
    hal_u32_t *max_iter;{input_fields}
}} *hexcal_hal;

/* the leg model's inputs (operating conditions) from their pins, before each kinematics call */
static void hexcal_read_inputs(void)
{{{input_reads}
}}

/* the fwd-kins-fail pin is the component's declared pin; kinematicsForward reaches it here */
#undef fwd_kins_fail
#define HEXCAL_FWD_KINS_FAIL (*__comp_first_inst->fwd_kins_fail)
{range_check}
EXTRA_SETUP() {{
    int res = 0;
    (void)__comp_inst;
    (void)extra_arg;
    hexcal_hal = hal_malloc(sizeof(*hexcal_hal));
    if (!hexcal_hal) return -1;
    res += hal_pin_float_newf(HAL_IN, &hexcal_hal->conv_criterion, comp_id, "%s.convergence-criterion", prefix);
    res += hal_pin_u32_newf(HAL_IN, &hexcal_hal->iter_limit, comp_id, "%s.limit-iterations", prefix);
    res += hal_pin_float_newf(HAL_IN, &hexcal_hal->max_error, comp_id, "%s.max-error", prefix);
    res += hal_pin_u32_newf(HAL_OUT, &hexcal_hal->last_iter, comp_id, "%s.last-iterations", prefix);
    res += hal_pin_u32_newf(HAL_OUT, &hexcal_hal->max_iter, comp_id, "%s.max-iterations", prefix);
{input_pins}    if (res) return -1;
    *hexcal_hal->conv_criterion = HEXCAL_FK_TOL;
    *hexcal_hal->iter_limit = HEXCAL_FK_MAX_ITER;
    *hexcal_hal->max_error = HEXCAL_FK_MAX_ERROR;
    *hexcal_hal->last_iter = 0;
    *hexcal_hal->max_iter = 0;
    return 0;
}}

KINS_NOT_SWITCHABLE
EXPORT_SYMBOL(kinematicsType);
EXPORT_SYMBOL(kinematicsForward);
EXPORT_SYMBOL(kinematicsInverse);

KINEMATICS_TYPE kinematicsType(void)
{{
    return KINEMATICS_BOTH;
}}

static void hexcal_pose_array(const EmcPose *pos, double p[6])
{{
    p[0] = pos->tran.x;
    p[1] = pos->tran.y;
    p[2] = pos->tran.z;
    p[3] = pos->a;
    p[4] = pos->b;
    p[5] = pos->c;
}}

int kinematicsForward(const double *joints, EmcPose *pos, const KINEMATICS_FORWARD_FLAGS *fflags,
                      KINEMATICS_INVERSE_FLAGS *iflags)
{{
    double seed[6], out[6], T0[4][4], T[4][4], residual;
    int iterations;
    (void)fflags;
    (void)iflags;
    hexcal_read_inputs();{range_forward}
    hexcal_pose_array(pos, seed);
    hexcal_matrix_from_xyzabc(seed, T0);
    int code = hexcal_forward_kinematics(joints, T0, T, *hexcal_hal->conv_criterion, (int)*hexcal_hal->iter_limit,
                                         *hexcal_hal->max_error, &iterations, &residual);
    *hexcal_hal->last_iter = iterations;
    if (code != HEXCAL_FK_OK) {{
        HEXCAL_FWD_KINS_FAIL = 1;
        return code;
    }}
    HEXCAL_FWD_KINS_FAIL = 0;
    if ((hal_u32_t)iterations > *hexcal_hal->max_iter)
        *hexcal_hal->max_iter = iterations;
    hexcal_xyzabc_from_matrix(T, seed, out);
    pos->tran.x = out[0];
    pos->tran.y = out[1];
    pos->tran.z = out[2];
    pos->a = out[3];
    pos->b = out[4];
    pos->c = out[5];
    pos->u = pos->v = pos->w = 0.0;
    return 0;
}}

int kinematicsInverse(const EmcPose *pos, double *joints, const KINEMATICS_INVERSE_FLAGS *iflags,
                      KINEMATICS_FORWARD_FLAGS *fflags)
{{
    double p[6], T[4][4];
    (void)iflags;
    (void)fflags;
    hexcal_read_inputs();{range_inverse}
    hexcal_pose_array(pos, p);
    hexcal_matrix_from_xyzabc(p, T);
    hexcal_inverse_kinematics(T, joints);  /* LinuxCNC checks the joint (stroke) limits itself */
    return 0;
}}
'''


_RANGE_CHECK = """
/* the inputs against the calibration's measured ranges (hexcal_conditions_state): the out pins say
 * where they lie; 1 when they lie far outside, where the inverse kinematics refuses */
#undef conditions_outside
#undef conditions_refused
static int hexcal_check_conditions(void)
{
    int state = hexcal_conditions_state();
    *__comp_first_inst->conditions_outside = state > 0;
    *__comp_first_inst->conditions_refused = state == 2;
    return state == 2;
}
"""
_RANGE_PINS = """
pin out bit conditions_outside "1 when an input condition lies outside the range the calibration measured it over (the model's terms are extrapolated)";
pin out bit conditions_refused "1 when an input condition lies far outside that range (a unit or wiring mix-up): the inverse kinematics fails, so LinuxCNC stops";"""


def _range_doc(checks) -> str:
    """The component description's sentence on the measured ranges of :func:`condition_checks`."""
    if not checks:
        return ""
    columns = {column: (u, low, high, far) for _, _, column, u, low, high, far in checks}
    return ("\nThe inputs are checked against the ranges the calibration measured the conditions over (pins "
            "conditions-outside, conditions-refused): " + "; ".join(
                f"{c} {low:.6g}..{high:.6g} {u}, refused beyond {far:.6g} {u} outside"
                for c, (u, low, high, far) in columns.items()) + ".")


def linuxcnc_component(model: Hexapod, unit: str = "mm", name: str = "hexcalkins",
                       ranges: ConditionRanges | None = None) -> str:
    """A LinuxCNC kinematics component (``halcompile`` source, ``NAME.comp``) of the calibrated model.

    Joint N is leg N+1's *reading* (hexcal's compensated inverse kinematics: gains, offsets and the
    model's terms applied), the pose is genhexkins' ``x y z a b c`` of ``T_D^W``, and the forward
    kinematics is hexcal's Newton solver seeded with LinuxCNC's previous pose. Pins, as genhexkins'
    where it has them: ``NAME.convergence-criterion``, ``NAME.limit-iterations``, ``NAME.max-error``
    (in), and ``NAME.last-iterations``, ``NAME.max-iterations``, ``NAME.fwd-kins-fail`` (out). The C
    model's inputs (:func:`hexcal.io.c_model.c_inputs`, the operating conditions its terms read) are
    input pins (:func:`component_input_pins`), read before every kinematics call and starting at
    their defaults: ``NAME.temperature.1`` ... ``.6`` (degC), ``NAME.load.fx`` ... ``.mz`` (N, N*mm),
    ``NAME.leg-force.1`` ... ``.6`` (N) with the bit ``NAME.leg-force.measured``, and
    ``NAME.condition.COLUMN`` (deg, degC) for the pose correction's columns. With the measured
    ``ranges`` of a calibration's conditions, the out pins ``NAME.conditions-outside`` and
    ``NAME.conditions-refused`` say where the inputs lie (``hexcal_conditions_state``), and the
    inverse kinematics fails where they lie far outside, as ``compensate`` refuses such a row.
    """
    scale = _check_linuxcnc_unit(unit)
    check_component_name(name)
    reading = _reading_text(model, unit)
    title = f"calibrated kinematics of the hexapod model {model.name!r}".replace('"', "'").replace("\\", "/")
    inputs = c_inputs(model, unit)
    checks = condition_checks(inputs, ranges, scale) if ranges is not None else []
    return _COMPONENT_TEMPLATE.format(
        range_pins=_RANGE_PINS if checks else "",
        range_check=_RANGE_CHECK if checks else "",
        range_forward="\n    hexcal_check_conditions();" if checks else "",
        range_inverse="\n    if (hexcal_check_conditions()) return -1;" if checks else "",
        range_doc=_range_doc(checks),
        input_fields="".join(_input_field(i) for i in inputs),
        input_reads="".join(_input_read(i) for i in inputs),
        input_pins="".join(_input_pin(i) for i in inputs),
        input_doc="".join(f"\n{pins}: {what}" for pins, what in _input_pin_summary(model, name, unit))
        or "\nnone: the model has no term that reads an operating condition.",
        name=name,
        title=title,
        version=hexcal_version(),
        reading=reading,
        unit=unit,
        c_source=c_model_source(model, scale, unit, ranges),
    )


def component_input_pins(model: Hexapod, name: str, unit: str = "mm") -> list[tuple[str, str, str]]:
    """``(pin, unit, what)`` of every input pin of the component ``name`` of ``model`` (``"bit"`` for a flag)."""
    return [(f"{name}.{i.pin}" + (f".{element}" if element else ""), u or "bit", i.what)
            for i in c_inputs(model, unit) for element, u in zip(i.elements or ("",), i.units)]


def _input_pin_summary(model: Hexapod, name: str, unit: str = "mm") -> list[tuple[str, str]]:
    """Per input of the component ``name``: ``("NAME.PIN.1 ... .6 (units)", what it is)``."""
    return [(f"{name}.{i.pin}" + (f".{i.elements[0]} ... .{i.elements[-1]}" if i.elements else "")
             + f" ({', '.join(dict.fromkeys(i.units)) or 'bit'})", i.what) for i in c_inputs(model, unit)]


def _field(i) -> str:
    return re.sub(r"[.-]", "_", i.pin)


def _input_field(i) -> str:
    """The component's pin pointer(s) of a :class:`~hexcal.io.c_model.CInput`."""
    return f"\n    hal_{'bit' if i.bit else 'float'}_t *{_field(i)}" + (f"[{len(i.elements)}];" if i.elements else ";")


def _input_read(i) -> str:
    """The C statement that sets an input from its pin(s)."""
    if i.elements:
        return f"\n    for (int i = 0; i < {len(i.elements)}; i++) {i.variable}[i] = *hexcal_hal->{_field(i)}[i];"
    return f"\n    {i.variable} = *hexcal_hal->{_field(i)};"


def _input_pin(i) -> str:
    """The C statements that make an input's pin(s), each starting at the input's default."""
    new = f"hal_pin_{'bit' if i.bit else 'float'}_newf"
    if not i.elements:
        return (f"    res += {new}(HAL_IN, &hexcal_hal->{_field(i)}, comp_id, \"%s.{i.pin}\", prefix);\n"
                f"    if (!res) *hexcal_hal->{_field(i)} = {i.variable};\n")
    numbered = tuple(i.elements) == tuple(str(k) for k in range(1, len(i.elements) + 1))
    names = "" if numbered else ("        static const char *const pins[] = {"
                                 + ", ".join(f'"{e}"' for e in i.elements) + "};\n")
    pin = f'"%s.{i.pin}.%d", prefix, i + 1' if numbered else f'"%s.{i.pin}.%s", prefix, pins[i]'
    return (f"    for (int i = 0; i < {len(i.elements)}; i++) {{\n{names}"
            f"        res += {new}(HAL_IN, &hexcal_hal->{_field(i)}[i], comp_id, {pin});\n"
            f"        if (!res) *hexcal_hal->{_field(i)}[i] = {i.variable}[i];\n    }}\n")


# -- JSON -----------------------------------------------------------------------------------------
JSON_CONVENTIONS = {
    "transforms": "4x4 homogeneous matrices as nested row lists; T_a_b maps coordinates in {b} to {a}: p_a = T_a_b p_b",
    "chain": "T_D^W = T_B^W . T_A^B . T_D^A with {W} the world (measuring instrument), {B} the base, {A} the "
    "moving platform and {D} the tool (docking) frame; world_base = T_B^W, platform_tool = T_D^A, home = T_A^B",
    "measured_conditions": "calibration.measured_conditions: {column: [low, high]} in SI (rad, N, N m; degC), the "
    "range of each operating condition the model's terms read over the calibration's poses; outside it the terms are "
    "extrapolated, and hexcal compensate refuses a value more than ten widths of its range outside it, that "
    "distance taken within 10..30 degC, 10..45 deg, 10..100 kN or 10..100 kN m",
    "joints": "base_joints[i] = b_i in {B}, platform_joints[i] = a_i in {A}; leg i+1 joins b_i to a_i",
    "legs": "joint-to-joint length L_i = leg_gains[i] * reading_i + leg_offsets[i] (+ the corrections of the "
    "model terms below that are not null); leg_min <= L_i <= leg_max",
    **{name: cls.json_convention for name, cls in TERM_CLASSES.items()},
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
    ``calibration.measured_conditions`` gives the range ``[low, high]`` (SI; degC) of each operating
    condition the terms read over the measured poses, where a controller should check its inputs
    as ``compensate`` does (:class:`hexcal.terms.ConditionRanges`).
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
        "model": _json_model(model),
        "parameters": None,
        "covariance": None,
        "calibration": None if record is None else {
            **_plain(record.info),
            "measured_conditions": None if record.measured_conditions is None else {
                c: list(r) for c, r in record.measured_conditions.ranges.items()},
        },
    }
    if result is not None:
        doc["parameters"], doc["covariance"] = _json_result_parameters(result)
    elif record is not None:
        doc["parameters"] = _json_record_parameters(model, record)
    return doc


def _json_model(model: Hexapod) -> dict:
    """The model's geometry, leg model, frames and terms (SI; transforms as nested row lists)."""
    return {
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
        **{name: None if model.term(name) is None else model.term(name).to_json() for name in TERM_CLASSES},
    }


def _json_result_parameters(result: ResultParameters) -> tuple[list, dict]:
    """The parameter entries of ``result.json`` (values, standard deviations, flags) and the
    covariance of the identifiable ones."""
    parameters = [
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
    covariance = {
        "names": [result.names[k] for k in keep],
        "matrix": _matrix(result.covariance[np.ix_(keep, keep)]),
    }
    return parameters, covariance


def _json_record_parameters(model: Hexapod, record: CalibrationRecord) -> list:
    """The parameter entries of a calibration record: values only (its correction, with the
    nominal recovered from the calibrated ``model``)."""
    nominal = record.spec.reference_values(nominal_from_correction(model, record.spec, record.correction))
    return [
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
