"""The gauge: its motions change no prediction, fixing it centres the joints on the nominal ones
without moving a prediction, and the closed-form frame alignment finds planted frames."""

import numpy as np

from hexcal.frames import transform_from_vector
from hexcal.identification import align_frames, apply_gauge, gauge_constraints, gauge_directions
from hexcal.kinematics import forward_kinematics, inverse_kinematics
from hexcal.parameters import CalibrationState, ParameterSpec
from hexcal.simulation import measure
from hexcal.workspace import Box


def _readings(nominal, n, seed):
    P = Box(0.3, 0.1).random(nominal, n, np.random.default_rng(seed))
    return inverse_kinematics(nominal, nominal.world_base @ P @ nominal.platform_tool)


def test_gauge_motions_change_no_tool_pose_to_second_order(paper_case):
    nominal, truth, _ = paper_case
    spec = ParameterSpec.for_model(truth)
    q = _readings(nominal, 10, 0)
    base = forward_kinematics(truth, q).poses
    for key, N in gauge_directions(truth, spec).items():
        for k in range(6):
            moved = forward_kinematics(spec.apply(truth, 1e-6 * N[:, k]), q).poses
            assert np.max(np.abs(moved - base)) < 1e-10, (key, k)  # first-order motion 1e-6: residue O(1e-12)
    # the constraints see the gauge motions: C N is invertible (12 x 12)
    Nall = np.hstack(list(gauge_directions(nominal, spec).values()))
    assert np.linalg.matrix_rank(gauge_constraints(nominal, spec, ["base", "platform"]) @ Nall) == 12


def test_apply_gauge_centres_the_joints_and_keeps_predictions(paper_case):
    nominal, truth, _ = paper_case
    fixed = apply_gauge(nominal, truth, ["base", "platform"])
    q = _readings(nominal, 20, 1)
    assert np.max(np.abs(forward_kinematics(fixed, q).poses - forward_kinematics(truth, q).poses)) < 1e-12
    for joints, ref in ((fixed.base_joints, nominal.base_joints), (fixed.platform_joints, nominal.platform_joints)):
        d = joints - ref
        assert np.max(np.abs(d.sum(axis=0))) < 1e-12
        assert np.max(np.abs(np.cross(ref - ref.mean(axis=0), d).sum(axis=0))) < 1e-12
    # idempotent, and the state form moves the same way
    again = apply_gauge(nominal, fixed, ["base", "platform"])
    assert np.max(np.abs(again.base_joints - fixed.base_joints)) < 1e-12
    state = apply_gauge(nominal, CalibrationState(truth), ["base"])
    assert np.max(np.abs(state.model.world_base - apply_gauge(nominal, truth, ["base"]).world_base)) < 1e-12


def test_align_frames_finds_planted_frames_in_closed_form(paper_case):
    nominal, _, _ = paper_case
    W = transform_from_vector([3.0, -2.0, 1.0, 0.5, 2.0, -1.0]) @ nominal.world_base
    V = nominal.platform_tool @ transform_from_vector([0.01, 0.02, -0.03, 0.02, -0.01, 0.03])
    truth = nominal.replace(world_base=W, platform_tool=V)
    P = Box(0.3, 0.3).random(nominal, 30, np.random.default_rng(2))
    q = inverse_kinematics(nominal, nominal.world_base @ P @ nominal.platform_tool)
    data = measure(truth, q, np.random.default_rng(0))
    platform = forward_kinematics(nominal, q).platform
    # the alternation converges linearly, to the planted frames
    exact = align_frames(nominal, data, platform, iterations=2000)
    assert np.max(np.abs(exact.world_base - W)) < 1e-12 and np.max(np.abs(exact.platform_tool - V)) < 1e-12
    # the default number of alternations gives a start within a few cm of them, from 3.7 m away
    start = align_frames(nominal, data, platform)
    off = np.max(np.abs(start.world_base[:3, 3] - W[:3, 3]))
    assert off < 0.05 < np.max(np.abs(nominal.world_base[:3, 3] - W[:3, 3]))
