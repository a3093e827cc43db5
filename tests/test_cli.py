"""The command line: every command on mm/deg intrinsic files and on m/rad extrinsic files gives the
same results; bad input gives one line naming the file and line or key, exit 1, inputs untouched."""

import hashlib
import json
import math
import os
import signal
from pathlib import Path

import numpy as np
import pytest

from hexcal.cli import main
from hexcal.cli.common import interrupt_between_chunks
from hexcal.io.model_file import read_model, write_model
from hexcal.io.tables import LEG_COLUMNS, read_table
from hexcal.io.units import Units
from hexcal.model import docking_simulator
from clirun import run

CONVENTIONS = {"si": Units("m", "rad", "xyz"), "mm": Units("mm", "deg", "ZYX")}


def digest(path):
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


@pytest.fixture(scope="module")
def campaigns(tmp_path_factory):
    """The same simulated campaign written in both conventions."""
    out = {}
    for key, u in CONVENTIONS.items():
        d = tmp_path_factory.mktemp(key)
        with pytest.raises(SystemExit) as info:
            main(["simulate", "--poses", "30", "--seed", "7", "--sigma-position", str(2e-5 / u.length_scale),
                  "--sigma-orientation", str(np.radians(0.005) / u.angle_scale), "--length-unit", u.length,
                  "--angle-unit", u.angle, "--euler", u.euler, "--out", str(d)])
        assert info.value.code == 0
        out[key] = d
    return out


def test_calibrate_same_results_in_both_conventions(campaigns, capsys, tmp_path):
    docs = {}
    for key, d in campaigns.items():
        before = digest(d / "measurements.csv"), digest(d / "nominal.toml")
        code, out, err = run(["calibrate", d / "nominal.toml", d / "measurements.csv", "--out", tmp_path / key,
                              "--sigma-position", 2e-5 / CONVENTIONS[key].length_scale,
                              "--sigma-orientation", np.radians(0.005) / CONVENTIONS[key].angle_scale], capsys)
        assert code == 0, err
        assert "rank 42" in out
        assert (digest(d / "measurements.csv"), digest(d / "nominal.toml")) == before
        docs[key] = json.loads((tmp_path / key / "result.json").read_text())
        read_model(tmp_path / key / "calibrated.toml")  # feeds back into every command
    si, mm = docs["si"], docs["mm"]
    for k in ("n_poses", "n_parameters", "rank", "iterations", "converged"):
        assert si[k] == mm[k]
    assert si["rank"] == 42 and si["n_parameters"] == 54 and si["n_poses"] == 30
    assert [h["iteration"] for h in si["history"]] == list(range(len(si["history"])))
    for a, b in zip(si["parameters"], mm["parameters"]):
        s = 1e-3 if a["unit"] == "m" else math.pi / 180
        assert a["name"] == b["name"] and b["unit"] in ("mm", "deg")
        # identical up to rounding of the unit conversion, amplified at most by the conditioning
        assert b["estimate"] * s == pytest.approx(a["estimate"], rel=1e-12, abs=1e-6 * a["std"])
        assert b["std"] * s == pytest.approx(a["std"], rel=1e-6)
    assert mm["residuals"]["after"]["rms_position"] * 1e-3 == pytest.approx(si["residuals"]["after"]["rms_position"], rel=1e-9)
    assert set(si["residuals"]["before"]) >= {"rms_position", "max_position", "rms_orientation", "max_orientation"}
    assert si["units"] == {"length": "m", "angle": "rad", "euler": "xyz"}
    # the calibrated models predict the same poses
    a, b = read_model(tmp_path / "si" / "calibrated.toml").model, read_model(tmp_path / "mm" / "calibrated.toml").model
    assert np.allclose(a.base_joints, b.base_joints, atol=1e-12) and np.allclose(a.world_base, b.world_base, atol=1e-12)


def test_ik_fk_same_results_in_both_conventions(campaigns, capsys, tmp_path):
    legs = {}
    for key, d in campaigns.items():
        u = CONVENTIONS[key]
        poses = tmp_path / f"poses-{key}.csv"
        code, _, err = run(["fk", d / "truth.toml", d / "measurements.csv", "-o", poses], capsys)
        assert code == 0, err
        code, _, err = run(["ik", d / "truth.toml", poses, "-o", tmp_path / f"legs-{key}.csv"], capsys)
        assert code == 0, err
        q = read_table(tmp_path / f"legs-{key}.csv").numbers(LEG_COLUMNS)
        q0 = read_table(d / "measurements.csv").numbers(LEG_COLUMNS)
        assert np.max(np.abs(q - q0)) * u.length_scale < 1e-11  # fk then ik gives the readings back
        legs[key] = q * u.length_scale
    assert np.allclose(legs["si"], legs["mm"], atol=1e-11)


def test_output_folder_is_not_clobbered(campaigns, capsys, tmp_path):
    d = campaigns["si"]
    args = ["calibrate", d / "nominal.toml", d / "measurements.csv", "--out", tmp_path / "o"]
    assert run(args, capsys)[0] == 0
    stamp = digest(tmp_path / "o" / "result.json")
    code, _, err = run(args, capsys)
    assert code == 1 and "--force" in err and digest(tmp_path / "o" / "result.json") == stamp
    assert run(args + ["--force"], capsys)[0] == 0


def test_demo_runs(capsys, tmp_path):
    code, out, err = run(["demo", "--out", tmp_path], capsys)
    assert code == 0, err
    assert "rank of the 54-parameter identification Jacobian: 42" in out
    doc = json.loads((tmp_path / "paper-noise-free" / "result.json").read_text())
    assert doc["rank"] == 42 and doc["iterations"] <= 6 and doc["history"][-1]["rmspe"] < 1e-9
    for case in ("paper-noise-free", "tracker-noise"):  # both calibrated models feed compensate / export
        cal = tmp_path / case / "calibrated.toml"
        assert read_model(cal).raw["calibration"]["n_poses"] == (9 if case == "paper-noise-free" else 40)
        assert run(["export", cal, "--format", "json", "-o", tmp_path / f"{case}.json"], capsys)[0] == 0


# -- bad input ---------------------------------------------------------------------------------

def model_text(**replace):
    """A valid model file (m, deg, xyz), with sections replaced by raw TOML text."""
    path_text = {
        "units": 'length = "m"\nangle = "deg"\neuler = "xyz"',
        "joints": None,
        "home": "pose = [0.0, 0.0, 4.0, 0.0, 0.0, 0.0]",
    }
    m = docking_simulator()
    rows = lambda a: "[" + ", ".join("[" + ", ".join(repr(float(v)) for v in r) + "]" for r in a) + "]"  # noqa: E731
    path_text["joints"] = f"base = {rows(m.base_joints)}\nplatform = {rows(m.platform_joints)}"
    path_text.update(replace)
    return "\n".join(f"[{k}]\n{v}" for k, v in path_text.items()) + "\n"


GOOD_CSV = "id,l1,l2,l3,l4,l5,l6,x,y,z,rx,ry,rz\n"


@pytest.fixture
def good_files(tmp_path):
    model = tmp_path / "model.toml"
    model.write_text(model_text())
    d = tmp_path / "sim"
    with pytest.raises(SystemExit):
        main(["simulate", "--model", str(model), "--poses", "12", "--seed", "1", "--out", str(d)])
    return model, d / "measurements.csv"


def joint_rows(n):
    m = docking_simulator()
    rows = np.vstack([m.base_joints] * 2)[:n]
    return "[" + ", ".join("[" + ", ".join(repr(float(v)) for v in r) + "]" for r in rows) + "]"


BAD_MODELS = {
    "missing joint row": (lambda: model_text(joints=f"base = {joint_rows(5)}\nplatform = {joint_rows(6)}"),
                          "[joints].base: expected 6 rows of 3 numbers, got 5 entries"),
    "extra joint row": (lambda: model_text(joints=f"base = {joint_rows(6)}\nplatform = {joint_rows(7)}"),
                        "[joints].platform: expected 6 rows of 3 numbers, got 7 entries"),
    "non-numeric": (lambda: model_text(home='pose = [0.0, 0.0, "four", 0.0, 0.0, 0.0]'), "[home].pose: entry 3 is 'four', not a number"),
    "non-finite": (lambda: model_text(home="pose = [0.0, 0.0, nan, 0.0, 0.0, 0.0]"), "[home].pose: entry 3 is nan, not a finite number"),
    "unknown length unit": (lambda: model_text(units='length = "inch"'), "[units]: unknown length unit 'inch'"),
    "unknown angle unit": (lambda: model_text(units='angle = "grad"'), "[units]: unknown angle unit 'grad'"),
    "unknown euler": (lambda: model_text(units='euler = "xyq"'), "[units]: unknown euler sequence 'xyq'"),
    "missing home": (lambda: model_text(home=""), "[home].pose: missing"),
    "misspelt home key": (lambda: model_text(home="pse = [0.0, 0.0, 4.0, 0.0, 0.0, 0.0]"),
                          "[home].pse: unknown key (did you mean pose?); expected one of pose"),
    "not toml": (lambda: "joints = [1, 2\n", "not valid TOML"),
}


@pytest.mark.parametrize("case", sorted(BAD_MODELS))
def test_bad_model_file(case, good_files, tmp_path, capsys):
    text, message = BAD_MODELS[case]
    bad = tmp_path / "bad.toml"
    bad.write_text(text())
    before = digest(bad)
    code, out, err = run(["calibrate", bad, good_files[1], "--out", tmp_path / "o"], capsys)
    assert code == 1
    assert err.strip() == f"hexcal: error: {bad}: {message}" or (message in err and str(bad) in err)
    assert len(err.strip().splitlines()) == 1 and "Traceback" not in err
    assert digest(bad) == before and not (tmp_path / "o").exists()


BAD_CSV = {
    "missing columns": ("id,l1,l2,l3,l4,l5,x,y,z,rx,ry,rz\na,1,2,3,4,5,0,0,4,0,0,0\n", ":1: missing column l6 (leg readings)"),
    "non-numeric": (GOOD_CSV + "a,4,4,4,4,4,4,0,0,4,0,0,0\nb,4,4,four,4,4,4,0,0,4,0,0,0\n", ":3: column 'l3': 'four' is not a number"),
    "non-finite": (GOOD_CSV + "# comment\na,4,4,4,4,4,inf,0,0,4,0,0,0\n", ":3: column 'l6': 'inf' is not a finite number"),
    "short row": (GOOD_CSV + "a,4,4,4,4,4,4,0,0,4,0,0\n", ":2: expected 13 values as in the header, got 12"),
    "no header": ("4,4,4,4,4,4,0,0,4,0,0,0\n", ":1: the first row holds numbers: a header row naming the columns is required"),
    "empty": ("", "empty file"),
    "duplicate id": (GOOD_CSV + "a,4,4,4,4,4,4,0,0,4,0,0,0\na,4,4,4,4,4,4,0,0,4,0,0,0\n", ":3: duplicate id 'a' (first on line 2)"),
}


@pytest.mark.parametrize("case", sorted(BAD_CSV))
def test_bad_measurement_file(case, good_files, tmp_path, capsys):
    text, message = BAD_CSV[case]
    bad = tmp_path / "bad.csv"
    bad.write_text(text)
    before = digest(bad)
    code, _, err = run(["calibrate", good_files[0], bad, "--out", tmp_path / "o"], capsys)
    assert code == 1 and f"{bad}{message}" in err or (code == 1 and message in err and str(bad) in err)
    assert len(err.strip().splitlines()) == 1 and "Traceback" not in err
    assert digest(bad) == before and not (tmp_path / "o").exists()


def test_unreachable_poses_are_listed_and_excluded(good_files, tmp_path, capsys):
    model, meas = good_files
    text = meas.read_text().rstrip("\n").splitlines()
    header = [t for t in text if not t.startswith("#")][0].split(",")
    row = ["far"] + ["0.1"] * 6 + ["0", "0", "4", "0", "0", "0"]
    order = {n: v for n, v in zip(["id", "l1", "l2", "l3", "l4", "l5", "l6", "x", "y", "z", "rx", "ry", "rz"], row)}
    bad = tmp_path / "with-unreachable.csv"
    bad.write_text("\n".join(text + [",".join(order[h] for h in header)]) + "\n")
    code, out, err = run(["calibrate", model, bad, "--out", tmp_path / "o"], capsys)
    assert code == 0
    assert "1 poses excluded" in err and "far" in err
    assert json.loads((tmp_path / "o" / "result.json").read_text())["excluded"] == ["far"]


def test_too_few_poses(good_files, tmp_path, capsys):
    model, meas = good_files
    lines = meas.read_text().splitlines()
    data = [t for t in lines if not t.startswith("#")]
    few = tmp_path / "few.csv"
    few.write_text("\n".join(data[:7]) + "\n")  # header + 6 poses
    code, _, err = run(["calibrate", model, few, "--out", tmp_path / "o"], capsys)
    assert code == 1 and "measure at least 7 poses" in err


def test_usage_error_exit_code(capsys):
    code, _, err = run(["calibrate"], capsys)
    assert code == 2 and "Missing argument" in err


def test_model_file_round_trip(tmp_path):
    m = docking_simulator()
    for u in CONVENTIONS.values():
        write_model(tmp_path / "m.toml", m, u)
        back = read_model(tmp_path / "m.toml")
        assert back.units == u
        for name in ("base_joints", "platform_joints", "world_base", "platform_tool", "home", "leg_min", "leg_max"):
            assert np.allclose(getattr(back.model, name), getattr(m, name), atol=1e-12)


def test_simulate_with_given_truth_and_actuator_sets(campaigns, capsys, tmp_path):
    d = campaigns["mm"]
    code, _, err = run(["simulate", "--model", d / "nominal.toml", "--truth", d / "truth.toml", "--legs", d / "measurements.csv",
                        "--out", tmp_path / "again"], capsys)
    assert code == 0, err
    a = read_table(d / "measurements.csv")
    b = read_table(tmp_path / "again" / "measurements.csv")
    assert np.array_equal(a.numbers(LEG_COLUMNS), b.numbers(LEG_COLUMNS))
    # noise-free now: the poses are the truth's forward kinematics of the same legs (mm, deg)
    assert np.allclose(a.numbers(["x", "y", "z"]), b.numbers(["x", "y", "z"]), atol=0.2)
    truth = read_model(d / "truth.toml").model
    from hexcal.kinematics import forward_kinematics

    T = forward_kinematics(truth, b.numbers(LEG_COLUMNS) * 1e-3).poses
    assert np.allclose(T[:, :3, 3] * 1e3, b.numbers(["x", "y", "z"]), atol=1e-9)


def test_outputs_are_byte_identical_across_runs(campaigns, capsys, tmp_path):
    d = campaigns["mm"]
    for k in ("a", "b"):
        code, _, err = run(["calibrate", d / "nominal.toml", d / "measurements.csv", "--out", tmp_path / k], capsys)
        assert code == 0, err
    assert (tmp_path / "a" / "calibrated.toml").read_bytes() == (tmp_path / "b" / "calibrated.toml").read_bytes()
    # result.json: the same bytes but for its provenance date, the time of the run to the second
    a, b = ((tmp_path / k / "result.json").read_bytes().split(b"\n") for k in ("a", "b"))
    differ = [(x, y) for x, y in zip(a, b) if x != y]
    assert len(a) == len(b) and all(x.lstrip().startswith(b'"date": "') and y.lstrip().startswith(b'"date": "')
                                    for x, y in differ), differ


def test_internal_error_gives_exit_3_a_hint_and_a_log(campaigns, capsys, tmp_path, monkeypatch):
    import hexcal.identification

    def boom(self, *a, **k):
        raise RuntimeError("planted failure")

    monkeypatch.setattr(hexcal.identification.Calibrator, "fit", boom)
    monkeypatch.chdir(tmp_path)
    d = campaigns["si"]
    code, _, err = run(["calibrate", d / "nominal.toml", d / "measurements.csv", "--out", tmp_path / "o"], capsys)
    assert code == 3
    assert "internal error" in err and "please report it" in err and "Traceback" not in err
    logs = list(tmp_path.glob("hexcal-crash-*.log"))
    assert len(logs) == 1 and "planted failure" in logs[0].read_text() and "Traceback" in logs[0].read_text()
    assert not (tmp_path / "o").exists()


def test_ctrl_c_is_deferred_to_the_next_chunk_and_a_second_one_stops_at_once():
    outer = signal.signal(signal.SIGINT, signal.default_int_handler)  # as in a terminal, even in a background job
    try:
        _deferred_ctrl_c()
    finally:
        signal.signal(signal.SIGINT, outer)


def _deferred_ctrl_c():
    before = signal.getsignal(signal.SIGINT)
    done = []
    with pytest.raises(KeyboardInterrupt):
        with interrupt_between_chunks() as checkpoint:
            checkpoint()  # nothing pending: no-op
            os.kill(os.getpid(), signal.SIGINT)
            done.append("rest of the chunk")  # the first Ctrl-C does not stop the chunk...
            checkpoint()  # ...but the next checkpoint does
            done.append("next chunk")
    assert done == ["rest of the chunk"]
    with pytest.raises(KeyboardInterrupt):
        with interrupt_between_chunks():
            os.kill(os.getpid(), signal.SIGINT)
            os.kill(os.getpid(), signal.SIGINT)  # the second one raises right here
            done.append("never")
    assert done == ["rest of the chunk"]
    assert signal.getsignal(signal.SIGINT) is before  # the previous handler is back
    with pytest.raises(KeyboardInterrupt):  # a Ctrl-C after the last checkpoint is not lost
        with interrupt_between_chunks():
            os.kill(os.getpid(), signal.SIGINT)
            done.append("after the last chunk")
    assert done == ["rest of the chunk", "after the last chunk"]
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # an ignored SIGINT (nohup) stays ignored
    try:
        with interrupt_between_chunks() as checkpoint:
            os.kill(os.getpid(), signal.SIGINT)
            checkpoint()
        assert signal.getsignal(signal.SIGINT) is signal.SIG_IGN
    finally:
        signal.signal(signal.SIGINT, before)


def test_model_files_are_compact_and_round_trip(tmp_path):
    """One line per pose and per joint, no -0.0, and the same numbers read back."""
    import tomllib

    from hexcal.io.model_file import model_to_toml, read_model
    from hexcal.io.units import Units
    from hexcal.model import docking_simulator

    model = docking_simulator()
    offset = np.eye(4)
    offset[:3, 3] = -0.0
    text = model_to_toml(model.replace(world_base=offset), Units("mm", "deg", "xyz"))
    assert "-0.0" not in text and len(text.splitlines()) < 45 and max(map(len, text.splitlines())) <= 100
    assert "pose = [0.0, 0.0, 4000.0, 0.0, 0.0, 0.0]" in text
    assert sum(line.startswith("    [") for line in text.splitlines()) == 12  # six joints in each table
    (tmp_path / "m.toml").write_text(text)
    back = read_model(tmp_path / "m.toml").model
    np.testing.assert_allclose(back.base_joints, model.base_joints, rtol=1e-15)
    np.testing.assert_allclose(back.platform_joints, model.platform_joints, rtol=1e-15)
    assert tomllib.loads(text)["legs"]["max"] == [float(v * 1e3) for v in model.leg_max]
