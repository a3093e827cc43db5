"""The model file (TOML): a contract shared with other tools.

Schema (every length in ``[units].length``, every angle in ``[units].angle``, every pose as
``[x, y, z, a1, a2, a3]`` in the ``[units].euler`` sequence)::

    name = "docking-simulator"
    [units]     length = "m" | "mm", angle = "rad" | "deg", euler = "xyz" (scipy sequence)
    [frames]    world_base = pose (T_B^W), platform_tool = pose (T_D^A); missing = identity
    [joints]    base = 6 x [x, y, z] (b_i in {B}), platform = 6 x [x, y, z] (a_i in {A})
    [legs]      offset = 6 numbers (default 0), min / max = 6 numbers (optional stroke limits),
                readings = "length" | "encoder", gain = 6 numbers (length per reading unit; default 1)
    [home]      pose = pose (T_A^B at home)
    [terms.NAME] optional model terms (hexcal.terms), each table read and written by its term:
    [terms.nonlinearity]  reading nonlinearity: order = K (>= 2),
                coefficients = 6 x (K - 1) lengths (c_i2 ... c_iK; default 0), centre = 6 lengths
                (default: the home lengths), scale = a length (default: half the stroke)
    [targets]   name = [x, y, z] per point target (positions in {D}; optional): the start of a
                point-target fit, and the positions ``validate`` scores point data with

Optional tables that other modules read: ``[units].quaternion`` and ``[sessions].per_session``
(measurement files), ``[limits]`` (planning), ``[targets]`` (point targets), ``[calibration]`` (the
record of ``hexcal calibrate``). Every other table or key is an error naming the closest known
name: a misspelt ``[unit]`` must not silently read a mm/deg model as m/rad.

The whole TOML table is kept in :attr:`ModelFile.raw`, so modules that define further keys read them there.
"""

from __future__ import annotations

import difflib
import math
import re
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import tomli_w

from ..errors import InputFileError
from ..model import Hexapod
from ..terms import TERM_CLASSES, TERM_NAMES
from .atomic import write_text
from .units import CONDITION_UNITS, Units

__all__ = ["ModelFile", "read_model", "read_toml", "read_targets", "write_model", "model_to_toml", "unknown_key", "MODEL_KEYS"]

# the known tables and keys of a model file (None: any key, e.g. target names)
MODEL_KEYS = {
    "name": (),
    "units": ("length", "angle", "euler", "quaternion"),
    "frames": ("world_base", "platform_tool"),
    "joints": ("base", "platform"),
    "legs": ("offset", "min", "max", "readings", "gain"),
    "home": ("pose",),
    "sessions": ("per_session",),
    "limits": None,  # hexcal.io.workspace_file's keys
    "targets": None,  # target names
    "terms": TERM_NAMES,  # model terms, hexcal.terms (each term checks its own table's keys)
    "calibration": None,  # checked by hexcal.io.results
}


@dataclass(frozen=True)
class ModelFile:
    """A model read from a file: the SI model, the file's units and the raw TOML table."""

    model: Hexapod
    units: Units
    raw: dict = field(default_factory=dict)


def _numbers(path, key, value, shape):
    """Validate a nested list of finite numbers of the given shape; return it as an array."""
    try:
        arr = np.array(value, dtype=object)
    except Exception:  # ragged lists
        arr = None
    if arr is None or arr.shape != shape:
        got = f"{len(value)} entries" if isinstance(value, list) else type(value).__name__
        if len(shape) == 2 and isinstance(value, list) and len(value) == shape[0]:
            row = next((i for i, r in enumerate(value) if not isinstance(r, list) or len(r) != shape[1]), None)
            if row is not None:
                r = value[row]
                got = f"row {row + 1} has {len(r)} entries" if isinstance(r, list) else f"row {row + 1} is {r!r}"
        what = f"{shape[0]} rows of {shape[1]} numbers" if len(shape) == 2 else f"{shape[0]} numbers"
        raise InputFileError(path, f"expected {what}, got {got}", key=key)
    flat = arr.ravel()
    for i, v in enumerate(flat):
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            raise InputFileError(path, f"entry {i + 1} is {v!r}, not a number", key=key)
        if not math.isfinite(v):
            raise InputFileError(path, f"entry {i + 1} is {v!r}, not a finite number", key=key)
    return arr.astype(float)


def read_toml(path) -> dict:
    """The TOML table of a file (read-only), with one-line errors for a missing or invalid file."""
    try:
        with open(path, "rb") as f:
            return tomllib.loads(f.read().decode("utf-8-sig"))  # a byte-order mark is not a TOML error
    except FileNotFoundError:
        raise InputFileError(path, "no such file") from None
    except IsADirectoryError:
        raise InputFileError(path, "is a directory, not a file") from None
    except tomllib.TOMLDecodeError as exc:
        raise InputFileError(path, f"not valid TOML: {exc}") from None
    except UnicodeDecodeError:
        raise InputFileError(path, "not a UTF-8 text file") from None


def unknown_key(path, name: str, known, where: str, kind: str = "key", expected: str | None = None) -> InputFileError:
    """The error for an unknown ``name`` (a key, table or group) at ``where`` (e.g. ``"[legs].minimum"``):
    the closest of the ``known`` names, when one is close, and the list of expected ones."""
    close = difflib.get_close_matches(name.strip("[]"), [k.strip("[]") for k in known], n=1, cutoff=0.6)
    hint = ""
    if close:
        match = next(k for k in known if k.strip("[]") == close[0])
        hint = f" (did you mean {match}?)"
    return InputFileError(path, f"unknown {kind}{hint}; expected {expected or 'one of ' + ', '.join(known)}", key=where)


def _check_keys(path, raw: dict) -> None:
    """Every table and key of a model file known (see :data:`MODEL_KEYS`)."""
    top = [k if v == () else f"[{k}]" for k, v in MODEL_KEYS.items()]
    for key, value in raw.items():
        if key not in MODEL_KEYS:
            label = f"[{key}]" if isinstance(value, dict) else key
            raise unknown_key(path, label, top, label, "table" if isinstance(value, dict) else "key")
        known = MODEL_KEYS[key]
        if isinstance(value, dict) and known:
            for k in value:
                if k not in known:
                    raise unknown_key(path, k, known, f"[{key}].{k}")
    limits = raw.get("limits")
    if isinstance(limits, dict):  # every command, not only plan, refuses a misspelt limit
        from .workspace_file import LIMIT_KEYS, TRACKER_KEYS

        tracker = limits.get("tracker")
        for table, keys, name in ((limits, LIMIT_KEYS, "limits"), (tracker, TRACKER_KEYS, "limits.tracker")):
            for k in table if isinstance(table, dict) else ():
                if k not in keys:
                    raise unknown_key(path, k, keys, f"[{name}].{k}")


def read_model(path) -> ModelFile:
    """Read and validate a model file; every problem names the file and the key."""
    path = Path(path)
    raw = read_toml(path)
    _check_keys(path, raw)

    def table(name):
        value = raw.get(name, {})
        if not isinstance(value, dict):
            raise InputFileError(path, "expected a table", key=f"[{name}]")
        return value

    u = table("units")
    try:
        units = Units(str(u.get("length", "m")), str(u.get("angle", "rad")), str(u.get("euler", "xyz")))
    except ValueError as exc:
        raise InputFileError(path, str(exc), key="[units]") from None
    ls, frames, joints, legs, home = units.length_scale, table("frames"), table("joints"), table("legs"), table("home")

    def pose(tbl, section, key, required=False):
        if key not in tbl:
            if required:
                raise InputFileError(path, "missing", key=f"[{section}].{key}")
            return np.eye(4)
        return units.pose_to_si(_numbers(path, f"[{section}].{key}", tbl[key], (6,)))

    for section, keys in (("joints", ("base", "platform")),):
        for k in keys:
            if k not in joints:
                raise InputFileError(path, "missing", key=f"[{section}].{k}")
    readings = str(legs.get("readings", "length"))
    if readings not in ("length", "encoder"):
        raise InputFileError(path, f"expected 'length' or 'encoder', got {readings!r}", key="[legs].readings")
    vec = lambda k: _numbers(path, f"[legs].{k}", legs[k], (6,)) if k in legs else None  # noqa: E731
    offset, lmin, lmax, gain = vec("offset"), vec("min"), vec("max"), vec("gain")
    if readings == "length" and gain is not None and not np.allclose(gain, 1.0):
        raise InputFileError(path, "gains other than 1 need readings = \"encoder\"", key="[legs].gain")
    name = raw.get("name", path.stem)
    if not isinstance(name, str):
        raise InputFileError(path, f"expected a string, got {name!r}", key="name")
    try:
        model = Hexapod(
            base_joints=_numbers(path, "[joints].base", joints["base"], (6, 3)) * ls,
            platform_joints=_numbers(path, "[joints].platform", joints["platform"], (6, 3)) * ls,
            leg_offsets=None if offset is None else offset * ls,
            world_base=pose(frames, "frames", "world_base"),
            platform_tool=pose(frames, "frames", "platform_tool"),
            home=pose(home, "home", "pose", required=True),
            leg_min=None if lmin is None else lmin * ls,
            leg_max=None if lmax is None else lmax * ls,
            # gains are length per reading unit: metres per reading unit inside
            leg_gains=None if gain is None else gain * ls,
            readings=readings,
            name=name,
        )
        terms = table("terms")
        reader = TableReader(path, ls, units.angle_scale, units.angle)
        model = model.replace(terms=[TERM_CLASSES[name].from_table(model, terms[name], reader)
                                     for name in TERM_NAMES if name in terms])
    except InputFileError:
        raise
    except ValueError as exc:
        raise InputFileError(path, str(exc)) from None
    return ModelFile(model, units, raw)


@dataclass(frozen=True)
class TableReader:
    """What a term's :meth:`~hexcal.terms.Term.from_table` reads its ``[terms.NAME]`` table with:
    the file's length unit and the model file's one-line errors naming the key."""

    path: object
    length_scale: float
    angle_scale: float = 1.0
    angle_unit: str = "rad"

    def numbers(self, key: str, value, shape) -> np.ndarray:
        """Finite numbers of ``shape`` (file units), or the error naming ``key``."""
        return _numbers(self.path, key, value, shape)

    def keys(self, key: str, table, known, expected: str) -> None:
        """``table`` is a table whose keys are all ``known``; ``expected`` says what it holds."""
        if not isinstance(table, dict):
            raise InputFileError(self.path, f"expected {expected}", key=key)
        for k in table:
            if k not in known:
                raise unknown_key(self.path, k, known, f"{key}.{k}")

    def error(self, key: str, message: str):
        raise InputFileError(self.path, message, key=key)

    def default_condition_unit(self, kind: str) -> str:
        """The unit of an operating condition of ``kind`` in a table that names none: the file's
        angle unit for angles, else the kind's first unit (:data:`hexcal.io.units.CONDITION_UNITS`)."""
        return self.angle_unit if kind == "angle" else next(iter(CONDITION_UNITS[kind]))

    def condition_scale(self, key: str, column: str, kind: str, unit) -> float:
        """SI per ``unit`` of the condition ``column`` of ``kind``, or the error naming ``key``."""
        known = CONDITION_UNITS[kind]
        if unit not in known:
            self.error(key, f"unknown {kind} unit {unit!r} for {column} (expected one of {', '.join(known)})")
        return known[unit]


def read_targets(mf: ModelFile, path) -> dict | None:
    """The ``[targets]`` table of a model file, ``{name: (3,) position in {D}, m}``, or None when
    the file has none; every entry must be three finite numbers (model length units)."""
    table = mf.raw.get("targets")
    if table is None:
        return None
    if not isinstance(table, dict):
        raise InputFileError(path, "expected a table of target positions (name = [x, y, z])", key="[targets]")
    if not table:
        raise InputFileError(path, "empty: give one [x, y, z] per target, or leave the table out", key="[targets]")
    return {str(k): _numbers(path, f"[targets].{k}", v, (3,)) * mf.units.length_scale for k, v in table.items()}


def _round(x):
    """Plain floats for TOML (repr round-trips exactly); -0.0 is written 0.0."""
    return [_round(v) for v in x] if isinstance(x, (list, np.ndarray)) else float(x) + 0.0


_ITEM = r'(?:"[^"\\\n,]*"|[-+]?(?:\d[\d.eE+-]*|inf|nan)|\[[^\[\]\n]*\])'
_ARRAY = re.compile(r"\[\n((?:[ \t]*" + _ITEM + r",\n)+)([ \t]*)\]")
LINE = 100  # characters: arrays that fit are written on one line, longer ones a few items per line


def _compact(text: str) -> str:
    """tomli_w's text with its one-item-per-line arrays of numbers and plain strings packed
    (``pose = [0.0, 0.0, 2.5, 0.0, 0.0, 0.0]``, a joint table as six lines of three numbers)."""

    def pack(match):
        items = [line.strip()[:-1] for line in match.group(1).splitlines()]
        indent = match.group(2)
        one = "[" + ", ".join(items) + "]"
        if len(one) + len(indent) <= LINE - 20:
            return one
        rows = items[0].startswith("[")  # rows of a table (the joints): one per line
        lines = [] if not rows else items
        for item in items if not rows else ():
            if not lines or len(indent) + 4 + len(lines[-1]) + len(item) + 2 > LINE:
                lines.append(item)
            else:
                lines[-1] = f"{lines[-1]}, {item}"
        return "[\n" + "".join(f"{indent}    {line},\n" for line in lines) + f"{indent}]"

    packed = None
    while packed != text:
        packed, text = text, _ARRAY.sub(pack, text)
    return text


def model_to_toml(model: Hexapod, units: Units, extra: dict | None = None, comments: dict | None = None) -> str:
    """The model file text of ``model`` in ``units`` (inverse of :func:`read_model`); ``extra``
    adds top-level tables, and ``comments`` maps a table name to comment lines written above it."""
    ls = units.length_scale
    legs = {"offset": _round(model.leg_offsets / ls)}
    if model.leg_min is not None:
        legs["min"] = _round(model.leg_min / ls)
    if model.leg_max is not None:
        legs["max"] = _round(model.leg_max / ls)
    if model.readings == "encoder":
        legs["readings"] = "encoder"
        legs["gain"] = _round(model.leg_gains / ls)
    doc = {
        "name": model.name,
        "units": units.to_dict(),
        "frames": {
            "world_base": _round(units.pose_from_si(model.world_base)),
            "platform_tool": _round(units.pose_from_si(model.platform_tool)),
        },
        "joints": {"base": _round(model.base_joints / ls), "platform": _round(model.platform_joints / ls)},
        "legs": legs,
        "home": {"pose": _round(units.pose_from_si(model.home))},
    }
    if model.terms:
        doc["terms"] = {t.name: {k: _round(v) if isinstance(v, (float, np.ndarray)) else v
                                 for k, v in t.to_file_table(units).items()} for t in model.terms}
    doc.update(extra or {})
    text = _compact(tomli_w.dumps(doc))
    for name, comment in (comments or {}).items():
        header = f"[{name}]\n"
        if not text.startswith(header) and f"\n{header}" not in text:
            raise ValueError(f"comments: the file has no table [{name}]")
        lines = "".join(f"# {line}\n" if line else "#\n" for line in comment.splitlines())
        text = lines + text if text.startswith(header) else text.replace(f"\n{header}", f"\n{lines}{header}", 1)
    return text


def write_model(path, model: Hexapod, units: Units, extra: dict | None = None, comments: dict | None = None) -> None:
    """Write ``model`` atomically as a model file in ``units`` (``extra``, ``comments`` as in
    :func:`model_to_toml`)."""
    write_text(path, model_to_toml(model, units, extra, comments))
