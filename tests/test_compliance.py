"""Axial leg compliance (hexcal.terms.LegCompliance): the statics of the leg forces, their pose
derivative and the Jacobian columns against central differences, the forward kinematics' fixed
point, compensation, the files and the exports."""

import numpy as np
import pytest

from hexcal.frames import pose_error, transform_from_vector
from hexcal.kinematics import forward_kinematics, inverse_kinematics, kinematic_jacobian
from hexcal.measurements import PoseMeasurements
from hexcal.model import docking_simulator, precision_hexapod
from hexcal.parameters import CalibrationState, ParameterSpec
from hexcal.residuals import Evaluation, LegResiduals
from hexcal.simulation import measure, random_errors
from hexcal.terms import FORCE_COLUMNS, LOAD_COLUMNS, LegCompliance, TermContext, parse_terms, reading_nonlinearity
from hexcal.workspace import Box

# (design, payload mass kg, centre of mass in {D} as a fraction of the home height, compliance m/N,
# load scale N): a docking mechanism of 4 t on hydraulic legs; 20 kg of optics on stiff struts
DESIGNS = {"docking": (docking_simulator, 4000.0, 0.2, 5e-9, 2e4), "precision": (precision_hexapod, 20.0, 0.3, 2e-7, 50.0)}


def loads(rng, n, scale, names=LOAD_COLUMNS):
    """Random per-pose extra loads (N, and N m over a metre) for the columns ``names``."""
    return {c: rng.uniform(-scale, scale, n) for c in names}


def compliant_model(case, rng, gains=True, nonlinear=False):
    """A perturbed design with frames, encoder gains, a payload and per-leg compliances (and with
    ``nonlinear`` a quadratic reading nonlinearity, a length-dependent term beside them)."""
    design, mass, com, c, _ = DESIGNS[case]
    nominal = design()
    h = float(nominal.home[2, 3])
    model = nominal.replace(
        world_base=transform_from_vector([0.1 * h, -0.05 * h, 0.02 * h, 0.1, -0.2, 0.3]),
        platform_tool=transform_from_vector([0.01 * h, 0.03 * h, 0.1 * h, 0.3, 0.2, -0.1]),
        readings="encoder" if gains else "length",
    ).with_term(LegCompliance(rng.uniform(0.6 * c, 1.6 * c, (6, 1)), mass, [0.1 * h, -0.05 * h, com * h]))
    if nonlinear:
        model = model.with_term(reading_nonlinearity(model, 2).replace(rng.normal(0, 2e-3 * h, (6, 1))))
    spec = ParameterSpec.for_model(model)
    model = spec.apply(model, random_errors(model, rng, joint=0.01 * h, offset=0.01 * h, spec=spec))
    P = Box(0.05 * h, 0.05).random(nominal, 8, rng)
    q = inverse_kinematics(model, model.world_base @ P @ model.platform_tool)
    return model, spec, q, h


def test_leg_forces_carry_the_payload():
    """Known answer: a symmetric design at home with the centre of mass on its axis shares the
    weight equally, each leg in compression by m g / (6 u_z); elsewhere M^T F is the wrench."""
    base = docking_simulator()
    term = LegCompliance(np.full((6, 1), 5e-9), 4000.0, [0.0, 0.0, 1.0])
    model = base.with_term(term)
    F = term.forces(TermContext(model, {}, base.home[None]))
    legs = base.platform_joints @ base.home[:3, :3].T + base.home[:3, 3] - base.base_joints
    uz = legs[:, 2] / np.linalg.norm(legs, axis=1)
    assert np.allclose(F, -4000.0 * 9.80665 / (6 * uz), rtol=1e-12)
    # an extra load at the tool, and a tilted world: the legs' wrench is the loads' wrench
    tilted = model.replace(world_base=transform_from_vector([0.3, -0.2, 0.1, 0.05, -0.1, 0.2]),
                           platform_tool=transform_from_vector([0.1, 0.2, 0.5, 0.1, 0.0, 0.3]))
    rng = np.random.default_rng(0)
    P = Box(0.3, 0.1).random(base, 5, rng)
    cond = loads(rng, 5, 1e4)
    F = term.forces(TermContext(tilted, cond, P))
    M = kinematic_jacobian(tilted, P)
    Rw = tilted.world_base[:3, :3]
    load = np.column_stack([cond[c] for c in LOAD_COLUMNS]) @ np.kron(np.eye(2), Rw)  # in {B}
    g = 4000.0 * Rw.T @ [0.0, 0.0, -9.80665]
    com = P[:, :3, :3] @ (tilted.platform_tool[:3, :3] @ [0.0, 0.0, 1.0] + tilted.platform_tool[:3, 3])
    tool = P[:, :3, :3] @ tilted.platform_tool[:3, 3]
    w = np.column_stack([g + load[:, :3], np.cross(com, g) + np.cross(tool, load[:, :3]) + load[:, 3:]])
    assert np.allclose(np.einsum("nji,nj->ni", M, F), w, rtol=1e-10, atol=1e-6)
    # measured forces replace the statics
    measured = {c: np.full(5, 1e3 * (i + 1)) for i, c in enumerate(FORCE_COLUMNS)}
    assert np.array_equal(term.forces(TermContext(tilted, measured, P)), np.tile(1e3 * np.arange(1, 7), (5, 1)))


@pytest.mark.parametrize("case", list(DESIGNS))
def test_pose_derivative_matches_central_differences(case):
    from scipy.spatial.transform import Rotation

    rng = np.random.default_rng(1)
    model, spec, q, h = compliant_model(case, rng)
    term = model.term("compliance")
    P = forward_kinematics(model, q).platform
    cond = loads(rng, len(q), DESIGNS[case][4])
    D = term.pose_derivative(None, TermContext(model, cond, P))
    Dfd = np.zeros_like(D)
    for j in range(6):
        def moved(s):
            T = P.copy()
            x = np.zeros(6)
            x[j] = s * 1e-6 * h
            T[:, :3, :3] = Rotation.from_rotvec(x[3:] / h).as_matrix() @ P[:, :3, :3]
            T[:, :3, 3] += x[:3]
            return T
        Dfd[:, :, j] = (term.delta(None, TermContext(model, cond, moved(1)))
                        - term.delta(None, TermContext(model, cond, moved(-1)))) / (2e-6 * h)
    Dfd[:, :, 3:] *= h
    assert np.max(np.abs(D - Dfd)) <= 1e-7 * np.max(np.abs(D))
    assert np.max(np.abs(D)) > 1e-6  # the forces do depend on the pose: a test that can fail


@pytest.mark.parametrize("case", list(DESIGNS))
@pytest.mark.parametrize("loaded, nonlinear", [(False, False), (True, False), (True, True)])
def test_pose_jacobian_columns_match_central_differences(case, loaded, nonlinear):
    """Forward formulation: every column, the compliances' and those through the forces' pose and
    geometry dependence, against central differences of the full forward kinematics; also beside
    a length-dependent term (the columns on ``(I - diag(delta')) M - D``)."""
    from hexcal.jacobian import pose_jacobian

    rng = np.random.default_rng(2)
    model, spec, q, h = compliant_model(case, rng, nonlinear=nonlinear)
    cond = loads(rng, len(q), DESIGNS[case][4]) if loaded else None
    fk = forward_kinematics(model, q, conditions=cond)
    assert fk.all_converged
    Ja = pose_jacobian(model, spec, fk.platform, q, cond)
    step = np.where(np.array(spec.units) == "compliance", 2e-3 * DESIGNS[case][3],
                    np.where(np.array(spec.units) == "angle", 1e-6, 1e-6 * h))
    Jf = np.zeros_like(Ja)
    for k in range(spec.size):
        e = np.zeros(spec.size)
        e[k] = step[k]
        plus = forward_kinematics(spec.apply(model, e), q, fk.platform, conditions=cond).poses
        minus = forward_kinematics(spec.apply(model, -e), q, fk.platform, conditions=cond).poses
        Jf[:, :, k] = (pose_error(fk.poses, plus) - pose_error(fk.poses, minus)) / (2 * step[k])
    scale = np.linalg.norm(Jf.reshape(-1, spec.size), axis=0)
    assert np.max(np.abs(Ja - Jf) / scale) <= 1e-6
    # without the forces' dependence on the pose and the geometry the joint columns would be off
    rigid = model.without_term("compliance")
    J0 = pose_jacobian(rigid, ParameterSpec.for_model(rigid), fk.platform, q)
    joints = [spec.index(f"base{i}.x") for i in range(1, 7)]
    assert np.max(np.abs(Ja[:, :, joints] - J0[:, :, joints]) / scale[joints]) > 1e-5


@pytest.mark.parametrize("case", list(DESIGNS))
@pytest.mark.parametrize("nonlinear", [False, True])
def test_implicit_jacobian_columns_match_central_differences(case, nonlinear):
    rng = np.random.default_rng(3)
    model, spec, q, h = compliant_model(case, rng, nonlinear=nonlinear)
    cond = loads(rng, len(q), DESIGNS[case][4])
    poses = forward_kinematics(model, q, conditions=cond).poses @ transform_from_vector(
        np.array([1e-4, -2e-4, 3e-4, 1e-4, 2e-4, -1e-4]) * [h, h, h, 1, 1, 1])
    res = LegResiduals(PoseMeasurements(q, poses, conditions=cond), ("1",), 1e-5, 1e-5)
    _, J, _ = res._linearise(spec, CalibrationState(model), slice(None))
    step = np.where(np.array(spec.units) == "compliance", 2e-3 * DESIGNS[case][3],
                    np.where(np.array(spec.units) == "angle", 1e-6, 1e-6 * h))
    Jf = np.zeros_like(J)
    for k in range(spec.size):
        e = np.zeros(spec.size)
        e[k] = step[k]
        rp = res._linearise(spec, CalibrationState(spec.apply(model, e)), slice(None))[0]
        rm = res._linearise(spec, CalibrationState(spec.apply(model, -e)), slice(None))[0]
        Jf[:, :, k] = -(rp - rm) / (2 * step[k])  # J is d(IK length - actual length)
    scale = np.linalg.norm(Jf.reshape(-1, spec.size), axis=0)
    assert np.max(np.abs(J - Jf) / scale) <= 1e-6


def test_implicit_jacobian_blocks_take_the_statics_of_the_evaluation():
    """The implicit Jacobian of a block of poses takes the statics that the evaluation at the same
    state computed for every pose (two sessions, blocks that cut them): the columns computed
    afresh; at another state (twice the compliance) it computes them again."""
    rng = np.random.default_rng(5)
    model, spec, q, h = compliant_model("docking", rng)
    q = np.concatenate([q, q[::-1]])
    cond = loads(rng, len(q), DESIGNS["docking"][4])
    poses = forward_kinematics(model, q, conditions=cond).poses
    sessions = ("1", "2", "2", "1", "1", "2", "1", "2") * 2
    res = LegResiduals(PoseMeasurements(q, poses, conditions=cond, sessions=sessions), ("1", "2"), 1e-5, 1e-5)
    state = CalibrationState(model, sessions=("1", "2"), session_offsets=[np.zeros(6), np.full(6, 1e-4 * h)])
    ev = res.evaluate(state)
    blocks = np.concatenate([res.jacobian(spec, state, ev, a, b) for a, b in ((0, 5), (5, 11), (11, 16))])
    scale = np.linalg.norm(blocks, axis=0)
    unshared = Evaluation(ev.r, ev.ok, {**ev.cache, "state": None})
    assert np.max(np.abs(blocks - res.jacobian(spec, state, unshared, 0, len(q))) / scale) <= 1e-13
    term = model.term("compliance")
    other = CalibrationState(model.with_term(term.replace(2 * term.coefficients)), sessions=("1", "2"),
                             session_offsets=state.session_offsets)
    J = res.jacobian(spec, other, ev, 0, len(q))
    assert np.max(np.abs(J - res.jacobian(spec, other, unshared, 0, len(q))) / scale) <= 1e-13
    assert np.max(np.abs(J - blocks) / scale) > 1e-6


@pytest.mark.parametrize("case", list(DESIGNS))
@pytest.mark.parametrize("columns", [(), LOAD_COLUMNS, FORCE_COLUMNS])
def test_forward_kinematics_solves_the_length_pose_fixed_point(case, columns):
    """The inverse kinematics at the pose and the forward kinematics of its readings agree to
    1e-12: the lengths depend on the pose they produce, and the iteration converges to it."""
    rng = np.random.default_rng(4)
    model, _, _, h = compliant_model(case, rng)
    P = Box(0.075 * h, np.radians(8)).random(model, 50, rng)
    T = model.world_base @ P @ model.platform_tool
    cond = loads(rng, 50, 5 * DESIGNS[case][4], columns)
    q = inverse_kinematics(model, T, cond)
    fk = forward_kinematics(model, q, conditions=cond)
    assert fk.all_converged and np.max(fk.residual) <= 1e-12
    e = pose_error(T, fk.poses)
    assert np.max(np.abs(e[:, :3])) <= 1e-12 * h and np.max(np.abs(e[:, 3:])) <= 1e-12
    # the term matters: the rigid model's readings differ by the stretch
    assert np.max(np.abs(q - inverse_kinematics(model.without_term("compliance"), T))) > 1e-6 * h


@pytest.mark.parametrize("case", list(DESIGNS))
@pytest.mark.parametrize("formulation", ["forward", "implicit"])
def test_fit_recovers_the_compliance_and_compensation_inverts_it(case, formulation):
    from hexcal.compensation import compensate, round_trip
    from hexcal.identification import Calibrator

    design, mass, com, c, scale = DESIGNS[case]
    base = design()
    h = float(base.home[2, 3])
    nominal = base.with_term(LegCompliance(np.zeros((6, 1)), mass, [0.1 * h, -0.05 * h, com * h]))
    spec = ParameterSpec.for_model(nominal)
    rng = np.random.default_rng(5)
    y = random_errors(nominal, rng, joint=1e-3 * h, offset=1e-3 * h, frame_position=2e-3 * h, frame_angle=5e-3, spec=spec)
    y[spec.slices()["compliance"]] = rng.uniform(0.6 * c, 1.6 * c, 6)
    truth = spec.apply(nominal, y)
    P = Box(0.075 * h, np.radians(8)).random(base, 60, rng)
    cond = loads(rng, 60, scale)
    data = measure(truth, inverse_kinematics(nominal, nominal.world_base @ P @ nominal.platform_tool), rng,
                   conditions=cond)
    cal = Calibrator(formulation=formulation).fit(nominal, data)
    assert cal.converged_
    sl = spec.slices()["compliance"]
    assert np.max(np.abs(cal.correction_[sl] - y[sl])) < 1e-6 * c
    # compensation inverts the extended model at the targets' loads: the truth reaches them
    targets = truth.world_base @ Box(0.075 * h, np.radians(8)).random(base, 50, rng) @ truth.platform_tool
    tc = loads(rng, 50, scale)
    comp = compensate(cal.model_, targets, conditions=tc)
    rt = round_trip(truth, targets, comp.readings, conditions=tc)
    assert rt.executed.all() and rt.max()[0] <= 1e-9 * h and rt.max()[1] <= 1e-9
    # the same commands without the loads, or without the term, miss by the stretch
    assert round_trip(truth, targets, compensate(cal.model_, targets).readings, conditions=tc).rms()[0] > 1e-6 * h
    wrong = compensate(cal.model_.without_term("compliance"), targets, conditions=tc)
    assert round_trip(truth, targets, wrong.readings, conditions=tc).rms()[0] > 1e-6 * h


def test_identifiability_names_compliance_against_offsets_when_the_force_never_changes():
    """Constant measured leg forces make each stretch a constant length: one lost direction per
    leg, offset against compliance, named with the reason; varying forces identify them."""
    from hexcal.identification import Calibrator

    base = docking_simulator()
    nominal = base.with_term(LegCompliance(np.zeros((6, 1))))
    rng = np.random.default_rng(6)
    q = inverse_kinematics(base, Box(0.3, np.radians(8)).random(base, 40, rng))
    constant = {c: np.full(40, -1e4) for c in FORCE_COLUMNS}
    varying = loads(rng, 40, 3e4, FORCE_COLUMNS)
    fits = [Calibrator(sigma_position=2e-5, sigma_orientation=1e-4).fit(nominal, measure(nominal, q, rng, conditions=c))
            for c in (constant, varying)]
    assert [f.rank_ for f in fits] == [60 - 12 - 6, 60 - 12]
    lost = fits[0].unidentifiable_[12:]
    assert len(lost) == 6 and all("the leg force hardly changed" in item["description"] for item in lost)
    assert all({n.split(".", 1)[1] for n in item["parameters"]} == {"offset", "compliance.c"} for item in lost)


def test_terms_spelling_and_candidates():
    from hexcal.selection import default_candidates, terms_label

    assert parse_terms("compliance") == {"compliance": None}
    assert parse_terms("nonlinearity:3,compliance") == {"nonlinearity": 3, "compliance": None}
    assert terms_label({"nonlinearity": 2, "compliance": None}) == "compliance,nonlinearity:2"
    with pytest.raises(ValueError, match="takes no option"):
        parse_terms("compliance:2")
    base = docking_simulator()
    q = np.zeros((3, 6))
    plain = PoseMeasurements(q, np.broadcast_to(np.eye(4), (3, 4, 4)))
    loaded = PoseMeasurements(q, plain.poses, conditions={c: np.zeros(3) for c in LOAD_COLUMNS})
    # no payload and no load columns: nothing could identify a compliance
    assert all("compliance" not in c for c in default_candidates(base, plain))
    assert {"compliance": None} in default_candidates(base, loaded)
    heavy = base.with_term(LegCompliance(np.zeros((6, 1)), 4000.0, [0.0, 0.0, 1.0]))
    both = default_candidates(heavy, plain)
    assert {"compliance": None} in both and {"nonlinearity": 2, "compliance": None} in both and len(both) == 6


def test_model_file_and_measurement_columns(tmp_path):
    from hexcal.errors import InputFileError
    from hexcal.io.measurement_file import read_measurements, write_measurements
    from hexcal.io.model_file import read_model, write_model
    from hexcal.io.units import Units

    rng = np.random.default_rng(7)
    model, _, q, _ = compliant_model("docking", rng)
    u = Units("mm", "deg", "xyz")
    write_model(tmp_path / "m.toml", model, u)
    text = (tmp_path / "m.toml").read_text()
    assert "[terms.compliance]" in text and "mass = 4000.0" in text
    back = read_model(tmp_path / "m.toml").model.term("compliance")
    term = model.term("compliance")
    assert np.allclose(back.coefficients, term.coefficients, rtol=1e-14, atol=0) and back.mass == term.mass
    assert np.allclose(back.centre_of_mass, term.centre_of_mass, rtol=1e-14) and np.array_equal(back.gravity, term.gravity)
    # a payload needs its centre of mass
    (tmp_path / "bad.toml").write_text(text.split("[terms.compliance]")[0] + "[terms.compliance]\nmass = 10.0\n")
    with pytest.raises(InputFileError, match=r"\[terms.compliance\].centre_of_mass: missing"):
        read_model(tmp_path / "bad.toml")
    # load columns in the file's units: kN and kN*m from the header, N by default
    data = measure(model, q, rng, conditions=loads(rng, len(q), 1e4))
    write_measurements(tmp_path / "meas.csv", data, u)  # the load columns in N and N*m
    assert np.allclose(read_measurements(tmp_path / "meas.csv", u, model.readings, model=model).conditions["mz"],
                       data.conditions["mz"], rtol=1e-12)
    plain = PoseMeasurements(data.readings, data.poses, data.ids)
    write_measurements(tmp_path / "plain.csv", plain, u)
    lines = (tmp_path / "plain.csv").read_text().splitlines()
    head = next(i for i, line in enumerate(lines) if line.startswith("id,"))
    lines[head] += ",fx [kN],fy [kN],fz [kN],mx [kN*m],my [kN*m],mz [kN*m]"
    for k in range(len(q)):
        lines[head + 1 + k] += "," + ",".join(repr(float(data.conditions[c][k] / 1e3)) for c in LOAD_COLUMNS)
    (tmp_path / "loaded.csv").write_text("\n".join(lines) + "\n")
    read = read_measurements(tmp_path / "loaded.csv", u, model.readings, model=model)
    assert all(np.allclose(read.conditions[c], data.conditions[c], rtol=1e-12) for c in LOAD_COLUMNS)
    # a load set given in part is an error naming the file and the missing column
    cut = "\n".join(line.rsplit(",", 1)[0] for line in lines[head:])
    (tmp_path / "part.csv").write_text("\n".join(lines[:head]) + "\n" + cut + "\n")
    with pytest.raises(InputFileError, match=r"part.csv.*missing column mz \(an operating condition the model's "
                                             r"\[terms.compliance\] needs\)"):
        read_measurements(tmp_path / "part.csv", u, model.readings, model=model)


def test_command_line_calibrates_and_exports_the_term(tmp_path, capsys):
    import json

    from clirun import run

    from hexcal.io.measurement_file import write_measurements
    from hexcal.io.model_file import read_model, write_model
    from hexcal.io.units import Units

    base = docking_simulator()
    rng = np.random.default_rng(8)
    truth = base.with_term(LegCompliance(rng.uniform(3e-9, 8e-9, (6, 1)))).replace(leg_offsets=rng.normal(0, 1e-3, 6))
    P = Box(0.3, np.radians(8)).random(base, 40, rng)
    cond = loads(rng, 40, 3e4, FORCE_COLUMNS)
    data = measure(truth, inverse_kinematics(base, P), rng, sigma_position=1e-5, sigma_orientation=np.radians(0.001),
                   conditions=cond)
    u = Units("mm", "deg", "xyz")
    write_model(tmp_path / "m.toml", base, u)
    write_measurements(tmp_path / "plain.csv", PoseMeasurements(data.readings, data.poses, data.ids), u)
    write_measurements(tmp_path / "forces.csv", data, u)  # with f1..f6, N
    args = ["calibrate", tmp_path / "m.toml", "--sigma-position", "0.01", "--sigma-orientation", "0.001", "--force"]
    # no payload in the model and no load columns in the file: the term cannot be used
    code, _, err = run(args[:2] + [tmp_path / "plain.csv"] + args[2:] + ["--out", tmp_path / "x", "--terms", "compliance"],
                       capsys)
    assert code != 0 and "plain.csv: missing column fx (an operating condition the model's [terms.compliance] needs)" in err
    code, out, err = run(args[:2] + [tmp_path / "forces.csv"] + args[2:] + ["--out", tmp_path / "out", "--terms", "auto",
                                                                          "--report"], capsys)
    assert code == 0, err
    assert "selected terms: compliance" in out
    fitted = read_model(tmp_path / "out" / "calibrated.toml").model.term("compliance")
    assert np.allclose(fitted.coefficients, truth.term("compliance").coefficients, rtol=0.05)
    assert (tmp_path / "out" / "figures" / "terms.png").is_file()
    page = (tmp_path / "out" / "report.html").read_text()
    assert "Fitted length change c_i F of each leg" in page and "leg1.compliance.c" in page
    # exports: JSON carries it, genhexkins cannot
    model = tmp_path / "out" / "calibrated.toml"
    code, _, _ = run(["export", model, "--format", "json", "-o", tmp_path / "m.json"], capsys)
    doc = json.loads((tmp_path / "m.json").read_text())["model"]["compliance"]
    assert code == 0 and np.allclose(np.ravel(doc["coefficients"]), fitted.coefficients.ravel(), rtol=1e-15)
    code, _, err = run(["export", model, "--format", "linuxcnc", "-o", tmp_path / "k.hal"], capsys)
    assert code == 1 and "cannot express the model's axial leg compliance" in err and "--format linuxcnc-kins" in err


LOADED_DRIVER = r"""
#include <stdio.h>
#include "model.h"
/* i T[16] load[6]: inverse kinematics; f q[6] T[16] load[6]: forward kinematics from a tool seed */
static int rd(double *v, int n) { for (int i = 0; i < n; i++) if (scanf("%lf", &v[i]) != 1) return 0; return 1; }
int main(void) {
    char c[4];
    while (scanf("%3s", c) == 1) {
        double T[4][4], q[6], out[4][4], res;
        int it, code;
        if (c[0] == 'i') {
            if (!rd(&T[0][0], 16) || !rd(hexcal_extra_load, 6)) return 1;
            code = hexcal_inverse_kinematics(T, q);
            for (int i = 0; i < 6; i++) printf("%.17g ", q[i]);
            printf("%d\n", code);
            continue;
        }
        if (!rd(q, 6) || !rd(&T[0][0], 16) || !rd(hexcal_extra_load, 6)) return 1;
        code = hexcal_forward_kinematics(q, T, out, HEXCAL_FK_TOL, HEXCAL_FK_MAX_ITER, HEXCAL_FK_MAX_ERROR, &it, &res);
        printf("%d ", code);
        for (int i = 0; i < 16; i++) printf("%.17g ", code == HEXCAL_FK_OK ? (&out[0][0])[i] : 0.0);
        printf("\n");
    }
    return 0;
}
"""


@pytest.mark.skipif(__import__("shutil").which("cc") is None and __import__("shutil").which("gcc") is None,
                    reason="no C compiler (cc or gcc) on this machine; .ci/run installs gcc")
def test_c_reference_code_carries_the_compliance(tmp_path):
    """The C leg model's stretch under the payload and hexcal_extra_load is hexcal's: inverse
    kinematics to 1e-13 of the strut length, forward kinematics (the same fixed point) to 1e-12."""
    import shutil
    import subprocess

    from hexcal.io.c_model import c_model_source

    rng = np.random.default_rng(9)
    model, _, _, h = compliant_model("docking", rng, gains=False)
    T = model.world_base @ Box(0.3, np.radians(8)).random(model, 200, rng) @ model.platform_tool
    cond = loads(rng, 200, 2e4)
    w = np.column_stack([cond[c] for c in LOAD_COLUMNS])
    q = inverse_kinematics(model, T, cond)
    (tmp_path / "model.h").write_text("#include <math.h>\n" + c_model_source(model, 1.0, "m"))
    (tmp_path / "driver.c").write_text(LOADED_DRIVER)
    cc = shutil.which("cc") or shutil.which("gcc")
    subprocess.run([cc, "-std=c99", "-O2", "-Wall", "-Werror", "-o", str(tmp_path / "d"), str(tmp_path / "driver.c"),
                    "-lm"], check=True, capture_output=True, text=True)
    num = lambda *a: " ".join(repr(float(v)) for x in a for v in np.ravel(x))  # noqa: E731
    lines = [f"i {num(T[k], w[k])}" for k in range(200)] + [f"f {num(q[k], T[k], w[k])}" for k in range(200)]
    out = subprocess.run([str(tmp_path / "d")], input="\n".join(lines) + "\n", check=True, capture_output=True,
                         text=True).stdout.splitlines()
    ik = np.array([[float(v) for v in line.split()] for line in out[:200]])
    fk = np.array([[float(v) for v in line.split()] for line in out[200:]])
    assert np.max(np.abs(ik[:, :6] - q)) <= 1e-13 * h
    assert np.all(fk[:, 0] == 0)
    assert np.max(np.abs(pose_error(T, fk[:, 1:].reshape(-1, 4, 4)))) <= 1e-12 * h
    # the term matters: without the loads the C commands are off by the stretch
    assert np.max(np.abs(inverse_kinematics(model, T) - q)) > 1e-6 * h
