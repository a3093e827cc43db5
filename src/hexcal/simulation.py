"""Synthetic calibration campaigns: a truth, commanded legs, true poses and instrument noise.

A campaign is simulated the way a real one runs: the controller computes leg commands for
desired poses with the *nominal* model, the *true* machine moves to wherever those commands take
it (forward kinematics of the truth), and the instrument measures that pose with Gaussian noise
(position noise isotropic, orientation noise as a small rotation in the tool frame). Every random
draw comes from an explicit ``numpy.random.Generator``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .errors import KinematicsError
from .frames import twist_transform
from .kinematics import forward_kinematics, inverse_kinematics
from .measurements import PoseMeasurements
from .model import Hexapod
from .parameters import ParameterSpec
from .terms import TERM_NAMES
from .workspace import Box

__all__ = ["Campaign", "random_errors", "measure", "simulate_campaign"]


@dataclass(frozen=True, eq=False)
class Campaign:
    """A simulated campaign: nominal and true models, the true correction and the measurements."""

    nominal: Hexapod
    truth: Hexapod
    correction: np.ndarray
    measurements: PoseMeasurements
    spec: ParameterSpec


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
    **terms: float,
) -> np.ndarray:
    """A random correction vector: independent Gaussian errors with the given standard deviations
    (m, rad, and relative for gains) for joints, leg offsets, frame positions and frame angles,
    and for the coefficients of each model term (keyword = term name, in the term's units; e.g.
    ``nonlinearity`` m); terms not named get no error."""
    spec = spec or ParameterSpec.for_model(model)
    sigma = np.empty(spec.size)
    for k, name in enumerate(spec.names):
        if name.startswith(("world_base", "platform_tool")):
            sigma[k] = frame_angle if name.split(".")[1].startswith("r") else frame_position
        elif name.endswith(".offset"):
            sigma[k] = offset
        elif name.count(".") == 2 and name.startswith("leg"):  # leg{i}.{term}.{suffix}
            sigma[k] = {"nonlinearity": nonlinearity, **terms}.get(name.split(".")[1], 0.0)
        elif name.split(".")[0] in TERM_NAMES:  # a term of the whole machine: {term}.{...}
            sigma[k] = terms.get(name.split(".")[0], 0.0)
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


def simulate_campaign(
    nominal: Hexapod,
    rng: np.random.Generator,
    *,
    n_poses: int | None = 30,
    readings: np.ndarray | None = None,
    correction: np.ndarray | None = None,
    sigma_position: float = 0.0,
    sigma_orientation: float = 0.0,
    box: Box | None = None,
    error_scale: dict | None = None,
) -> Campaign:
    """Simulate a campaign on ``nominal``.

    The truth is ``nominal`` with ``correction`` applied (default: :func:`random_errors` with
    ``error_scale`` keyword overrides). Leg readings are ``readings`` when given, otherwise the
    nominal inverse kinematics of ``n_poses`` random poses of ``box`` (default:
    :meth:`hexcal.workspace.Box.default`, the stroke box), drawn by :meth:`~hexcal.workspace.Box.random`.
    """
    spec = ParameterSpec.for_model(nominal)
    if correction is None:
        correction = random_errors(nominal, rng, spec=spec, **(error_scale or {}))
    truth = spec.apply(nominal, correction)
    if readings is None:
        box = box or Box.default(nominal)
        platform = box.random(nominal, n_poses, rng)
        readings = inverse_kinematics(nominal, nominal.world_base @ platform @ nominal.platform_tool)
    data = measure(truth, readings, rng, sigma_position=sigma_position, sigma_orientation=sigma_orientation)
    return Campaign(nominal, truth, np.asarray(correction, dtype=float), data, spec)
