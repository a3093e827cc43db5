"""Thermal growth of the legs (hexcal.terms.ThermalGrowth): the length model and its Jacobian
columns against central differences, the round trips through the kinematics and compensation, the
files, the C leg model, and what a constant temperature cannot separate."""

import numpy as np
import pytest

from hexcal.frames import pose_error, transform_from_vector
from hexcal.jacobian import finite_difference_jacobian, pose_jacobian
from hexcal.kinematics import forward_kinematics, inverse_kinematics
from hexcal.measurements import PoseMeasurements
from hexcal.model import docking_simulator, precision_hexapod
from hexcal.parameters import CalibrationState, ParameterSpec
from hexcal.residuals import LegResiduals
from hexcal.simulation import measure, random_errors
from hexcal.terms import TEMPERATURE_COLUMNS, ThermalGrowth, parse_terms
from hexcal.workspace import Box


def cycle(rng, n, per_leg=False):
    """A thermal cycle of +/- 4 K about 20 degC over ``n`` poses, per pose or per leg (degC)."""
    phase = 2 * np.pi * np.arange(n) / n + rng.uniform(0, 2 * np.pi)
    if not per_leg:
        return {"temperature": 20.0 + 4.0 * np.sin(phase) + rng.normal(0, 0.2, n)}
    return {c: 20.0 + 4.0 * np.sin(phase + 0.3 * i) + rng.normal(0, 0.2, n)
            for i, c in enumerate(TEMPERATURE_COLUMNS[1:])}


def thermal_model(design, rng, gains=True):
    nominal = design()
    h = float(nominal.home[2, 3])
    model = nominal.replace(
        world_base=transform_from_vector([0.1 * h, -0.05 * h, 0.02 * h, 0.1, -0.2, 0.3]),
        platform_tool=transform_from_vector([0.01 * h, 0.03 * h, 0.1 * h, 0.3, 0.2, -0.1]),
        readings="encoder" if gains else "length",
    ).with_term(ThermalGrowth(rng.uniform(10e-6, 25e-6, (6, 1)), 21.0))
    spec = ParameterSpec.for_model(model)
    model = spec.apply(model, random_errors(model, rng, joint=0.01 * h, offset=0.01 * h, spec=spec))
    P = Box(0.05 * h, 0.05).random(nominal, 8, rng)
    q = inverse_kinematics(model, model.world_base @ P @ model.platform_tool)
    return model, spec, q, h


@pytest.mark.parametrize("per_leg", [False, True])
def test_length_model_and_round_trips(per_leg):
    """L = g q + o + alpha L (T - T_ref) solved exactly; ik then fk returns the pose to 1e-12."""
    rng = np.random.default_rng(0)
    model, _, _, h = thermal_model(precision_hexapod, rng)
    P = Box(0.075 * h, np.radians(8)).random(model, 50, rng)
    T = model.world_base @ P @ model.platform_tool
    cond = cycle(rng, 50, per_leg)
    q = inverse_kinematics(model, T, cond)
    L = model.actual_lengths(q, cond)
    temps = np.column_stack([cond[c] for c in TEMPERATURE_COLUMNS[1:]]) if per_leg else cond["temperature"][:, None]
    alpha = model.term("thermal").coefficients[:, 0]
    assert np.max(np.abs(L - alpha * L * (temps - 21.0) - (model.leg_gains * q + model.leg_offsets))) <= 1e-15
    fk = forward_kinematics(model, q, conditions=cond)
    e = pose_error(T, fk.poses)
    assert fk.all_converged and np.max(np.abs(e[:, :3])) <= 1e-12 * h and np.max(np.abs(e[:, 3:])) <= 1e-12
    # at the reference temperature the term is silent; elsewhere it moves the commands
    ref = {"temperature": np.full(50, 21.0)}
    assert np.allclose(inverse_kinematics(model, T, ref), inverse_kinematics(model.without_term("thermal"), T),
                       rtol=0, atol=1e-15)
    assert np.max(np.abs(q - inverse_kinematics(model, T, ref)) * model.leg_gains) > 1e-6 * h


@pytest.mark.parametrize("design", [docking_simulator, precision_hexapod])
def test_jacobian_columns_match_central_differences(design):
    rng = np.random.default_rng(1)
    model, spec, q, h = thermal_model(design, rng)
    cond = cycle(rng, len(q))
    fk = forward_kinematics(model, q, conditions=cond)
    Ja = pose_jacobian(model, spec, fk.platform, q, cond)
    # one step for all: the expansion columns (1/K) are scaled by L (T - T_ref) ~ h K
    Jf = finite_difference_jacobian(model, spec, q, step=1e-6 * h, conditions=cond)
    scale = np.linalg.norm(Jf.reshape(-1, spec.size), axis=0)
    assert np.max(np.abs(Ja - Jf) / scale) <= 1e-6
    poses = fk.poses @ transform_from_vector(np.array([1e-4, -2e-4, 3e-4, 1e-4, 2e-4, -1e-4]) * [h, h, h, 1, 1, 1])
    res = LegResiduals(PoseMeasurements(q, poses, conditions=cond), ("1",), 1e-5, 1e-5)
    _, J, _ = res._linearise(spec, CalibrationState(model), slice(None))
    Jf = np.zeros_like(J)
    for k in range(spec.size):
        e = np.zeros(spec.size)
        e[k] = 1e-6 * h
        rp = res._linearise(spec, CalibrationState(spec.apply(model, e)), slice(None))[0]
        rm = res._linearise(spec, CalibrationState(spec.apply(model, -e)), slice(None))[0]
        Jf[:, :, k] = -(rp - rm) / (2e-6 * h)
    scale = np.linalg.norm(Jf.reshape(-1, spec.size), axis=0)
    assert np.max(np.abs(J - Jf) / scale) <= 1e-6


@pytest.mark.parametrize("formulation", ["forward", "implicit"])
def test_fit_recovers_the_expansion_and_compensation_inverts_it(formulation):
    from hexcal.compensation import compensate, round_trip
    from hexcal.identification import Calibrator

    base = precision_hexapod()
    h = float(base.home[2, 3])
    nominal = base.with_term(ThermalGrowth(np.zeros((6, 1))))
    spec = ParameterSpec.for_model(nominal)
    rng = np.random.default_rng(2)
    y = random_errors(nominal, rng, joint=1e-3 * h, offset=1e-3 * h, frame_position=2e-3 * h, frame_angle=5e-3, spec=spec)
    y[spec.slices()["thermal"]] = rng.uniform(10e-6, 25e-6, 6)
    truth = spec.apply(nominal, y)
    P = Box(0.075 * h, np.radians(8)).random(base, 60, rng)
    data = measure(truth, inverse_kinematics(nominal, P), rng, conditions=cycle(rng, 60))
    cal = Calibrator(formulation=formulation).fit(nominal, data)
    sl = spec.slices()["thermal"]
    assert cal.converged_ and np.max(np.abs(cal.correction_[sl] - y[sl])) < 1e-12
    targets = truth.world_base @ Box(0.075 * h, np.radians(8)).random(base, 50, rng) @ truth.platform_tool
    tc = cycle(rng, 50)
    rt = round_trip(truth, targets, compensate(cal.model_, targets, conditions=tc).readings, conditions=tc)
    assert rt.executed.all() and rt.max()[0] <= 1e-9 * h and rt.max()[1] <= 1e-9
    wrong = compensate(cal.model_, targets).readings  # at the reference temperature
    assert round_trip(truth, targets, wrong, conditions=tc).rms()[0] > 1e-6 * h


def test_identifiability_names_thermal_against_the_leg_model_when_the_temperature_never_changes():
    from hexcal.identification import Calibrator

    base = precision_hexapod().replace(readings="encoder")
    nominal = base.with_term(ThermalGrowth(np.zeros((6, 1))))
    rng = np.random.default_rng(3)
    q = inverse_kinematics(base, Box(0.015, np.radians(8)).random(base, 40, rng))
    fits = [Calibrator(sigma_position=1e-6, sigma_orientation=1e-5).fit(nominal, measure(nominal, q, rng, conditions=c))
            for c in ({"temperature": np.full(40, 25.0)}, cycle(rng, 40))]
    assert [f.rank_ for f in fits] == [66 - 12 - 6, 66 - 12]
    lost = fits[0].unidentifiable_[12:]
    assert len(lost) == 6 and all("the temperature hardly changed" in item["description"] for item in lost)
    assert all("thermal.alpha" in " ".join(item["parameters"]) for item in lost)


def test_files_spelling_and_c_leg_model(tmp_path):
    import shutil
    import subprocess

    from hexcal.errors import InputFileError
    from hexcal.io.c_model import c_model_source
    from hexcal.io.measurement_file import read_measurements, write_measurements
    from hexcal.io.model_file import read_model, write_model
    from hexcal.io.units import Units
    from hexcal.selection import default_candidates

    assert parse_terms("thermal") == {"thermal": None}
    rng = np.random.default_rng(4)
    model, _, q, h = thermal_model(precision_hexapod, rng, gains=False)
    u = Units("mm", "deg", "xyz")
    write_model(tmp_path / "m.toml", model, u)
    back = read_model(tmp_path / "m.toml").model.term("thermal")
    assert back.reference == 21.0 and np.array_equal(back.coefficients, model.term("thermal").coefficients)
    data = measure(model, q, rng, conditions=cycle(rng, len(q)))
    write_measurements(tmp_path / "meas.csv", data, u)
    read = read_measurements(tmp_path / "meas.csv", u, model.readings, model=model)
    assert np.allclose(read.conditions["temperature"], data.conditions["temperature"], rtol=1e-15)
    write_measurements(tmp_path / "plain.csv", PoseMeasurements(data.readings, data.poses), u)
    with pytest.raises(InputFileError, match=r"plain.csv:1: missing column temperature \(an operating condition "
                                             r"the model's \[terms.thermal\] needs\)"):
        read_measurements(tmp_path / "plain.csv", u, model.readings, model=model)
    # selection offers the term only when the temperature changes
    assert {"thermal": None} in default_candidates(precision_hexapod(), data)
    flat = PoseMeasurements(data.readings, data.poses, conditions={"temperature": np.full(len(q), 25.0)})
    assert all("thermal" not in c for c in default_candidates(precision_hexapod(), flat))
    # the C leg model with hexcal_leg_temperature set per pose
    cc = shutil.which("cc") or shutil.which("gcc")
    if cc is None:
        pytest.skip("no C compiler (cc or gcc) on this machine; .ci/run installs gcc")
    T = model.world_base @ Box(0.015, np.radians(8)).random(model, 100, rng) @ model.platform_tool
    cond = cycle(rng, 100, per_leg=True)
    temps = np.column_stack([cond[c] for c in TEMPERATURE_COLUMNS[1:]])
    q = inverse_kinematics(model, T, cond)
    driver = r"""
#include <stdio.h>
#include "model.h"
static int rd(double *v, int n) { for (int i = 0; i < n; i++) if (scanf("%lf", &v[i]) != 1) return 0; return 1; }
int main(void) {
    double T[4][4], q[6], out[4][4], res;
    int it;
    while (rd(&T[0][0], 16) && rd(hexcal_leg_temperature, 6) && rd(q, 6)) {
        double ik[6];
        hexcal_inverse_kinematics(T, ik);
        int code = hexcal_forward_kinematics(q, T, out, HEXCAL_FK_TOL, HEXCAL_FK_MAX_ITER, HEXCAL_FK_MAX_ERROR, &it, &res);
        for (int i = 0; i < 6; i++) printf("%.17g ", ik[i]);
        printf("%d ", code);
        for (int i = 0; i < 16; i++) printf("%.17g ", (&out[0][0])[i]);
        printf("\n");
    }
    return 0;
}
"""
    (tmp_path / "model.h").write_text("#include <math.h>\n" + c_model_source(model, 1.0, "m"))
    (tmp_path / "driver.c").write_text(driver)
    subprocess.run([cc, "-std=c99", "-O2", "-Wall", "-Werror", "-o", str(tmp_path / "d"), str(tmp_path / "driver.c"),
                    "-lm"], check=True, capture_output=True, text=True)
    lines = [" ".join(repr(float(v)) for v in np.concatenate([T[k].ravel(), temps[k], q[k]])) for k in range(100)]
    out = subprocess.run([str(tmp_path / "d")], input="\n".join(lines) + "\n", check=True, capture_output=True,
                         text=True).stdout.splitlines()
    rows = np.array([[float(v) for v in line.split()] for line in out])
    assert np.max(np.abs(rows[:, :6] - q)) <= 1e-15 * h and np.all(rows[:, 6] == 0)
    assert np.max(np.abs(pose_error(T, rows[:, 7:].reshape(-1, 4, 4)))) <= 1e-12 * h


def test_linuxcnc_component_reads_the_leg_temperatures_from_pins(tmp_path, capsys):
    """The generated kinematics component carries the thermal leg model and sets its leg
    temperatures from input pins NAME.temperature.1..6 before every kinematics call (starting at
    T_ref); a model without such a term has no input pins."""
    from clirun import run

    from hexcal.io.controllers import linuxcnc_component
    from hexcal.io.model_file import write_model
    from hexcal.io.units import Units

    model = docking_simulator().with_term(ThermalGrowth(np.full((6, 1), 12e-6), 22.0))
    write_model(tmp_path / "m.toml", model, Units("mm", "deg", "xyz"))
    code, _, err = run(["export", tmp_path / "m.toml", "--format", "linuxcnc-kins", "-o", tmp_path / "hexcalkins.comp"],
                       capsys)
    comp = (tmp_path / "hexcalkins.comp").read_text()
    assert code == 0, err
    assert 'hal_pin_float_newf(HAL_IN, &hexcal_hal->temperature[i], comp_id, "%s.temperature.%d", prefix, i + 1)' in comp
    assert "if (!res) *hexcal_hal->temperature[i] = hexcal_leg_temperature[i];" in comp
    assert "hexcal_leg_temperature[i] = *hexcal_hal->temperature[i];" in comp
    forward, inverse = comp.split("int kinematicsForward(")[1], comp.split("int kinematicsInverse(")[1]
    assert "hexcal_read_inputs();" in forward.split("hexcal_forward_kinematics(")[0]
    assert "hexcal_read_inputs();" in inverse.split("hexcal_inverse_kinematics(")[0]
    assert "temperature[" not in linuxcnc_component(docking_simulator())


def test_compensate_extrapolates_near_the_measured_temperatures_and_refuses_far_from_them(tmp_path, capsys):
    """calibrate records the temperature range of its poses; compensate flags a target just
    outside it (its commands still the model's) and refuses one in kelvin (no commands)."""
    import csv
    import json

    from clirun import run

    from hexcal.io.model_file import read_model
    from hexcal.io.results import read_calibration

    d = tmp_path
    code, _, err = run(["simulate", "--design", "precision-hexapod", "--terms", "thermal", "--poses", "40", "--seed",
                        "5", "--sigma-position", "1e-6", "--sigma-orientation", "1e-4", "-o", d / "sim", "-q"], capsys)
    assert code == 0, err
    code, _, err = run(["calibrate", d / "sim" / "nominal.toml", d / "sim" / "measurements.csv", "--terms", "thermal",
                        "--sigma-position", "1e-6", "--sigma-orientation", "1e-4", "-o", d / "fit", "-q"], capsys)
    assert code == 0, err
    def read_csv(path):
        return list(csv.DictReader(line for line in open(path) if not line.startswith("#")))

    sim = read_csv(d / "sim" / "measurements.csv")
    table = {c: np.array([float(r[c]) for r in sim]) for c in ("x", "y", "z", "rx", "ry", "rz", "temperature")}
    mf = read_model(d / "fit" / "calibrated.toml")
    ranges = read_calibration(mf, d / "fit" / "calibrated.toml").measured_conditions.ranges
    assert ranges == {"temperature": (table["temperature"].min(), table["temperature"].max())}
    low, high = ranges["temperature"]
    temps = [0.5 * (low + high), high + 1.5, low - 2.0, 0.5 * (low + high) + 273.15]
    with open(d / "targets.csv", "w") as f:
        f.write("id,x,y,z,rx,ry,rz,temperature\n")
        for k, t in enumerate(temps):
            pose = [table[c][0] for c in ("x", "y", "z", "rx", "ry", "rz")]  # one measured pose
            f.write(",".join(map(repr, [k + 1, *map(float, pose), t])) + "\n")
    code, out, err = run(["compensate", d / "fit" / "calibrated.toml", d / "targets.csv", "-o", d / "cmd.csv", "--json"],
                         capsys)
    assert code == 0, err
    rows = read_csv(d / "cmd.csv")
    assert [r["reachable"] for r in rows] == ["true", "true", "true", "false"]
    assert rows[0]["status"] == "ok"
    assert rows[1]["status"] == f"extrapolated: temperature {high + 1.5:.2f} degC outside the measured {low:.2f} degC..{high:.2f} degC"
    assert rows[2]["status"].startswith("extrapolated: temperature")
    assert rows[3]["status"].startswith("refused: temperature") and "kelvin" in rows[3]["status"]
    assert all(rows[3][f"l{i}"] == "" for i in range(1, 7))
    # the extrapolated commands are the model's inverse kinematics at the given temperature
    T = transform_from_vector(np.r_[[table[c][0] for c in ("x", "y", "z")],
                                    np.radians([table[c][0] for c in ("rx", "ry", "rz")])])[None]
    q = inverse_kinematics(mf.model, T, {"temperature": np.array([high + 1.5])})[0]
    np.testing.assert_allclose([float(rows[1][f"l{i}"]) for i in range(1, 7)], q, rtol=0, atol=1e-15)
    summary = json.loads(out[out.index("{"):])
    assert summary["reachable"] == 3 and summary["extrapolated"] == 2 and summary["outside_box"] == 0
    assert summary["conditions_outside"]["temperature"] == pytest.approx(2.0, abs=1e-12)
    assert "operating conditions outside the ranges the calibration measured, temperature by up to 2.000 degC" in err
    # the exports carry the ranges: the C header checks its inputs against them, the JSON lists them
    code, _, err = run(["export", d / "fit" / "calibrated.toml", "--format", "c-header", "-o", d / "m.h"], capsys)
    assert code == 0, err
    header = (d / "m.h").read_text()
    assert header.count("hexcal_range_state(hexcal_leg_temperature[") == 6
    assert f"hexcal_range_state(hexcal_leg_temperature[0], {low!r}, {high!r}," in header
    code, _, err = run(["export", d / "fit" / "calibrated.toml", "--format", "json", "-o", d / "m.json"], capsys)
    assert code == 0, err
    assert json.loads((d / "m.json").read_text())["calibration"]["measured_conditions"] == {"temperature": [low, high]}
