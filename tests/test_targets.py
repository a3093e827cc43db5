"""Point targets (laser-tracker reflectors) at the edges of a calibration: starting positions from
the model's [targets] table or a --targets file, the CAD-aligned target frame, registration output
that validates, validate --nominal on point data, target parameter names and the bad inputs."""

import json
import tomllib

import numpy as np
import pytest
import tomli_w

from hexcal.errors import IdentificationError
from hexcal.frames import invert, pose_error, rigid_fit
from hexcal.identification import Calibrator
from hexcal.io.model_file import write_model
from hexcal.io.units import Units
from hexcal.kinematics import forward_kinematics
from hexcal.parameters import CalibrationState
from hexcal.simulation import measure
from hexcal.targets import measure_targets, tool_poses
from hexcal.validation import score
from test_measurement_types import SIGMA, TARGETS, readings, truth_state
from test_validate import exported_and_compensated
from clirun import run

MM = Units("mm", "deg", "xyz")
FOUR = np.vstack([TARGETS, [[0.01, 0.02, 0.06]]])  # four reflectors, off a common plane


def fit_chi2(cal, data) -> float:
    """Chi-square of the fitted state on its own point data (sigma = the calibrator's)."""
    s = cal.sigma_point or cal.sigma_position
    e = score(cal.state_, data)
    return float(np.sum(e.position**2) / s**2)


def write_point_files(d, data, scale=1e3):
    """legs.csv and points.csv (mm) of point measurements."""
    legs = ["id," + ",".join(f"l{i}" for i in range(1, 7))] + [
        ",".join([pid] + [repr(float(v)) for v in r * scale]) for pid, r in zip(data.ids, data.readings)]
    (d / "legs.csv").write_text("\n".join(legs) + "\n")
    pts = ["pose_id,target,x [mm],y [mm],z [mm]"] + [
        ",".join([data.ids[i], data.targets[k]] + [repr(float(v)) for v in p * 1e3])
        for i, k, p in zip(data.pose_index, data.target_index, data.points)]
    (d / "points.csv").write_text("\n".join(pts) + "\n")


def write_target_file(path, names, positions):
    lines = ["target,x [mm],y [mm],z [mm]"] + [",".join([k] + [repr(float(v * 1e3)) for v in p])
                                               for k, p in zip(names, positions)]
    path.write_text("\n".join(lines) + "\n")


def model_with_targets(src, dst, table):
    doc = tomllib.loads(src.read_text())
    doc["targets"] = table
    dst.write_text(tomli_w.dumps(doc))
    return dst


@pytest.fixture(scope="module")
def campaign(tmp_path_factory):
    """A nominal model (mm) and three named reflectors seen in 40 poses."""
    d = tmp_path_factory.mktemp("targets")
    nominal, truth, rng = truth_state(1600, targets=TARGETS)
    q = readings(nominal, 40, rng)
    data = measure_targets(truth, q, rng, sigma=SIGMA, names=("t1", "t2", "t3"))
    write_model(d / "nominal.toml", nominal, MM)
    write_point_files(d, data)
    return d, nominal, truth, data


def calibrate(d, capsys, out, *extra, model="nominal.toml"):
    code, stdout, err = run(["calibrate", d / model, d / "legs.csv", "--points", d / "points.csv", "--out", out,
                             "--sigma-position", SIGMA * 1e3, *extra], capsys)
    assert code == 0, err
    return json.loads((out / "result.json").read_text()), stdout, err


# -- 1. registration output validates -------------------------------------------------------------
def test_registration_route_output_validates_on_point_data(campaign, tmp_path, capsys):
    d, nominal, truth, data = campaign
    doc, out, err = calibrate(d, capsys, tmp_path / "reg", "--targets-route", "registration", "--cv", 3)
    # held-out folds are scored with the registered layout too
    assert doc["cross_validation"]["pooled"]["rms_position"] < 5 * SIGMA * 1e3
    text = (tmp_path / "reg" / "calibrated.toml").read_text()
    written = tomllib.loads(text)["targets"]
    assert set(written) == {"t1", "t2", "t3"} and written == doc["targets"]
    assert doc["targets_frame"]["frame"] == "gauge"
    assert "# The target positions are in {D}, the frame these coordinates define" in text
    assert text.index("# The target positions") < text.index("[targets]")
    code, out, err = run(["validate", tmp_path / "reg" / "calibrated.toml", d / "legs.csv", "--points", d / "points.csv",
                          "--out", tmp_path / "v"], capsys)
    assert code == 0, err
    after = json.loads((tmp_path / "v" / "validation.json").read_text())["errors"]["after (calibrated)"]
    # the fit's own points: the RMS point residual is sigma sqrt(3 (m - p) / m) per coordinate triple
    assert 0.8 * np.sqrt(3) * SIGMA * 1e3 < after["rms_position"] < 1.05 * np.sqrt(3) * SIGMA * 1e3
    # and it predicts new points of the true machine as well as the direct route does
    test_q = readings(nominal, 30, np.random.default_rng(7))
    test = measure_targets(truth, test_q, np.random.default_rng(8), sigma=0.0, names=data.targets)
    reg = Calibrator(targets_route="registration").fit(nominal, data)
    direct = Calibrator().fit(nominal, data)
    held = [float(np.sqrt(np.mean(score(c.state_, test).position ** 2))) for c in (reg, direct)]
    assert held[0] == pytest.approx(held[1], rel=0.05) and held[0] < 3 * SIGMA


# -- 2. approximate target positions start the fit ------------------------------------------------
def test_given_start_positions_converge_to_the_same_optimum(campaign):
    d, nominal, truth, data = campaign
    own = Calibrator().fit(nominal, data)
    rng = np.random.default_rng(3)
    off = rng.normal(size=(3, 3))
    start = own.targets_ + 5e-3 * off / np.linalg.norm(off, axis=1, keepdims=True)  # 5 mm off each
    given = Calibrator(targets=dict(zip(data.targets, start))).fit(nominal, data)
    # started there: the iteration-0 residuals are those of the nominal model with these targets
    first = score(CalibrationState(nominal, start), data)
    assert given.residuals_before_.rms_position == pytest.approx(first.rms_position, rel=1e-12)
    assert given.residuals_before_.rms_position > 100 * own.residuals_after_.rms_position
    assert given.converged_ and own.converged_
    assert fit_chi2(given, data) == pytest.approx(fit_chi2(own, data), rel=1e-9)
    assert given.variance_factor_ == pytest.approx(own.variance_factor_, rel=1e-9)
    assert np.allclose(given.targets_, own.targets_, atol=1e-9)


def test_model_targets_table_and_targets_file_start_the_fit(campaign, tmp_path, capsys):
    d, nominal, truth, data = campaign
    own, _, _ = calibrate(d, capsys, tmp_path / "own")
    start = np.array([own["targets"][k] for k in data.targets]) + [[5.0, 0.0, 0.0], [0.0, -5.0, 0.0], [0.0, 0.0, 5.0]]
    model_with_targets(d / "nominal.toml", tmp_path / "start.toml", {k: list(p) for k, p in zip(data.targets, start)})
    for label, extra, model in (("table", (), tmp_path / "start.toml"), ("file", ("--targets", tmp_path / "t.csv"), d / "nominal.toml")):
        write_target_file(tmp_path / "t.csv", data.targets, start * 1e-3)
        doc, out, err = calibrate(d, capsys, tmp_path / label, *extra, model=model)
        first = score(CalibrationState(nominal, start * 1e-3), data)
        assert doc["history"][0]["rmspe"] == pytest.approx(first.rms_position * 1e3, rel=1e-9), label
        assert doc["variance_factor"] == pytest.approx(own["variance_factor"], rel=1e-9), label
        assert doc["converged"]
    # the table starts the direct route only: the registration route says so
    _, _, err = calibrate(d, capsys, tmp_path / "reg", "--targets-route", "registration", model=tmp_path / "start.toml")
    assert "note: the registration route estimates the target layout" in err


# -- 3. the CAD-aligned target frame ---------------------------------------------------------------
def test_cad_frame_targets_match_the_truth_to_the_predicted_sigma():
    """CAD positions 0.2 mm off the truth (a real layout departs from its drawing): the calibrated
    targets in the CAD-aligned {D} agree with the true targets in that frame to the covariance's
    prediction, and the aligned model predicts the true tool pose of that frame to its own."""
    sq_t, var_t, chi_pose, n_pose, gauge_off = [], [], 0.0, 0, []
    for seed in range(12):
        nominal, truth, rng = truth_state(1700 + seed, targets=FOUR)
        cad = FOUR + rng.normal(0, 2e-4, FOUR.shape)
        data = measure_targets(truth, readings(nominal, 40, rng), rng, sigma=SIGMA)
        cal = Calibrator(targets=dict(zip(data.targets, cad)), targets_frame="cad").fit(nominal, data)
        Gt = rigid_fit(FOUR, cad)  # the true targets' own best fit onto the drawing: the true {D'}
        true_aligned = FOUR @ Gt[:3, :3].T + Gt[:3, 3]
        e = (cal.targets_ - true_aligned).ravel()
        cov = cal.covariance_[cal.spec_.slices()["targets"]][:, cal.spec_.slices()["targets"]]
        sq_t.append(e @ e)
        var_t.append(np.trace(cov))
        # the reported misfit is the layout's departure from the drawing (non-rigid part of the CAD error)
        assert cal.target_frame_.residuals == pytest.approx(true_aligned - cad, abs=5 * SIGMA)
        # predictions are those of the gauge frame, and the tool pose is the true {D'}
        gauge = Calibrator().fit(nominal, data)
        assert np.allclose(score(cal.state_, data).position, score(gauge.state_, data).position, atol=1e-12)
        q = readings(nominal, 4, rng)
        T_true = tool_poses(truth, q) @ invert(Gt)
        T_est = forward_kinematics(cal.model_, q).poses
        err = pose_error(T_est, T_true)
        C = cal.predicted_covariance(q)
        chi_pose += float(np.einsum("ni,nij,nj->", err, np.linalg.inv(C), err))
        n_pose += 6 * len(q)
        gauge_off.append(np.linalg.norm(pose_error(forward_kinematics(gauge.model_, q).poses, T_true)[:, :3], axis=1).max())
    ratio = np.sqrt(np.sum(sq_t) / np.sum(var_t))
    assert 0.8 <= ratio <= 1.2, ratio
    assert 0.6 <= chi_pose / n_pose <= 1.5, chi_pose / n_pose
    assert np.sqrt(np.mean(sq_t) / 12) < 2 * SIGMA  # micrometres per coordinate
    assert min(gauge_off) > 1e-4 and max(gauge_off) > 1e-3  # the gauge frame's tool is 0.1-several mm off {D'}


def test_cad_frame_on_the_command_line(campaign, tmp_path, capsys):
    d, nominal, truth, data = campaign
    write_target_file(tmp_path / "cad.csv", data.targets, TARGETS)
    gauge, _, _ = calibrate(d, capsys, tmp_path / "gauge", "--targets", tmp_path / "cad.csv")
    doc, out, err = calibrate(d, capsys, tmp_path / "cad", "--targets", tmp_path / "cad.csv", "--targets-frame", "cad")
    text = (tmp_path / "cad" / "calibrated.toml").read_text()
    assert "# The target positions are in the CAD-aligned {D}" in text
    assert "targets: in the CAD-aligned {D}" in out
    tf = doc["targets_frame"]
    assert tf["frame"] == "cad" and tf["rms"] < 0.01  # mm: the CAD positions are the true ones
    written = np.array([tomllib.loads(text)["targets"][k] for k in data.targets])
    in_gauge = np.array([gauge["targets"][k] for k in data.targets])
    assert np.max(np.abs(written - TARGETS * 1e3)) < 0.01  # um-level: compare with the drawing
    assert np.max(np.abs(in_gauge - TARGETS * 1e3)) > 0.3  # the gauge frame's rigid offset
    params = {p["name"]: p for p in doc["parameters"]}
    assert not params["platform_tool.x"]["fixed"] and params["platform_tool.x"]["std"] > 0
    assert params["target.t1.x"]["estimate"] == pytest.approx(written[0, 0], abs=1e-9)
    # the CAD positions are the true ones here: the written targets are the truth to their sigma
    std = np.array([[params[f"target.{k}.{c}"]["std"] for c in "xyz"] for k in data.targets])
    assert np.all(np.abs(written - TARGETS * 1e3) < 4 * std) and np.all(std < 0.3 * SIGMA * 1e3)
    # the two files predict the same points: validate gives the same errors
    rms = []
    for name in ("gauge", "cad"):
        code, out, err = run(["validate", tmp_path / name / "calibrated.toml", d / "legs.csv", "--points",
                              d / "points.csv", "--out", tmp_path / f"v{name}"], capsys)
        assert code == 0, err
        rms.append(json.loads((tmp_path / f"v{name}" / "validation.json").read_text())["errors"]["after (calibrated)"]
                   ["rms_position"])
    assert rms[0] == pytest.approx(rms[1], rel=1e-9)
    code, out, err = run(["report", tmp_path / "cad"], capsys)
    assert code == 0, err
    assert "CAD-aligned {D}" in (tmp_path / "cad" / "report.html").read_text()
    exported_and_compensated(tmp_path / "cad" / "calibrated.toml", tmp_path, capsys)


# -- 4. validate --nominal on point data -----------------------------------------------------------
def test_validate_nominal_on_point_data(campaign, tmp_path, capsys):
    d, nominal, truth, data = campaign
    calibrate(d, capsys, tmp_path / "cal")
    args = ["validate", tmp_path / "cal" / "calibrated.toml", d / "legs.csv", "--points", d / "points.csv"]
    code, out, err = run(args + ["--nominal", d / "nominal.toml", "--out", tmp_path / "v0"], capsys)
    assert code == 0, err
    assert "no 'before (nominal)' row" in err and "has no [targets] table" in err
    assert list(json.loads((tmp_path / "v0" / "validation.json").read_text())["errors"]) == ["after (calibrated)"]
    # with the CAD positions in the nominal model, the nominal model is scored too
    cad = model_with_targets(d / "nominal.toml", tmp_path / "cad.toml",
                             {k: list(p * 1e3) for k, p in zip(data.targets, TARGETS)})
    code, out, err = run(args + ["--nominal", cad, "--out", tmp_path / "v1"], capsys)
    assert code == 0, err
    errors = json.loads((tmp_path / "v1" / "validation.json").read_text())["errors"]
    expected = score(CalibrationState(nominal, TARGETS), data).rms_position * 1e3
    assert errors["before (nominal)"]["rms_position"] == pytest.approx(expected, rel=1e-9)
    assert errors["before (nominal)"]["rms_position"] > 10 * errors["after (calibrated)"]["rms_position"]
    assert "before (nominal)" in out and "no 'before" not in err


# -- 5. names and identifiability ------------------------------------------------------------------
def test_target_parameter_names_and_rank_per_number_of_targets(campaign):
    d, nominal, truth, data = campaign
    rng = np.random.default_rng(5)
    for K, rank in ((1, 39), (2, 42), (3, 45), (4, 48)):
        sub = truth.replace(targets=FOUR[:K])
        cal = Calibrator().fit(nominal, measure_targets(sub, readings(nominal, 40, rng), rng, sigma=SIGMA,
                                                        names=[f"t{k + 1}" for k in range(K)]))
        assert cal.rank_ == rank == 36 + 3 * K
        assert cal.names_[54:57] == ("target.t1.x", "target.t1.y", "target.t1.z")
        assert len(cal.unidentifiable_) == 12


# -- bad input -------------------------------------------------------------------------------------
@pytest.mark.parametrize("table,expected", [
    (3, "nominal-bad.toml: [targets]: expected a table of target positions"),
    ({}, "nominal-bad.toml: [targets]: empty"),
    ({"t1": [1.0, 2.0], "t2": [0, 0, 0], "t3": [0, 0, 0]}, "nominal-bad.toml: [targets].t1: expected 3 numbers"),
    ({"t1": [1.0, "x", 0], "t2": [0, 0, 0], "t3": [0, 0, 0]}, "nominal-bad.toml: [targets].t1: entry 2 is 'x'"),
    ({"t1": [0, 0, 0], "t2": [0, 0, 0], "t3": [0, 0, 0], "T9": [0, 0, 0]},
     "nominal-bad.toml: [targets].T9: no such target in"),
    ({"t1": [0, 0, 0], "t2": [0, 0, 0]}, "nominal-bad.toml: [targets]: no position for target 't3' of"),
])
def test_bad_targets_table(campaign, tmp_path, capsys, table, expected):
    d = campaign[0]
    model_with_targets(d / "nominal.toml", tmp_path / "nominal-bad.toml", table)
    code, out, err = run(["calibrate", tmp_path / "nominal-bad.toml", d / "legs.csv", "--points", d / "points.csv",
                          "--out", tmp_path / "o"], capsys)
    assert code == 1 and expected in err and len(err.strip().splitlines()) == 1, err
    assert "Traceback" not in err and not (tmp_path / "o").exists()


@pytest.mark.parametrize("lines,extra,expected", [
    (["target,x,y,z", "t1,0,0,0", "t1,1,1,1"], (), "t.csv:3: target 't1' appears twice (first on line 2)"),
    (["target,x,y", "t1,0,0"], (), "t.csv:1: missing column z"),
    (["target,x,y,z", "t1,0,0,0", "t2,0,0,0", "t3,0,0,0", "T9,0,0,0"], (), "t.csv: target 'T9': no such target in"),
    (["target,x,y,z", "t1,0,0,0"], (), "t.csv: no position for target 't2' of"),
    (["target,x,y,z", "t1,0,0,0", "t2,0,0,1"], ("--targets-frame", "cad"), "t.csv: no position for target 't3'"),
    (None, ("--targets-frame", "cad"), "--targets-frame"),
])
def test_bad_targets_file_and_frame(campaign, tmp_path, capsys, lines, extra, expected):
    d = campaign[0]
    given = ()
    if lines is not None:
        (tmp_path / "t.csv").write_text("\n".join(lines) + "\n")
        given = ("--targets", tmp_path / "t.csv")
    code, out, err = run(["calibrate", d / "nominal.toml", d / "legs.csv", "--points", d / "points.csv",
                          "--out", tmp_path / "o", *given, *extra], capsys)
    assert code == (1 if lines is not None else 2) and expected in err, err
    assert lines is None or len(err.strip().splitlines()) == 1
    assert "Traceback" not in err and not (tmp_path / "o").exists()


def test_cad_frame_needs_three_targets_off_a_line():
    nominal, truth, rng = truth_state(1800, targets=TARGETS[:2])
    data = measure_targets(truth, readings(nominal, 30, rng), rng, sigma=SIGMA)
    with pytest.raises(IdentificationError, match="at least 3 targets off a common line"):
        Calibrator(targets=dict(zip(data.targets, TARGETS[:2])), targets_frame="cad").fit(nominal, data)
    with pytest.raises(IdentificationError, match="needs the CAD positions"):
        Calibrator(targets_frame="cad").fit(nominal, data)
    poses = measure(truth.model, readings(nominal, 10, rng), rng, sigma_position=SIGMA)
    with pytest.raises(IdentificationError, match="needs point-target data"):
        Calibrator(targets={"1": TARGETS[0]}, targets_frame="cad").fit(nominal, poses)


def test_tool_poses_use_each_sessions_model_and_name_an_unknown_session():
    """Each pose through the forward kinematics of its own session's machine (shifted world frame
    and leg offsets), checked pose by pose; an unknown label is a one-line error naming it."""
    from hexcal.errors import KinematicsError

    nominal, truth, rng = truth_state(1601, sessions=("mon", "tue"))
    q = readings(nominal, 6, rng)
    sessions = ("mon", "tue", "tue", "mon", "tue", "mon")
    T = tool_poses(truth, q, sessions)
    for k, s in enumerate(sessions):
        want = forward_kinematics(truth.session_model(truth.sessions.index(s)), q[k:k + 1]).poses[0]
        np.testing.assert_allclose(T[k], want, atol=1e-12)
    assert np.abs(T[1][:3, 3] - tool_poses(truth, q[1:2])[0][:3, 3]).max() > 1e-4  # the sessions do differ
    with pytest.raises(KinematicsError, match="session 'wed' is not one of the calibrated sessions"):
        tool_poses(truth, q[:1], ["wed"])
