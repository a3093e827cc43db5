"""Compensation: closed-form commands of the calibrated model, stroke checks, row alignment, the
round trip through a true machine, the acceptance simulation, and the `compensate` command."""

import math

import numpy as np
import pytest

from hexcal.compensation import compensate, compensation_trial, nominal_from_correction, round_trip
from hexcal.identification import Calibrator
from hexcal.io.measurement_file import write_poses
from hexcal.io.model_file import read_model
from hexcal.io.tables import read_table
from hexcal.io.units import Units
from hexcal.kinematics import inverse_kinematics
from hexcal.model import docking_simulator
from hexcal.paper import paper_truth
from hexcal.parameters import ParameterSpec
from hexcal.simulation import measure, random_errors
from hexcal.workspace import Box
from clirun import run

TRACKER_SIGMA_POSITION = 20e-6  # m
TRACKER_SIGMA_ORIENTATION = np.radians(0.005)  # rad


def encoder_model(rng):
    """A docking simulator with encoder readings, gains and offsets, and non-identity frames."""
    m = docking_simulator()
    spec = ParameterSpec.for_model(m, gains=True)
    y = random_errors(m, rng, spec=spec, gain=0.0)
    y[spec.slices()["gains"]] = rng.uniform(-0.2, 0.2, 6)  # gains 0.8 .. 1.2 m per unit
    return spec.apply(m.replace(readings="encoder"), y)


def targets_of(model, n, rng, translation=0.2):
    return model.world_base @ Box(translation, np.radians(5.0)).random(model, n, rng) @ model.platform_tool


def test_commands_are_the_closed_form_with_offsets_and_gains(rng):
    model = encoder_model(rng)
    T = targets_of(model, 50, rng)
    comp = compensate(model, T)
    # independent: T_A^B = W^-1 T V^-1 with explicit inverses, then a loop over the legs
    W, V = model.world_base, model.platform_tool
    for k in range(len(T)):
        P = np.linalg.inv(W) @ T[k] @ np.linalg.inv(V)
        for i in range(6):
            L = np.linalg.norm(P[:3, :3] @ model.platform_joints[i] + P[:3, 3] - model.base_joints[i])
            assert comp.lengths[k, i] == pytest.approx(L, abs=1e-12)
            assert comp.readings[k, i] == pytest.approx((L - model.leg_offsets[i]) / model.leg_gains[i], abs=1e-12)
    assert comp.reachable.all() and comp.valid.all() and np.all(comp.excess == 0)


def test_stroke_limits_are_reported_never_clipped(rng):
    model = docking_simulator()
    T = targets_of(model, 20, rng)
    T[3, 2, 3] += 1.5  # 1.5 m higher: every leg beyond its maximum
    T[7, 2, 3] -= 2.5  # far below: beyond the minimum
    comp = compensate(model, T)
    assert comp.reachable.tolist() == [k not in (3, 7) for k in range(20)]
    np.testing.assert_allclose(comp.readings, inverse_kinematics(model, T), atol=1e-12)  # not clipped
    L = comp.lengths
    np.testing.assert_allclose(comp.excess[3], L[3] - model.leg_max, atol=1e-12)
    np.testing.assert_allclose(comp.excess[7], L[7] - model.leg_min, atol=1e-12)
    assert np.all(comp.excess[3] > 0) and np.all(comp.excess[7] < 0)
    assert np.all(comp.excess[np.r_[0:3, 4:7, 8:20]] == 0)


def test_bad_rows_are_flagged_and_alignment_kept(rng):
    model = docking_simulator()
    T = targets_of(model, 6, rng)
    T[1, 0, 3] = np.nan
    T[4, :3, :3] *= 1.01  # not a rotation
    comp = compensate(model, T, nominal=model)
    assert comp.valid.tolist() == [True, False, True, True, False, True]
    assert comp.reachable.tolist() == comp.valid.tolist()
    assert np.all(np.isnan(comp.readings[[1, 4]]))
    good = [0, 2, 3, 5]
    np.testing.assert_allclose(comp.readings[good], inverse_kinematics(model, T[good]), atol=1e-12)
    np.testing.assert_allclose(comp.correction[good], 0.0, atol=1e-12)


def test_correction_is_the_change_against_nominal_commands(paper_case, rng):
    nominal, truth, _ = paper_case
    T = targets_of(truth, 30, rng)
    comp = compensate(truth, T, nominal)
    d = inverse_kinematics(truth, T) - inverse_kinematics(nominal, T)
    np.testing.assert_allclose(comp.correction, d, atol=1e-12)
    np.testing.assert_allclose(comp.correction_size, np.max(np.abs(d), axis=1), atol=1e-12)
    assert comp.correction_size.min() > 1e-3  # the paper's errors move the legs by millimetres


def test_nominal_from_correction_undoes_a_calibration(rng):
    model = encoder_model(rng)
    spec = ParameterSpec.for_model(model, gains=True)
    y = random_errors(model, rng, spec=spec, frame_angle=0.3, frame_position=0.5, gain=0.1)
    calibrated = spec.apply(model, y)
    back = nominal_from_correction(calibrated, spec, y)
    for name in ("base_joints", "platform_joints", "leg_offsets", "leg_gains", "world_base", "platform_tool"):
        np.testing.assert_allclose(getattr(back, name), getattr(model, name), atol=1e-13, err_msg=name)
    np.testing.assert_allclose(spec.difference(back, calibrated), y, atol=1e-13)


def test_round_trip_through_the_same_model_is_exact(rng):
    model = encoder_model(rng)
    T = targets_of(model, 200, rng)
    comp = compensate(model, T)
    run = np.ones(200, dtype=bool)
    run[5] = False
    rt = round_trip(model, T, comp.readings, run)
    assert rt.executed.tolist() == run.tolist()
    assert np.all(np.isnan(rt.errors[5]))
    assert rt.max()[0] < 1e-11 and rt.max()[1] < 1e-11


def test_round_trip_measures_the_true_error(paper_case, rng):
    """Executing nominal commands on the truth gives the pose the truth reaches (independently:
    the truth's own inverse kinematics of the reached pose returns the commands)."""
    nominal, truth, _ = paper_case
    T = targets_of(nominal, 50, rng)
    q = inverse_kinematics(nominal, T)
    rt = round_trip(truth, T, q)
    assert rt.executed.all()
    np.testing.assert_allclose(inverse_kinematics(truth, rt.poses), q, atol=1e-10)
    assert rt.rms()[0] > 0.05  # Table 1's frame errors: decimetres at the tool


def _trial(seed):
    nominal, truth, _ = paper_truth(seed)
    rng = np.random.default_rng(seed)
    platform = Box(0.3, np.radians(8.0)).random(nominal, 40, rng)
    readings = inverse_kinematics(nominal, nominal.world_base @ platform @ nominal.platform_tool)
    data = measure(
        truth, readings, rng, sigma_position=TRACKER_SIGMA_POSITION, sigma_orientation=TRACKER_SIGMA_ORIENTATION
    )
    cal = Calibrator(sigma_position=TRACKER_SIGMA_POSITION, sigma_orientation=TRACKER_SIGMA_ORIENTATION).fit(
        nominal, data
    )
    return compensation_trial(nominal, truth, cal, rng, n=1000)


@pytest.mark.slow
def test_acceptance_compensated_error_matches_prediction_and_beats_nominal():
    """Docking simulator, laser-tracker noise, 40 poses per calibration, 1,000 compensated targets
    executed on the truth. One calibration's RMS is a single draw of the parameter error, so the
    mean squared errors are pooled over 20 independent campaigns before comparing with the
    predicted sqrt(mean trace(J Cov J^T)) (position and orientation)."""
    trials = [_trial(seed) for seed in range(20)]
    for t in trials:
        assert t.n_unreachable == 0 and t.compensated.executed.all()
        assert min(t.improvement) >= 20.0
    pos2 = np.concatenate([t.compensated.position**2 for t in trials])
    ori2 = np.concatenate([t.compensated.orientation**2 for t in trials])
    pred_p = np.concatenate([t.predicted_position for t in trials])
    pred_o = np.concatenate([t.predicted_orientation for t in trials])
    ratio_p = math.sqrt(pos2.mean() / pred_p.mean())
    ratio_o = math.sqrt(ori2.mean() / pred_o.mean())
    assert abs(ratio_p - 1) <= 0.10, ratio_p
    assert abs(ratio_o - 1) <= 0.10, ratio_o
    nominal_rms = math.sqrt(np.mean(np.concatenate([t.nominal.position**2 for t in trials])))
    assert nominal_rms >= 20 * math.sqrt(pos2.mean())


def test_acceptance_fails_for_an_uncalibrated_model():
    """The same comparison with an un-refined model (nominal joints, true frames only) is far from
    the prediction: the test above can fail."""
    nominal, truth, _ = paper_truth(3)
    rng = np.random.default_rng(3)
    platform = Box(0.3, np.radians(8.0)).random(nominal, 40, rng)
    data = measure(
        truth,
        inverse_kinematics(nominal, nominal.world_base @ platform @ nominal.platform_tool),
        rng,
        sigma_position=TRACKER_SIGMA_POSITION,
        sigma_orientation=TRACKER_SIGMA_ORIENTATION,
    )
    cal = Calibrator(sigma_position=TRACKER_SIGMA_POSITION, sigma_orientation=TRACKER_SIGMA_ORIENTATION).fit(
        nominal, data
    )
    cal.model_ = cal.model_.replace(base_joints=nominal.base_joints)  # spoil the calibration
    t = compensation_trial(nominal, truth, cal, rng, n=200)
    assert t.compensated.rms()[0] > 3 * t.predicted_rms[0]


# -- the `compensate` command ---------------------------------------------------------------------




def _targets_file(path, model, units, n, rng):
    T = targets_of(model, n, rng, translation=0.25)
    write_poses(path, T, [f"t{k}" for k in range(n)], units)
    return T


def test_cli_compensate_rows_match_the_library(calibrated, capsys, tmp_path, rng):
    d, camp = calibrated
    mf = read_model(d / "out" / "calibrated.toml")
    T = _targets_file(tmp_path / "targets.csv", mf.model, mf.units, 30, rng)
    lines = (tmp_path / "targets.csv").read_text().splitlines()
    lines[1 + 4] = lines[1 + 4].rsplit(",", 1)[0] + ",nan"  # row t4: NaN
    cells = lines[1 + 9].split(",")
    cells[3] = str(float(cells[3]) + 2000.0)  # row t9: 2 m higher, out of reach
    lines[1 + 9] = ",".join(cells)
    cells = lines[1 + 12].split(",")
    cells[1:4] = [str(float(v) / 1000.0) for v in cells[1:4]]  # row t12: position written in metres
    lines[1 + 12] = ",".join(cells)
    (tmp_path / "targets.csv").write_text("\n".join(lines) + "\n")
    code, out, err = run(
        [
            "compensate",
            d / "out" / "calibrated.toml",
            tmp_path / "targets.csv",
            "-o",
            tmp_path / "cmd.csv",
            "--check",
            d / "truth.toml",
        ],
        capsys,
    )
    assert code == 0, err
    table = read_table(tmp_path / "cmd.csv")
    assert table.strings("id") == [f"t{k}" for k in range(30)]  # one row per input row, in order
    reach = [s == "true" for s in table.strings("reachable")]
    assert reach == [k not in (4, 9, 12) for k in range(30)]
    status = table.strings("status")
    assert status[4] == "bad input: column rz: 'nan' is not a finite number"
    assert status[9].startswith("unreachable: leg 1 ") and "above its maximum" in status[9]
    assert status[12].endswith("reachable if the lengths were in m: check --length-unit")
    assert all(s == "ok" for k, s in enumerate(status) if reach[k])
    assert "t4: bad input" in err and "3 of 30 rows" in err
    good = [k for k in range(30) if reach[k]]
    nominal = camp.nominal
    comp = compensate(mf.model, T[good], nominal)
    got = np.array([[float(table.strings(f"l{i}")[k]) for i in range(1, 7)] for k in good]) * 1e-3
    np.testing.assert_allclose(got, comp.readings, atol=1e-12)
    dl = np.array([[float(table.strings(f"dl{i}")[k]) for i in range(1, 7)] for k in good]) * 1e-3
    np.testing.assert_allclose(dl, comp.correction, atol=1e-9)  # nominal recovered from the calibration record
    assert all(table.strings("l1")[k] == "" for k in (4, 9, 12))  # never a clipped command
    # the round trip through the truth: tens of micrometres, as the calibration predicts
    pos = np.array([float(table.strings("check_position")[k]) for k in good])
    assert 1e-4 < np.sqrt(np.mean(pos**2)) < 0.2  # mm
    assert "Round trip through truth.toml" in out and "27 of 27" in out


def test_cli_compensate_refuses_a_model_without_calibration(calibrated, capsys, tmp_path, rng):
    d, _ = calibrated
    mf = read_model(d / "nominal.toml")
    _targets_file(tmp_path / "targets.csv", mf.model, mf.units, 5, rng)
    code, _, err = run(["compensate", d / "nominal.toml", tmp_path / "targets.csv", "-o", tmp_path / "c.csv"], capsys)
    assert code == 1
    assert "nominal.toml: no [calibration] table" in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "c.csv").exists()
    code, _, err = run(
        ["compensate", d / "nominal.toml", tmp_path / "targets.csv", "-o", tmp_path / "c.csv", "--allow-uncalibrated"],
        capsys,
    )
    assert code == 0 and "has no [calibration] table" in err
    table = read_table(tmp_path / "c.csv")
    assert table.strings("correction") == [""] * 5 and table.strings("reachable") == ["true"] * 5


def test_cli_compensate_bad_calibration_record(calibrated, capsys, tmp_path, rng):
    d, _ = calibrated
    text = (d / "out" / "calibrated.toml").read_text().replace('"leg1.offset"', '"leg1.offsett"')
    (tmp_path / "broken.toml").write_text(text)
    mf = read_model(tmp_path / "broken.toml")
    _targets_file(tmp_path / "targets.csv", mf.model, mf.units, 3, rng)
    code, _, err = run(
        ["compensate", tmp_path / "broken.toml", tmp_path / "targets.csv", "-o", tmp_path / "c.csv"], capsys
    )
    assert code == 1 and "broken.toml: [calibration].parameters" in err


def test_cli_compensate_unit_override(calibrated, capsys, tmp_path, rng):
    """Targets written in m/rad, read with --length-unit m --angle-unit rad, give the same commands."""
    d, _ = calibrated
    mf = read_model(d / "out" / "calibrated.toml")
    T = _targets_file(tmp_path / "t_si.csv", mf.model, Units("m", "rad", "xyz"), 8, rng)
    code, _, err = run(
        [
            "compensate",
            d / "out" / "calibrated.toml",
            tmp_path / "t_si.csv",
            "-o",
            tmp_path / "c.csv",
            "--length-unit",
            "m",
            "--angle-unit",
            "rad",
        ],
        capsys,
    )
    assert code == 0, err
    table = read_table(tmp_path / "c.csv")
    got = table.numbers([f"l{i}" for i in range(1, 7)])
    np.testing.assert_allclose(got, compensate(mf.model, T).readings, atol=1e-12)  # metres, as read


def test_cli_compensate_long_trajectory(calibrated, capsys, tmp_path, rng):
    """A trajectory longer than one processing block keeps every row."""
    d, _ = calibrated
    mf = read_model(d / "out" / "calibrated.toml")
    n = 25_000
    T = _targets_file(tmp_path / "traj.csv", mf.model, mf.units, n, rng)
    code, _, err = run(
        ["compensate", d / "out" / "calibrated.toml", tmp_path / "traj.csv", "-o", tmp_path / "c.csv"], capsys
    )
    assert code == 0, err
    table = read_table(tmp_path / "c.csv")
    assert len(table) == n
    got = table.numbers(["l3"])[:, 0] * 1e-3
    np.testing.assert_allclose(got, compensate(mf.model, T).readings[:, 2], atol=1e-12)


def test_compensate_places_each_target_against_the_measured_region():
    """With the region a calibration measured, a target outside the box or a condition's range is
    extrapolated (its commands unchanged), one with a condition far outside is refused (not
    reachable), and the box excess is the box's own; without a region nothing is marked."""
    from hexcal.compensation import MeasuredRegion
    from hexcal.model import precision_hexapod
    from hexcal.terms import ConditionRanges, ThermalGrowth

    model = precision_hexapod().with_term(ThermalGrowth(np.full((6, 1), 12e-6), 20.0))
    rng = np.random.default_rng(8)
    box = Box(0.01, np.radians(2.0))
    P = Box(0.012, np.radians(2.4)).random(model, 200, rng)
    T = model.world_base @ P @ model.platform_tool
    temperature = rng.uniform(17.0, 23.0, 200)
    temperature[:20] += 273.15  # kelvin
    region = MeasuredRegion(box, ConditionRanges({"temperature": (18.0, 22.0)}))
    cond = {"temperature": temperature}
    comp = compensate(model, T, conditions=cond, region=region)
    plain = compensate(model, T, conditions=cond)
    refused = plain.reachable & (temperature > 22.0 + 40.0)
    np.testing.assert_array_equal(comp.refused, refused)
    np.testing.assert_array_equal(comp.reachable, plain.reachable & ~refused)
    in_box = np.all(np.abs(Box.coordinates(model, P)) <= box.half_widths, axis=1)
    in_range = (temperature >= 18.0) & (temperature <= 22.0)
    np.testing.assert_array_equal(comp.extrapolated, comp.reachable & ~(in_box & in_range))
    assert comp.extrapolated.sum() > 50 and (comp.reachable & in_box & in_range).sum() > 5
    np.testing.assert_allclose(comp.outside[comp.reachable], box.excess(model, P[comp.reachable]), rtol=0, atol=0)
    np.testing.assert_allclose(comp.condition_excess["temperature"],
                               np.maximum(18.0 - temperature, 0) + np.maximum(temperature - 22.0, 0), rtol=1e-15)
    assert np.array_equal(comp.readings, plain.readings)  # the region marks rows, it never changes a command
    assert not plain.extrapolated.any() and not plain.refused.any() and plain.condition_excess == {}


def test_condition_ranges_refuse_unit_mix_ups_however_wide_the_range_and_map_leg_temperatures():
    """Far outside is ten widths of the range, within a floor and a cap of its kind: a temperature
    in kelvin or degF, an angle in degrees under a rad header, are refused even beside a wide
    range; a leg's t_i is checked against the calibration's one temperature and the reverse."""
    from hexcal.terms import ConditionRanges

    r = ConditionRanges({"temperature": (5.0, 35.0), "elevation": (np.radians(20), np.radians(80))})
    temperature, elevation = np.array([36.0, 5.0 + 273.15, 68.0]), np.radians([100.0, 573.0, 10.0])
    e = r.excess({"temperature": temperature, "elevation": elevation})
    assert list(e["temperature"] > r.far("temperature")) == [False, True, True] and r.far("temperature") == 30.0
    assert list(e["elevation"] > r.far("elevation")) == [False, True, False]
    np.testing.assert_allclose(e["elevation"], np.radians([20.0, 493.0, 10.0]), rtol=1e-12)
    assert ConditionRanges({"temperature": (16.0, 24.0)}).far("temperature") == 30.0  # 80, capped
    assert ConditionRanges({"temperature": (20.0, 20.5)}).far("temperature") == 10.0  # 5, floored
    one = ConditionRanges({"temperature": (16.0, 24.0)})
    assert one.range_of("t3") == (16.0, 24.0) and one.excess({"t3": np.array([30.0])})["t3"][0] == 6.0
    legs = ConditionRanges({"t1": (16.0, 24.0), "t2": (18.0, 26.0)})
    assert legs.range_of("temperature") == (16.0, 26.0) and legs.range_of("elevation") is None
    assert legs.excess({"temperature": np.array([27.0]), "t2": np.array([17.0])}) == {"t2": [1.0], "temperature": [1.0]}
