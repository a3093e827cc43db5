"""Measurement types: analytic Jacobians against finite differences, ranks, Cramer-Rao accuracy,
encoder gains, and the point-target routes."""

import numpy as np
import pytest

from hexcal.errors import IdentificationError, InputFileError
from hexcal.frames import skew, twist_transform
from hexcal.identification import Calibrator, prediction_errors
from hexcal.kinematics import inverse_kinematics
from hexcal.measurements import PoseMeasurements
from hexcal.model import precision_hexapod
from hexcal.parameters import CalibrationState, ParameterSpec
from hexcal.residuals import LegResiduals, PointResiduals, PoseResiduals
from hexcal.simulation import measure, random_errors
from hexcal.workspace import Box
from hexcal.targets import measure_sessions, measure_targets
from hexcal.validation import score

SIGMA = 1e-5
SIGMA_O = np.radians(0.01)
TARGETS = np.array([[0.05, 0.0, 0.01], [-0.03, 0.04, 0.012], [-0.02, -0.045, 0.008]])


def truth_state(seed, targets=TARGETS, sessions=("1",), gains=False):
    rng = np.random.default_rng(seed)
    nominal = precision_hexapod()
    if gains:
        nominal = nominal.replace(readings="encoder", leg_gains=np.full(6, 1e-5),
                                  leg_offsets=nominal.home_lengths - 1e-5 * 2e4)
    spec = ParameterSpec.for_model(nominal)
    y = random_errors(nominal, rng, joint=2e-4, offset=2e-4, frame_position=1e-3, frame_angle=2e-3,
                      gain=1e-3 if gains else 0.0, spec=spec)
    truth = spec.apply(nominal, y)
    S = len(sessions)
    world = np.stack([np.eye(4)] + [twist_transform(rng.normal(0, [2e-3] * 3 + [3e-3] * 3)) for _ in range(S - 1)])
    offsets = np.vstack([np.zeros(6)] + [rng.normal(0, 5e-4, 6) for _ in range(S - 1)])
    return nominal, CalibrationState(truth, targets, tuple(sessions), world, offsets), rng


def readings(nominal, n, rng):
    plat = Box(0.01, np.radians(3)).random(nominal, n, rng)
    return inverse_kinematics(nominal, nominal.world_base @ plat @ nominal.platform_tool)


def _fd_check(problem, spec, state, step=1e-7):
    ev = problem.evaluate(state)
    J = problem.jacobian(spec, state, ev, 0, problem.n)
    Jfd = np.zeros_like(J)
    for k in range(spec.size):
        e = np.zeros(spec.size)
        e[k] = step * (1e-5 if spec.units[k] == "gain" else 1.0)  # gains are m per count
        step_k = e[k]
        rp = problem.evaluate(spec.apply(state, e), ev).r
        rm = problem.evaluate(spec.apply(state, -e), ev).r
        Jfd[:, k] = -(rp - rm) / (2 * step_k)  # r = measured - predicted
    scale = np.abs(Jfd).max(axis=0) + 1e-12
    return np.max(np.abs(J - Jfd) / scale)


@pytest.mark.parametrize("kind", ["pose", "implicit", "points"])
def test_jacobians_match_finite_differences_with_sessions_gains_and_targets(kind):
    nominal, truth, rng = truth_state(1, sessions=("a", "b"), gains=True)
    truth = truth.replace(session_gains=np.vstack([np.zeros(6), rng.normal(0, 1e-8, 6)]))
    q = readings(nominal, 8, rng)
    sessions = ["a", "b"] * 4
    points = kind == "points"
    spec = ParameterSpec.for_model(nominal, targets=("1", "2", "3") if points else (), sessions=("a", "b"),
                                   per_session=("world_base", "offsets", "gains"))
    assert spec.names[-1] == "session.b.leg6.gain_shift" and spec.units[-1] == "gain"
    if points:
        data = measure_targets(truth, q, rng, sessions=sessions)
        problem = PointResiduals(data, ("a", "b"), 1e-5)
        state = truth
    else:
        data = measure_sessions(truth, q, sessions, rng)
        cls = PoseResiduals if kind == "pose" else LegResiduals
        problem = cls(data, ("a", "b"), 1e-5, 1e-4)
        state = truth.replace(targets=np.zeros((0, 3)))
    assert _fd_check(problem, spec, state) < 1e-5


def _rank(nominal, data, **kw):
    return Calibrator(**kw).fit(nominal, data)


def test_ranks_match_theory():
    nominal, truth, rng = truth_state(2)
    q = readings(nominal, 60, rng)
    one = _rank(nominal, measure_targets(truth.replace(targets=TARGETS[:1]), q, rng, sigma=SIGMA))
    three = _rank(nominal, measure_targets(truth, q, rng, sigma=SIGMA))
    pose = _rank(nominal, measure(truth.model, q, rng, sigma_position=SIGMA, sigma_orientation=SIGMA_O))
    # one target: 54 + 3 parameters, T_D^A held (6), the base gauge (6) and the platform gauge,
    # which now moves the target with the platform joints (6), are lost: 39 = 54 + 3 - 6 - 12
    assert (len(one.names_), int((~one.fixed_).sum()), one.rank_) == (57, 51, 39)
    assert (len(three.names_), three.rank_) == (63, 45)  # 54 + 9 - 6 - 12 = 36 + 3K
    assert pose.rank_ == 42
    for cal in (one, three):
        kinds = [u["description"].split(":")[0] for u in cal.unidentifiable_]
        assert kinds.count("rigid motion of {B} against the base joints (absorbed by world_base)") == 6
        assert kinds.count("rigid motion of {D} against the platform joints (absorbed by the targets)") == 6
        assert len(kinds) == 12
        assert np.all(np.isfinite(cal.std_[cal.identifiable_]))


def _point_truth_data(truth, q, targets):
    return measure_targets(truth.replace(targets=targets), q, np.random.default_rng(0), sigma=0.0)


def _point_prediction_variance(cal, test):
    """Mean over observations of trace(J Cov J^T) for the held-out target positions."""
    problem = PointResiduals(test, cal.state_.sessions, 1.0)
    ev = problem.evaluate(cal.state_)
    J = problem.jacobian(cal.spec_, cal.state_, ev, 0, problem.n).reshape(-1, 3, cal.spec_.size)
    return np.mean(np.einsum("nip,pq,niq->n", J, cal.covariance_, J))


@pytest.mark.parametrize("route,targets", [("direct", TARGETS[:1]), ("direct", TARGETS), ("registration", TARGETS)])
def test_point_routes_reach_cramer_rao_held_out_accuracy(route, targets):
    mse, crb = [], []
    for seed in range(12):
        nominal, truth, rng = truth_state(100 + seed, targets=targets)
        data = measure_targets(truth, readings(nominal, 40, rng), rng, sigma=SIGMA)
        cal = Calibrator(targets_route=route).fit(nominal, data)
        test_q = readings(nominal, 50, rng)
        test = _point_truth_data(truth, test_q, targets)
        if route == "registration":
            # the model predicts the pose of the registered constellation frame, whose target
            # positions the state carries; the bound comes from the pose covariance:
            # a point p_k of {D} moves by R (v - [p_k]x w), so E|e|^2 = tr(A_k C A_k^T)
            assert np.array_equal(cal.state_.targets, cal.registration_.targets)
            err = score(cal.state_, test)
            C = cal.predicted_covariance(test_q)
            A = np.concatenate([np.broadcast_to(np.eye(3), (len(targets), 3, 3)),
                                -skew(cal.registration_.targets)], axis=2)
            crb.append(np.mean(np.einsum("kia,nab,kib->nk", A, C, A)))
        else:
            err = score(cal.state_, test)
            crb.append(_point_prediction_variance(cal, test))
        mse.append(np.mean(err.position**2))
    ratio = np.sqrt(np.mean(mse) / np.mean(crb))
    assert 0.85 <= ratio <= 1.15, ratio


def test_full_pose_route_reaches_cramer_rao_held_out_accuracy():
    mse, crb = [], []
    for seed in range(12):
        nominal, truth, rng = truth_state(200 + seed)
        data = measure(truth.model, readings(nominal, 40, rng), rng, sigma_position=SIGMA, sigma_orientation=SIGMA_O)
        cal = Calibrator(sigma_position=SIGMA, sigma_orientation=SIGMA_O).fit(nominal, data)
        tq = readings(nominal, 50, rng)
        err, _ = prediction_errors(cal.model_, measure(truth.model, tq, rng))
        cov = cal.predicted_covariance(tq)
        mse.append(np.mean(err.position**2))
        crb.append(np.mean(np.trace(cov[:, :3, :3], axis1=1, axis2=2)))
    ratio = np.sqrt(np.mean(mse) / np.mean(crb))
    assert 0.85 <= ratio <= 1.15, ratio


def test_encoder_gains_are_recovered_within_their_sigma():
    z = []
    for seed in range(10):
        nominal, truth, rng = truth_state(300 + seed, gains=True)
        data = measure(truth.model, readings(nominal, 40, rng), rng, sigma_position=SIGMA, sigma_orientation=SIGMA_O)
        cal = Calibrator(sigma_position=SIGMA, sigma_orientation=SIGMA_O).fit(nominal, data)
        g = cal.spec_.slices()["gains"]
        assert cal.names_[g][0] == "leg1.gain" and cal.identifiable_[g].all()
        z.append((cal.model_.leg_gains - truth.model.leg_gains) / cal.std_[g])
    z = np.array(z)
    assert np.all(np.abs(z) < 4.0)
    assert 0.75 <= np.sqrt(np.mean(z**2)) <= 1.25, np.sqrt(np.mean(z**2))


def test_implicit_and_forward_formulations_agree_on_the_same_data():
    nominal, truth, rng = truth_state(400)
    data = measure(truth.model, readings(nominal, 60, rng), rng, sigma_position=SIGMA, sigma_orientation=SIGMA_O)
    fwd = Calibrator(sigma_position=SIGMA, sigma_orientation=SIGMA_O).fit(nominal, data)
    imp = Calibrator(sigma_position=SIGMA, sigma_orientation=SIGMA_O, formulation="implicit").fit(nominal, data)
    assert imp.kind_ == "legs" and fwd.kind_ == "pose" and imp.rank_ == fwd.rank_ == 42
    tq = readings(nominal, 100, rng)
    test = measure(truth.model, tq, rng)
    e_f, e_i = prediction_errors(fwd.model_, test)[0], prediction_errors(imp.model_, test)[0]
    cov = fwd.predicted_covariance(tq)
    floor = np.sqrt(np.mean(np.trace(cov[:, :3, :3], axis1=1, axis2=2)))
    # to first order the two estimators coincide (same information); both sit at the bound
    assert e_f.rms_position < 1.3 * floor and e_i.rms_position < 1.3 * floor
    assert abs(imp.variance_factor_ - fwd.variance_factor_) < 0.1 * fwd.variance_factor_


def test_pose_columns_quaternion_and_matrix_give_the_same_fit(tmp_path):
    from hexcal.io.measurement_file import read_measurements, write_measurements
    from hexcal.io.units import Units
    from scipy.spatial.transform import Rotation

    nominal, truth, rng = truth_state(500)
    data = measure(truth.model, readings(nominal, 30, rng), rng, sigma_position=SIGMA, sigma_orientation=SIGMA_O)
    units = Units("mm", "deg", "xyz")
    euler = tmp_path / "euler.csv"
    write_measurements(euler, data, units)
    text = euler.read_text().splitlines()
    header = text[0].split(",")
    rows = [r.split(",") for r in text[1:]]
    R = data.poses[:, :3, :3]
    qx = Rotation.from_matrix(R).as_quat()  # x, y, z, w
    base_cols = header.index("rx")
    wxyz = tmp_path / "wxyz.csv"
    wxyz.write_text(",".join(header[:base_cols] + ["qw", "qx", "qy", "qz"]) + "\n" + "\n".join(
        ",".join(r[:base_cols] + [repr(float(v)) for v in q[[3, 0, 1, 2]]]) for r, q in zip(rows, qx)) + "\n")
    mat = tmp_path / "matrix.csv"
    mat.write_text(",".join(header[:base_cols] + [f"r{i}{j}" for i in range(1, 4) for j in range(1, 4)]) + "\n" + "\n".join(
        ",".join(r[:base_cols] + [repr(float(v)) for v in m.ravel()]) for r, m in zip(rows, R)) + "\n")
    a = read_measurements(euler, units)
    b = read_measurements(wxyz, units, quaternion="wxyz")
    c = read_measurements(mat, units)
    assert np.allclose(a.poses, data.poses, atol=1e-12)
    assert np.allclose(b.poses, data.poses, atol=1e-12) and np.allclose(c.poses, data.poses, atol=1e-12)
    assert isinstance(b, PoseMeasurements)
    # one annotated column sets the file's length unit, over the caller's; encoder counts take no unit
    header[header.index("l1")] = "l1 [mm]"
    mm = tmp_path / "mm.csv"
    mm.write_text(",".join(header) + "\n" + "\n".join(",".join(r) for r in rows) + "\n")
    np.testing.assert_allclose(read_measurements(mm, Units("m", "deg", "xyz")).readings, data.readings, atol=1e-12)
    with pytest.raises(InputFileError, match=r"mm.csv:1: column 'l1': the model reads encoder counts"):
        read_measurements(mm, units, "encoder")


def test_registration_fit_residuals_point_at_a_knocked_target():
    from hexcal.measurements import PointMeasurements
    from hexcal.registration import register_points

    nominal, truth, rng = truth_state(510, targets=np.vstack([TARGETS, [[0.0, 0.0, 0.03]]]))
    data = measure_targets(truth, readings(nominal, 30, rng), rng, sigma=SIGMA)
    pts = np.array(data.points)
    pts[(data.pose_index == 7) & (data.target_index == 1)] += [0.0, 3e-4, 0.0]  # 0.3 mm knock
    knocked = PointMeasurements(data.readings, data.ids, data.pose_index, data.target_index, pts, data.targets)
    reg = register_points(knocked, SIGMA)
    assert reg.suspect() == ("8",)
    assert np.all(reg.dof == 6) and np.median(reg.chi2) < 10  # chi-square with 3 x 4 - 6 = 6 dof
    # three targets 50 um off a line, measured with 10 um noise: not registrable, said so
    line = np.array([[-0.05, 0.0, 0.01], [0.0, 0.00005, 0.01], [0.05, 0.0, 0.01]])
    nominal, truth, rng = truth_state(511, targets=line)
    flat = measure_targets(truth, readings(nominal, 10, rng), rng, sigma=SIGMA)
    with pytest.raises(IdentificationError, match=r"pose '1': its targets are \(nearly\) collinear"):
        register_points(flat, SIGMA)
