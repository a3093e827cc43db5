"""Exports: LinuxCNC genhexkins geometry against genhexkins' own pose convention, the C header
compiled and run against Python, the JSON document, the calibration record and the command."""

import json
import shutil
import subprocess

import numpy as np
import pytest
from clirun import run
from scipy.spatial.transform import Rotation

from hexcal.errors import InputFileError
from hexcal.frames import make_transform
from hexcal.identification import Calibrator
from hexcal.compensation import compensate
from hexcal.io.c_model import c_model_source
from hexcal.io.controllers import (
    TOOL_OFFSET_NET,
    c_header,
    genhexkins_max_error,
    json_document,
    linuxcnc_component,
    linuxcnc_hal,
    linuxcnc_ini,
    merge_ini,
)
from hexcal.io.model_file import read_model, write_model
from hexcal.io.results import calibration_table, read_calibration, read_result, result_document, write_result
from hexcal.io.units import Units
from hexcal.kinematics import forward_kinematics, inverse_kinematics, joint_lengths, platform_pose
from hexcal.model import Hexapod, docking_simulator, precision_hexapod
from hexcal.parameters import ParameterSpec
from hexcal.simulation import random_errors, simulate_campaign
from hexcal.workspace import Box

UNITS = Units("mm", "deg", "xyz")


@pytest.fixture(scope="module")
def fitted(tmp_path_factory):
    """A calibrated docking simulator with large frame errors, its files and the calibrator."""
    d = tmp_path_factory.mktemp("fit")
    camp = simulate_campaign(
        docking_simulator(),
        np.random.default_rng(5),
        n_poses=40,
        sigma_position=20e-6,
        sigma_orientation=np.radians(0.005),
        box=Box(0.3, np.radians(8.0)),
        error_scale={"frame_position": 0.05, "frame_angle": 0.05},
    )
    cal = Calibrator(sigma_position=20e-6, sigma_orientation=np.radians(0.005)).fit(camp.nominal, camp.measurements)
    write_model(d / "calibrated.toml", cal.model_, UNITS, extra={"calibration": calibration_table(cal, UNITS, "m.csv")})
    write_result(d / "result.json", result_document(cal, UNITS, cal.ids_))
    return d, cal, camp


def random_tool_poses(model, n, seed):
    rng = np.random.default_rng(seed)
    return (
        model.world_base
        @ Box(0.3, np.radians(8.0)).random(model, n, rng)
        @ model.platform_tool
    )


def parse_hal(text):
    """genhexkins joints from `setp` lines: base (6, 3), platform (6, 3)."""
    out = {"base": np.full((6, 3), np.nan), "platform": np.full((6, 3), np.nan)}
    for line in text.splitlines():
        parts = line.split()
        if parts[:1] == ["setp"] and parts[1].startswith(("genhexkins.base.", "genhexkins.platform.")):
            _, kind, n, axis = parts[1].split(".")
            out[kind][int(n), "xyz".index(axis)] = float(parts[2])
    return out["base"], out["platform"]


def genhexkins_strut_lengths(base, platform, x, y, z, a, b, c):
    """genhexkins' inverse kinematics: R = Rz(c) Ry(b) Rx(a), a, b, c in degrees (one pose)."""
    a, b, c = np.radians([a, b, c])
    Rx = np.array([[1, 0, 0], [0, np.cos(a), -np.sin(a)], [0, np.sin(a), np.cos(a)]])
    Ry = np.array([[np.cos(b), 0, np.sin(b)], [0, 1, 0], [-np.sin(b), 0, np.cos(b)]])
    Rz = np.array([[np.cos(c), -np.sin(c), 0], [np.sin(c), np.cos(c), 0], [0, 0, 1]])
    R = Rz @ Ry @ Rx
    return np.linalg.norm(platform @ R.T + np.array([x, y, z]) - base, axis=1)


@pytest.mark.parametrize("unit, scale", [("mm", 1e-3), ("m", 1.0)])
def test_linuxcnc_geometry_reproduces_leg_lengths(fitted, unit, scale):
    _, cal, _ = fitted
    model = cal.model_
    assert not np.allclose(model.world_base, np.eye(4), atol=1e-3)  # frames really are folded
    base, plat = parse_hal(linuxcnc_hal(model, unit))
    assert np.all(np.isfinite(base)) and np.all(np.isfinite(plat))
    T = random_tool_poses(model, 1000, 1)
    xyz = T[:, :3, 3] / scale
    abc = Rotation.from_matrix(T[:, :3, :3]).as_euler("xyz", degrees=True)  # genhexkins' a, b, c
    expected = joint_lengths(model, platform_pose(model, T)) / scale
    got = np.array([genhexkins_strut_lengths(base, plat, *xyz[k], *abc[k]) for k in range(len(T))])
    assert np.max(np.abs(got - expected)) <= 1e-9


def ini_values(text):
    """{section: {key: [values]}} of an INI text."""
    out, section = {}, None
    for line in text.splitlines():
        line = line.strip()
        if line.startswith("["):
            section = out.setdefault(line.strip("[]"), {})
        elif "=" in line and not line.startswith("#"):
            k, v = (p.strip() for p in line.split("=", 1))
            section.setdefault(k, []).append(v)
    return out


def test_linuxcnc_ini_homes_at_the_model_home(fitted):
    """HOME = HOME_OFFSET = the strut length at [home]; [TRAJ]HOME = the tool pose there; the
    Cartesian box holds every reachable pose and is tight (a corner pose is out of reach)."""
    _, cal, _ = fitted
    model = cal.model_
    text = linuxcnc_ini(model, "mm")
    assert "sim/axis/vismach/hexapod-sim" in text and TOOL_OFFSET_NET in text  # tested with; net to remove
    assert "sim/axis/vismach/hexapod-sim" in linuxcnc_hal(model) and TOOL_OFFSET_NET in linuxcnc_hal(model)
    ini = ini_values(text)
    home = np.array([float(ini[f"JOINT_{n}"]["HOME"][0]) for n in range(6)])
    np.testing.assert_allclose(home, model.home_lengths * 1e3, rtol=0, atol=1e-12)
    assert all(ini[f"JOINT_{n}"]["HOME_OFFSET"] == ini[f"JOINT_{n}"]["HOME"] for n in range(6))
    np.testing.assert_allclose([float(ini[f"JOINT_{n}"]["MIN_LIMIT"][0]) for n in range(6)], model.leg_min * 1e3)
    pose = np.array(ini["TRAJ"]["HOME"][0].split(), dtype=float)
    T_home = model.world_base @ model.home @ model.platform_tool
    np.testing.assert_allclose(pose[:3], T_home[:3, 3] * 1e3, atol=1e-9)
    R = Rotation.from_euler("xyz", pose[3:], degrees=True).as_matrix()
    np.testing.assert_allclose(R, T_home[:3, :3], atol=1e-15)
    assert ini["TRAJ"]["LINEAR_UNITS"] == ["mm"] and ini["KINS"]["KINEMATICS"] == ["genhexkins"]
    lo = np.array([float(ini[f"AXIS_{a}"]["MIN_LIMIT"][0]) for a in "XYZ"])
    hi = np.array([float(ini[f"AXIS_{a}"]["MAX_LIMIT"][0]) for a in "XYZ"])
    T = random_tool_poses(model, 2000, 7)
    reachable = compensate(model, T).reachable
    assert reachable.sum() > 1000
    assert np.all((T[reachable, :3, 3] * 1e3 >= lo) & (T[reachable, :3, 3] * 1e3 <= hi))
    assert np.all(hi - lo < 4 * 1e3 * np.max(model.leg_max))  # a bound from the strokes, not +-infinity


def test_linuxcnc_ini_home_switch_and_stroke_checks():
    m = docking_simulator()
    m = m.replace(readings="encoder", leg_gains=np.full(6, 2e-6), leg_offsets=np.linspace(3.0, 3.5, 6))
    q_home = m.readings_for(m.home_lengths)
    switch = q_home + 1000.0  # 2 mm further out, in counts
    ini = ini_values(linuxcnc_ini(m, "mm", home_switch=switch))
    offsets = np.array([float(ini[f"JOINT_{n}"]["HOME_OFFSET"][0]) for n in range(6)])
    np.testing.assert_allclose(offsets, m.home_lengths * 1e3 + 2.0, rtol=0, atol=1e-9)
    np.testing.assert_allclose([float(ini[f"JOINT_{n}"]["INPUT_SCALE"][0]) for n in range(6)], 500.0)
    with pytest.raises(ValueError, match=r"joint 2 \(leg 3\): HOME_OFFSET \(the home switch\) .* outside the stroke"):
        linuxcnc_ini(m, "mm", home_switch=np.where(np.arange(6) == 2, q_home + 1e6, q_home))
    far = m.replace(home=make_transform(np.eye(3), [0.0, 0.0, 6.0]))  # struts 1.5 m above their stroke
    with pytest.raises(ValueError, match=r"joint 0 \(leg 1\): HOME \(the model's home pose\) .* outside the stroke"):
        linuxcnc_ini(far, "mm")
    with pytest.raises(ValueError, match="LINEAR_UNITS has no 'm'"):
        linuxcnc_ini(m, "m")
    with pytest.raises(ValueError, match="no stroke limits"):
        linuxcnc_ini(m.replace(leg_min=None, leg_max=None), "mm")


def test_linuxcnc_ini_for_the_component_uses_readings():
    """With the calibrated-kinematics component a joint is a leg reading: a negative gain swaps the
    limits, and the HOME is the reading at home."""
    m = docking_simulator()
    gains = np.array([2e-6, -2e-6, 1e-6, 1e-6, 3e-6, 2e-6])
    m = m.replace(readings="encoder", leg_gains=gains, leg_offsets=m.home_lengths - 0.5)
    ini = ini_values(linuxcnc_ini(m, "mm", kinematics="mykins"))
    assert ini["KINS"]["KINEMATICS"] == ["mykins"]
    home = np.array([float(ini[f"JOINT_{n}"]["HOME"][0]) for n in range(6)])
    np.testing.assert_allclose(home, 0.5 / gains, rtol=1e-12)
    lo = np.array([float(ini[f"JOINT_{n}"]["MIN_LIMIT"][0]) for n in range(6)])
    hi = np.array([float(ini[f"JOINT_{n}"]["MAX_LIMIT"][0]) for n in range(6)])
    assert lo[1] == pytest.approx(-1.5 / 2e-6) and hi[1] == pytest.approx(0.5 / 2e-6)
    assert np.all(lo < home) and np.all(home < hi) and "INPUT_SCALE" not in ini["JOINT_0"]


def test_linuxcnc_hal_max_error_scales_with_the_unit():
    m = precision_hexapod()
    values = {}
    for unit in ("mm", "m"):
        for line in linuxcnc_hal(m, unit).splitlines():
            if line.startswith("setp genhexkins.max-error"):
                values[unit] = float(line.split()[2])
    assert values["mm"] == pytest.approx(2 * 6 * 50.0) and values["m"] == pytest.approx(0.6)
    assert genhexkins_max_error(m.replace(leg_min=None, leg_max=None), "mm") == pytest.approx(500 * 25.4)


def test_merge_ini_sets_keys_and_keeps_the_rest():
    template = (
        "[EMC]\nMACHINE = x\n\n[TRAJ]\n# note\nHOME = 0 0 20 0 0 0\nLINEAR_UNITS = inch\n\n"
        "[JOINT_0]\nHOME_OFFSET= 1\nHOME = 1\nHOME = 2\nMAX_VELOCITY = 20.0\n\n[HAL]\nHALFILE = a.hal\nHALFILE = b.hal\n"
    )
    settings = "# c\n[TRAJ]\nHOME = 1 2 3 4 5 6\nLINEAR_UNITS = mm\nCOORDINATES = X Y Z A B C\n[JOINT_0]\nHOME = 7\nHOME_OFFSET = 7\n[KINS]\nJOINTS = 6\n"
    merged = merge_ini(template, settings)
    v = ini_values(merged)
    assert v["TRAJ"] == {"HOME": ["1 2 3 4 5 6"], "LINEAR_UNITS": ["mm"], "COORDINATES": ["X Y Z A B C"]}
    assert v["JOINT_0"] == {"HOME_OFFSET": ["7"], "HOME": ["7"], "MAX_VELOCITY": ["20.0"]}
    assert v["HAL"]["HALFILE"] == ["a.hal", "b.hal"] and v["KINS"] == {"JOINTS": ["6"]} and v["EMC"]["MACHINE"] == ["x"]
    assert "# note" in merged and merged.index("[TRAJ]") < merged.index("COORDINATES") < merged.index("[JOINT_0]")


def test_linuxcnc_without_frame_folding_fails_the_check(fitted):
    """The same check with the model's own joints (frames not folded) is off by millimetres."""
    _, cal, _ = fitted
    model = cal.model_
    T = random_tool_poses(model, 50, 2)
    abc = Rotation.from_matrix(T[:, :3, :3]).as_euler("xyz", degrees=True)
    expected = joint_lengths(model, platform_pose(model, T)) * 1e3
    got = np.array(
        [
            genhexkins_strut_lengths(
                model.base_joints * 1e3, model.platform_joints * 1e3, *(T[k, :3, 3] * 1e3), *abc[k]
            )
            for k in range(50)
        ]
    )
    assert np.max(np.abs(got - expected)) > 1.0


DRIVER = r"""
#include <stdio.h>
#include "model.h"
/* i T[16]: inverse kinematics; p q[6] P[16]: forward from a platform seed T_A^B; f q[6] T[16]:
 * forward from a tool seed T_D^W; e pose[6] near[6]: xyzabc -> matrix -> xyzabc */
static int rd(double *v, int n) { for (int i = 0; i < n; i++) if (scanf("%lf", &v[i]) != 1) return 0; return 1; }
int main(void) {
    char c[4];
    while (scanf("%3s", c) == 1) {
        double T[4][4], q[6], S[4][4], out[4][4], L[6], res, pose[6], near[6];
        int it, code = 0;
        if (c[0] == 'i') {
            if (!rd(&T[0][0], 16)) return 1;
            int outside = hexcal_inverse_kinematics(T, q);
            for (int i = 0; i < 6; i++) printf("%.17g ", q[i]);
            printf("%d\n", outside);
            continue;
        }
        if (c[0] == 'e') {
            if (!rd(pose, 6) || !rd(near, 6)) return 1;
            hexcal_matrix_from_xyzabc(pose, out);
            hexcal_xyzabc_from_matrix(out, near, q);
            for (int i = 0; i < 6; i++) printf("%.17g ", q[i]);
        } else {
            if (!rd(q, 6) || !rd(&S[0][0], 16)) return 1;
            if (c[0] == 'p') {
                for (int i = 0; i < 6; i++) L[i] = hexcal_strut_length(i, q[i], 0.0);
                code = hexcal_platform_forward(L, S, HEXCAL_FK_TOL, HEXCAL_FK_MAX_ITER, HEXCAL_FK_MAX_ERROR, &it, &res);
                if (code == HEXCAL_FK_OK) hexcal_world_tool_from_platform(S, out);
            } else {
                code = hexcal_forward_kinematics(q, S, out, HEXCAL_FK_TOL, HEXCAL_FK_MAX_ITER, HEXCAL_FK_MAX_ERROR,
                                                 &it, &res);
            }
            printf("%d ", code);
        }
        for (int i = 0; i < 16; i++) printf("%.17g ", code == HEXCAL_FK_OK ? (&out[0][0])[i] : 0.0);
        printf("\n");
    }
    return 0;
}
"""


def _compiler():
    return shutil.which("cc") or shutil.which("gcc")


def _numbers(*arrays):
    return " ".join(repr(float(v)) for a in arrays for v in np.ravel(a))


def run_c(header: str, lines: list[str], folder) -> np.ndarray:
    """Output rows of the driver compiled with ``header`` on the command ``lines``."""
    (folder / "model.h").write_text(header)
    (folder / "driver.c").write_text(DRIVER)
    exe = folder / "driver"
    subprocess.run(
        [_compiler(), "-std=c99", "-O2", "-Wall", "-Werror", "-o", str(exe), str(folder / "driver.c"), "-lm"],
        check=True,
        capture_output=True,
        text=True,
    )
    res = subprocess.run([str(exe)], input="\n".join(lines) + "\n", check=True, capture_output=True, text=True)
    return np.array([[float(v) for v in line.split()] for line in res.stdout.splitlines()])


def run_c_ik(header: str, T: np.ndarray, folder) -> tuple[np.ndarray, np.ndarray]:
    rows = run_c(header, ["i " + _numbers(M) for M in T], folder)
    return rows[:, :6], rows[:, 6].astype(int)


def _encoder_variant(model):
    return model.replace(readings="encoder", leg_gains=np.linspace(0.9, 1.1, 6) * 1e-6, leg_offsets=model.leg_offsets + 3.0)


needs_cc = pytest.mark.skipif(_compiler() is None, reason="no C compiler (cc or gcc) on this machine; .ci/run installs gcc")


@needs_cc
@pytest.mark.parametrize("readings", ["length", "encoder"])
def test_c_header_matches_python(fitted, tmp_path, readings):
    """The C inverse kinematics is hexcal's to 1e-15 of the strut length (metre header) and to
    1e-12 m in a millimetre header; legs out of stroke are counted, never clipped."""
    _, cal, _ = fitted
    model = cal.model_ if readings == "length" else _encoder_variant(cal.model_)
    T = random_tool_poses(model, 1000, 3)
    T[7, 2, 3] += 2.0  # out of reach: reported by the return value, readings still computed
    q_c, outside = run_c_ik(c_header(model, "m"), T, tmp_path)
    q_py = inverse_kinematics(model, T)
    L = joint_lengths(model, platform_pose(model, T))
    assert np.max(np.abs(q_c - q_py) * model.leg_gains / L) <= 1e-15
    assert np.mean(q_c == q_py) > 0.5  # most of them bit for bit
    assert outside[7] == 6 and np.all(np.delete(outside, 7) == 0)
    T_mm = T.copy()
    T_mm[:, :3, 3] *= 1e3
    q_mm, _ = run_c_ik(c_header(model, "mm"), T_mm, tmp_path)
    scale = 1e3 if readings == "length" else 1.0
    assert np.max(np.abs(q_mm / scale - q_py) * model.leg_gains) <= 1e-12


@needs_cc
@pytest.mark.parametrize("readings", ["length", "encoder"])
def test_c_forward_kinematics_is_hexcals_bit_for_bit(fitted, tmp_path, readings):
    """The C Newton solver repeats hexcal's operation for operation: from the same platform seed it
    returns the same doubles; from a tool seed (as a controller calls it) within 1e-14 relative."""
    _, cal, _ = fitted
    model = cal.model_ if readings == "length" else _encoder_variant(cal.model_)
    T = random_tool_poses(model, 1000, 4)
    q = inverse_kinematics(model, T)
    fk = forward_kinematics(model, q)
    assert fk.all_converged
    home_tool = model.world_base @ model.home @ model.platform_tool
    rows = run_c(
        c_header(model, "m"),
        [f"p {_numbers(qq, model.home)}" for qq in q] + [f"f {_numbers(qq, home_tool)}" for qq in q],
        tmp_path,
    )
    assert np.all(rows[:, 0] == 0)
    platform_seeded = rows[:1000, 1:].reshape(-1, 4, 4)
    assert np.array_equal(platform_seeded, fk.poses)
    # from the home tool pose, which the C turns into its platform seed with its own products: a seed a
    # few ulps away, so a solution a few ulps away
    tool_seeded = rows[1000:, 1:].reshape(-1, 4, 4)
    assert np.max(np.abs(tool_seeded[:, :3, 3] - fk.poses[:, :3, 3])) <= 1e-14 * np.max(np.abs(fk.poses[:, :3, 3]))
    assert np.max(np.abs(tool_seeded[:, :3, :3] - fk.poses[:, :3, :3])) <= 1e-14
    # out of reach: a clear failure code, no pose
    far = run_c(c_header(model, "m"), [f"f {_numbers(q[0] + 1e9 * (readings == 'encoder') + 50.0, home_tool)}"], tmp_path)
    assert far[0, 0] < 0 and np.all(far[0, 1:] == 0)


@needs_cc
def test_c_pose_conversion_is_linuxcncs(tmp_path):
    """x y z a b c <-> T with R = Rz(c) Ry(b) Rx(a) (scipy "xyz", degrees); angles returned within
    180 degrees of a previous pose, and b = 90 (gimbal lock) keeps c."""
    rng = np.random.default_rng(3)
    poses = np.column_stack([rng.uniform(-500, 500, (200, 3)), rng.uniform(-179, 179, (200, 3)) * [1, 0.49, 1]])
    near = poses.copy()
    near[:100, 3:] += 360.0 * rng.integers(-2, 3, (100, 3))  # the same angles, whole turns away
    near[5] = poses[5]
    poses[5, 4] = 90.0
    rows = run_c(c_header(docking_simulator(), "mm"), [f"e {_numbers(p, n)}" for p, n in zip(poses, near)], tmp_path)
    back, T = rows[:, :6], rows[:, 6:].reshape(-1, 4, 4)
    R = Rotation.from_euler("xyz", poses[:, 3:], degrees=True).as_matrix()
    np.testing.assert_allclose(T[:, :3, :3], R, atol=1e-15)
    np.testing.assert_array_equal(T[:, :3, 3], poses[:, :3])
    expected = poses.copy()
    expected[:100, 3:] += 360.0 * np.round((near[:100, 3:] - poses[:100, 3:]) / 360.0)
    keep = np.arange(200) != 5
    np.testing.assert_allclose(back[keep], expected[keep], atol=1e-10)
    np.testing.assert_allclose(Rotation.from_euler("xyz", back[5, 3:], degrees=True).as_matrix(), R[5], atol=1e-12)
    assert back[5, 5] == near[5, 5]


def test_header_and_component_share_one_c_source():
    m = precision_hexapod()
    source = c_model_source(m, 1e-3, "mm")
    assert source in c_header(m, "mm") and source in linuxcnc_component(m, "mm", "mykins")
    assert "hexcal_strut_length(i, readings[i], stretch[i])" in source
    assert "hexcal_leg_reading(i, L[i], stretch[i])" in source and "hexcal_leg_stretch(P, stretch)" in source


@needs_cc
def test_c_header_without_limits_compiles(tmp_path):
    m = docking_simulator().replace(leg_min=None, leg_max=None, name="no limits */ #error\n2")  # a hostile name
    T = random_tool_poses(docking_simulator(), 5, 4)
    T[:, :3, 3] *= 1e3
    q, outside = run_c_ik(c_header(m, "mm"), T, tmp_path)
    T[:, :3, 3] *= 1e-3
    np.testing.assert_allclose(q * 1e-3, inverse_kinematics(m, T), atol=1e-12)
    assert np.all(outside == 0)


def test_json_document_carries_model_parameters_and_covariance(fitted):
    d, cal, _ = fitted
    mf = read_model(d / "calibrated.toml")
    doc = json.loads(
        json.dumps(
            json_document(
                mf.model, read_result(d / "result.json", mf.model), read_calibration(mf, d / "calibrated.toml")
            )
        )
    )
    m = doc["model"]
    rebuilt = Hexapod(
        m["base_joints"],
        m["platform_joints"],
        leg_offsets=m["leg_offsets"],
        world_base=m["world_base"],
        platform_tool=m["platform_tool"],
        home=m["home"],
        leg_min=m["leg_min"],
        leg_max=m["leg_max"],
    )
    T = random_tool_poses(cal.model_, 20, 5)
    np.testing.assert_allclose(inverse_kinematics(rebuilt, T), inverse_kinematics(cal.model_, T), atol=1e-12)
    names = [p["name"] for p in doc["parameters"]]
    assert names == list(cal.names_)
    np.testing.assert_allclose([p["estimate"] for p in doc["parameters"]], cal.estimate_values_, rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose([p["correction"] for p in doc["parameters"]], cal.correction_, rtol=1e-9, atol=1e-15)
    ident = np.flatnonzero(cal.identifiable_)
    assert doc["covariance"]["names"] == [cal.names_[k] for k in ident]
    np.testing.assert_allclose(
        doc["covariance"]["matrix"], cal.covariance_[np.ix_(ident, ident)], rtol=1e-12, atol=1e-30
    )
    assert doc["units"]["length"] == "m" and "T_a_b" in doc["conventions"]["transforms"]
    assert doc["calibration"]["n_poses"] == 40


def test_json_from_the_record_alone(fitted):
    d, cal, _ = fitted
    mf = read_model(d / "calibrated.toml")
    doc = json_document(mf.model, None, read_calibration(mf, d / "calibrated.toml"))
    np.testing.assert_allclose([p["correction"] for p in doc["parameters"]], cal.correction_, rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose([p["nominal"] for p in doc["parameters"]], cal.nominal_values_, atol=1e-12)
    assert doc["covariance"] is None


def test_calibration_record_round_trip(fitted):
    d, cal, _ = fitted
    mf = read_model(d / "calibrated.toml")
    rec = read_calibration(mf, d / "calibrated.toml")
    assert rec.names == cal.names_ and rec.info["rank"] == cal.rank_
    np.testing.assert_allclose(rec.correction, cal.correction_, rtol=1e-12, atol=1e-15)
    assert read_calibration(read_model(_nominal_file(d, cal)), "x") is None


def _nominal_file(d, cal):
    path = d / "plain.toml"
    write_model(path, cal.model_, UNITS)
    return path


def test_result_of_another_model_is_refused(fitted):
    d, _, camp = fitted
    with pytest.raises(InputFileError, match="does not belong to this model"):
        read_result(d / "result.json", camp.nominal)


def test_folding_is_a_rigid_change_of_frames():
    """Folded joints of a model with random frames: a pure frame change (lengths kept) under a
    random T_D^W, also checked against a shifted genhexkins-style computation."""
    rng = np.random.default_rng(9)
    m = docking_simulator()
    spec = ParameterSpec.for_model(m)
    m = spec.apply(m, random_errors(m, rng, frame_position=1.0, frame_angle=0.5))
    base, plat = parse_hal(linuxcnc_hal(m, "m"))
    for _ in range(5):
        P = Box(0.2, np.radians(5.0)).random(m, 1, rng)[0]
        T = m.world_base @ P @ m.platform_tool
        L = np.linalg.norm(plat @ T[:3, :3].T + T[:3, 3] - base, axis=1)
        np.testing.assert_allclose(L, joint_lengths(m, P[None])[0], atol=1e-12)
    assert not np.allclose(base, m.base_joints, atol=0.1)


# -- the `export` command -------------------------------------------------------------------------


def test_cli_export_formats(fitted, capsys, tmp_path):
    d, _, _ = fitted
    model_path = d / "calibrated.toml"
    code, out, err = run(["export", model_path, "--format", "linuxcnc", "-o", tmp_path / "hex.hal"], capsys)
    assert code == 0, err
    lines = out.strip().splitlines()
    assert (
        lines[0].startswith("convention: machine world = {W}, machine platform frame = {D}")
        and "Rz(c)*Ry(b)*Rx(a)" in lines[0]
    )
    assert len(lines) == 2 and (tmp_path / "hex.ini").exists()
    assert (
        sum(line.startswith("setp genhexkins.base.") for line in (tmp_path / "hex.hal").read_text().splitlines()) == 18
    )
    code, out, err = run(
        ["export", model_path, "--format", "c-header", "-o", tmp_path / "m.h", "--length-unit", "model"], capsys
    )
    assert code == 0 and "T_D^W as a row-major 4x4 matrix in mm" in out
    code, out, err = run(
        ["export", model_path, "--format", "json", "-o", tmp_path / "m.json", "--result", d / "result.json"], capsys
    )
    assert code == 0 and "convention" not in out
    assert json.loads((tmp_path / "m.json").read_text())["covariance"] is not None
    code, out, err = run(["export", model_path, "--format", "json", "-o", tmp_path / "m2.json"], capsys)
    assert code == 0 and "no --result" not in err and f"covariance from {d / 'result.json'}" in out
    assert (tmp_path / "m2.json").read_text() == (tmp_path / "m.json").read_text()  # the result.json beside it
    alone = tmp_path / "alone"
    alone.mkdir()
    shutil.copy(model_path, alone / "calibrated.toml")
    code, _, err = run(["export", alone / "calibrated.toml", "--format", "json", "-o", tmp_path / "m3.json"], capsys)
    assert code == 0 and "no --result" in err


def test_cli_export_identity_frames_prints_no_convention(capsys, tmp_path):
    write_model(tmp_path / "nominal.toml", docking_simulator(), UNITS)
    code, out, err = run(
        ["export", tmp_path / "nominal.toml", "--format", "linuxcnc", "-o", tmp_path / "g.hal"], capsys
    )
    assert code == 0 and "convention" not in out
    assert "no [calibration] table" in err


def test_cli_export_bad_inputs(fitted, capsys, tmp_path):
    d, _, camp = fitted
    write_model(tmp_path / "nominal.toml", camp.nominal, UNITS)
    code, _, err = run(
        [
            "export",
            tmp_path / "nominal.toml",
            "--format",
            "json",
            "-o",
            tmp_path / "x.json",
            "--result",
            d / "result.json",
        ],
        capsys,
    )
    assert code == 1 and "result.json: parameters: does not belong to this model" in err
    assert not (tmp_path / "x.json").exists()
    code, _, err = run(["export", d / "calibrated.toml", "--format", "linuxcnc", "-o", tmp_path / "x.ini"], capsys)
    assert code == 2 and "must not end in .ini" in err
    code, _, err = run(
        ["export", d / "calibrated.toml", "--format", "json", "-o", tmp_path / "z.json", "--length-unit", "mm"], capsys
    )
    assert code == 2 and "always in SI" in err
    code, _, err = run(["export", d / "calibrated.toml", "--format", "c-header", "-o", tmp_path / "z.h", "--result",
                        d / "result.json"], capsys)
    assert code == 2 and "--result applies to the json export" in err and not (tmp_path / "z.h").exists()
    (tmp_path / "bad.json").write_text("{not json")
    code, _, err = run(
        [
            "export",
            d / "calibrated.toml",
            "--format",
            "json",
            "-o",
            tmp_path / "y.json",
            "--result",
            tmp_path / "bad.json",
        ],
        capsys,
    )
    assert code == 1 and "bad.json: not valid JSON" in err


def test_cli_export_linuxcnc_options(fitted, capsys, tmp_path):
    d, cal, _ = fitted
    model_path = d / "calibrated.toml"
    template = tmp_path / "hexapod.ini"
    template.write_text("[EMC]\nMACHINE = hexapod\n[TRAJ]\nHOME = 0 0 20 0 0 0\nLINEAR_UNITS = inch\n[HAL]\nHALFILE = kinematics.hal\n")
    code, out, err = run(
        ["export", model_path, "--format", "linuxcnc-kins", "-o", tmp_path / "mykins.comp", "--ini",
         tmp_path / "machine.ini", "--ini-template", template],
        capsys,
    )
    assert code == 0, err
    assert out.startswith("convention: the pose x y z a b c is T_D^W") and "folded" not in out
    assert (tmp_path / "mykins.comp").read_text().startswith("component mykins ")
    ini = ini_values((tmp_path / "machine.ini").read_text())
    assert ini["EMC"]["MACHINE"] == ["hexapod"] and ini["HAL"]["HALFILE"] == ["kinematics.hal"]
    assert ini["KINS"]["KINEMATICS"] == ["mykins"] and ini["TRAJ"]["LINEAR_UNITS"] == ["mm"]
    q_home = cal.model_.readings_for(cal.model_.home_lengths) * 1e3
    switch = ",".join(repr(float(v)) for v in q_home + 0.5)
    code, _, err = run(["export", model_path, "--format", "linuxcnc", "-o", tmp_path / "k.hal", "--home-switch", switch],
                       capsys)
    assert code == 0, err
    ini = ini_values((tmp_path / "k.ini").read_text())
    np.testing.assert_allclose([float(ini[f"JOINT_{n}"]["HOME_OFFSET"][0]) for n in range(6)],
                               cal.model_.home_lengths * 1e3 + 0.5, atol=1e-9)
    bad = ",".join(repr(float(v)) for v in q_home + np.array([0, 0, 0, 5000.0, 0, 0]))
    code, _, err = run(["export", model_path, "--format", "linuxcnc", "-o", tmp_path / "b.hal", "--home-switch", bad],
                       capsys)
    assert code == 1 and len(err.strip().splitlines()) == 1
    assert "calibrated.toml: joint 3 (leg 4): HOME_OFFSET (the home switch)" in err and "outside the stroke" in err
    assert not (tmp_path / "b.hal").exists() and not (tmp_path / "b.ini").exists()
    for args, message in [
        (["--format", "linuxcnc", "-o", tmp_path / "c.hal", "--home-switch", "1,2,3"], "six comma-separated"),
        (["--format", "linuxcnc-kins", "-o", tmp_path / "kins.c"], "must be NAME.comp"),
        (["--format", "linuxcnc-kins", "-o", tmp_path / "My-Kins.comp"], "a C identifier"),
        (["--format", "json", "-o", tmp_path / "j.json", "--ini", tmp_path / "x.ini"], "apply to the linuxcnc"),
    ]:
        code, _, err = run(["export", model_path, *args], capsys)
        assert code == 2 and message in err, err
    code, _, err = run(["export", model_path, "--format", "linuxcnc", "-o", tmp_path / "m.hal", "--length-unit", "m"],
                       capsys)
    assert code == 1 and "LINEAR_UNITS has no 'm'" in err


# -- every term in the C model, alone and all at once ------------------------------------------------
ALL_TERMS = ("nonlinearity", "compliance", "thermal", "pose_correction")


def term_model(base, names, rng):
    """``base`` with the terms ``names``, each moving the commands by a millimetre or more over the
    workspace and the conditions of :func:`random_conditions`: a cubic reading nonlinearity, the
    compliance of hydraulic legs under a 4 t payload whose gravity is tilted in {W}, steel-to-
    aluminium thermal growth about 21 degC, and a quadratic pose correction in elevation and
    temperature."""
    from hexcal.terms import LegCompliance, PoseCorrection, ThermalGrowth, reading_nonlinearity

    nl = reading_nonlinearity(base, 3)
    pc = PoseCorrection.start(base, (("elevation", "temperature"), 2))
    terms = {
        "nonlinearity": nl.replace(np.array([[2e-3, -1e-3]] * 6) * np.linspace(0.5, 1.5, 6)[:, None]),
        "compliance": LegCompliance(np.linspace(3e-9, 8e-9, 6), 4000.0, [0.1, -0.05, 0.5], [0.3, -0.2, -9.8]),
        "thermal": ThermalGrowth(np.linspace(10e-6, 23e-6, 6), 21.0),
        "pose_correction": pc.replace(rng.normal(size=pc.coefficients.shape) * np.array([[2e-3]] * 3 + [[2e-3]] * 3)),
    }
    return base.replace(terms=[terms[n] for n in names])


def random_conditions(model, n, rng) -> dict:
    """Operating conditions (SI) of ``n`` poses for every column the model's terms read: leg
    temperatures 15-30 degC, extra loads of +-20 kN and +-20 kN m, leg forces of +-50 kN (the
    load cells), elevations 0-90 deg and machine temperatures 10-30 degC."""
    cond = {}
    for term in model.terms:
        for column in term.columns:
            if column in ("t1", "t2", "t3", "t4", "t5", "t6"):
                cond[column] = rng.uniform(15.0, 30.0, n)
            elif column in ("fx", "fy", "fz", "mx", "my", "mz"):
                cond[column] = rng.uniform(-2e4, 2e4, n)
            elif column in ("f1", "f2", "f3", "f4", "f5", "f6"):
                cond[column] = rng.uniform(-5e4, 5e4, n)
            elif column in ("elevation", "azimuth"):
                cond[column] = rng.uniform(0.0, np.pi / 2, n)
            elif column == "temperature" and term.name == "pose_correction":
                cond[column] = rng.uniform(10.0, 30.0, n)
    return cond


def python_conditions(cond, measured: bool) -> dict:
    """The conditions hexcal's kinematics see: the measured leg forces f1..f6 (which replace the
    statics) only for a batch of poses ``measured``."""
    return {k: v for k, v in cond.items() if measured or k not in ("f1", "f2", "f3", "f4", "f5", "f6")}


def c_input_values(model, cond, measured, unit_scale: float) -> np.ndarray:
    """The C model's inputs ``(n, k)`` for ``cond`` (SI), in the order of ``c_inputs`` and in their
    units: degrees, degC, N, and N times the header's length unit (``unit_scale`` m)."""
    from hexcal.io.c_model import c_inputs

    columns = {
        "hexcal_leg_temperature": lambda: [cond[f"t{i}"] for i in range(1, 7)],
        "hexcal_extra_load": lambda: [cond[c] for c in ("fx", "fy", "fz")] + [cond[c] / unit_scale for c in ("mx", "my", "mz")],
        "hexcal_leg_force": lambda: [cond[f"f{i}"] for i in range(1, 7)],
        "hexcal_leg_force_measured": lambda: [measured.astype(float)],
        "hexcal_condition_elevation": lambda: [np.degrees(cond["elevation"])],
        "hexcal_condition_temperature": lambda: [cond["temperature"]],
    }
    return np.column_stack([np.zeros(len(measured))] + [v for i in c_inputs(model) for v in columns[i.variable]()])[:, 1:]


def input_driver(model) -> str:
    """A driver of the C model that reads the model's inputs after each pose or reading:
    ``i T[16] inputs``: inverse kinematics; ``f q[6] T_seed[16] inputs``: forward kinematics."""
    from hexcal.io.c_model import c_inputs

    reads = []
    for i in c_inputs(model):
        if i.bit:
            reads.append(f"{{ double b; if (!rd(&b, 1)) return 0; {i.variable} = (int)b; }}")
        else:
            reads.append(f"if (!rd({'' if i.elements else '&'}{i.variable}, {len(i.elements) or 1})) return 0;")
    return r"""
#include <stdio.h>
#include "model.h"
static int rd(double *v, int n) { for (int i = 0; i < n; i++) if (scanf("%lf", &v[i]) != 1) return 0; return 1; }
static int inputs(void) { """ + " ".join(reads) + r""" return 1; }
int main(void) {
    char c[4];
    while (scanf("%3s", c) == 1) {
        double T[4][4], q[6], out[4][4], res;
        int it, code;
        if (c[0] == 'i') {
            if (!rd(&T[0][0], 16) || !inputs()) return 1;
            code = hexcal_inverse_kinematics(T, q);
            for (int i = 0; i < 6; i++) printf("%.17g ", q[i]);
            printf("%d\n", code);
            continue;
        }
        if (!rd(q, 6) || !rd(&T[0][0], 16) || !inputs()) return 1;
        code = hexcal_forward_kinematics(q, T, out, HEXCAL_FK_TOL, HEXCAL_FK_MAX_ITER, HEXCAL_FK_MAX_ERROR, &it, &res);
        printf("%d ", code);
        for (int i = 0; i < 16; i++) printf("%.17g ", code == HEXCAL_FK_OK ? (&out[0][0])[i] : 0.0);
        printf("\n");
    }
    return 0;
}
"""


def run_input_driver(model, unit, lines, folder, n: int) -> tuple[np.ndarray, np.ndarray]:
    """The rows of the first ``n`` commands and of the others of :func:`input_driver` on ``lines``."""
    (folder / "model.h").write_text(c_header(model, unit))
    (folder / "driver.c").write_text(input_driver(model))
    subprocess.run([_compiler(), "-std=c99", "-O2", "-Wall", "-Werror", "-o", str(folder / "driver"),
                    str(folder / "driver.c"), "-lm"], check=True, capture_output=True, text=True)
    res = subprocess.run([str(folder / "driver")], input="\n".join(lines) + "\n", check=True, capture_output=True,
                         text=True)
    rows = [[float(v) for v in line.split()] for line in res.stdout.splitlines()]
    return np.array(rows[:n]), np.array(rows[n:])


def python_kinematics(model, T, seed, cond, measured):
    """hexcal's commands of the tool poses ``T`` under each pose's conditions, and its forward
    kinematics of them from the platform pose of the tool ``seed`` under those conditions; the
    poses with measured leg forces and the others each in one batch."""
    readings, poses = np.full((len(T), 6), np.nan), np.full((len(T), 4, 4), np.nan)
    for group, forces in ((measured, True), (~measured, False)):
        if group.any():
            c = python_conditions({k: v[group] for k, v in cond.items()}, forces)
            readings[group] = inverse_kinematics(model, T[group], c)
            init = platform_pose(model, np.broadcast_to(seed, (int(group.sum()), 4, 4)), c)
            poses[group] = forward_kinematics(model, readings[group], init, conditions=c).poses
    return readings, poses


@needs_cc
@pytest.mark.parametrize("names", [(n,) for n in ALL_TERMS] + [ALL_TERMS], ids=[*ALL_TERMS, "all"])
def test_c_model_carries_every_term_and_their_combination(fitted, tmp_path, names):
    """Each term alone and all four at once, on 300 random poses with random conditions and loads
    (a third of the poses with measured leg forces): the C inverse kinematics is hexcal's to 1e-14 of
    the strut length, the C forward kinematics from the home tool pose hexcal's from the same seed to
    1e-13 m and 1e-13 (rotation entries), in a metre header and in a millimetre header (inputs in
    degrees, degC, N and N mm). The terms, and their conditions, move the commands by 0.4 to 20 mm,
    so a term or an input the C code left out would show."""
    _, cal, _ = fitted
    rng = np.random.default_rng(11)
    model = term_model(_encoder_variant(cal.model_), names, rng)
    n = 300
    T = random_tool_poses(model, n, 12)
    cond = random_conditions(model, n, rng)
    measured = ("compliance" in names) & (np.arange(n) % 3 == 0)
    seed = model.world_base @ model.home @ model.platform_tool
    q, poses = python_kinematics(model, T, seed, cond, measured)
    rigid, reference = inverse_kinematics(model.replace(terms=()), T), inverse_kinematics(model, T)
    assert np.max(np.abs(q - rigid) * model.leg_gains) > 2e-4  # the terms move the commands
    if names != ("nonlinearity",):  # and so do their conditions
        assert np.max(np.abs(q - reference) * model.leg_gains) > 2e-4
    L = joint_lengths(model, platform_pose(model, T, cond))
    for unit, s in (("m", 1.0), ("mm", 1e-3)):
        inputs = c_input_values(model, cond, measured, s)
        Ts, seed_s = T.copy(), _scaled(seed) if s != 1.0 else seed
        Ts[:, :3, 3] /= s
        ik, fk = run_input_driver(model, unit, [f"i {_numbers(Ts[k], inputs[k])}" for k in range(n)]
                                  + [f"f {_numbers(q[k], seed_s, inputs[k])}" for k in range(n)], tmp_path, n)
        assert np.max(np.abs(ik[:, :6] - q) * model.leg_gains / L) <= 1e-14
        assert np.all(ik[:, 6] == 0) and np.all(fk[:, 0] == 0)
        got = fk[:, 1:].reshape(-1, 4, 4)
        assert np.max(np.abs(got[:, :3, 3] * s - poses[:, :3, 3])) <= 1e-13
        assert np.max(np.abs(got[:, :3, :3] - poses[:, :3, :3])) <= 1e-13
    # hexcal's own round trip: the forward kinematics of the commands is the target
    assert np.max(np.abs(poses[:, :3, 3] - T[:, :3, 3])) <= 1e-12


def _scaled(T):
    """A transform with its translation in mm."""
    out = np.array(T, dtype=float)
    out[:3, 3] *= 1e3
    return out


def test_component_pins_and_ini_of_a_model_with_every_term(fitted):
    """The component of a model with all four terms has one input pin per input value, named and in
    the units the docs give, each made with its default and read before every kinematics call; its
    INI settings list them and home at the readings of the home pose with the payload's stretch;
    genhexkins refuses every term and points to the component."""
    from hexcal.io.controllers import component_input_pins

    _, cal, _ = fitted
    model = term_model(_encoder_variant(cal.model_), ALL_TERMS, np.random.default_rng(3))
    pins = component_input_pins(model, "mykins")
    assert [p for p, _, _ in pins] == ([f"mykins.load.{c}" for c in ("fx", "fy", "fz", "mx", "my", "mz")]
                                       + [f"mykins.leg-force.{i}" for i in range(1, 7)] + ["mykins.leg-force.measured"]
                                       + [f"mykins.temperature.{i}" for i in range(1, 7)]
                                       + ["mykins.condition.elevation", "mykins.condition.temperature"])
    assert [u for _, u, _ in pins] == ["N"] * 3 + ["N*mm"] * 3 + ["N"] * 6 + ["bit"] + ["degC"] * 6 + ["deg", "degC"]
    comp = linuxcnc_component(model, "mm", "mykins")
    assert 'hal_pin_float_newf(HAL_IN, &hexcal_hal->load[i], comp_id, "%s.load.%s", prefix, pins[i])' in comp
    assert 'hal_pin_bit_newf(HAL_IN, &hexcal_hal->leg_force_measured, comp_id, "%s.leg-force.measured", prefix)' in comp
    assert "if (!res) *hexcal_hal->condition_elevation = hexcal_condition_elevation;" in comp
    assert "hexcal_condition_temperature = *hexcal_hal->condition_temperature;" in comp
    assert "mykins.condition.elevation (deg): operating condition elevation" in comp
    ini = linuxcnc_ini(model, "mm", kinematics="mykins")
    assert "#   mykins.load.fx ... .mz (N, N*mm)" in ini and "#   mykins.condition.temperature (degC)" in ini
    values = ini_values(ini)
    home = np.array([float(values[f"JOINT_{n}"]["HOME"][0]) for n in range(6)])
    q_home = inverse_kinematics(model, model.world_base @ model.home @ model.platform_tool)  # reference conditions
    np.testing.assert_allclose(home, q_home, rtol=1e-14, atol=0)
    stretch = model.without_term("compliance").readings_for(model.home_lengths[None])[0] - q_home
    assert np.all(np.abs(stretch * model.leg_gains) > 1e-5)  # the payload's stretch is in it
    for name in ALL_TERMS:
        with pytest.raises(ValueError, match=r"cannot express the model's .*\(--format linuxcnc-kins\), which carries it"):
            linuxcnc_ini(model.replace(terms=[model.term(name)]), "mm")
    assert "Inputs:" not in linuxcnc_ini(model.replace(terms=[model.term("nonlinearity")]), "mm", kinematics="mykins")
