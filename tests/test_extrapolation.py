"""Extrapolation flags: the [calibration] record keeps the box spanned by the measured poses;
`compensate` marks the rows outside it (status `extrapolated`, with the distance), gives their
predicted uncertainty, and that prediction agrees with the round-trip error against the truth
(pooled over seeds); `accuracy-map` marks its rows the same way."""

import shutil

import numpy as np
import pytest

from conftest import TRACKER_SIGMA_ORIENTATION, TRACKER_SIGMA_POSITION
from hexcal.io.measurement_file import write_measurements, write_poses
from hexcal.io.model_file import read_model, write_model
from hexcal.io.results import read_calibration
from hexcal.io.tables import read_table
from hexcal.io.units import Units
from hexcal.kinematics import platform_pose
from hexcal.model import docking_simulator
from hexcal.simulation import simulate_campaign
from hexcal.workspace import Box
from clirun import run

MM = Units("mm", "deg", "xyz")
MEASURED = Box(0.2, np.radians(5.0))
TARGETS = Box(0.6, np.radians(12.0))


def campaign(tmp_path, seed, capsys):
    """A 40-pose campaign in MEASURED (tracker noise), calibrated by `calibrate`: (folder, campaign)."""
    d = tmp_path / f"s{seed}"
    d.mkdir()
    camp = simulate_campaign(docking_simulator(), np.random.default_rng(seed), n_poses=40,
                             sigma_position=TRACKER_SIGMA_POSITION, sigma_orientation=TRACKER_SIGMA_ORIENTATION,
                             box=MEASURED)
    write_model(d / "nominal.toml", camp.nominal, MM)
    write_model(d / "truth.toml", camp.truth, MM)
    write_measurements(d / "measurements.csv", camp.measurements, MM)
    code, _, err = run(["calibrate", d / "nominal.toml", d / "measurements.csv", "--out", d / "out",
                        "--sigma-position", TRACKER_SIGMA_POSITION * 1e3,
                        "--sigma-orientation", np.degrees(TRACKER_SIGMA_ORIENTATION)], capsys)
    assert code == 0, err
    return d, camp


def independent_outside(model, measured_platform, T_world_tool, pad=(0.0, 0.0)):
    """Independent: per target, the per-axis amounts by which its box coordinates (translation from
    home, xyz angles of the rotation from home) exceed the largest ones of the measured poses (plus
    ``pad``, m and rad)."""
    from scipy.spatial.transform import Rotation

    def coords(T):
        rot = Rotation.from_matrix(T[:, :3, :3] @ model.home[:3, :3].T).as_euler("xyz")
        return np.column_stack([T[:, :3, 3] - model.home[:3, 3], rot])

    m = np.abs(coords(measured_platform))
    half = np.repeat([m[:, :3].max() + pad[0], m[:, 3:].max() + pad[1]], 3)
    over = np.clip(np.abs(coords(platform_pose(model, T_world_tool))) - half, 0, None)
    return np.linalg.norm(over[:, :3], axis=1), np.linalg.norm(over[:, 3:], axis=1)


def test_compensate_flags_extrapolation_and_predicts_its_error(tmp_path, capsys):
    predicted, actual, inside_pred, inside_act = [], [], [], []
    for seed in range(1, 7):
        d, camp = campaign(tmp_path, seed, capsys)
        cal = read_model(d / "out" / "calibrated.toml")
        box = read_calibration(cal, d / "out" / "calibrated.toml").measured_box
        # the record's box is the one the measured tool poses span, seen through the calibrated
        # frames (its forward kinematics at the readings differs from them by the residuals, um)
        model = cal.model
        measured_platform = platform_pose(model, camp.measurements.poses)
        spanned = Box.spanned(model, measured_platform)
        tol = (5 * TRACKER_SIGMA_POSITION, 5 * TRACKER_SIGMA_ORIENTATION)  # the measurement noise
        assert box.translation == pytest.approx(spanned.translation, abs=tol[0])
        assert box.rotation == pytest.approx(spanned.rotation, abs=tol[1])
        g = np.random.default_rng(100 + seed)
        inner = Box(0.9 * MEASURED.translation, 0.9 * MEASURED.rotation)
        P = np.concatenate([inner.random(model, 100, g), TARGETS.random(model, 300, g)])
        T = model.world_base @ P @ model.platform_tool
        write_poses(d / "targets.csv", T, [f"t{i}" for i in range(len(T))], MM)
        code, out, err = run(["compensate", d / "out" / "calibrated.toml", d / "targets.csv", "-o", d / "cmd.csv",
                              "--check", d / "truth.toml"], capsys)
        assert code == 0, err
        t = read_table(d / "cmd.csv")
        status = t.strings("status")
        reachable = np.array([v == "true" for v in t.strings("reachable")])
        dt, da = independent_outside(model, measured_platform, T, tol)
        clearly_out = (dt > 0) | (da > 0)
        dt, da = independent_outside(model, measured_platform, T, (-tol[0], -tol[1]))
        clearly_in = (dt == 0) & (da == 0)
        assert clearly_in.sum() > 80 and clearly_out.sum() > 250
        for s, r, o, i in zip(status, reachable, clearly_out, clearly_in):
            if r and o:
                assert s.startswith("extrapolated: ") and "outside the measured box" in s
            if r and i:
                assert s == "ok"
        n_ext = sum(s.startswith("extrapolated") for s in status)
        assert n_ext > 100
        assert f"warning: extrapolated: {n_ext} of {int(reachable.sum())} reachable rows outside the measured box" in err
        sigma = t.numbers(["sigma_position"])[:, 0] * 1e-3
        check = t.numbers(["check_position"])[:, 0] * 1e-3
        ext = np.array([s.startswith("extrapolated") for s in status])
        ok = reachable & np.isfinite(check)
        predicted.append(sigma[ok & ext])
        actual.append(check[ok & ext])
        inside_pred.append(sigma[ok & ~ext])
        inside_act.append(check[ok & ~ext])
    rms = lambda parts: float(np.sqrt(np.mean(np.concatenate(parts) ** 2)))  # noqa: E731
    ratio = rms(actual) / rms(predicted)
    assert 1 / 1.5 < ratio < 1.5, ratio
    assert rms(predicted) > 2 * rms(inside_pred)  # extrapolation is worse, and the prediction says so


def test_accuracy_map_marks_the_poses_outside_the_measured_box(tmp_path, capsys):
    d, camp = campaign(tmp_path, 7, capsys)
    cal = read_model(d / "out" / "calibrated.toml")
    model = cal.model
    measured_platform = platform_pose(model, camp.measurements.poses)
    code, out, err = run(["accuracy-map", d / "out", "-o", d / "stroke.csv", "--poses", "200"], capsys)
    assert code == 0, err  # without the measurements beside result.json, the default is the stroke box
    assert sum(s.startswith("extrapolated: ") for s in read_table(d / "stroke.csv").strings("status")) > 190
    shutil.copy(d / "measurements.csv", d / "out" / "measurements.csv")
    code, out, err = run(["accuracy-map", d / "out", "-o", d / "inside.csv", "--poses", "200"], capsys)
    assert code == 0, err
    assert all(s == "ok" for s in read_table(d / "inside.csv").strings("status"))  # now the measured box
    assert "extrapolated: 0 of 200 poses outside the measured box" in out
    code, out, err = run(["accuracy-map", d / "out", "-o", d / "map.csv", "--poses", "400", "--translation", "400",
                          "--rotation", "10"], capsys)
    assert code == 0, err
    t = read_table(d / "map.csv")
    status = t.strings("status")
    T = MM.pose_to_si(t.numbers(["x", "y", "z", "rx", "ry", "rz"]))
    tol = (5 * TRACKER_SIGMA_POSITION, 5 * TRACKER_SIGMA_ORIENTATION)
    out_t, out_a = independent_outside(model, measured_platform, T, tol)
    in_t, in_a = independent_outside(model, measured_platform, T, (-tol[0], -tol[1]))
    ext = np.array([s.startswith("extrapolated: ") for s in status])
    assert np.all(ext[(out_t > 0) | (out_a > 0)]) and not np.any(ext[(in_t == 0) & (in_a == 0)])
    assert 300 < ext.sum() < 400
    assert f"extrapolated: {int(ext.sum())} of 400 poses outside the measured box" in out
    sigma = t.numbers(["sigma_position"])[:, 0]
    assert np.sqrt(np.mean(sigma[ext] ** 2)) > 2 * np.sqrt(np.mean(sigma[~ext] ** 2))
