"""Measurement planning: the reduced information against the full Jacobian and the calibrator's
covariance, rank-6 updates against direct recomputation, exchange against brute force, the
acceptance comparisons (planned vs random, predicted and by calibrating simulated noisy data),
constraints on adversarial limits, clear errors, and the ``hexcal plan`` command."""

import itertools

import numpy as np
import pytest
from scipy.optimize import minimize

from hexcal.errors import HexcalError
from hexcal.frames import position_orientation_errors
from hexcal.identification import Calibrator
from hexcal.io.measurement_file import read_measurements
from hexcal.io.model_file import model_to_toml, read_model
from hexcal.io.tables import read_table
from hexcal.io.units import Units
from hexcal.io.workspace_file import read_limits
from hexcal.kinematics import forward_kinematics, inverse_kinematics, joint_lengths, kinematic_jacobian
from hexcal.model import docking_simulator, precision_hexapod
from hexcal.parameters import ParameterSpec
from hexcal.planning import (
    _add_gain,
    _loss,
    _remove_cost,
    accuracy_weights,
    candidate_pool,
    orientation_floor,
    plan_poses,
    select_poses,
)
from hexcal.prediction import commanded
from hexcal.simulation import measure, random_errors
from hexcal.workspace import Box, WorkspaceLimits, check_poses
from clirun import run

SP, SO = 1e-5, np.radians(0.01)
DESIGNS = {"docking": docking_simulator, "precision": precision_hexapod}


@pytest.fixture(scope="module")
def case():
    """Per design: model, plans of 15 and 30 poses (3000 candidates), held-out test poses."""
    out = {}
    for name, design in DESIGNS.items():
        m = design()
        plans = {n: plan_poses(m, n, candidates=3000, seed=0, sigma_position=SP, sigma_orientation=SO)
                 for n in (15, 30)}
        pool = plans[30].pool
        test = candidate_pool(m, 300, box=pool.box, seed=99).poses
        out[name] = {"model": m, "plans": plans, "pool": pool, "info": plans[30].info, "test": test}
    return out


def scaled_full_jacobian(info, T):
    J = info.jacobian(T) * info.weights[None, :, None] / info.scale
    return J.reshape(-1, J.shape[-1])


def pose_covariance(info, F, T):
    """``(N, 6, 6)`` predicted tool-pose covariance (SI) from the reduced information ``F``."""
    R = info.rows(T, weighted=False)
    return R @ np.linalg.inv(F) @ np.swapaxes(R, 1, 2)


def test_reduced_rows_keep_the_nonzero_spectrum_of_the_full_jacobian(case):
    c = case["docking"]
    T = c["pool"].poses[:12]
    s_full = np.linalg.svd(scaled_full_jacobian(c["info"], T), compute_uv=False)
    s_red = np.linalg.svd(c["info"].rows(T).reshape(-1, c["info"].rank), compute_uv=False)
    assert c["info"].rank == 42 and len(s_full) == 54
    np.testing.assert_allclose(s_red, s_full[:42], rtol=1e-9)
    assert s_full[42] < 1e-9 * s_full[0]  # the 12 gauge directions are exactly null


def test_indices_from_the_full_spectrum(case):
    c = case["precision"]
    info = c["info"]
    for T in (c["pool"].poses[:20], c["plans"][30].poses):
        s = np.linalg.svd(scaled_full_jacobian(info, T), compute_uv=False)[:42]
        ind = info.indices(info.rows(T))
        assert ind.rank == 42 and ind.n_poses == len(T)
        assert ind.o1 == pytest.approx(np.prod(s ** (1 / 42)) / np.sqrt(6 * len(T)), rel=1e-9)
        assert ind.d == pytest.approx(np.prod(s ** (2 / 42)), rel=1e-9)
        assert ind.condition == pytest.approx(s[0] / s[-1], rel=1e-7)
        assert ind.e == pytest.approx(s[-1], rel=1e-7)
        assert ind.o4 == pytest.approx(s[-1] ** 2 / s[0], rel=1e-7)
        assert ind.a == pytest.approx(np.mean(s**-2), rel=1e-7)
    few = info.indices(info.rows(c["pool"].poses[:5]))  # 30 rows for 42 combinations
    assert few.rank == 30 and few.condition == np.inf and few.e == 0.0


def test_predicted_covariance_is_the_calibrators(case):
    """J_t Cov J_t^T from the reduced information equals the calibrator's predicted covariance
    (which uses the pseudo-inverse of the 54-parameter normal matrix and its own gauge)."""
    c = case["precision"]
    m, info = c["model"], c["info"]
    T = c["pool"].poses[:25]
    _, q = commanded(m, T)
    data = measure(m, q, np.random.default_rng(4), sigma_position=1e-12, sigma_orientation=1e-12)
    cal = Calibrator(sigma_position=SP, sigma_orientation=SO).fit(m, data)
    test = c["test"][:40]
    want = cal.predicted_covariance(commanded(m, test)[1])
    got = pose_covariance(info, info.information(info.rows(T)), test)
    np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-8 * np.abs(want).max())


@pytest.mark.parametrize("criterion", ["D", "A", "accuracy", "E"])
def test_rank6_updates_match_direct_recomputation(case, criterion):
    c = case["docking"]
    info = c["info"]
    X = info.rows(c["pool"].poses[:40])
    M = accuracy_weights(X, info.rows(c["test"], weighted=False))
    F = info.information(X[:10])
    Finv = np.linalg.inv(F)
    cand = X[10:]
    gain = _add_gain(F, Finv, cand, criterion, M)
    direct = np.array([_loss(F, criterion, M) - _loss(F + x.T @ x, criterion, M) for x in cand])
    if criterion == "E":  # Rayleigh-Ritz upper bounds, exact at the best candidate
        k = int(np.argmax(gain))
        assert k == int(np.argmax(direct)) and gain[k] == pytest.approx(direct[k], rel=1e-9)
        assert np.all(gain >= direct - 1e-6 * np.abs(direct).max())
    else:
        np.testing.assert_allclose(gain, direct, rtol=1e-7, atol=1e-10 * np.abs(direct).max())
    F2 = info.information(X[:20])
    cost = _remove_cost(F2, np.linalg.inv(F2), X[:20], criterion, M)
    direct = np.array([_loss(F2 - x.T @ x, criterion, M) - _loss(F2, criterion, M) for x in X[:20]])
    np.testing.assert_allclose(cost, direct, rtol=1e-7, atol=1e-10 * np.abs(direct).max())


@pytest.mark.parametrize("criterion", ["D", "A", "accuracy", "E"])
def test_exchange_finds_the_brute_force_optimum(case, criterion):
    c = case["precision"]
    info = c["info"]
    X = info.rows(c["pool"].poses[100:114])
    M = accuracy_weights(X, info.rows(c["test"], weighted=False))
    sel = select_poses(X, 8, criterion=criterion, workspace=M)
    best = min(_loss(info.information(X[list(s)]), criterion, M) for s in itertools.combinations(range(14), 8))
    assert sel["loss"] <= sel["greedy_loss"]
    assert len(set(sel["index"])) == 8
    assert _loss(info.information(X[sel["index"]]), criterion, M) == pytest.approx(sel["loss"], rel=1e-9)
    assert best - 1e-9 * abs(best) <= sel["loss"] <= best + 0.02 * abs(best)


def random_accuracy(info, X, test_rows, n, draws, seed):
    """Mean squared predicted errors (position m^2, orientation rad^2) of random n-subsets."""
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(draws):
        a = info.accuracy(info.information(X[rng.choice(len(X), n, replace=False)]), test_rows)
        out.append([a.rms_position**2, a.rms_orientation**2])
    return np.mean(out, axis=0)


def combined(mse):
    """Noise-weighted total: position and orientation mean squared errors in units of sigma^2."""
    return mse[0] / SP**2 + mse[1] / SO**2


@pytest.mark.parametrize("design", DESIGNS)
def test_planned_poses_predict_at_least_1p5_times_lower_workspace_error(case, design):
    c = case[design]
    info = c["info"]
    X = info.rows(c["pool"].sample)  # random feasible poses: uniform over the feasible workspace
    test = info.rows(c["test"], weighted=False)  # held out: not the poses the plan optimised over
    for n in (15, 30):
        plan = c["plans"][n]
        assert plan.loss <= plan.greedy_loss
        a = info.accuracy(info.information(info.rows(plan.poses)), test)
        planned = np.array([a.rms_position**2, a.rms_orientation**2])
        rand = random_accuracy(info, X, test, n, 10, seed=n)
        assert np.sqrt(rand[0] / planned[0]) >= 1.5, n
        assert np.sqrt(combined(rand) / combined(planned)) >= 1.5, n
        assert planned[1] < rand[1]  # orientation is better too, if by less (see docs/planning.md)
    a30 = info.accuracy(info.information(info.rows(c["plans"][30].poses)), test)
    rand60 = random_accuracy(info, X, test, 60, 10, seed=60)
    assert a30.rms_position**2 <= rand60[0]
    assert combined([a30.rms_position**2, a30.rms_orientation**2]) <= combined(rand60)


@pytest.mark.parametrize("design", DESIGNS)
def test_no_pose_set_beats_the_orientation_floor(case, design):
    """Every test pose's predicted orientation covariance is at least sigma_o^2 / n * I, for
    planned, random and tiny sets alike; the plans reach it on the docking simulator, which is why
    30 planned poses cannot match 60 random ones in orientation there."""
    c = case[design]
    info = c["info"]
    X = info.rows(c["pool"].sample)
    rng = np.random.default_rng(3)
    sets = [info.rows(c["plans"][n].poses) for n in (15, 30)]
    sets += [X[rng.choice(len(X), n, replace=False)] for n in (7, 8, 30, 60, 200)]
    for Xs in sets:
        cov = pose_covariance(info, info.information(Xs), c["test"])[:, 3:, 3:]
        smallest = np.linalg.eigvalsh(cov)[:, 0]
        assert smallest.min() >= SO**2 / len(Xs) * (1 - 1e-7), len(Xs)
    # the premise: the tool-rotation columns move no position and the same orientation at every
    # pose, so n readings of noise sigma measure them (with the rest known) to sigma^2 / n exactly
    J = info.jacobian(c["test"])
    cols = [info.spec.names.index(f"platform_tool.r{a}") for a in "xyz"]
    assert np.abs(J[:, :3][:, :, cols]).max() == 0
    rot = J[:, 3:][:, :, cols]
    np.testing.assert_allclose(rot, np.broadcast_to(rot[0], rot.shape), atol=1e-12)
    for n in (15, 30):
        Fu = n * rot[0].T @ rot[0] / SO**2  # information on the tool rotation alone
        test_cov = rot[0] @ np.linalg.inv(Fu) @ rot[0].T
        assert np.trace(test_cov) == pytest.approx(orientation_floor(n, SO) ** 2, rel=1e-9)
    plan30 = c["plans"][30]
    assert plan30.orientation_floor == pytest.approx(orientation_floor(30, SO))
    assert plan30.accuracy.rms_orientation >= plan30.orientation_floor
    if design == "docking":
        assert plan30.accuracy.rms_orientation < 1.05 * plan30.orientation_floor  # at the floor
        rand60 = random_accuracy(info, X, info.rows(c["test"], weighted=False), 60, 10, seed=60)
        assert np.sqrt(rand60[1]) < 0.8 * plan30.orientation_floor  # 60 random poses are below it


@pytest.mark.parametrize("design", DESIGNS)
def test_planned_poses_calibrate_better_than_random_ones(case, design):
    """Calibrate simulated noisy campaigns (seeded truths and noise) on planned and random feasible
    poses; compare the held-out errors of the calibrated models against the truth."""
    c = case[design]
    m, pool = c["model"], c["pool"]
    spec = ParameterSpec.for_model(m)
    q_test = commanded(m, c["test"])[1]
    scale = m.home[2, 3] / 4.0  # error sizes of the docking simulator, scaled to the machine
    mse = {}
    for s in range(16):
        rng = np.random.default_rng([7, s])
        truth = spec.apply(m, random_errors(m, rng, joint=0.003 * scale, offset=0.003 * scale,
                                            frame_position=0.01 * scale))
        true_poses = forward_kinematics(truth, q_test).poses
        sets = {f"plan{n}": c["plans"][n].readings for n in (15, 30)}
        for n in (15, 30, 60):
            sets[f"random{n}"] = commanded(m, pool.sample[rng.choice(len(pool.sample), n, replace=False)])[1]
        for key, q in sets.items():
            cal = Calibrator(sigma_position=SP, sigma_orientation=SO).fit(
                m, measure(truth, q, rng, sigma_position=SP, sigma_orientation=SO))
            pe, oe = position_orientation_errors(forward_kinematics(cal.model_, q_test).poses, true_poses)
            mse.setdefault(key, []).append([np.mean(pe**2), np.mean(oe**2)])
    mse = {k: np.mean(v, axis=0) for k, v in mse.items()}
    for n in (15, 30):
        assert np.sqrt(mse[f"random{n}"][0] / mse[f"plan{n}"][0]) >= 1.5, n
        assert np.sqrt(combined(mse[f"random{n}"]) / combined(mse[f"plan{n}"])) >= 1.5, n
    assert mse["plan30"][0] <= mse["random60"][0]
    assert combined(mse["plan30"]) <= combined(mse["random60"])
    # the held-out errors are the predicted ones (the calibration is statistically efficient)
    info = c["info"]
    a = info.accuracy(info.information(info.rows(c["plans"][30].poses)), info.rows(c["test"], weighted=False))
    assert 0.75 < mse["plan30"][0] / a.rms_position**2 < 1.33
    # orientation errors come mostly from the 3 orientation combinations of {D}: few degrees of
    # freedom per fit, so the 16-fit mean scatters by about 20 %
    assert 0.55 < mse["plan30"][1] / a.rms_orientation**2 < 1.6
    # fits agree with the floor within the scatter of 16 fits (about 20 %, see above)
    assert mse["plan30"][1] > 0.55 * orientation_floor(30, SO) ** 2


def test_adding_to_existing_poses(case):
    c = case["precision"]
    m, info = c["model"], c["info"]
    existing = c["pool"].poses[:10]
    plan = plan_poses(m, 8, candidates=3000, seed=0, existing=existing)
    assert plan.indices.n_poses == 18
    assert not any(np.allclose(p, e) for p in plan.poses for e in existing)
    test = info.rows(c["test"], weighted=False)
    F_plan = info.information(info.rows(np.concatenate([existing, plan.poses])))
    planned = info.accuracy(F_plan, test)
    rng = np.random.default_rng(3)
    for _ in range(5):
        extra = c["pool"].poses[rng.choice(np.arange(10, len(c["pool"])), 8, replace=False)]
        rand = info.accuracy(info.information(info.rows(np.concatenate([existing, extra]))), test)
        assert planned.rms_position < rand.rms_position
    # the plan's own figures are those of the union
    assert plan.indices.d == pytest.approx(info.indices(info.rows(np.concatenate([existing, plan.poses]))).d, rel=1e-9)
    # with existing poses fewer than 7 new ones are allowed
    assert len(plan_poses(m, 2, candidates=500, seed=0, existing=existing).poses) == 2


ADVERSARIAL = dict(
    base_joint_angle=np.radians(20), platform_joint_angle=np.radians(24), leg_diameter=0.46, clearance=0.04,
    max_condition=4.8, tracker_position=[6.0, -2.0, 11.0], target=[0.3, 0.2, 0.1], target_axis=[0.2, 0.0, 1.0],
    tracker_cone=np.radians(35),
)


def segment_gap(p0, p1, q0, q1):
    f = lambda x: np.sum((p0 + x[0] * (p1 - p0) - q0 - x[1] * (q1 - q0)) ** 2)  # noqa: E731
    return np.sqrt(minimize(f, [0.5, 0.5], bounds=[(0, 1), (0, 1)], method="L-BFGS-B",
                            options={"ftol": 1e-15, "gtol": 1e-12}).fun)


def test_every_planned_pose_satisfies_every_constraint_on_adversarial_limits():
    m = docking_simulator()
    lim = WorkspaceLimits(**ADVERSARIAL)
    plan = plan_poses(m, 12, limits=lim, candidates=800, seed=3)
    feas = plan.pool.feasibility
    assert feas.ok.mean() < 0.05  # the limits bite: most of the box is removed
    assert all(v.sum() > 0 for v in feas.violations.values())  # and every constraint removes poses
    # the same plan without limits would break them
    free = plan_poses(m, 12, candidates=800, seed=3)
    assert not check_poses(m, lim, free.poses).ok.all()
    # independent checks of every planned pose
    T = plan.poses
    L = joint_lengths(m, T)
    assert np.all(L >= m.leg_min) and np.all(L <= m.leg_max)
    np.testing.assert_allclose(plan.readings, inverse_kinematics(m, plan.tool_poses))
    u_home = m.platform_joints @ m.home[:3, :3].T + m.home[:3, 3] - m.base_joints
    u_home /= np.linalg.norm(u_home, axis=1, keepdims=True)
    R_world = m.world_base[:3, :3]
    for Tk, tool in zip(T, plan.tool_poses):
        a = Tk[:3, :3] @ m.platform_joints.T + Tk[:3, 3:4]
        u = (a.T - m.base_joints) / np.linalg.norm(a.T - m.base_joints, axis=1, keepdims=True)
        ang = lambda x, y: np.arctan2(np.linalg.norm(np.cross(x, y)), np.dot(x, y))  # noqa: E731
        for i in range(6):
            assert ang(u[i], u_home[i]) <= ADVERSARIAL["base_joint_angle"]
            assert ang(u[i], Tk[:3, :3] @ m.home[:3, :3].T @ u_home[i]) <= ADVERSARIAL["platform_joint_angle"]
        for i in range(6):
            for j in range(i + 1, 6):
                gap = segment_gap(m.base_joints[i], a[:, i], m.base_joints[j], a[:, j]) - ADVERSARIAL["leg_diameter"]
                assert gap >= ADVERSARIAL["clearance"] - 1e-9
        J = kinematic_jacobian(m, Tk)
        rho = np.mean(np.linalg.norm(m.platform_joints, axis=1))
        assert np.linalg.cond(np.hstack([J[:, :3], J[:, 3:] / rho])) <= ADVERSARIAL["max_condition"]
        target = tool[:3, :3] @ ADVERSARIAL["target"] + tool[:3, 3]
        axis = tool[:3, :3] @ np.array(ADVERSARIAL["target_axis"]) / np.linalg.norm(ADVERSARIAL["target_axis"])
        sight = np.array(ADVERSARIAL["tracker_position"]) - target
        assert ang(sight, axis) <= ADVERSARIAL["tracker_cone"]
        for i in range(6):  # no leg cylinder crosses the sight line
            b_w, a_w = R_world @ m.base_joints[i], R_world @ a[:, i]
            assert segment_gap(b_w, a_w, target, target + sight) >= ADVERSARIAL["leg_diameter"] / 2


def test_planned_poses_keep_the_target_in_sight_past_the_platform_plate():
    # a tracker low beside the platform sees a target 0.3 m above {D} only past the plate's rim
    m = docking_simulator()
    tracker, target = np.array([8.0, 0.0, 3.0]), np.array([0.0, 0.0, 0.3])
    lim = WorkspaceLimits(tracker_position=tracker, target=target, tracker_cone=np.pi)
    plan = plan_poses(m, 12, limits=lim, candidates=800, seed=3)
    sight = plan.pool.feasibility.violations["line of sight"]
    assert 0.3 < sight.mean() < 0.7  # the plate bites
    assert not check_poses(m, lim, plan_poses(m, 12, candidates=800, seed=3).poses).ok.all()
    for Tk in plan.poses:  # independent: the sight line meets the plate's plane outside the 2 m rim
        p0 = Tk[:3, :3] @ target + Tk[:3, 3]
        normal, centre = Tk[:3, 2], Tk[:3, 3]
        s = np.dot(normal, centre - p0) / np.dot(normal, tracker - p0)
        assert not 0 < s < 1 or np.linalg.norm(p0 + s * (tracker - p0) - centre) >= 2.0


def test_impossible_limits_name_the_constraint():
    m = docking_simulator()
    with pytest.raises(HexcalError, match=r"no feasible candidate pose.*singularity removed \d+"):
        plan_poses(m, 10, limits=WorkspaceLimits(max_condition=1.01), candidates=200)
    with pytest.raises(HexcalError, match=r"no feasible.*leg clearance removed"):
        plan_poses(m, 10, limits=WorkspaceLimits(leg_diameter=1.0), candidates=200)


def test_more_poses_than_candidates_names_what_removed_them():
    m = precision_hexapod()
    with pytest.raises(HexcalError, match=r"asked for 60 poses but only 50 feasible candidates.*stroke removed"):
        plan_poses(m, 60, candidates=50)
    # a near-impossible joint angle limit leaves a handful of feasible poses of the 65536 drawn
    lim = WorkspaceLimits(base_joint_angle=np.radians(1.0))
    with pytest.raises(HexcalError, match=r"asked for 30 poses but only \d+ feasible.*base joint angle removed"):
        plan_poses(m, 30, limits=lim, candidates=5000)


@pytest.mark.parametrize("kwargs, message", [
    (dict(n=5), "at least 7"),
    (dict(n=0), "at least 1"),
    (dict(n=10, criterion="G"), "criterion"),
    (dict(n=10, box=Box(0.0, 0.0)), "half-ranges"),
    (dict(n=10, sigma_position=0.0), "sigma_position"),
])
def test_bad_requests(kwargs, message):
    n = kwargs.pop("n")
    with pytest.raises(HexcalError, match=message):
        plan_poses(precision_hexapod(), n, candidates=300, **kwargs)


# -- the command ------------------------------------------------------------------------------


LIMITS = """
[limits]
base_joint_angle = 25
platform_joint_angle = 30
leg_diameter = 8
clearance = 1
max_condition = 6
"""


def test_plan_command_writes_a_ready_plan(tmp_path, capsys):
    units = Units("mm", "deg", "XYZ")
    model_path = tmp_path / "model.toml"
    model_path.write_text(model_to_toml(precision_hexapod(), units) + LIMITS)
    out = tmp_path / "plan.csv"
    code, stdout, err = run(["plan", model_path, "--poses", 12, "-o", out, "--candidates", 1500, "--seed", 2], capsys)
    assert code == 0, err
    assert "O1" in stdout and "RMS position" in stdout and "condition" in stdout
    assert "orientation floor for 12 poses: 5.000 mdeg RMS" in " ".join(stdout.split())  # 0.01 deg * sqrt(3/12)
    table = read_table(out)
    assert table.header == ("id", "x", "y", "z", "rx", "ry", "rz", "l1", "l2", "l3", "l4", "l5", "l6")
    assert table.strings("id") == [f"P{i:02d}" for i in range(1, 13)]
    mf = read_model(model_path)
    poses = units.pose_to_si(table.numbers(["x", "y", "z", "rx", "ry", "rz"]))
    legs = table.numbers([f"l{i}" for i in range(1, 7)]) * 1e-3
    np.testing.assert_allclose(inverse_kinematics(mf.model, poses), legs, atol=1e-12)
    T = np.linalg.inv(mf.model.world_base) @ poses @ np.linalg.inv(mf.model.platform_tool)
    assert check_poses(mf.model, read_limits(mf, model_path), T).ok.all()
    assert (tmp_path / "plan.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    # once measured, the same columns make a measurement file
    assert len(read_measurements(out, units, "length")) == 12
    # the same command gives the same plan, byte for byte
    again = tmp_path / "again.csv"
    code, _, err = run(["plan", model_path, "--poses", 12, "-o", again, "--candidates", 1500, "--seed", 2], capsys)
    assert code == 0, err
    assert again.read_bytes() == out.read_bytes()
    # no silent overwrite
    code, _, err = run(["plan", model_path, "--poses", 12, "-o", out, "--candidates", 1500], capsys)
    assert code == 1 and "--force" in err
    # measure a few more: the plan file is also a leg file
    more = tmp_path / "more.csv"
    code, stdout, err = run(["plan", model_path, "--poses", 4, "-o", more, "--candidates", 1500, "--existing", out],
                            capsys)
    assert code == 0, err
    assert "+ 12 measured" in stdout and "orientation floor for 16 poses" in " ".join(stdout.split())
    extra = units.pose_to_si(read_table(more).numbers(["x", "y", "z", "rx", "ry", "rz"]))
    assert not any(np.allclose(p, e, atol=1e-9) for p in extra for e in poses)


def test_plan_command_errors_name_the_constraint(tmp_path, capsys):
    units = Units("mm", "deg", "XYZ")
    model_path = tmp_path / "model.toml"
    model_path.write_text(model_to_toml(precision_hexapod(), units) + "[limits]\nmax_condition = 1.001\n")
    code, _, err = run(["plan", model_path, "--poses", 10, "-o", tmp_path / "p.csv", "--candidates", 100], capsys)
    assert code == 1 and "singularity removed" in err and len(err.strip().splitlines()) == 1
    model_path.write_text(model_to_toml(precision_hexapod(), units) + "[limits]\nleg_diameter = -3\n")
    code, _, err = run(["plan", model_path, "--poses", 10, "-o", tmp_path / "p.csv"], capsys)
    assert code == 1 and "[limits].leg_diameter" in err and str(model_path) in err
    model_path.write_text(model_to_toml(precision_hexapod(), units))
    code, _, err = run(["plan", model_path, "--poses", 100, "-o", tmp_path / "p.csv", "--candidates", 40], capsys)
    assert code == 1 and "asked for 100 poses but only 40" in err
    assert not (tmp_path / "p.csv").exists() and not (tmp_path / "p.png").exists()


def test_criterion_and_exchange_beat_a_plain_greedy_d_pick(case):
    """The default (accuracy criterion, exchange) predicts a lower held-out error than a greedy
    D-optimal pick from the same candidates."""
    for c in case.values():
        info = c["info"]
        X = info.rows(c["pool"].poses)
        greedy_d = select_poses(X, 30, criterion="D", exchange=False)["index"]
        test = info.rows(c["test"], weighted=False)
        a_d = info.accuracy(info.information(X[greedy_d]), test)
        a = info.accuracy(info.information(info.rows(c["plans"][30].poses)), test)
        planned = combined([a.rms_position**2, a.rms_orientation**2])
        assert planned < combined([a_d.rms_position**2, a_d.rms_orientation**2])
        assert a.rms_position < a_d.rms_position


def test_encoder_models_need_more_poses():
    m = precision_hexapod().replace(readings="encoder", leg_gains=np.full(6, 1e-6))
    with pytest.raises(HexcalError, match="48 identifiable parameter combinations: plan at least 8 poses"):
        plan_poses(m, 7, candidates=200)
    plan = plan_poses(m, 10, candidates=500)
    assert plan.info.rank == 48 and plan.indices.rank == 48


def test_planned_poses_keep_the_stroke_and_joint_angle_margins(tmp_path, capsys):
    units = Units("mm", "deg", "xyz")
    m = docking_simulator()
    model_path = tmp_path / "model.toml"
    model_path.write_text(model_to_toml(m, units) + "\n[limits]\nbase_joint_angle = 14\nplatform_joint_angle = 14\n")
    stroke = m.leg_max - m.leg_min
    limit = np.radians(14)
    u_home = m.home[:3, 3] + m.platform_joints @ m.home[:3, :3].T - m.base_joints
    u_home /= np.linalg.norm(u_home, axis=1, keepdims=True)

    def margins(margin_args):
        out = tmp_path / ("plan" + "-".join(map(str, margin_args)) + ".csv")
        code, _, err = run(["plan", model_path, "--poses", 12, "-o", out, "--candidates", 600, "--seed", 1,
                            *margin_args], capsys)
        assert code == 0, err
        t = read_table(out)
        L = m.actual_lengths(t.numbers([f"l{i}" for i in range(1, 7)]) * 1e-3)
        gap = np.minimum(L - m.leg_min, m.leg_max - L) / stroke  # fraction of the stroke left, per leg
        # independent: the base joint angle from the leg vector of the commanded tool pose
        T = units.pose_to_si(t.numbers(["x", "y", "z", "rx", "ry", "rz"]))
        P = np.linalg.inv(m.world_base) @ T @ np.linalg.inv(m.platform_tool)
        legs = np.einsum("njk,ik->nij", P[:, :3, :3], m.platform_joints) + P[:, None, :3, 3] - m.base_joints
        cos = np.einsum("nij,ij->ni", legs / np.linalg.norm(legs, axis=-1, keepdims=True), u_home)
        return gap.min(), np.arccos(np.clip(cos, -1, 1)).max()

    gap, angle = margins([])  # the defaults: 2% of the stroke, 2% of the joint-angle limit
    assert gap >= 0.02 - 1e-9 and angle <= 0.98 * limit + 1e-9
    gap, angle = margins(["--stroke-margin", 10, "--joint-angle-margin", 10])
    assert gap >= 0.10 - 1e-9 and angle <= 0.90 * limit + 1e-9
    # without them the edge-seeking plan uses the room: the joint angles (which bind first here) reach
    # their limit, the legs come nearer their strokes than the 10% margin allowed
    gap, angle = margins(["--stroke-margin", 0, "--joint-angle-margin", 0])
    assert gap < 0.10 and angle > 0.99 * limit
