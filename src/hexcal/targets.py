"""Simulated point-target and multi-session campaigns, for planning, tests and benchmarks.

The true machine is a :class:`~hexcal.parameters.CalibrationState` (geometry, target positions
in {D}, per-session world-frame and leg-offset shifts). Point targets are measured with isotropic
Gaussian noise in {W}; poses as in :func:`hexcal.simulation.measure`, each with its session's
model. Every random draw comes from an explicit ``numpy.random.Generator``.
"""

from __future__ import annotations

import numpy as np

from .errors import KinematicsError
from .measurements import PointMeasurements, PoseMeasurements
from .parameters import CalibrationState
from .residuals import session_forward_kinematics, session_index
from .simulation import measure

__all__ = ["measure_targets", "measure_sessions", "tool_poses"]


def _session_index(state: CalibrationState, sessions, n):
    """The session labels of ``n`` poses (default: all in the reference session) and their indices."""
    sessions = (state.sessions[0],) * n if sessions is None else tuple(sessions)
    return sessions, session_index(sessions, state.sessions)


def tool_poses(state: CalibrationState, readings: np.ndarray, sessions=None, conditions=None) -> np.ndarray:
    """True tool poses ``T_D^W`` ``(N, 4, 4)`` of ``state`` at leg readings ``(N, 6)``, per session
    (``conditions``: the poses' operating conditions)."""
    readings = np.asarray(readings, dtype=float)
    _, sess = _session_index(state, sessions, len(readings))
    _, poses, ok = session_forward_kinematics(state, readings, sess, conditions=conditions)
    if not ok.all():
        raise KinematicsError("the true machine cannot reach some of the commanded leg readings")
    return poses


def measure_targets(state: CalibrationState, readings: np.ndarray, rng: np.random.Generator, *, sigma: float = 0.0,
                    names=None, sessions=None, visible: np.ndarray | None = None, ids=None) -> PointMeasurements:
    """Point-target measurements of the true ``state`` at leg readings ``(N, 6)``.

    ``visible`` ``(N, K)`` bool says which target is seen in which pose (default: all);
    ``sigma`` is the noise of each coordinate, m.
    """
    readings = np.asarray(readings, dtype=float)
    n, K = len(readings), len(state.targets)
    sessions, _ = _session_index(state, sessions, n)
    T = tool_poses(state, readings, sessions)
    visible = np.ones((n, K), dtype=bool) if visible is None else np.asarray(visible, dtype=bool)
    pi, ti = np.nonzero(visible)
    pts = np.einsum("nij,nj->ni", T[pi, :3, :3], state.targets[ti]) + T[pi, :3, 3]
    pts = pts + rng.normal(0.0, sigma, pts.shape)
    names = tuple(str(k + 1) for k in range(K)) if names is None else tuple(names)
    ids = tuple(str(i + 1) for i in range(n)) if ids is None else ids
    return PointMeasurements(readings, ids, pi, ti, pts, names, sessions)


def measure_sessions(state: CalibrationState, readings: np.ndarray, sessions, rng: np.random.Generator, *,
                     sigma_position: float = 0.0, sigma_orientation: float = 0.0) -> PoseMeasurements:
    """Full-pose measurements of the true ``state`` at leg readings ``(N, 6)``, each pose in its
    session (labels ``(N,)``)."""
    readings = np.asarray(readings, dtype=float)
    sessions, sess = _session_index(state, sessions, len(readings))
    poses = np.zeros((len(readings), 4, 4))
    for s in np.unique(sess):
        idx = np.flatnonzero(sess == s)
        m = measure(state.session_model(s), readings[idx], rng, sigma_position=sigma_position,
                    sigma_orientation=sigma_orientation)
        poses[idx] = m.poses
    return PoseMeasurements(readings, poses, None, sessions)
