"""Operating-condition pose correction (hexcal.terms.PoseCorrection): the tool-frame offset in the
kinematics, its Jacobian columns against central differences in both formulations, the model file,
identifiability, and its round trips through the fit, compensation, the exports and the command
line."""

import json

import numpy as np
import pytest

from hexcal.frames import pose_error, transform_from_vector, twist_transform
from hexcal.jacobian import pose_jacobian
from hexcal.kinematics import forward_kinematics, inverse_kinematics
from hexcal.measurements import PoseMeasurements
from hexcal.model import docking_simulator, precision_hexapod
from hexcal.parameters import CalibrationState, ParameterSpec
from hexcal.residuals import LegResiduals
from hexcal.simulation import random_errors
from hexcal.terms import PoseCorrection, TermContext, monomials, parse_terms
from hexcal.workspace import Box

ELEVATIONS = (15.0, 90.0)  # deg, a telescope's working range


def corrected_model(design, rng, columns=("elevation", "temperature"), order=2, size=1e-3, n=8):
    """A perturbed ``design`` (encoder readings, frames off identity) with a pose correction of about
    ``size`` of its height (and rad) in ``columns``, and the readings and conditions of ``n`` poses."""
    nominal = design()
    h = float(nominal.home[2, 3])
    model = nominal.replace(
        world_base=transform_from_vector([0.1 * h, -0.05 * h, 0.02 * h, 0.1, -0.2, 0.3]),
        platform_tool=transform_from_vector([0.01 * h, 0.03 * h, 0.1 * h, 0.3, 0.2, -0.1]),
        readings="encoder",
    )
    pc = PoseCorrection.start(model, (columns, order))
    scale = np.array([h, h, h, 1, 1, 1])[:, None] * size
    model = model.with_term(pc.replace(rng.normal(0, 1, pc.coefficients.shape) * scale))
    spec = ParameterSpec.for_model(model)
    model = spec.apply(model, random_errors(model, rng, joint=0.01 * h, offset=0.01 * h, spec=spec))
    P = Box(0.05 * h, 0.05).random(design(), n, rng)
    cond = {"elevation": np.radians(rng.uniform(*ELEVATIONS, n)), "temperature": rng.uniform(5.0, 25.0, n)}
    cond = {c: cond[c] for c in columns}
    q = inverse_kinematics(model, model.world_base @ P @ model.platform_tool, cond)
    return model, spec, q, cond


def test_the_offset_is_applied_after_the_tool_frame(rng):
    model, _, q, cond = corrected_model(precision_hexapod, rng)
    pc = model.term("pose_correction")
    plain = model.without_term("pose_correction")
    fk, fk0 = forward_kinematics(model, q, conditions=cond), forward_kinematics(plain, q)
    x = np.column_stack([np.degrees(cond["elevation"]) / 90.0, (cond["temperature"] - 20.0) / 10.0])
    m = np.column_stack([x[:, 0], x[:, 1], x[:, 0] ** 2, x[:, 0] * x[:, 1], x[:, 1] ** 2])  # by degree
    assert np.allclose(pc.tool_basis(TermContext(model, cond), len(q)), m, rtol=1e-13)
    assert np.allclose(fk.poses, fk0.poses @ twist_transform(m @ pc.coefficients.T), atol=1e-15)
    assert np.max(np.abs(inverse_kinematics(model, fk.poses, cond) - q) * model.leg_gains) < 1e-15
    assert np.max(np.abs(fk.platform - fk0.platform)) == 0.0  # the legs do not see it
    # a column not given is at its reference, as the conditions at the reference are: no offset
    at_reference = {"elevation": np.zeros(len(q)), "temperature": np.full(len(q), 20.0)}
    assert np.max(np.abs(forward_kinematics(model, q, conditions=at_reference).poses - fk0.poses)) < 1e-15
    assert np.max(np.abs(forward_kinematics(model, q).poses - fk0.poses)) < 1e-15
    assert monomials(2, 2) == ((1, 0), (0, 1), (2, 0), (1, 1), (0, 2))
    assert pc.monomial_labels == ("elevation", "temperature", "elevation^2", "elevation*temperature", "temperature^2")


@pytest.mark.parametrize("design", [docking_simulator, precision_hexapod])
def test_pose_jacobian_columns_match_central_differences(design, rng):
    model, spec, q, cond = corrected_model(design, rng, size=0.02)
    h = float(model.home[2, 3])
    fk = forward_kinematics(model, q, conditions=cond)
    Ja = pose_jacobian(model, spec, fk.platform, q, cond)
    assert spec.size == 60 + 30
    step = 1e-6 * h
    Jf = np.zeros_like(Ja)
    for k in range(spec.size):
        e = np.zeros(spec.size)
        e[k] = step
        plus = forward_kinematics(spec.apply(model, e), q, fk.platform, conditions=cond).poses
        minus = forward_kinematics(spec.apply(model, -e), q, fk.platform, conditions=cond).poses
        Jf[:, :, k] = (pose_error(fk.poses, plus) - pose_error(fk.poses, minus)) / (2 * step)
    scale = np.linalg.norm(Jf.reshape(-1, spec.size), axis=0)
    assert np.max(np.abs(Ja - Jf) / scale) <= 1e-6
    # the offset matters: without Ad(E^-1) and the rotation's right Jacobian the columns are off
    plain = model.without_term("pose_correction")
    J0 = pose_jacobian(plain, ParameterSpec.for_model(plain), fk.platform, q)
    assert np.max(np.abs(Ja[:, :, :60] - J0) / scale[:60]) > 1e-3


@pytest.mark.parametrize("design", [docking_simulator, precision_hexapod])
def test_implicit_jacobian_columns_match_central_differences(design, rng):
    model, spec, q, cond = corrected_model(design, rng, size=0.02)
    poses = forward_kinematics(model, q, conditions=cond).poses @ transform_from_vector(
        [1e-4, -2e-4, 3e-4, 1e-4, 2e-4, -1e-4])
    res = LegResiduals(PoseMeasurements(q, poses, conditions=cond), ("1",), 1e-5, 1e-5)
    _, J, _ = res._linearise(spec, CalibrationState(model), slice(None))
    step = 1e-6 * float(model.home[2, 3])
    Jf = np.zeros_like(J)
    for k in range(spec.size):
        e = np.zeros(spec.size)
        e[k] = step
        rp = res._linearise(spec, CalibrationState(spec.apply(model, e)), slice(None))[0]
        rm = res._linearise(spec, CalibrationState(spec.apply(model, -e)), slice(None))[0]
        Jf[:, :, k] = -(rp - rm) / (2 * step)
    scale = np.linalg.norm(Jf.reshape(-1, spec.size), axis=0)
    assert np.max(np.abs(J - Jf) / scale) <= 1e-6


def test_parameter_block_and_spellings():
    model = precision_hexapod().with_term(PoseCorrection.start(precision_hexapod(), (("elevation",), 2)))
    spec = ParameterSpec.for_model(model)
    names = [n for n in spec.names if n.startswith("pose_correction.")]
    assert names == [f"pose_correction.{a}.{m}" for a in ("x", "y", "z", "rx", "ry", "rz")
                     for m in ("elevation", "elevation^2")]
    assert [spec.units[spec.index(n)] for n in names] == ["length"] * 6 + ["angle"] * 6
    assert parse_terms("pose_correction:elevation/2") == {"pose_correction": (("elevation",), 2)}
    assert parse_terms("pose_correction:elevation+temperature") == {"pose_correction": (("elevation", "temperature"), 1)}
    assert PoseCorrection.spelling((("elevation",), 2)) == "pose_correction:elevation/2"
    for text, message in (("pose_correction", "name its condition columns"),
                          ("pose_correction:altitude", "unknown condition column 'altitude'"),
                          ("pose_correction:elevation/0", "order after '/' must be an integer >= 1")):
        with pytest.raises(ValueError, match=message):
            parse_terms(text)
    # a default of the kind: elevation about 0 deg, one unit = 90 deg; temperature about 20 degC, 10 K
    pc = PoseCorrection.start(model, (("elevation", "temperature"), 1))
    assert np.allclose(pc.reference, [0.0, 20.0]) and np.allclose(pc.scale, [np.pi / 2, 10.0])


def test_model_file_carries_the_term(tmp_path, rng):
    from hexcal.io.model_file import read_model, write_model
    from hexcal.io.units import Units

    model, _, q, cond = corrected_model(precision_hexapod, rng)
    write_model(tmp_path / "m.toml", model, Units("mm", "deg", "xyz"))
    text = (tmp_path / "m.toml").read_text()
    assert "[terms.pose_correction]" in text and 'columns = ["elevation", "temperature"]' in text
    assert 'units = ["deg", "degC"]' in text and "scale = [90.0, 10.0]" in text  # the file's angle unit
    back = read_model(tmp_path / "m.toml").model
    pc, got = model.term("pose_correction"), back.term("pose_correction")
    assert got.order == 2 and got.variables == pc.variables
    assert np.allclose(got.coefficients, pc.coefficients, rtol=1e-12, atol=0)  # rotation in deg in the file
    fk = forward_kinematics(model, q, conditions=cond).poses
    assert np.max(np.abs(forward_kinematics(back, q, conditions=cond).poses - fk)) < 1e-13
    # opting in with the columns alone, the reference and scale in the table's units
    plain = text.split("[terms.pose_correction]")[0] + ('[terms.pose_correction]\ncolumns = ["elevation"]\n'
                                                        'units = ["rad"]\norder = 2\nreference = [0.5]\n')
    (tmp_path / "p.toml").write_text(plain)
    got = read_model(tmp_path / "p.toml").model.term("pose_correction")
    assert got.order == 2 and not got.coefficients.any() and got.reference[0] == 0.5 and got.scale[0] == np.pi / 2


@pytest.mark.parametrize("table, message", [
    ("[terms.pose_correction]\norder = 2\n", "[terms.pose_correction].columns: expected a list of condition column names"),
    ('[terms.pose_correction]\ncolumns = ["altitude"]\n', "[terms.pose_correction].columns: unknown condition column 'altitude'"),
    ('[terms.pose_correction]\ncolumns = ["elevation"]\nunits = ["grad"]\n', "[terms.pose_correction].units: unknown angle unit 'grad'"),
    ('[terms.pose_correction]\ncolumns = ["elevation"]\norder = 0\n', "[terms.pose_correction].order: expected an integer >= 1"),
    ('[terms.pose_correction]\ncolumns = ["elevation"]\ntranslation = [1, 2, 3]\n', "[terms.pose_correction].translation: expected 3 rows of 1 numbers"),
    ('[terms.pose_correction]\ncolumns = ["elevation"]\nscale = [0]\n', "[terms.pose_correction].scale: expected positive values"),
])
def test_bad_pose_correction_table_names_the_key(tmp_path, table, message):
    from hexcal.errors import InputFileError
    from hexcal.io.model_file import read_model, write_model
    from hexcal.io.units import Units

    write_model(tmp_path / "m.toml", precision_hexapod(), Units("mm", "deg", "xyz"))
    (tmp_path / "m.toml").write_text((tmp_path / "m.toml").read_text() + table)
    with pytest.raises(InputFileError) as info:
        read_model(tmp_path / "m.toml")
    assert message in str(info.value)


def planted(design, rng, n=60, size=2e-4):
    """A nominal model with a zero order-2 elevation correction and a truth with geometric errors and
    a correction of ``size`` of the height (and rad), ``n`` poses over the elevation range."""
    base = design()
    h = float(base.home[2, 3])
    nominal = base.with_term(PoseCorrection.start(base, (("elevation",), 2)))
    spec = ParameterSpec.for_model(nominal)
    y = random_errors(nominal, rng, joint=1e-3 * h, offset=1e-3 * h, frame_position=2e-3 * h, frame_angle=5e-3, spec=spec)
    y[spec.slices()["pose_correction"]] = rng.normal(0, size, 12) * np.repeat([h, h, h, 1, 1, 1], 2)
    P = Box(0.075 * h, np.radians(8)).random(base, n, rng)
    return base, nominal, spec, y, spec.apply(nominal, y), P, {"elevation": np.radians(rng.uniform(*ELEVATIONS, n))}


@pytest.mark.parametrize("design", [docking_simulator, precision_hexapod])
@pytest.mark.parametrize("formulation", ["forward", "implicit"])
def test_fit_recovers_the_term_and_compensation_inverts_it(design, formulation, rng):
    from hexcal.compensation import compensate, round_trip
    from hexcal.identification import Calibrator
    from hexcal.simulation import measure

    base, nominal, spec, y, truth, P, cond = planted(design, rng)
    h = float(base.home[2, 3])
    data = measure(truth, inverse_kinematics(nominal, nominal.world_base @ P @ nominal.platform_tool, cond), rng,
                   conditions=cond)
    cal = Calibrator(formulation=formulation).fit(nominal, data)
    assert cal.converged_ and not cal.unidentifiable_[12:]
    sl = spec.slices()["pose_correction"]
    assert np.max(np.abs(cal.correction_[sl] - y[sl])) < 1e-9
    targets = truth.world_base @ Box(0.075 * h, np.radians(8)).random(base, 50, rng) @ truth.platform_tool
    tc = {"elevation": np.radians(rng.uniform(*ELEVATIONS, 50))}
    comp = compensate(cal.model_, targets, conditions=tc)
    rt = round_trip(truth, targets, comp.readings, conditions=tc)
    assert rt.executed.all() and rt.max()[0] <= 1e-9 * h and rt.max()[1] <= 1e-9
    # commands for the zenith miss by the correction
    wrong = compensate(cal.model_, targets, conditions={"elevation": np.full(50, np.pi / 2)})
    assert round_trip(truth, targets, wrong.readings, conditions=tc).rms()[0] > 1e-5 * h


def test_identifiability_names_a_condition_that_never_changes(rng):
    from hexcal.identification import Calibrator
    from hexcal.simulation import measure

    base = precision_hexapod()
    nominal = base.with_term(PoseCorrection.start(base, (("elevation",), 1)))
    P = Box(0.015, np.radians(8)).random(base, 40, rng)
    q = inverse_kinematics(base, P)
    fits = {}
    for label, el in (("flat", np.full(40, 0.7)), ("range", np.radians(rng.uniform(*ELEVATIONS, 40)))):
        data = measure(nominal, q, rng, sigma_position=1e-6, sigma_orientation=1e-5, conditions={"elevation": el})
        fits[label] = Calibrator(sigma_position=1e-6, sigma_orientation=1e-5).fit(nominal, data)
    own = [fits["range"].spec_.index(f"pose_correction.{a}.elevation") for a in ("x", "y", "z", "rx", "ry", "rz")]
    named = [u for u in fits["flat"].unidentifiable_ if "cannot be told from platform_tool" in u["description"]]
    assert len(named) == 1 and "elevation never changes" in named[0]["description"]
    assert {f"pose_correction.{a}.elevation" for a in "x y z rx ry rz".split()} | {"platform_tool.x"} <= set(
        named[0]["parameters"])
    assert not fits["flat"].identifiable_[own].any() and fits["flat"].rank_ == fits["range"].rank_ - 6
    assert fits["range"].identifiable_[own].all()
    assert not any("pose correction" in u["description"] for u in fits["range"].unidentifiable_)


def test_cli_calibrate_compensate_and_exports(tmp_path, capsys, rng):
    from clirun import run

    from hexcal.io.measurement_file import write_measurements, write_poses
    from hexcal.io.model_file import read_model, write_model
    from hexcal.io.tables import read_table
    from hexcal.io.units import Units
    from hexcal.simulation import measure

    base, nominal, spec, y, truth, P, cond = planted(precision_hexapod, rng, n=40, size=5e-4)
    u = Units("mm", "deg", "xyz")
    data = measure(truth, inverse_kinematics(nominal, P, cond), rng, sigma_position=1e-6,
                   sigma_orientation=np.radians(0.001), conditions=cond)
    write_model(tmp_path / "nominal.toml", base, u)
    write_model(tmp_path / "truth.toml", truth, u)
    write_measurements(tmp_path / "meas.csv", data, u)
    header = read_table(tmp_path / "meas.csv").header
    assert "elevation" in header
    # the file's elevations are in degrees (the default unit of an angle condition)
    assert np.allclose(read_table(tmp_path / "meas.csv").numbers(("elevation",))[:, 0], np.degrees(cond["elevation"]))
    args = ["calibrate", tmp_path / "nominal.toml", tmp_path / "meas.csv", "--sigma-position", "0.001",
            "--sigma-orientation", "0.001", "--force", "--out", tmp_path / "out"]
    code, out, err = run(args + ["--terms", "pose_correction:elevation/2", "--report"], capsys)
    assert code == 0, err
    fitted = read_model(tmp_path / "out" / "calibrated.toml").model
    doc = json.loads((tmp_path / "out" / "result.json").read_text())
    params = {p["name"]: p for p in doc["parameters"] if p["name"].startswith("pose_correction.")}
    assert params["pose_correction.x.elevation"]["unit"] == "mm" and params["pose_correction.rz.elevation^2"]["unit"] == "deg"
    sl = spec.slices()["pose_correction"]
    std = np.array([params[n]["std"] for n in spec.names[sl]]) * np.repeat([1e-3] * 3 + [np.pi / 180] * 3, 2)
    assert np.all(np.abs(fitted.term("pose_correction").coefficients.ravel() - y[sl]) < 4.5 * std)
    assert "pose_correction.x.elevation" in (tmp_path / "out" / "report.html").read_text()
    # --terms auto compares the elevation correction because the data carry elevations
    code, out, err = run(args[:-1] + [tmp_path / "auto", "--terms", "auto"], capsys)
    sel = json.loads((tmp_path / "auto" / "result.json").read_text())["term_selection"]
    assert code == 0 and sel["selected"].startswith("pose_correction:elevation"), (err, sel["selected"])
    labels = [c["terms"] for c in sel["candidates"]]
    assert labels[:3] == ["none", "nonlinearity:2", "pose_correction:elevation"] and len(labels) == 9
    assert {"pose_correction:elevation/2", "nonlinearity:3,pose_correction:elevation/2"} <= set(labels)
    # compensate needs the targets' elevations
    targets = truth.world_base @ Box(0.015, np.radians(5)).random(base, 20, rng) @ truth.platform_tool
    el = rng.uniform(*ELEVATIONS, 20)
    write_poses(tmp_path / "targets.csv", targets, [str(i) for i in range(20)], u, extra={"elevation": el})
    code, out, err = run(["compensate", tmp_path / "out" / "calibrated.toml", tmp_path / "targets.csv", "-o",
                          tmp_path / "cmd.csv"], capsys)
    assert code == 0, err
    q = read_table(tmp_path / "cmd.csv").numbers(("l1", "l2", "l3", "l4", "l5", "l6")) * 1e-3
    assert np.allclose(q, inverse_kinematics(fitted, targets, {"elevation": np.radians(el)}), atol=1e-12, rtol=0)
    write_poses(tmp_path / "zenith.csv", targets, [str(i) for i in range(20)], u)
    code, _, err = run(["compensate", tmp_path / "out" / "calibrated.toml", tmp_path / "zenith.csv", "-o",
                        tmp_path / "cmd2.csv"], capsys)
    assert code == 1 and "zenith.csv" in err and "missing column elevation" in err and len(err.strip().splitlines()) == 1
    # exports: JSON and the C code carry it; genhexkins says it cannot
    code, _, err = run(["export", tmp_path / "out" / "calibrated.toml", "--format", "json", "-o", tmp_path / "m.json"],
                       capsys)
    j = json.loads((tmp_path / "m.json").read_text())["model"]["pose_correction"]
    assert code == 0 and j["variables"] == ["elevation"] and j["exponents"] == [[1], [2]]
    assert np.allclose(j["coefficients"], fitted.term("pose_correction").coefficients, rtol=1e-15, atol=0)
    code, _, err = run(["export", tmp_path / "out" / "calibrated.toml", "--format", "linuxcnc", "-o", tmp_path / "k.hal"],
                       capsys)
    assert code == 1 and "cannot express the model's operating-condition pose correction" in err
    code, _, err = run(["export", tmp_path / "out" / "calibrated.toml", "--format", "c-header", "-o", tmp_path / "m.h"],
                       capsys)
    assert code == 0, err  # the C code carries it, its condition an input in degrees (tests/test_export.py)
    assert "static double hexcal_condition_elevation = 0.0;" in (tmp_path / "m.h").read_text()
