"""Reachability beyond strokes: the assembly mode (always) and the [limits] constraints checked by
`ik`, `fk` and `compensate`, each row naming what it breaks, against independent computations:
poses mirrored through the base plane (same leg lengths, so the strokes cannot see them), a sweep
through the base plane, joint angles from the geometry of pure translations, and leg clearance
by dense sampling of the leg segments."""

import numpy as np
import pytest
from scipy.optimize import lsq_linear

from hexcal.compensation import compensate
from hexcal.frames import make_transform
from hexcal.io.measurement_file import write_poses
from hexcal.io.model_file import model_to_toml
from hexcal.io.tables import read_table
from hexcal.io.units import Units
from hexcal.kinematics import joint_lengths
from hexcal.model import docking_simulator
from hexcal.workspace import Box, WorkspaceLimits, check_poses
from clirun import run

SI = Units("m", "rad", "xyz")
MIRROR = np.diag([1.0, 1.0, -1.0])


def mirrored(T):
    """The platform pose mirrored through the base plane z = 0 of {B}: with every joint in the planes
    z = 0 of {B} and {A}, joint a_i goes to M a_i, a proper pose with the same leg lengths."""
    return make_transform(MIRROR @ T[:, :3, :3] @ MIRROR, T[:, :3, 3] @ MIRROR)


def sweep_poses(m):
    """Poses through the base plane (z from -1.2 to +1.2 home heights, home orientation), their
    mirror images of random box poses, and the random poses themselves."""
    z = np.linspace(-1.2, 1.2, 49) * m.home[2, 3]
    through = make_transform(np.broadcast_to(np.eye(3), (len(z), 3, 3)), np.column_stack([0 * z, 0 * z, z]))
    real = Box(0.4, np.radians(8)).random(m, 40, np.random.default_rng(5))
    return np.concatenate([through, mirrored(real), real])


def expected_mode(m, T):
    """Independent: a pose is in the built assembly mode when every platform joint is above the base
    plane (z > 0 in {B}) and every base joint below the platform plane (all joints lie in z = 0)."""
    a = np.einsum("njk,ik->nij", T[:, :3, :3], m.platform_joints) + T[:, None, :3, 3]
    below = np.einsum("nij,nj->ni", m.base_joints[None] - a, T[:, :3, 2])
    return np.all(a[..., 2] > 0, axis=1) & np.all(below < 0, axis=1)


def write_inputs(tmp_path, m, T, limits=None):
    model = tmp_path / "model.toml"
    model.write_text(model_to_toml(m, SI, extra={"limits": limits} if limits else None))
    poses = tmp_path / "poses.csv"
    write_poses(poses, m.world_base @ T @ m.platform_tool, [f"p{i}" for i in range(len(T))], SI)
    return model, poses


def test_mirrored_poses_have_the_same_lengths_and_break_the_assembly_mode():
    m = docking_simulator()
    assert np.all(m.base_joints[:, 2] == 0) and np.all(m.platform_joints[:, 2] == 0)
    T = sweep_poses(m)
    want = expected_mode(m, T)
    real = T[-40:]
    np.testing.assert_allclose(joint_lengths(m, mirrored(real)), joint_lengths(m, real), rtol=1e-12)
    f = check_poses(m, None, T)
    np.testing.assert_array_equal(f.violations["assembly mode"], ~want)
    assert (~want).sum() == 24 + 1 + 40  # z < 0, z = 0 and every mirror image
    # the strokes pass for every mirror image: only the assembly mode rejects them
    assert not f.violations["stroke"][-80:-40].any()
    comp = compensate(m, m.world_base @ T @ m.platform_tool)
    np.testing.assert_array_equal(comp.reachable, want & ~f.violations["stroke"])


def test_ik_fk_and_compensate_name_the_assembly_mode(tmp_path, capsys):
    m = docking_simulator()
    T = sweep_poses(m)
    want = expected_mode(m, T)
    stroke = ~check_poses(m, None, T).violations["stroke"]
    model, poses = write_inputs(tmp_path, m, T)
    code, _, err = run(["ik", model, poses, "-o", tmp_path / "legs.csv"], capsys)
    assert code == 0, err
    t = read_table(tmp_path / "legs.csv")
    ok = np.array([v == "true" for v in t.strings("within_limits")])
    np.testing.assert_array_equal(ok, want & stroke)
    status = t.strings("status")
    for s, w in zip(status, want):
        assert ("assembly mode" in s) == (not w)
    assert f"{int((~(want & stroke)).sum())} poses break a limit (stroke " in err and "assembly mode 65" in err

    code, _, err = run(["compensate", model, poses, "-o", tmp_path / "cmd.csv", "--allow-uncalibrated"], capsys)
    assert code == 0, err
    t = read_table(tmp_path / "cmd.csv")
    np.testing.assert_array_equal([v == "true" for v in t.strings("reachable")], want & stroke)
    for s, w, k in zip(t.strings("status"), want, stroke):
        assert ("breaks assembly mode" in s) == (not w) and (s == "ok") == (w and k)

    # fk of the mirror images' readings finds the real poses (the mode the Newton search starts in)
    code, _, err = run(["fk", model, tmp_path / "legs.csv", "-o", tmp_path / "back.csv"], capsys)
    assert code == 0, err
    t = read_table(tmp_path / "back.csv")
    conv = np.array([v == "true" for v in t.strings("converged")])
    assert conv[-80:].all()
    assert all(s == "ok" for s in np.asarray(t.strings("status"))[-80:])


def joint_angles_of_translation(m, d):
    """Independent: under a pure translation d (home orientation) leg i turns, at both joints, by
    the angle between a_i + d - b_i and a_i - b_i (atan2 of cross and dot)."""
    a = m.home[:3, :3] @ m.platform_joints.T
    legs0 = (a.T + m.home[:3, 3]) - m.base_joints
    out = []
    for dv in d:
        legs = legs0 + dv
        c = np.linalg.norm(np.cross(legs0, legs), axis=1)
        out.append(np.max(np.arctan2(c, np.einsum("ij,ij->i", legs0, legs))))
    return np.array(out)


def segment_gap(m, T, i, j):
    """Independent: the distance between legs i and j, min ||b_i + s u - b_j - t v|| over s, t in
    [0, 1], a bounded linear least-squares problem."""
    a = m.platform_joints @ T[:3, :3].T + T[:3, 3]
    u, v = a[i] - m.base_joints[i], a[j] - m.base_joints[j]
    res = lsq_linear(np.column_stack([u, -v]), m.base_joints[j] - m.base_joints[i], bounds=(0, 1), tol=1e-14)
    return float(np.linalg.norm(res.fun))


def test_joint_angle_and_clearance_sweeps_through_the_cli(tmp_path, capsys):
    m = docking_simulator()
    # joint angles: translations along x through the limit
    d = np.column_stack([np.linspace(-1.0, 1.0, 41), np.zeros(41), np.zeros(41)])
    angle = joint_angles_of_translation(m, d)
    limit = np.radians(12.0)
    assert 0 < (angle > limit).sum() < 41
    Tj = make_transform(np.broadcast_to(m.home[:3, :3], (41, 3, 3)), m.home[:3, 3] + d)
    # clearance: random box poses, the threshold at their median gap; gaps by bounded least squares
    Tc = Box(1.0, np.radians(20)).random(m, 33, np.random.default_rng(2))
    diameter = 0.2
    gaps = np.array([min(segment_gap(m, T, i, j) for i in range(6) for j in range(i + 1, 6)) for T in Tc]) - diameter
    g = np.sort(gaps)
    clearance = round(float(g[15] + g[16]) / 2, 6)  # between two poses' gaps, kept exactly by the file
    tight, loose = gaps < clearance - 1e-9, gaps > clearance + 1e-9
    assert tight.sum() == 16 and loose.sum() == 17
    T = np.concatenate([Tj, Tc])
    limits = {"base_joint_angle": 12.0, "platform_joint_angle": 12.0, "leg_diameter": diameter,
              "clearance": clearance}
    limits = {k: (np.radians(v) if "angle" in k else v) for k, v in limits.items()}
    model, poses = write_inputs(tmp_path, m, T, limits)
    code, _, err = run(["ik", model, poses, "-o", tmp_path / "legs.csv"], capsys)
    assert code == 0, err
    status = list(read_table(tmp_path / "legs.csv").strings("status"))
    stroke = check_poses(m, None, T).violations["stroke"]
    for k in range(41):
        assert ("base joint angle" in status[k]) == (angle[k] > limit) and ("platform joint angle" in status[k]) == (
            angle[k] > limit)
    for k in range(33):
        st = status[41 + k]
        assert ("leg clearance" in st) == tight[k] and ("leg clearance" not in st) == loose[k]
        assert ("stroke" in st) == stroke[41 + k]
    code, _, err = run(["compensate", model, poses, "-o", tmp_path / "cmd.csv", "--allow-uncalibrated"], capsys)
    assert code == 0, err
    cstatus = list(read_table(tmp_path / "cmd.csv").strings("status"))
    for k in range(41):
        assert ("base joint angle" in cstatus[k]) == (angle[k] > limit)
    assert all(("leg clearance" in cstatus[41 + k]) for k in np.flatnonzero(tight))
    code, _, err = run(["fk", model, tmp_path / "legs.csv", "-o", tmp_path / "back.csv"], capsys)
    assert code == 0, err
    fstatus = list(read_table(tmp_path / "back.csv").strings("status"))
    for k in range(41):
        assert ("base joint angle" in fstatus[k]) == (angle[k] > limit)


def test_limits_object_validates_margins():
    with pytest.raises(ValueError, match="stroke_margin"):
        WorkspaceLimits(stroke_margin=-1.0)
    with pytest.raises(ValueError, match="leaves nothing"):
        WorkspaceLimits(base_joint_angle=0.1, joint_angle_margin=0.2)
