"""Model terms (hexcal.terms): the reading nonlinearity's length model, its Jacobian columns against
central differences, and its round trips through the kinematics and compensation."""

import numpy as np
import pytest

from hexcal.frames import transform_from_vector
from hexcal.jacobian import finite_difference_jacobian, pose_jacobian
from hexcal.kinematics import forward_kinematics, inverse_kinematics
from hexcal.measurements import PoseMeasurements
from hexcal.model import docking_simulator, precision_hexapod
from hexcal.parameters import CalibrationState, ParameterSpec
from hexcal.residuals import LegResiduals
from hexcal.simulation import random_errors
from hexcal.workspace import Box
from hexcal.terms import ReadingNonlinearity, parse_terms, reading_nonlinearity


def nonlinear_model(design, rng, order=3, gains=True):
    """A perturbed ``design`` with encoder gains and a nonlinearity of a few tenths of a percent of
    its stroke, and some poses' readings."""
    nominal = design()
    h = float(nominal.home[2, 3])
    model = nominal.replace(
        world_base=transform_from_vector([0.1 * h, -0.05 * h, 0.02 * h, 0.1, -0.2, 0.3]),
        platform_tool=transform_from_vector([0.01 * h, 0.03 * h, 0.1 * h, 0.3, 0.2, -0.1]),
        readings="encoder" if gains else "length",
    )
    nl = reading_nonlinearity(model, order)
    model = model.with_term(nl.replace(rng.normal(0, 0.01 * nl.scale, nl.coefficients.shape)))
    spec = ParameterSpec.for_model(model)
    model = spec.apply(model, random_errors(model, rng, joint=0.01 * h, offset=0.01 * h, spec=spec))
    P = Box(0.05 * h, 0.05).random(design(), 8, rng)
    q = inverse_kinematics(model, model.world_base @ P @ model.platform_tool)
    return model, spec, q


def test_length_model_inverts_exactly(rng):
    model, _, q = nonlinear_model(docking_simulator, rng)
    L = model.actual_lengths(q)
    nl = model.term("nonlinearity")
    assert np.max(np.abs(L - nl.delta(L) - (model.leg_gains * q + model.leg_offsets))) < 1e-14
    assert np.max(np.abs(model.readings_for(L) - q)) < 1e-12
    # the polynomial is c2 x^2 + c3 x^3 about the centre
    x = (L - nl.centre) / nl.scale
    assert np.allclose(nl.delta(L), nl.coefficients[:, 0] * x**2 + nl.coefficients[:, 1] * x**3, rtol=1e-13, atol=0)
    step = 1e-6
    assert np.allclose(nl.slope(L), (nl.delta(L + step) - nl.delta(L - step)) / (2 * step), rtol=1e-7, atol=1e-12)


@pytest.mark.parametrize("design", [docking_simulator, precision_hexapod])
@pytest.mark.parametrize("gains", [False, True])
def test_pose_jacobian_columns_match_central_differences(design, gains, rng):
    model, spec, q = nonlinear_model(design, rng, gains=gains)
    h = float(model.home[2, 3])
    fk = forward_kinematics(model, q)
    assert fk.all_converged
    Ja = pose_jacobian(model, spec, fk.platform, q)
    Jf = finite_difference_jacobian(model, spec, q, step=1e-6 * h)
    assert spec.size == (60 if gains else 54) + 12
    scale = np.linalg.norm(Jf.reshape(-1, spec.size), axis=0)
    assert np.max(np.abs(Ja - Jf) / scale) <= 1e-6
    # without the factor 1/(1 - delta') the offset columns would be visibly off
    offsets = [spec.index(f"leg{i}.offset") for i in range(1, 7)]
    assert np.max(np.abs(Ja[:, :, offsets] - pose_jacobian(model.without_term("nonlinearity"),
                         ParameterSpec.for_model(model.without_term("nonlinearity")), fk.platform, q)[:, :, offsets])
                  / scale[offsets]) > 1e-4


@pytest.mark.parametrize("design", [docking_simulator, precision_hexapod])
def test_implicit_jacobian_columns_match_central_differences(design, rng):
    model, spec, q = nonlinear_model(design, rng)
    poses = forward_kinematics(model, q).poses @ transform_from_vector([1e-4, -2e-4, 3e-4, 1e-4, 2e-4, -1e-4])
    data = PoseMeasurements(q, poses)
    res = LegResiduals(data, ("1",), 1e-5, 1e-5)
    state = CalibrationState(model)
    r0, J, _ = res._linearise(spec, state, slice(None))
    h = 1e-6 * float(model.home[2, 3])
    Jf = np.zeros_like(J)
    for k in range(spec.size):
        e = np.zeros(spec.size)
        e[k] = h
        rp = res._linearise(spec, CalibrationState(spec.apply(model, e)), slice(None))[0]
        rm = res._linearise(spec, CalibrationState(spec.apply(model, -e)), slice(None))[0]
        Jf[:, :, k] = -(rp - rm) / (2 * h)  # J is d(IK length - actual length)
    scale = np.linalg.norm(Jf.reshape(-1, spec.size), axis=0)
    assert np.max(np.abs(J - Jf) / scale) <= 1e-6


def test_parameter_block_names_and_round_trip(rng):
    model, spec, _ = nonlinear_model(precision_hexapod, rng, order=2)
    names = [n for n in spec.names if "nonlinearity" in n]
    assert names == [f"leg{i}.nonlinearity.c2" for i in range(1, 7)]
    assert {spec.units[spec.index(n)] for n in names} == {"length"}
    y = rng.normal(size=spec.size) * 1e-4
    moved = spec.apply(model, y)
    assert np.allclose(spec.difference(model, moved), y, atol=1e-12)
    assert np.allclose(moved.term("nonlinearity").coefficients.ravel(), model.term("nonlinearity").coefficients.ravel() + y[spec.slices()["nonlinearity"]])


def test_bad_terms_are_refused():
    with pytest.raises(ValueError, match="order must be at least 2"):
        parse_terms("nonlinearity:1")
    with pytest.raises(ValueError, match="unknown term 'creep'"):
        parse_terms("creep")
    assert parse_terms("none") == {} and parse_terms("nonlinearity") == {"nonlinearity": 2}
    assert parse_terms("nonlinearity:3") == {"nonlinearity": 3}
    with pytest.raises(ValueError, match="expected shape"):
        ReadingNonlinearity(np.zeros((6, 0)), np.zeros(6), 1.0)
    with pytest.raises(ValueError, match="positive length"):
        ReadingNonlinearity(np.zeros((6, 1)), np.zeros(6), 0.0)


def test_model_file_carries_the_term(tmp_path, rng):
    from hexcal.io.model_file import read_model, write_model
    from hexcal.io.units import Units

    model, _, q = nonlinear_model(precision_hexapod, rng)
    write_model(tmp_path / "m.toml", model, Units("mm", "deg", "xyz"))
    text = (tmp_path / "m.toml").read_text()
    assert "[terms.nonlinearity]" in text and "order = 3" in text
    back = read_model(tmp_path / "m.toml").model
    assert back.term("nonlinearity").order == 3 and back.term("nonlinearity").scale == pytest.approx(model.term("nonlinearity").scale, rel=1e-15)
    assert np.allclose(back.term("nonlinearity").coefficients, model.term("nonlinearity").coefficients, rtol=1e-14, atol=0)
    assert np.max(np.abs(back.actual_lengths(q) - model.actual_lengths(q))) < 1e-14
    # opting in with the order alone: zero coefficients about the home lengths, half the stroke
    plain = (tmp_path / "m.toml").read_text().split("[terms.nonlinearity]")[0] + "[terms.nonlinearity]\norder = 2\n"
    (tmp_path / "p.toml").write_text(plain)
    nl = read_model(tmp_path / "p.toml").model.term("nonlinearity")
    assert nl.order == 2 and not nl.coefficients.any() and nl.scale == pytest.approx(0.025)


@pytest.mark.parametrize("table, message", [
    ("[terms.creep]\norder = 2\n", "[terms].creep: unknown key; expected one of nonlinearity"),
    ("[terms.nonlinearity]\norder = 1\n", "[terms.nonlinearity].order: expected an integer >= 2"),
    ("[terms.nonlinearity]\norder = 2\ncoefficients = [1, 2]\n", "[terms.nonlinearity].coefficients: expected 6 rows of 1 numbers"),
    ("[terms.nonlinearity]\norder = 2\nscale = -1\n", "[terms.nonlinearity].scale: expected a positive length"),
    ("[terms.nonlinearity]\norder = 2\nsize = 1\n", "[terms.nonlinearity].size: unknown key"),
])
def test_bad_terms_table_names_the_key(tmp_path, table, message):
    from hexcal.errors import InputFileError
    from hexcal.io.model_file import read_model, write_model
    from hexcal.io.units import Units

    write_model(tmp_path / "m.toml", precision_hexapod(), Units("mm", "deg", "xyz"))
    (tmp_path / "m.toml").write_text((tmp_path / "m.toml").read_text() + table)
    with pytest.raises(InputFileError) as info:
        read_model(tmp_path / "m.toml")
    assert message in str(info.value)


@pytest.mark.parametrize("design", [docking_simulator, precision_hexapod])
@pytest.mark.parametrize("formulation", ["forward", "implicit"])
def test_fit_recovers_the_term_and_compensation_inverts_it(design, formulation, rng):
    from hexcal.compensation import compensate, round_trip
    from hexcal.identification import Calibrator
    from hexcal.simulation import measure

    base = design()
    h = float(base.home[2, 3])
    nominal = base.with_term(reading_nonlinearity(base, 3))
    spec = ParameterSpec.for_model(nominal)
    y = random_errors(nominal, rng, joint=1e-3 * h, offset=1e-3 * h, frame_position=2e-3 * h, frame_angle=5e-3, spec=spec)
    y[spec.slices()["nonlinearity"]] = rng.normal(0, 2e-4 * h, 12)
    truth = spec.apply(nominal, y)
    P = Box(0.075 * h, np.radians(8)).random(base, 60, rng)
    data = measure(truth, inverse_kinematics(nominal, nominal.world_base @ P @ nominal.platform_tool), rng)
    cal = Calibrator(formulation=formulation).fit(nominal, data)
    assert cal.converged_
    sl = spec.slices()["nonlinearity"]
    assert np.max(np.abs(cal.correction_[sl] - y[sl])) < 1e-9 * h
    # compensation inverts the extended model: the truth reaches the targets
    targets = truth.world_base @ Box(0.075 * h, np.radians(8)).random(base, 50, rng) @ truth.platform_tool
    comp = compensate(cal.model_, targets)
    rt = round_trip(truth, targets, comp.readings)
    assert rt.executed.all() and rt.max()[0] <= 1e-9 * h and rt.max()[1] <= 1e-9
    # the same commands with the term dropped miss by the size of the term
    wrong = compensate(cal.model_.without_term("nonlinearity"), targets)
    assert round_trip(truth, targets, wrong.readings).rms()[0] > 1e-5 * h


def test_exports_carry_the_term_or_say_they_cannot(tmp_path, capsys):
    import json

    from clirun import run

    from hexcal.io.model_file import write_model
    from hexcal.io.units import Units

    base = docking_simulator()
    nl = reading_nonlinearity(base, 2)
    model = base.with_term(nl.replace(np.full((6, 1), 1e-3)))
    write_model(tmp_path / "m.toml", model, Units("mm", "deg", "xyz"))
    code, _, err = run(["export", tmp_path / "m.toml", "--format", "linuxcnc", "-o", tmp_path / "k.hal"], capsys)
    assert code == 1 and "cannot express the model's reading nonlinearity" in err and "--format linuxcnc-kins" in err
    assert not (tmp_path / "k.hal").exists()
    code, _, _ = run(["export", tmp_path / "m.toml", "--format", "linuxcnc-kins", "-o", tmp_path / "hexcalkins.comp"], capsys)
    assert code == 0 and "hexcal_leg_delta" in (tmp_path / "hexcalkins.comp").read_text()
    code, _, _ = run(["export", tmp_path / "m.toml", "--format", "json", "-o", tmp_path / "m.json"], capsys)
    doc = json.loads((tmp_path / "m.json").read_text())["model"]["nonlinearity"]
    assert code == 0 and doc["order"] == 2 and doc["coefficients"] == [[1e-3]] * 6 and doc["scale"] == nl.scale


def test_calibrate_terms_auto_records_the_selection(tmp_path, capsys):
    import json

    from clirun import run

    from hexcal.io.measurement_file import write_measurements
    from hexcal.io.model_file import read_model, write_model
    from hexcal.io.units import Units
    from hexcal.simulation import measure

    base = precision_hexapod()
    rng = np.random.default_rng(3)
    nl = reading_nonlinearity(base, 2)
    truth = base.with_term(nl.replace(rng.normal(0, 50e-6, (6, 1)))).replace(leg_offsets=rng.normal(0, 1e-4, 6))
    P = Box(0.015, np.radians(8)).random(base, 40, rng)
    data = measure(truth, inverse_kinematics(base, P), rng, sigma_position=1e-6, sigma_orientation=np.radians(0.001))
    u = Units("mm", "deg", "xyz")
    write_model(tmp_path / "m.toml", base, u)
    write_measurements(tmp_path / "meas.csv", data, u)
    args = ["calibrate", tmp_path / "m.toml", tmp_path / "meas.csv", "--sigma-position", "0.001",
            "--sigma-orientation", "0.001", "--force"]
    code, out, _ = run(args + ["--out", tmp_path / "out", "--terms", "auto", "--report"], capsys)
    assert code == 0 and "selected terms: nonlinearity:2" in out
    # the report draws each leg's fitted curve with its band
    assert (tmp_path / "out" / "figures" / "terms.png").is_file()
    page = (tmp_path / "out" / "report.html").read_text()
    assert "Model terms" in page and "95% band from the covariance of the leg&#x27;s coefficients" in page
    sel = json.loads((tmp_path / "out" / "result.json").read_text())["term_selection"]
    assert sel["selected"] == "nonlinearity:2" and [c["terms"] for c in sel["candidates"]] == [
        "none", "nonlinearity:2", "nonlinearity:3"]
    none, two = sel["candidates"][:2]
    assert none["held_out_rms"] > 3 * two["held_out_rms"] and two["gain"] > two["fold_scatter"]
    fitted = read_model(tmp_path / "out" / "calibrated.toml").model
    assert np.allclose(fitted.term("nonlinearity").coefficients, truth.term("nonlinearity").coefficients, atol=3e-6)
    # an explicit term set, and a bad one
    # without the term the geometric model cannot reach the data: the quality check fails the fit (exit 4)
    code, _, err = run(args + ["--out", tmp_path / "none", "--terms", "none"], capsys)
    assert code == 4 and "failed its quality check" in err
    assert read_model(tmp_path / "none" / "calibrated.toml").model.term("nonlinearity") is None
    code, _, err = run(args + ["--out", tmp_path / "bad", "--terms", "nonlinearity:1"], capsys)
    assert code == 2 and "order must be at least 2" in err


def test_tolerance_analysis_refuses_a_model_with_terms(tmp_path, capsys):
    from clirun import run

    from hexcal.io.model_file import write_model
    from hexcal.io.units import Units

    base = precision_hexapod()
    write_model(tmp_path / "m.toml", base.with_term(reading_nonlinearity(base, 2)), Units("mm", "deg", "xyz"))
    (tmp_path / "tol.toml").write_text('[units]\nlength = "mm"\nangle = "deg"\n[defaults]\njoints = 0.01\n')
    code, _, err = run(["accuracy", tmp_path / "m.toml", "--tolerances", tmp_path / "tol.toml"], capsys)
    assert code == 1 and "[terms].nonlinearity: the tolerance analysis covers the geometric model" in err
    assert "Traceback" not in err


def test_identifiability_names_what_three_leg_lengths_cannot_separate():
    """With every leg at only three lengths, offset, gain and a cubic are four unknowns for three
    values: one lost combination per leg, named among the leg-model parameters; poses spread over
    the strokes identify them all."""
    from hexcal.identification import Calibrator
    from hexcal.simulation import measure

    base = precision_hexapod().replace(readings="encoder")
    nominal = base.with_term(reading_nonlinearity(base, 3))
    rng = np.random.default_rng(0)
    q0 = nominal.readings_for(nominal.home_lengths)
    grid = q0 + np.array([-0.01, 0.0, 0.01])[rng.integers(0, 3, (60, 6))]
    spread = q0 + rng.uniform(-0.01, 0.01, (60, 6))
    fits = [Calibrator(sigma_position=1e-6, sigma_orientation=1e-5).fit(nominal, measure(nominal, q, rng))
            for q in (grid, spread)]
    assert [f.rank_ for f in fits] == [72 - 12 - 6, 72 - 12]
    lost = fits[0].unidentifiable_[12:]
    assert len(lost) == 6 and len(fits[1].unidentifiable_) == 12
    leg_model = ("offset", "gain", "nonlinearity.c2", "nonlinearity.c3")
    assert all(n.split(".", 1)[1] in leg_model for item in lost for n in item["parameters"])
    assert {n.split(".")[0] for item in lost for n in item["parameters"] if "nonlinearity" in n} == {
        f"leg{i}" for i in range(1, 7)}
