"""The solvers' stopping statuses, each produced by a fit that really stops that way, and what a
fitted calibrator and the `calibrate` command report of them."""

import json
import re

import numpy as np
import pytest

from hexcal.cli import main
from hexcal.identification import Calibrator, NormalEquations, build_problem, gauss_newton, levenberg_marquardt
from hexcal.identification.solvers import LM_STEP_TOL, STATUSES
from hexcal.io.measurement_file import write_measurements
from hexcal.io.model_file import write_model
from hexcal.io.units import Units
from hexcal.kinematics import forward_kinematics, inverse_kinematics
from hexcal.measurements import PoseMeasurements
from hexcal.paper import paper_readings
from hexcal.simulation import measure
from hexcal.workspace import Box

SP, SO = 20e-6, np.radians(0.005)


def platform_height(fk):
    """Height of the platform origin above the base plane, m."""
    return float(fk.platform[0, 2, 3])


@pytest.fixture(scope="module")
def noisy(paper_case):
    nominal, truth, _ = paper_case
    rng = np.random.default_rng(3)
    P = Box(0.3, np.radians(8)).random(nominal, 40, rng)
    return nominal, measure(truth, inverse_kinematics(nominal, P), rng, sigma_position=SP, sigma_orientation=SO)


def _start(cal, nominal, data):
    """The scaled normal equations, start state and residuals of a fit of ``cal``."""
    problem = build_problem(nominal, data, cal)
    w = np.ones(problem.residuals.n)
    eqs = NormalEquations.rescaled(problem.residuals, problem.spec, problem.free, problem.start, problem.start_eval, w)
    return eqs, problem.start, problem.start_eval, w


@pytest.mark.parametrize("method", ["lm", "paper"])
def test_converged(method, paper_case):
    nominal, truth, _ = paper_case
    data = measure(truth, paper_readings(nominal), np.random.default_rng(0))
    cal = Calibrator(method=method).fit(nominal, data)
    assert cal.status_ == "converged" and cal.converged_
    assert ("Eq. 31" in cal.message_) == (method == "paper")
    assert cal.residuals_after_.max_position < 1e-9


def test_iteration_limit(noisy):
    nominal, data = noisy
    cal = Calibrator(max_iter=2, sigma_position=SP, sigma_orientation=SO).fit(nominal, data)
    assert cal.status_ == "iteration_limit" and not cal.converged_ and cal.n_iter_ == 2
    assert "max_iter = 2" in cal.message_
    full = Calibrator(sigma_position=SP, sigma_orientation=SO).fit(nominal, data)
    assert full.status_ == "converged" and full.n_iter_ > 2
    # the limit stopped it short of the minimum: the residuals are still above the converged ones
    assert cal.residuals_after_.rms_position > full.residuals_after_.rms_position * (1 + 1e-6)
    eqs, state, ev, w = _start(Calibrator(method="paper", sigma_position=SP, sigma_orientation=SO), nominal, data)
    assert gauss_newton(eqs, state, ev, w, max_iter=1).status == "iteration_limit"


def test_damping_limit_once_rounding_is_all_that_is_left(paper_case):
    """Without the step test, LM iterates the noise-free paper case down to rounding level, where
    no step lowers the cost any more: it stops at the damping limit, not converged."""
    nominal, truth, _ = paper_case
    data = measure(truth, paper_readings(nominal), np.random.default_rng(0))
    eqs, state, ev, w = _start(Calibrator(), nominal, data)
    result = levenberg_marquardt(eqs, state, ev, w, step_tol=0.0)
    assert result.status == "damping_limit" and not result.success
    assert result.cost < 1e-20 * eqs.cost(state, ev, w)  # at the minimum to rounding level
    normal = levenberg_marquardt(eqs, state, ev, w)
    assert normal.status == "converged" and normal.n_iter < result.n_iter
    assert normal.cost < 1e-20 * eqs.cost(state, ev, w) and LM_STEP_TOL == 1e-6


def test_implicit_formulation_converges_on_the_cost_test(paper_case):
    """The implicit formulation's whitening moves with the parameters and its Jacobian leaves that
    out, so its Gauss-Newton step does not vanish at the minimum and the step test is never met.
    There no step lowers the cost while the model predicts a reduction of ~1e-10 of it: that is
    convergence on the cost test, and the fit matches the forward formulation's."""
    nominal, truth, _ = paper_case
    rng = np.random.default_rng(3)
    P = Box(0.3, np.radians(8)).random(nominal, 40, rng)
    data = measure(truth, inverse_kinematics(nominal, P), rng, sigma_position=SP, sigma_orientation=SO)
    cal = Calibrator(formulation="implicit", sigma_position=SP, sigma_orientation=SO).fit(nominal, data)
    assert cal.status_ == "converged" and cal.converged_ and "predicts a reduction" in cal.message_
    pose = Calibrator(sigma_position=SP, sigma_orientation=SO).fit(nominal, data)
    assert cal.residuals_after_.rms_position == pytest.approx(pose.residuals_after_.rms_position, rel=1e-2)


def test_step_failed_kinematics_at_the_singular_base_plane(paper_case):
    """One pose 0.5 m above the base plane is measured mirrored below it (a sign slip in z). The
    fit pulls that pose down towards the plane, where the legs lie flat (a singularity: the
    assembly mode changes there), until every trial step, however damped, would take it across:
    the iterations stop there and say so (before, this counted as converged)."""
    nominal, truth, _ = paper_case
    rng = np.random.default_rng(1)
    low = nominal.home.copy()
    low[2, 3] = 0.5
    P = np.concatenate([Box(0.3, np.radians(8)).random(nominal, 40, rng), low[None]])
    q = inverse_kinematics(truth, truth.world_base @ P @ truth.platform_tool)
    data = measure(truth, q, rng, sigma_position=SP, sigma_orientation=SO)
    poses = np.array(data.poses)
    base = np.linalg.inv(truth.world_base) @ poses[-1]
    base[2, 3] = -base[2, 3]  # the position mirrored through the base plane, the orientation kept
    poses[-1] = truth.world_base @ base
    cal = Calibrator(sigma_position=SP, sigma_orientation=SO).fit(nominal, PoseMeasurements(q, poses))
    assert cal.status_ == "step_failed_kinematics" and not cal.converged_
    assert "left the workspace" in cal.message_ and cal.excluded_ == ()
    assert np.all(np.isfinite(cal.estimate_values_))
    # the mirrored pose was pulled down towards the plane (from 0.5 m), and is still far from its measurement
    fk = forward_kinematics(cal.model_, q[-1:])
    assert fk.converged[0] and platform_height(fk) < 0.3
    assert cal.residuals_after_.position[-1] > 0.5


def test_result_json_and_summary_carry_the_status(noisy, tmp_path, capsys):
    nominal, data = noisy
    u = Units("mm", "deg", "xyz")
    write_model(tmp_path / "m.toml", nominal, u)
    write_measurements(tmp_path / "d.csv", data, u)
    for out, extra in (("ok", []), ("short", ["--max-iter", "1"])):
        with pytest.raises(SystemExit) as info:
            main([str(a) for a in ("calibrate", tmp_path / "m.toml", tmp_path / "d.csv", "--out", tmp_path / out,
                                   "--sigma-position", SP * 1e3, "--sigma-orientation", np.degrees(SO), *extra)])
        # one iteration from the nominal leaves the residuals far above the noise: the verdict fails (exit 4)
        assert info.value.code == (0 if out == "ok" else 4)
        captured = capsys.readouterr()
        stdout, stderr = " ".join(captured.out.split()), " ".join(captured.err.split())  # undo the line wrapping
        doc = json.loads((tmp_path / out / "result.json").read_text())
        assert doc["status"] in STATUSES and doc["message"]
        assert doc["converged"] == (doc["status"] == "converged")
        if out == "ok":
            assert doc["status"] == "converged" and re.search(r"iterations \d+, converged, variance factor", stdout)
            assert "(converged)" not in stdout  # the status is said once
        else:
            assert doc["status"] == "iteration_limit" and doc["iterations"] == 1
            assert re.search(r"iterations 1, NOT converged \(iteration_limit\), variance factor", stdout)
            assert "stopped before converging (iteration_limit)" in stderr
