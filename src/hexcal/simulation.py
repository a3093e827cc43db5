"""Synthetic calibration campaigns: a truth, commanded legs, true poses and instrument noise.

A campaign is simulated the way a real one runs: the controller computes leg commands for
desired poses with the *nominal* model, the *true* machine moves to wherever those commands take
it (forward kinematics of the truth), and the instrument measures that pose with Gaussian noise
(position noise isotropic, orientation noise as a small rotation in the tool frame). Model terms
that read operating conditions (temperatures, a telescope's elevation, contact loads) get them
drawn per pose (:class:`ConditionDraw`); both the commands and the true machine see them, and
they are recorded with the measurements. Every random draw comes from an explicit
``numpy.random.Generator``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .errors import KinematicsError
from .frames import twist_transform
from .kinematics import forward_kinematics, inverse_kinematics
from .measurements import PoseMeasurements
from .model import Hexapod
from .parameters import ParameterSpec
from .terms import CONDITION_COLUMNS, LOAD_COLUMNS, TERM_CLASSES, TERM_NAMES
from .workspace import Box

__all__ = ["Campaign", "ConditionDraw", "DRAWN_COLUMNS", "TERM_ERRORS", "common_terms", "condition_columns",
           "random_errors", "measure", "simulate_campaign"]

# Standard deviations of a random truth's term coefficients about the nominal's, SI, in each term's
# units: a screw-pitch nonlinearity of 0.1 mm at half the stroke, a hydraulic leg's compliance
# (m/N), a steel leg's expansion (1/K), a telescope top end's flexure (m and rad per monomial)
TERM_ERRORS = {"nonlinearity": 1e-4, "compliance": 5e-9, "thermal": 12e-6,
               "pose_correction": {"length": 20e-6, "angle": 20e-6}}
# the operating-condition columns a campaign's conditions can be drawn for
DRAWN_COLUMNS = ("temperature", "elevation", "azimuth") + LOAD_COLUMNS


@dataclass(frozen=True, eq=False)
class Campaign:
    """A simulated campaign: nominal and true models, the true correction and the measurements
    (with the poses' operating conditions, ``measurements.conditions``)."""

    nominal: Hexapod
    truth: Hexapod
    correction: np.ndarray
    measurements: PoseMeasurements
    spec: ParameterSpec


@dataclass(frozen=True)
class ConditionDraw:
    """How the operating conditions of a campaign's poses are drawn (SI; temperatures degC).

    Attributes
    ----------
    temperature : (low, high)
        degC: a thermal cycle, one sine period between ``low`` and ``high`` over the poses in
        their order, at a random phase (column ``temperature``).
    elevation, azimuth : (low, high)
        rad: uniform per pose (columns ``elevation``, ``azimuth``).
    load : (force, moment)
        N and N m: contact loads in {W} on every other pose (the second, fourth, ...), each of
        ``fx fy fz`` uniform in +/- ``force`` and ``mx my mz`` in +/- ``moment``; the other poses
        carry none.
    """

    temperature: tuple = (16.0, 24.0)
    elevation: tuple = (math.radians(15.0), math.radians(90.0))
    azimuth: tuple = (0.0, 2 * math.pi)
    load: tuple = (2e4, 2e4)

    def __post_init__(self):
        for name in ("temperature", "elevation", "azimuth", "load"):
            value = tuple(float(v) for v in getattr(self, name))
            if len(value) != 2 or not all(map(math.isfinite, value)):
                raise ValueError(f"expected two finite numbers, got {getattr(self, name)!r}")
            if name == "load" and min(value) < 0:
                raise ValueError(f"expected a force and a moment >= 0, got {value[0]:g}, {value[1]:g}")
            if name != "load" and value[0] > value[1]:
                raise ValueError(f"expected LOW <= HIGH, got {value[0]:g}, {value[1]:g}")
            object.__setattr__(self, name, value)

    def draw(self, columns, n: int, rng: np.random.Generator) -> dict:
        """The conditions ``{column: (n,)}`` of ``n`` poses for ``columns`` (some of
        :data:`DRAWN_COLUMNS`), drawn in the order of :data:`hexcal.terms.CONDITION_COLUMNS`."""
        unknown = [c for c in columns if c not in DRAWN_COLUMNS]
        if unknown:
            raise ValueError(f"cannot draw the operating condition {unknown[0]!r} (those drawn: "
                             f"{', '.join(DRAWN_COLUMNS)})")
        out = {}
        for c in (c for c in CONDITION_COLUMNS if c in columns):
            if c == "temperature":
                low, high = self.temperature
                phase = 2 * np.pi * np.arange(n) / n + rng.uniform(0, 2 * np.pi)
                out[c] = low + (high - low) * 0.5 * (1 + np.sin(phase))
            elif c in ("elevation", "azimuth"):
                out[c] = rng.uniform(*getattr(self, c), n)
            else:
                size = self.load[0] if CONDITION_COLUMNS[c] == "force" else self.load[1]
                out[c] = rng.uniform(-size, size, n)
                out[c][::2] = 0.0
        return out


def condition_columns(model: Hexapod, have=()) -> tuple:
    """The operating-condition columns ``model``'s terms need beyond the names ``have``, a
    group's columns all at once (the six load columns of a compliance without a payload)."""
    have, out = set(have), []
    while missing := [c for _, c in model.missing_conditions(have | set(out))]:
        out += [c for c in dict.fromkeys(missing) if c not in out]
    return tuple(out)


def _zero(term):
    return term.replace(np.zeros_like(term.coefficients))


def _close(a, b) -> bool:
    """Whether two JSON-like values agree, numbers to 1e-9 (relative)."""
    if isinstance(a, dict):
        return isinstance(b, dict) and a.keys() == b.keys() and all(_close(a[k], b[k]) for k in a)
    if isinstance(a, (list, tuple)):
        return isinstance(b, (list, tuple)) and len(a) == len(b) and all(map(_close, a, b))
    if isinstance(a, float) and isinstance(b, (int, float)):
        return math.isclose(a, b, rel_tol=1e-9, abs_tol=1e-300)
    return a == b


def common_terms(nominal: Hexapod, truth: Hexapod) -> tuple[Hexapod, Hexapod]:
    """``nominal`` and ``truth`` each carrying the terms of both, a term one of them lacks taken
    from the other at zero coefficients; ``ValueError`` when a term's fixed constants (payload,
    reference temperature, columns, scales) differ: a truth differs from its nominal in the
    parameters only."""
    for name in TERM_NAMES:
        a, b = nominal.term(name), truth.term(name)
        if a is None and b is not None:
            nominal = nominal.with_term(_zero(b))
        elif b is None and a is not None:
            truth = truth.with_term(_zero(a))
        elif a is not None and not _close(_zero(a).to_json(), _zero(b).to_json()):
            raise ValueError(f"[terms.{name}]: the truth's fixed constants differ from the nominal's (only the "
                             "coefficients may differ)")
    return nominal, truth


def random_errors(
    model: Hexapod,
    rng: np.random.Generator,
    *,
    joint: float = 0.003,
    offset: float = 0.003,
    frame_position: float = 0.01,
    frame_angle: float = 0.02,
    gain: float = 0.0,
    nonlinearity: float = 0.0,
    spec: ParameterSpec | None = None,
    **terms,
) -> np.ndarray:
    """A random correction vector: independent Gaussian errors with the given standard deviations
    (m, rad, and relative for gains) for joints, leg offsets, frame positions and frame angles,
    and for the coefficients of each model term (keyword = term name, in the term's units; e.g.
    ``nonlinearity`` m; a term with parameters of several kinds takes ``{kind: sigma}``, e.g.
    ``pose_correction={"length": 2e-5, "angle": 2e-5}``); terms not named get no error."""
    spec = spec or ParameterSpec.for_model(model)
    scales = {"nonlinearity": nonlinearity, **terms}
    sigma = np.empty(spec.size)
    for k, (name, kind) in enumerate(zip(spec.names, spec.units)):
        if name.startswith(("world_base", "platform_tool")):
            sigma[k] = frame_angle if name.split(".")[1].startswith("r") else frame_position
        elif name.endswith(".offset"):
            sigma[k] = offset
        elif (name.count(".") == 2 and name.startswith("leg")) or name.split(".")[0] in TERM_NAMES:
            # a leg's term, leg{i}.{term}.{suffix}, or a term of the whole machine, {term}.{...}
            s = scales.get(name.split(".")[1] if name.startswith("leg") else name.split(".")[0], 0.0)
            sigma[k] = s.get(kind, 0.0) if isinstance(s, dict) else s
        elif name.endswith(".gain"):
            sigma[k] = gain * abs(model.leg_gains[int(name[3]) - 1])
        else:
            sigma[k] = joint
    return rng.normal(0.0, 1.0, spec.size) * sigma


def measure(
    truth: Hexapod,
    readings: np.ndarray,
    rng: np.random.Generator,
    *,
    sigma_position: float = 0.0,
    sigma_orientation: float = 0.0,
    ids=None,
    conditions=None,
) -> PoseMeasurements:
    """Measurements of the true machine at leg readings ``(N, 6)``, with Gaussian noise, under the
    poses' operating ``conditions`` ``{column: (N,)}`` (recorded with the measurements)."""
    fk = forward_kinematics(truth, readings, conditions=conditions)
    if not fk.all_converged:
        bad = np.flatnonzero(~fk.converged) + 1
        raise KinematicsError(f"the true machine cannot reach the commanded leg readings of {len(bad)} rows (forward "
                              f"kinematics did not converge): rows {', '.join(map(str, bad[:10]))}")
    n = len(readings)
    noise = np.column_stack([rng.normal(0, sigma_position, (n, 3)), rng.normal(0, sigma_orientation, (n, 3))])
    poses = fk.poses @ twist_transform(np.column_stack([np.zeros((n, 3)), noise[:, 3:]]))
    poses[:, :3, 3] += noise[:, :3]
    return PoseMeasurements(readings, poses, ids, conditions=conditions)


def _models(nominal, rng, terms, truth, correction, error_scale):
    """The nominal model with ``terms`` switched on, its spec, the true correction and the truth."""
    for name, argument in (terms or {}).items():
        nominal = nominal.with_term(TERM_CLASSES[name].start(nominal, argument, nominal.term(name)))
    if truth is not None:
        nominal, truth = common_terms(nominal, truth)
    spec = ParameterSpec.for_model(nominal)
    if truth is not None:
        correction = spec.difference(nominal, truth)
    elif correction is None:
        scale = {t.name: TERM_ERRORS[t.name] for t in nominal.terms} | dict(error_scale or {})
        correction = random_errors(nominal, rng, spec=spec, **scale)
    return nominal, spec, np.asarray(correction, dtype=float), spec.apply(nominal, correction)


def simulate_campaign(
    nominal: Hexapod,
    rng: np.random.Generator,
    *,
    n_poses: int | None = 30,
    readings: np.ndarray | None = None,
    correction: np.ndarray | None = None,
    truth: Hexapod | None = None,
    terms: dict | None = None,
    sigma_position: float = 0.0,
    sigma_orientation: float = 0.0,
    box: Box | None = None,
    error_scale: dict | None = None,
    conditions: dict | None = None,
    draw: ConditionDraw | None = None,
    columns=(),
) -> Campaign:
    """Simulate a campaign on ``nominal``.

    ``terms`` (``{name: argument}``, as :func:`hexcal.terms.parse_terms` gives) are switched on in
    the nominal model at zero (the campaign's ``nominal``). The truth is ``truth`` (the nominal and
    it then carry the terms of both, :func:`common_terms`), or ``nominal`` with ``correction``
    applied (default: :func:`random_errors` with the term errors :data:`TERM_ERRORS` for every
    term and ``error_scale`` keyword overrides). Leg readings are ``readings`` when given,
    otherwise the nominal inverse kinematics of ``n_poses`` random poses of ``box`` (default:
    :meth:`hexcal.workspace.Box.default`, the stroke box), drawn by :meth:`~hexcal.workspace.Box.random`.
    The poses' operating conditions are ``conditions`` ``{column: (N,)}`` (given with the
    readings), and, drawn by ``draw`` (default :class:`ConditionDraw`), the ``columns`` asked for
    and those the terms need (:func:`condition_columns`); the commands and the truth use them.
    """
    nominal, spec, correction, truth = _models(nominal, rng, terms, truth, correction, error_scale)
    given = dict(conditions or {})
    platform = None
    if readings is None:
        box = box or Box.default(nominal)
        platform = box.random(nominal, n_poses, rng)
    n = len(platform if readings is None else readings)
    wanted = [c for c in dict.fromkeys((*columns, *condition_columns(truth, given))) if c not in given]
    drawn = (draw or ConditionDraw()).draw(wanted, n, rng) if wanted else {}
    cond = {c: np.asarray((given | drawn)[c], dtype=float) for c in CONDITION_COLUMNS if c in given | drawn} or None
    if readings is None:
        readings = inverse_kinematics(nominal, nominal.world_base @ platform @ nominal.platform_tool, cond)
    data = measure(truth, readings, rng, sigma_position=sigma_position, sigma_orientation=sigma_orientation,
                   conditions=cond)
    return Campaign(nominal, truth, correction, data, spec)
