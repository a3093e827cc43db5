"""`hexcal validate` (with --refit-session), `hexcal calibrate --cv`, point-target files, and the
bad-input cases of the measurement files: each a one-line error naming the file, exit 1."""

import json
import tomllib

import numpy as np
import pytest
import tomli_w
from scipy.spatial.transform import Rotation

from hexcal.io.measurement_file import write_poses
from hexcal.io.model_file import read_model, write_model
from hexcal.io.units import Units
from test_measurement_types import SIGMA, SIGMA_O, TARGETS, readings, truth_state
from hexcal.targets import measure_sessions, measure_targets
from clirun import run

MM = Units("mm", "deg", "xyz")


def write_poses_file(path, data, quaternion="xyzw"):
    """A measurement file in mm with quaternion columns in the given order."""
    q = Rotation.from_matrix(data.poses[:, :3, :3]).as_quat()
    qcols = {"xyzw": [0, 1, 2, 3], "wxyz": [3, 0, 1, 2]}[quaternion]
    names = ["q" + "xyzw"[k] for k in qcols]
    lines = ["id,session,l1,l2,l3,l4,l5,l6,x,y,z," + ",".join(names)]
    for i, (pid, s) in enumerate(zip(data.ids, data.sessions)):
        vals = list(data.readings[i] * 1e3) + list(data.poses[i, :3, 3] * 1e3) + list(q[i, qcols])
        lines.append(",".join([pid, s] + [repr(float(v)) for v in vals]))
    path.write_text("\n".join(lines) + "\n")


@pytest.fixture(scope="module")
def days(tmp_path_factory):
    """A nominal model file, and two days of pose measurements with re-homing and a moved tracker."""
    d = tmp_path_factory.mktemp("days")
    nominal, truth, rng = truth_state(1000, sessions=("1", "2"))
    write_model(d / "nominal.toml", nominal, MM)
    q = readings(nominal, 90, rng)
    day1 = measure_sessions(truth, q[:60], ["1"] * 60, rng, sigma_position=SIGMA, sigma_orientation=SIGMA_O)
    day2 = measure_sessions(truth, q[60:], ["2"] * 30, rng, sigma_position=SIGMA, sigma_orientation=SIGMA_O)
    write_poses_file(d / "day1.csv", day1)
    write_poses_file(d / "day2.csv", day2, "wxyz")
    return d


def test_calibrate_then_validate_a_new_day_with_session_refit(days, tmp_path, capsys):
    sig = ["--sigma-position", SIGMA * 1e3, "--sigma-orientation", np.degrees(SIGMA_O)]
    code, out, err = run(["calibrate", days / "nominal.toml", days / "day1.csv", "--out", tmp_path / "cal",
                          "--quaternion-order", "xyzw", "--cv", 3, *sig], capsys)
    assert code == 0, err
    assert "3-fold cross-validation" in out and "rank 42" in out
    doc = json.loads((tmp_path / "cal" / "result.json").read_text())
    cv = doc["cross_validation"]
    assert [f["fold"] for f in cv["folds"]] == [1, 2, 3] and sum(len(f["test_ids"]) for f in cv["folds"]) == 60
    assert cv["pooled"]["rms_position"] < 0.05  # mm: held-out, tens of um
    assert cv["mean"]["rms_position"] == pytest.approx(np.mean([f["errors"]["rms_position"] for f in cv["folds"]]))
    assert "mean over folds: RMS position" in out
    assert doc["measurement"] == "pose" and doc["outliers"] == []

    cal = tmp_path / "cal" / "calibrated.toml"
    exported_and_compensated(cal, tmp_path, capsys)
    code, out, err = run(["validate", cal, days / "day2.csv", "--quaternion-order", "wxyz", "--nominal",
                          days / "nominal.toml", "--out", tmp_path / "v0", *sig], capsys)
    assert code == 0, err
    assert "holds session(s) 2" in err and "--refit-session" in err
    plain = json.loads((tmp_path / "v0" / "validation.json").read_text())["errors"]
    code, out, err = run(["validate", cal, days / "day2.csv", "--quaternion-order", "wxyz", "--refit-session",
                          "--nominal", days / "nominal.toml", "--out", tmp_path / "v1", *sig], capsys)
    assert code == 0, err
    assert "session parameters re-fitted" in out and "holds session" not in err
    refit = json.loads((tmp_path / "v1" / "validation.json").read_text())["errors"]
    after, before = refit["after (calibrated)"], refit["before (nominal)"]
    # a new day: without the refit the moved tracker and re-homing dominate; with it, the geometry
    # from day 1 predicts day 2 to the tens of micrometres
    assert plain["after (calibrated)"]["rms_position"] > 1.0
    assert after["rms_position"] < 0.05 and after["rms_legs"] < 0.05
    assert before["rms_position"] > 1.5 * after["rms_position"]  # the joint errors are small (0.2 mm)
    assert len(after["per_pose"]) == 30 and after["per_pose"][0]["id"] == "1"
    # cross-fitted beside it: the session refit on 4 of 5 folds of day 2, scored on the fifth
    doc = json.loads((tmp_path / "v1" / "validation.json").read_text())
    crossed = doc["cross_fitted"]["after (calibrated)"]
    assert doc["per_session"] == ["world_base", "offsets"] and crossed["k"] == 5 and len(crossed["folds"]) == 5
    assert sorted(i for f in crossed["folds"] for i in f["test_ids"]) == sorted(p["id"] for p in after["per_pose"])
    assert all(f["n_train"] == 24 for f in crossed["folds"])
    folds = [f["errors"]["rms_legs"] for f in crossed["folds"]]
    assert crossed["scatter"]["rms_legs"] == pytest.approx(np.std(folds, ddof=1))
    # 12 session parameters on 24 poses: held out, the error is larger than on the fitted poses
    assert after["rms_legs"] < crossed["pooled"]["rms_legs"] < 1.3 * after["rms_legs"]
    assert "after (calibrated), 5-fold cross-fitted, mean ± fold-to-fold scatter: RMS position" in out
    code, out, err = run(["validate", cal, days / "day2.csv", "--quaternion-order", "wxyz", "--refit-session",
                          "--cv-folds", 3, "--out", tmp_path / "v2", *sig], capsys)
    assert code == 0, err
    assert len(json.loads((tmp_path / "v2" / "validation.json").read_text())["cross_fitted"]["after (calibrated)"]
               ["folds"]) == 3
    code, out, err = run(["validate", cal, days / "day2.csv", "--quaternion-order", "wxyz", "--refit-session",
                          "--per-session", "world_base,offsets,gains", *sig], capsys)
    assert code == 1 and "per_session 'gains'" in err and "readings are lengths" in err and len(err.splitlines()) == 1


def test_points_files_calibrate_and_validate(tmp_path, capsys):
    nominal, truth, rng = truth_state(1100)
    q = readings(nominal, 60, rng)
    data = measure_targets(truth, q, rng, sigma=SIGMA, names=("A", "B", "C"))
    write_model(tmp_path / "nominal.toml", nominal, MM)
    legs = ["id," + ",".join(f"l{i}" for i in range(1, 7))] + [
        ",".join([pid] + [repr(float(v)) for v in r * 1e3]) for pid, r in zip(data.ids, data.readings)]
    (tmp_path / "legs.csv").write_text("\n".join(legs) + "\n")
    pts = ["pose_id,target,x [mm],y [mm],z [mm]"] + [
        ",".join([data.ids[i], data.targets[k]] + [repr(float(v)) for v in p * 1e3])
        for i, k, p in zip(data.pose_index, data.target_index, data.points)]
    (tmp_path / "points.csv").write_text("\n".join(pts) + "\n")
    shapes = []
    for route in ("direct", "registration"):
        code, out, err = run(["calibrate", tmp_path / "nominal.toml", tmp_path / "legs.csv", "--points",
                              tmp_path / "points.csv", "--targets-route", route, "--out", tmp_path / route,
                              "--sigma-position", SIGMA * 1e3], capsys)
        assert code == 0, err
        doc = json.loads((tmp_path / route / "result.json").read_text())
        assert set(doc["targets"]) == {"A", "B", "C"}
        assert doc["rank"] == (45 if route == "direct" else 42)
        assert doc["residuals"]["after"]["rms_orientation"] is None or route == "registration"
        p = np.array([doc["targets"][k] for k in "ABC"])
        shapes.append(np.linalg.norm(p[:, None] - p[None], axis=-1))  # distances: the same in every gauge
    true = np.linalg.norm(TARGETS[:, None] - TARGETS[None], axis=-1) * 1e3
    assert np.allclose(shapes[0], true, atol=0.02) and np.allclose(shapes[1], true, atol=0.02)
    code, out, err = run(["validate", tmp_path / "direct" / "calibrated.toml", tmp_path / "legs.csv", "--points",
                          tmp_path / "points.csv", "--out", tmp_path / "v"], capsys)
    assert code == 0, err
    after = json.loads((tmp_path / "v" / "validation.json").read_text())["errors"]["after (calibrated)"]
    assert after["rms_position"] < 0.03  # mm: the fit's own data, ~ sigma
    exported_and_compensated(tmp_path / "direct" / "calibrated.toml", tmp_path, capsys)
    code, out, err = run(["report", tmp_path / "direct"], capsys)
    assert code == 0, err
    page = (tmp_path / "direct" / "report.html").read_text()
    assert "No outlier test" in page and "this one used point targets" in page and "every pose passes" not in page
    # two poses whose readings the machine cannot assemble: said, and left out of the errors
    lines = (tmp_path / "legs.csv").read_text().splitlines()
    for k in (3, 7):
        cells = lines[k].split(",")
        lines[k] = ",".join(cells[:1] + [repr(float(c) * 0.3) for c in cells[1:]])
    (tmp_path / "far.csv").write_text("\n".join(lines) + "\n")
    code, out, err = run(["validate", tmp_path / "direct" / "calibrated.toml", tmp_path / "far.csv", "--points",
                          tmp_path / "points.csv"], capsys)
    assert code == 0, err
    assert f"forward kinematics did not converge for 2 of 60 poses ({data.ids[2]}, {data.ids[6]})" in err
    # a malformed target position is a one-line error naming the key
    doc = tomllib.loads((tmp_path / "direct" / "calibrated.toml").read_text())
    bad = tmp_path / "bad.toml"
    for entry in ([0.5, 0.02], "x", [0.5, 0.02, float("nan")]):
        doc["targets"]["A"] = entry
        bad.write_text(tomli_w.dumps(doc))
        code, out, err = run(["validate", bad, tmp_path / "legs.csv", "--points", tmp_path / "points.csv"], capsys)
        assert code == 1 and "bad.toml: [targets].A: " in err and err.count("\n") == 1, (entry, err)
        assert ("entry 3 is nan" if isinstance(entry, list) and len(entry) == 3 else "expected 3 numbers") in err


def exported_and_compensated(calibrated, tmp_path, capsys):
    """A calibration with session or target parameters still exports and compensates: the
    [calibration] record and result.json are read for the model's own parameters."""
    code, out, err = run(["export", calibrated, "--format", "linuxcnc", "-o", tmp_path / "hex.hal"], capsys)
    assert code == 0, err
    code, out, err = run(["export", calibrated, "--format", "json", "--result", calibrated.parent / "result.json",
                          "-o", tmp_path / "model.json"], capsys)
    assert code == 0, err
    doc = json.loads((tmp_path / "model.json").read_text())
    assert [p["name"] for p in doc["parameters"]][:2] == ["world_base.x", "world_base.y"]
    assert len(doc["parameters"]) == 54 and 0 < len(doc["covariance"]["names"]) <= 54
    mf = read_model(calibrated)
    home = (mf.model.world_base @ mf.model.home @ mf.model.platform_tool)[None]
    write_poses(tmp_path / "targets.csv", home, ["home"], mf.units)
    code, out, err = run(["compensate", calibrated, tmp_path / "targets.csv", "-o", tmp_path / "cmd.csv"], capsys)
    assert code == 0, err
    assert "1 reachable" in (tmp_path / "cmd.csv").read_text()


def _bad(tmp_path, capsys, model, files, extra=()):
    code, out, err = run(["calibrate", model, *files, "--out", tmp_path / "o", *extra], capsys)
    assert code == 1, (out, err)
    assert len(err.strip().splitlines()) == 1 and "Traceback" not in err
    assert not (tmp_path / "o").exists()
    return err


def _edit(src, dst, fn):
    lines = src.read_text().splitlines()
    dst.write_text("\n".join(fn(lines)) + "\n")
    return dst


def test_quaternion_not_unit_norm(days, tmp_path, capsys):
    def scale(lines):
        cells = lines[3].split(",")
        cells[-4:] = [repr(float(c) * 1.01) for c in cells[-4:]]
        return lines[:3] + [",".join(cells)] + lines[4:]
    f = _edit(days / "day1.csv", tmp_path / "q.csv", scale)
    err = _bad(tmp_path, capsys, days / "nominal.toml", [f], ["--quaternion-order", "xyzw"])
    assert f"{f}:4:" in err and "quaternion norm is 1.01" in err


def test_quaternion_order_must_be_declared_and_match_the_header(days, tmp_path, capsys):
    err = _bad(tmp_path, capsys, days / "nominal.toml", [days / "day1.csv"])
    assert "quaternion order not declared" in err and "--quaternion-order" in err
    err = _bad(tmp_path, capsys, days / "nominal.toml", [days / "day2.csv"], ["--quaternion-order", "xyzw"])
    assert "qw,qx,qy,qz" in err and "declared order is xyzw" in err


def test_mixed_units_in_the_header(days, tmp_path, capsys):
    f = _edit(days / "day1.csv", tmp_path / "mixed.csv",
              lambda lines: [lines[0].replace(",x,y,z,", ",x [mm],y [m],z [mm],")] + lines[1:])
    err = _bad(tmp_path, capsys, days / "nominal.toml", [f], ["--quaternion-order", "xyzw"])
    assert f"{f}:1:" in err and "mixed length units" in err and "'y' in m" in err


def test_duplicate_pose_ids(days, tmp_path, capsys):
    f = _edit(days / "day1.csv", tmp_path / "dup.csv", lambda lines: lines + [lines[5]])
    err = _bad(tmp_path, capsys, days / "nominal.toml", [f], ["--quaternion-order", "xyzw"])
    assert "duplicate id '5'" in err


@pytest.fixture
def point_files(tmp_path):
    nominal, truth, rng = truth_state(1200)
    q = readings(nominal, 12, rng)
    data = measure_targets(truth, q, rng, sigma=SIGMA)
    write_model(tmp_path / "nominal.toml", nominal, Units("m", "rad", "xyz"))
    legs = ["id,l1,l2,l3,l4,l5,l6"] + [",".join([p] + [repr(float(v)) for v in r]) for p, r in zip(data.ids, data.readings)]
    pts = ["pose_id,target,x,y,z"] + [",".join([data.ids[i], data.targets[k]] + [repr(float(v)) for v in p])
                                      for i, k, p in zip(data.pose_index, data.target_index, data.points)]
    (tmp_path / "legs.csv").write_text("\n".join(legs) + "\n")
    (tmp_path / "points.csv").write_text("\n".join(pts) + "\n")
    return tmp_path


def test_target_seen_in_too_few_poses(point_files, capsys):
    d = point_files
    _edit(d / "points.csv", d / "few.csv", lambda lines: lines + ["3,T9,0.01,0.02,0.2", "4,T9,0.01,0.02,0.2"])
    err = _bad(d, capsys, d / "nominal.toml", [d / "legs.csv", "--points", d / "few.csv"])
    assert "target 'T9' is seen in 2 poses" in err and "at least 3" in err


def test_pose_id_with_no_leg_readings(point_files, capsys):
    d = point_files
    _edit(d / "points.csv", d / "orphan.csv", lambda lines: lines + ["99,1,0.01,0.02,0.2"])
    err = _bad(d, capsys, d / "nominal.toml", [d / "legs.csv", "--points", d / "orphan.csv"])
    assert "orphan.csv:" in err and "pose_id '99' has no leg readings" in err


def test_pose_with_legs_but_no_target_and_duplicate_observation(point_files, capsys):
    d = point_files
    _edit(d / "points.csv", d / "missing.csv", lambda lines: [l for l in lines if not l.startswith("7,")])
    err = _bad(d, capsys, d / "nominal.toml", [d / "legs.csv", "--points", d / "missing.csv"])
    assert "legs.csv:8:" in err and "pose '7' has leg readings but no target" in err
    _edit(d / "points.csv", d / "twice.csv", lambda lines: lines + [lines[1]])
    err = _bad(d, capsys, d / "nominal.toml", [d / "legs.csv", "--points", d / "twice.csv"])
    assert "appears twice" in err


def test_rotation_matrix_that_is_not_a_rotation(days, tmp_path, capsys):
    header = "id,l1,l2,l3,l4,l5,l6,x,y,z," + ",".join(f"r{i}{j}" for i in range(1, 4) for j in range(1, 4))
    (tmp_path / "m.csv").write_text(header + "\n1,1,1,1,1,1,1,0,0,200,1,0,0,0,1,0,0,0,1.2\n")
    err = _bad(tmp_path, capsys, days / "nominal.toml", [tmp_path / "m.csv"])
    assert "m.csv:2:" in err and "not a rotation matrix" in err


def test_cv_folds_without_refit_session_is_a_usage_error(calibrated, capsys):
    """--cv-folds sets the folds of the cross-fitted session refit: without --refit-session nothing
    is fitted to the data, so the option is refused rather than silently ignored."""
    d, _ = calibrated
    code, out, err = run(["validate", d / "out" / "calibrated.toml", d / "measurements.csv", "--cv-folds", "3"], capsys)
    assert code == 2 and out == "" and "Traceback" not in err
    assert "Error: --cv-folds applies with --refit-session" in err
    code, out, err = run(["validate", d / "out" / "calibrated.toml", d / "measurements.csv"], capsys)
    assert code == 0 and "cross-fitted" not in out  # the default needs no --refit-session
