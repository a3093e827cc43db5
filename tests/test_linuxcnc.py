"""The export in the real LinuxCNC 2.9: genhexkins.so and the generated calibrated-kinematics
component driven directly (1,000 poses), and the whole LinuxCNC headless (homing, 20 MDI moves),
for a calibrated model of each built-in design, and for one that carries every model term, its
conditions and loads set on the component's input pins. Skipped with the reason where LinuxCNC is
absent; `.ci/run` installs it."""

import os
import subprocess

import numpy as np
import pytest
import real_linuxcnc
from clirun import run

from test_export import ALL_TERMS, c_input_values, python_conditions, random_conditions, term_model

from hexcal.compensation import compensate
from hexcal.identification import Calibrator
from hexcal.io.controllers import component_input_pins
from hexcal.io.model_file import read_model, write_model
from hexcal.io.results import calibration_table
from hexcal.io.tables import read_table
from hexcal.io.units import Units
from hexcal.kinematics import joint_lengths, platform_pose
from hexcal.model import docking_simulator, precision_hexapod
from hexcal.simulation import simulate_campaign
from hexcal.workspace import Box

REASON = real_linuxcnc.missing()
pytestmark = pytest.mark.skipif(REASON is not None, reason=REASON or "")

UNITS = Units("mm", "deg", "xyz")
DESIGNS = {"docking": (docking_simulator, 0.3), "precision": (precision_hexapod, 0.01)}  # and their workspace, m
SIGMA_P, SIGMA_O = 20e-6, np.radians(0.005)


@pytest.fixture(scope="module")
def designs(tmp_path_factory):
    """``get(name, readings)``: a simulated campaign of a built-in design (with encoder readings:
    gains near 1 um per count and leg offsets of metres or decimetres), calibrated and written as
    calibrated.toml in mm/deg; each one made once."""
    made = {}

    def get(name, readings):
        if (name, readings) not in made:
            made[name, readings] = _calibrated_design(tmp_path_factory, name, readings)
        return made[name, readings]

    return get


def _calibrated_design(tmp_path_factory, name, readings):
    factory, reach = DESIGNS[name]
    nominal = factory()
    if readings == "encoder":
        nominal = nominal.replace(
            readings="encoder", leg_gains=np.full(6, 1e-6), leg_offsets=nominal.home_lengths - 0.5 * reach
        )
    camp = simulate_campaign(
        nominal, np.random.default_rng(5), n_poses=40, sigma_position=SIGMA_P, sigma_orientation=SIGMA_O,
        box=Box(reach, np.radians(5.0)),
    )
    cal = Calibrator(sigma_position=SIGMA_P, sigma_orientation=SIGMA_O).fit(camp.nominal, camp.measurements)
    folder = tmp_path_factory.mktemp(f"{name}-{readings}")
    path = folder / "calibrated.toml"
    write_model(path, cal.model_, UNITS, extra={"calibration": calibration_table(cal, UNITS, "m.csv")})
    model = read_model(path).model  # the model exactly as the export reads it
    assert np.abs(model.world_base[:3, 3]).max() > 1e-3  # the frames to fold are not trivial
    if readings == "encoder":
        assert np.all(np.abs(model.leg_offsets) > 0.1 * reach)
    return path, model, reach


ALL = [(d, r) for d in DESIGNS for r in ("length", "encoder")]


@pytest.fixture(scope="module")
def termed(designs, tmp_path_factory):
    """The calibrated docking simulator on encoder readings with all four model terms
    (tests/test_export.py's), written as terms.toml in mm/deg (without a [calibration] table) and
    read back."""
    _, model, reach = designs("docking", "encoder")
    path = tmp_path_factory.mktemp("terms") / "terms.toml"
    write_model(path, term_model(model, ALL_TERMS, np.random.default_rng(21)), UNITS)
    return path, read_model(path).model, reach


def pin_values(model, name, cond, measured):
    """Per pose, the ``(pin, value)`` of every input pin of the component ``name`` for the conditions
    ``cond`` (SI) and the poses with ``measured`` leg forces: mm, degrees, degC, N and N mm."""
    pins = component_input_pins(model, name)
    values = c_input_values(model, cond, measured, 1e-3)
    return [[(pin, str(int(v)) if unit == "bit" else repr(float(v))) for (pin, unit, _), v in zip(pins, row)]
            for row in values]


def conditioned_commands(model, T, cond, measured):
    """``compensate``'s readings of the tool poses ``T`` under each pose's conditions (the poses with
    measured leg forces and the others each in one call)."""
    out = np.full((len(T), 6), np.nan)
    for group, forces in ((measured, True), (~measured, False)):
        if group.any():
            c = python_conditions({k: v[group] for k, v in cond.items()}, forces)
            out[group] = compensate(model, T[group], conditions=c).readings
    return out


def tool_poses(model, n, reach, seed):
    """``n`` reachable tool poses T_D^W and their LinuxCNC pose vectors (mm, degrees)."""
    P = Box(reach, np.radians(5.0)).random(model, n, np.random.default_rng(seed))
    T = model.world_base @ P @ model.platform_tool
    return T, UNITS.pose_from_si(T)


def home_vector(model):
    return UNITS.pose_from_si(model.world_base @ model.home @ model.platform_tool)


def assert_pose_close(got, commanded, tol=1e-9):
    """Positions in mm and angles in degrees, each within ``tol``."""
    got, commanded = np.asarray(got), np.asarray(commanded)
    assert np.max(np.abs(got[..., :3] - commanded[..., :3])) <= tol
    dang = (got[..., 3:] - commanded[..., 3:] + 180.0) % 360.0 - 180.0
    assert np.max(np.abs(dang)) <= tol


def export(capsys, *args):
    code, out, err = run(["export", *map(str, args)], capsys)
    assert code == 0, err
    return out


@pytest.fixture(scope="module")
def harness(tmp_path_factory):
    return real_linuxcnc.KinsHarness(tmp_path_factory.mktemp("harness"))


def _fk_commands(joints, seed):
    return [
        "fk " + " ".join(repr(float(v)) for v in j) + " " + " ".join(repr(float(v)) for v in seed) for j in joints
    ]


def _parse(lines):
    rows = np.array([[float(v) for v in line.split()] for line in lines])
    return rows[:, 0].astype(int), rows[:, 1:]


@pytest.mark.parametrize("name, readings", ALL)
def test_real_genhexkins_with_the_exported_hal(name, readings, designs, harness, tmp_path, capsys):
    """genhexkins.so with the exported setp lines: its strut lengths are hexcal's, and its forward
    kinematics from [TRAJ]HOME lands on the pose, on 1,000 poses."""
    path, model, reach = designs(name, readings)
    export(capsys, path, "--format", "linuxcnc", "-o", tmp_path / "kinematics.hal")
    T, vec = tool_poses(model, 1000, reach, 11)
    expected = joint_lengths(model, platform_pose(model, T)) * 1e3
    home = home_vector(model)
    setp = real_linuxcnc.setp_lines((tmp_path / "kinematics.hal").read_text())
    # the kinematics-switching wrapper starts its first forward call from zeros: make one call first
    warm = _fk_commands(joint_lengths(model, model.home[None]) * 1e3, home)
    ik = ["ik " + " ".join(repr(float(v)) for v in p) for p in vec]
    lines = harness.run(real_linuxcnc.MODULES / "genhexkins.so", setp + warm + ik + _fk_commands(expected, home))
    code, joints = _parse(lines[1:1001])
    assert np.all(code == 0)
    assert np.max(np.abs(joints[:, :6] - expected)) <= 1e-9
    code, poses = _parse(lines[1001:])
    assert np.all(code == 0)
    assert_pose_close(poses, vec)


def _build_component(path, folder, name, capsys, install=False):
    comp = folder / f"{name}.comp"
    export(capsys, path, "--format", "linuxcnc-kins", "-o", comp, "--ini", folder / f"{name}-settings.ini")
    res = subprocess.run(
        ["halcompile", "--install" if install else "--compile", comp.name], cwd=folder, capture_output=True, text=True
    )
    assert res.returncode == 0, res.stdout + res.stderr
    return folder / f"{name}.so"


@pytest.mark.parametrize("name, readings", ALL)
def test_component_kinematics_match_compensate(name, readings, designs, harness, tmp_path, capsys):
    """The generated component, built by halcompile: its joints are hexcal's compensated readings
    and its forward kinematics returns the pose, on 1,000 poses."""
    path, model, reach = designs(name, readings)
    so = _build_component(path, tmp_path, "hexcalkins", capsys)
    T, vec = tool_poses(model, 1000, reach, 12)
    comp = compensate(model, T)
    readings = comp.readings * (1e3 if model.readings == "length" else 1.0)
    ik = ["ik " + " ".join(repr(float(v)) for v in p) for p in vec]
    lines = harness.run(so, ik + _fk_commands(readings, home_vector(model)) + ["getp hexcalkins.fwd-kins-fail"])
    code, joints = _parse(lines[:1000])
    assert np.all(code == 0)
    gains_mm = 1.0 if model.readings == "length" else model.leg_gains * 1e3  # mm per reading unit
    assert np.max(np.abs(joints[:, :6] - readings) * gains_mm) <= 1e-9  # as lengths, mm
    code, poses = _parse(lines[1000:2000])
    assert np.all(code == 0)
    assert_pose_close(poses, vec)
    assert lines[2000] == "0"


def test_component_with_every_term_follows_its_input_pins(termed, harness, tmp_path, capsys):
    """The component of a model with all four terms, built by halcompile: its input pins start at
    the terms' reference conditions, and on 1,000 poses, each with its own conditions and loads set
    on the pins (a third with measured leg forces), its joints are `compensate`'s commands for the
    same conditions (1e-9 mm) and its forward kinematics returns the pose (1e-9 mm, 1e-9 deg)."""
    path, model, reach = termed
    so = _build_component(path, tmp_path, "hexcalkins", capsys)
    n = 1000
    T, vec = tool_poses(model, n, reach, 15)
    cond = random_conditions(model, n, np.random.default_rng(16))
    measured = np.arange(n) % 3 == 0
    commands = conditioned_commands(model, T, cond, measured)
    pins = pin_values(model, "hexcalkins", cond, measured)
    setp = [[f"setp {pin} {value}" for pin, value in pose] for pose in pins]
    defaults = [f"getp {pin}" for pin, _, _ in component_input_pins(model, "hexcalkins")]
    lines = harness.run(so, defaults + [c for k, p in enumerate(vec) for c in setp[k] + ["ik " + _numbers(p)]]
                        + [c for k in range(n) for c in setp[k] + _fk_commands(commands[k:k + 1], home_vector(model))])
    pc = model.term("pose_correction")
    reference = {**{k: np.zeros(1) for k in cond}, **{f"t{i}": np.full(1, model.term("thermal").reference) for i in
                 range(1, 7)}, **{v: np.full(1, r) for v, r in zip(pc.variables, pc.reference)}}
    expected = c_input_values(model, reference, np.zeros(1, dtype=bool), 1e-3)[0]
    assert np.array_equal(np.array(lines[:len(defaults)], dtype=float), expected)
    code, joints = _parse(lines[len(defaults):len(defaults) + n])
    assert np.all(code == 0)
    assert np.max(np.abs(joints[:, :6] - commands) * model.leg_gains * 1e3) <= 1e-9  # as lengths, mm
    code, poses = _parse(lines[len(defaults) + n:])
    assert np.all(code == 0)
    assert_pose_close(poses, vec)
    # the pins matter: the commands at the reference conditions are a millimetre and more away
    assert np.max(np.abs(compensate(model, T).readings - commands) * model.leg_gains) > 1e-3


def _numbers(values):
    return " ".join(repr(float(v)) for v in values)


def _targets_csv(path, vec, columns=None):
    """A target file of the poses ``vec`` (mm, deg) and the condition ``columns`` (in the files' default units)."""
    columns = columns or {}
    rows = [",".join(["x", "y", "z", "rx", "ry", "rz", *columns])]
    rows += [",".join(repr(float(v)) for v in [*p, *(c[k] for c in columns.values())]) for k, p in enumerate(vec)]
    path.write_text("\n".join(rows) + "\n")


def assert_sample_untouched(cfg):
    """The copied sample configuration (the export's template) is as LinuxCNC ships it."""
    for p in real_linuxcnc.SAMPLE.rglob("*"):
        if p.is_file():
            assert (cfg / p.relative_to(real_linuxcnc.SAMPLE)).read_bytes() == p.read_bytes(), p.name


def ini_hal_entries(ini):
    """The uncommented HALFILE, POSTGUI_HALFILE and HALCMD lines of an INI, spaces normalised."""
    keys = ("HALFILE", "POSTGUI_HALFILE", "HALCMD")
    entries = [line.split("=", 1) for line in ini.read_text().splitlines() if line.split("=")[0].strip() in keys]
    return [f"{k.strip()} = {' '.join(v.split())}" for k, v in entries]


def _check_run(record, model, vec, expected_joints, joint_scale):
    """No error, homed at [home], and each move's joints and pose as expected (1e-9 mm, 1e-9 deg)."""
    assert record["errors"] == [], record["log"]
    assert record["homed"]
    assert_pose_close(record["home"]["pose"], home_vector(model))
    assert len(record["moves"]) == len(vec)
    joints = np.array([m["joints"] for m in record["moves"]])
    assert np.max(np.abs(joints - expected_joints) * joint_scale) <= 1e-9
    assert_pose_close([m["pose"] for m in record["moves"]], vec)


@pytest.mark.parametrize("name", list(DESIGNS))
def test_full_linuxcnc_with_genhexkins(name, designs, tmp_path, capsys):
    """The documented path: copy the stock hexapod sample, export into it, run the written INI
    headless; the template's files are left as they were."""
    path, model, reach = designs(name, "length")
    cfg = real_linuxcnc.copy_sample(tmp_path / "hexapod")
    export(capsys, path, "--format", "linuxcnc", "-o", cfg / "calibrated.hal",
           "--ini", cfg / "calibrated.ini", "--ini-template", cfg / "hexapod.ini")
    assert_sample_untouched(cfg)
    hal = ini_hal_entries(cfg / "calibrated.ini")
    assert "HALFILE = calibrated.hal" in hal and "HALFILE = kinematics.hal" not in hal
    real_linuxcnc.make_headless(cfg / "calibrated.ini")
    T, vec = tool_poses(model, 20, reach, 13)
    record = real_linuxcnc.run_stack(cfg / "calibrated.ini", vec)
    _check_run(record, model, vec, joint_lengths(model, platform_pose(model, T)) * 1e3, 1.0)
    home_joints = np.array(record["home"]["joints"])
    assert np.max(np.abs(home_joints - model.home_lengths * 1e3)) <= 1e-9


needs_install = pytest.mark.skipif(REASON is None and real_linuxcnc.cannot_install() is not None,
                                   reason=real_linuxcnc.cannot_install() or "")


@needs_install
@pytest.mark.parametrize("name", list(DESIGNS))
def test_full_linuxcnc_with_the_calibrated_component(name, designs, tmp_path, capsys):
    """The component built, installed and loaded as [KINS]KINEMATICS drives an encoder model (gains,
    offsets of decimetres or metres) to the commands of `hexcal compensate`."""
    path, model, reach = designs(name, "encoder")
    T, vec = tool_poses(model, 20, reach, 14)
    record, commands = _run_component(path, vec, name, None, tmp_path, capsys)
    _check_run(record, model, vec, commands, model.leg_gains * 1e3)


@needs_install
def test_full_linuxcnc_with_every_term_and_its_pins_set_by_halcmd(termed, tmp_path, capsys):
    """The component of a model with all four terms in the full LinuxCNC: before each of 20 MDI moves
    `halcmd setp` sets its input pins to that pose's conditions and loads (leg temperatures, an
    extra load on {D}, elevation and machine temperature; leg forces given but not selected), and
    the joints are the commands of `hexcal compensate` for a target file with the same conditions
    in its columns (N, N m, deg, degC): the pins' units are converted as the files' are."""
    path, model, reach = termed
    T, vec = tool_poses(model, 20, reach, 17)
    cond = random_conditions(model, 20, np.random.default_rng(18))
    measured = np.zeros(20, dtype=bool)
    columns = {k: np.degrees(v) if k == "elevation" else v for k, v in python_conditions(cond, False).items()}
    record, commands = _run_component(path, vec, "terms", (columns, pin_values(model, "PIN", cond, measured)),
                                      tmp_path, capsys)
    _check_run(record, model, vec, commands, model.leg_gains * 1e3)
    assert np.max(np.abs(compensate(model, T).readings - commands) * model.leg_gains) > 1e-3  # the pins matter


def _run_component(path, vec, tag, conditions, tmp_path, capsys):
    """Build and install the component of the model file ``path``, write the configuration from the
    stock sample, run it headless to the poses ``vec`` and return the display's record and the
    commands of `hexcal compensate` for the poses; ``conditions`` is None, or the target file's
    condition columns and each pose's pin values (pins named ``PIN.*``, set before its move)."""
    comp_name = f"hexcaltest{os.getpid()}{tag}"  # installed for all: unique to this run
    cfg = real_linuxcnc.copy_sample(tmp_path / "hexapod")
    build = tmp_path / "build"
    build.mkdir()
    installed = real_linuxcnc.MODULES / f"{comp_name}.so"
    columns, pins = conditions or ({}, None)
    if pins is not None:
        pins = [[(pin.replace("PIN.", comp_name + ".", 1), value) for pin, value in pose] for pose in pins]
    try:
        _build_component(path, build, comp_name, capsys, install=True)
        export(capsys, path, "--format", "linuxcnc-kins", "-o", build / f"{comp_name}.comp", "--force",
               "--ini", cfg / "calibrated.ini", "--ini-template", cfg / "hexapod.ini")
        assert_sample_untouched(cfg)
        hal = ini_hal_entries(cfg / "calibrated.ini")
        assert not any("kinematics.hal" in e or "switchkins" in e for e in hal), hal
        assert "POSTGUI_HALFILE = calibrated.hexapod_postgui.hal" in hal
        real_linuxcnc.make_headless(cfg / "calibrated.ini")
        _targets_csv(tmp_path / "targets.csv", vec, columns)
        uncalibrated = [] if conditions is None else ["--allow-uncalibrated"]  # terms.toml has no [calibration]
        code, _, err = run(["compensate", str(path), str(tmp_path / "targets.csv"), "-o", str(tmp_path / "cmd.csv"),
                            *uncalibrated], capsys)
        assert code == 0, err
        table = read_table(tmp_path / "cmd.csv")
        commands = np.column_stack([np.array(table.strings(f"l{i}"), dtype=float) for i in range(1, 7)])
        record = real_linuxcnc.run_stack(cfg / "calibrated.ini", vec, pins=pins)
    finally:
        installed.unlink(missing_ok=True)
    return record, commands
