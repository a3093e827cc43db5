"""Calibration cases whose estimates are stored as a reference (tests/data/identification_reference.npz).

The reference pins the calibration figures across refactorings: the paper's case (noise-free, both
methods) and 30 seeded noisy campaigns cycling through the fit's paths (Levenberg-Marquardt, the
paper's Gauss-Newton, a robust loss with planted outliers, the implicit formulation, two sessions,
point targets). Regenerate with the code the figures must match, e.g.::

    git worktree add /tmp/ref 79be3bf
    PYTHONPATH=/tmp/ref/src python tests/reference_cases.py tests/data/identification_reference.npz

Only public names of hexcal are used, so the script runs on old and new code alike.
"""

from __future__ import annotations

import sys

import numpy as np
from scipy.spatial.transform import Rotation

from hexcal.identification import Calibrator
from hexcal.kinematics import inverse_kinematics, joint_lengths
from hexcal.measurements import PoseMeasurements
from hexcal.paper import paper_readings, paper_truth
from hexcal.parameters import CalibrationState
from hexcal.simulation import measure
from hexcal.targets import measure_targets

SIGMA_P, SIGMA_O = 20e-6, np.radians(0.005)
N_NOISY = 30
VARIANTS = ("lm", "paper", "huber", "implicit", "sessions", "points")
TARGETS = np.array([[0.15, 0.0, 0.05], [-0.08, 0.13, 0.05], [-0.08, -0.13, 0.08]])


def _box_poses(model, n, rng, translation, rotation):
    """``n`` random platform poses of the box around home inside the strokes, drawn here (angles,
    then translations, redrawn outside the strokes) so that the reference data do not depend on
    the code under test."""
    out = np.empty((0, 4, 4))
    while len(out) < n:
        m = max(2 * (n - len(out)), 16)
        R = Rotation.from_euler("xyz", rng.uniform(-rotation, rotation, (m, 3))).as_matrix()
        T = np.tile(np.eye(4), (m, 1, 1))
        T[:, :3, :3] = R @ model.home[:3, :3]
        T[:, :3, 3] = rng.uniform(-translation, translation, (m, 3)) + model.home[:3, 3]
        L = joint_lengths(model, T)
        ok = np.ones(m, dtype=bool)
        if model.leg_min is not None:
            ok &= np.all(L >= model.leg_min, axis=1)
        if model.leg_max is not None:
            ok &= np.all(L <= model.leg_max, axis=1)
        out = np.concatenate([out, T[ok]])[:n]
    return out


def _paper(method):
    nominal, truth, _ = paper_truth(2018)
    data = measure(truth, paper_readings(nominal), np.random.default_rng(0))
    return nominal, data, Calibrator(method=method)


def _noisy(seed):
    """Campaign ``seed``: 40 workspace poses of the paper's machine, tracker-class noise, fitted
    along variant ``VARIANTS[seed % 6]``."""
    nominal, truth, _ = paper_truth(2018)
    rng = np.random.default_rng(seed)
    variant = VARIANTS[seed % len(VARIANTS)]
    q = inverse_kinematics(nominal, _box_poses(nominal, 40, rng, 0.3, np.radians(8)))
    settings = {"sigma_position": SIGMA_P, "sigma_orientation": SIGMA_O}
    if variant == "points":
        data = measure_targets(CalibrationState(truth, TARGETS), q, rng, sigma=SIGMA_P)
        return nominal, data, Calibrator(**settings)
    data = measure(truth, q, rng, sigma_position=SIGMA_P, sigma_orientation=SIGMA_O)
    if variant == "huber":
        poses = np.array(data.poses)
        poses[[3, 17], :3, 3] += [[0.002, 0.0, 0.0], [0.0, -0.003, 0.001]]
        data = PoseMeasurements(data.readings, poses)
        return nominal, data, Calibrator(loss="huber", **settings)
    if variant == "sessions":
        shifted = truth.replace(world_base=truth.world_base @ np.array(
            [[1, 0, 0, 0.01], [0, 1, 0, -0.02], [0, 0, 1, 0.005], [0, 0, 0, 1.0]]))
        second = measure(shifted, q[20:], rng, sigma_position=SIGMA_P, sigma_orientation=SIGMA_O)
        poses = np.concatenate([data.poses[:20], second.poses])
        return nominal, PoseMeasurements(q, poses, None, ("a",) * 20 + ("b",) * 20), Calibrator(**settings)
    if variant == "implicit":
        return nominal, data, Calibrator(formulation="implicit", **settings)
    return nominal, data, Calibrator(method=variant, **settings)


def cases():
    """``{name: (nominal, data, calibrator)}`` of every reference case."""
    out = {"paper-lm": _paper("lm"), "paper-paper": _paper("paper")}
    out.update({f"noisy-{seed}-{VARIANTS[seed % len(VARIANTS)]}": _noisy(seed) for seed in range(N_NOISY)})
    return out


def fitted(cal) -> dict:
    """The figures pinned by the reference, of a fitted calibrator."""
    return {"estimate": cal.estimate_values_, "std": cal.std_, "rank": np.array(cal.rank_),
            "n_iter": np.array(cal.n_iter_)}


def main(path):
    arrays = {}
    for name, (nominal, data, cal) in cases().items():
        for key, value in fitted(cal.fit(nominal, data)).items():
            arrays[f"{name}/{key}"] = value
    np.savez_compressed(path, **arrays)


if __name__ == "__main__":
    main(sys.argv[1])
