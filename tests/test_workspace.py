"""Workspace feasibility: every constraint against an independent computation; the workspace box
(its poses against an independent construction, its samples, grid and random draws, the default
stroke box); and the ``[limits]`` table of the model file (units, errors naming the key)."""

import numpy as np
import pytest
from scipy.optimize import minimize
from scipy.spatial.transform import Rotation

from hexcal.errors import HexcalError, InputFileError
from hexcal.frames import make_transform
from hexcal.io.model_file import model_to_toml, read_model
from hexcal.io.units import Units
from hexcal.io.workspace_file import read_limits
from hexcal.kinematics import joint_lengths, kinematic_jacobian
from hexcal.model import docking_simulator, precision_hexapod
from hexcal.workspace import (
    CONSTRAINTS,
    Box,
    WorkspaceLimits,
    check_poses,
    segment_distances,
)


def box_poses(model, unit, translation, rotation):
    box = Box(translation, rotation)
    return box.poses(model, box.from_unit(unit))


def random_poses(model, n, rng, translation, rotation):
    return box_poses(model, rng.uniform(0, 1, (n, 6)), translation, rotation)


def brute_distance(p0, p1, q0, q1, k=801):
    """Distance between two segments by dense sampling of both (an upper bound within ~1e-6 rel)."""
    s = np.linspace(0, 1, k)
    P = p0 + s[:, None] * (p1 - p0)
    Q = q0 + s[:, None] * (q1 - q0)
    return np.min(np.linalg.norm(P[:, None] - Q[None], axis=-1))


def test_segment_distances_match_dense_sampling(rng):
    cases = [rng.normal(size=(4, 3)) for _ in range(40)]
    base = rng.normal(size=3)
    d = rng.normal(size=3)
    cases.append(np.array([base, base + d, base + [0, 0, 1.0], base + [0, 0, 1.0] + d]))  # parallel
    cases.append(np.array([[0, 0, 0], [1, 0, 0], [0.5, -1, 0], [0.5, 1, 0]], float))  # crossing: 0
    cases.append(np.array([[0, 0, 0], [1, 0, 0], [2, 0, 0], [3, 0, 0]], float))  # collinear, gap 1
    P = np.array(cases)
    got = segment_distances(P[:, 0], P[:, 1], P[:, 2], P[:, 3])
    want = np.array([brute_distance(*c) for c in cases])
    np.testing.assert_allclose(got, want, atol=2e-5 * np.max(np.abs(P)))
    assert got[-2] == pytest.approx(0.0, abs=1e-12) and got[-1] == pytest.approx(1.0, abs=1e-12)


def test_stroke_matches_leg_lengths(rng):
    m = docking_simulator()
    T = random_poses(m, 2000, rng, 1.2, np.radians(25))
    L = joint_lengths(m, T)
    want = np.any((L < m.leg_min) | (L > m.leg_max), axis=1)
    f = check_poses(m, None, T)
    assert 100 < want.sum() < 1900  # both kinds present
    np.testing.assert_array_equal(f.violations["stroke"], want)
    np.testing.assert_array_equal(f.ok, ~want)
    assert f.reasons(int(np.argmax(want))) == ["stroke"] and f.reasons(int(np.argmin(want))) == []


def joint_angle(u, axis):
    """Angle between unit vectors by atan2 (independent of the arccos of the dot product)."""
    return np.arctan2(np.linalg.norm(np.cross(u, axis), axis=-1), np.einsum("...i,...i", u, axis))


def test_joint_angles_against_independent_angles(rng):
    m = precision_hexapod()
    base_axes = np.tile([0.0, 0.0, 1.0], (6, 1))  # axes straight up in {B}
    plat_axes = rng.normal([0, 0, 1], 0.2, (6, 3))  # tilted axes in {A}
    plat_axes /= np.linalg.norm(plat_axes, axis=1, keepdims=True)
    T = random_poses(m, 3000, rng, 0.03, np.radians(15))
    a = np.einsum("njk,ik->nij", T[:, :3, :3], m.platform_joints) + T[:, None, :3, 3]
    u = (a - m.base_joints) / np.linalg.norm(a - m.base_joints, axis=-1, keepdims=True)
    base_angle = joint_angle(u, base_axes).max(axis=1)
    plat_angle = joint_angle(u, np.einsum("njk,ik->nij", T[:, :3, :3], plat_axes)).max(axis=1)
    lim_b, lim_p = np.median(base_angle), np.median(plat_angle)
    f = check_poses(m, WorkspaceLimits(base_joint_angle=lim_b, platform_joint_angle=lim_p, base_axes=base_axes,
                                       platform_axes=plat_axes * 3.0), T)  # axes need not be unit
    np.testing.assert_array_equal(f.violations["base joint angle"], base_angle > lim_b)
    np.testing.assert_array_equal(f.violations["platform joint angle"], plat_angle > lim_p)


def test_default_joint_axes_are_the_home_leg_directions():
    m = docking_simulator()
    lim = WorkspaceLimits(base_joint_angle=1e-6, platform_joint_angle=1e-6)
    # home: zero angle everywhere; a small tilt breaks both
    tilt = m.home @ make_transform(np.eye(3), [0.01, 0, 0])
    f = check_poses(m, lim, np.array([m.home, tilt]))
    assert list(f.ok) == [True, False]
    assert f.reasons(1) == ["base joint angle", "platform joint angle"]


def minimized_distance(p0, p1, q0, q1):
    """Distance between two segments by bounded minimisation over (s, t) (a convex problem)."""
    f = lambda x: np.sum((p0 + x[0] * (p1 - p0) - q0 - x[1] * (q1 - q0)) ** 2)  # noqa: E731
    res = minimize(f, [0.5, 0.5], bounds=[(0, 1), (0, 1)], method="L-BFGS-B", options={"ftol": 1e-15, "gtol": 1e-12})
    return np.sqrt(res.fun)


def test_leg_clearance_against_minimised_distances(rng):
    m = docking_simulator()
    T = random_poses(m, 40, rng, 1.0, np.radians(30))
    a = np.einsum("njk,ik->nij", T[:, :3, :3], m.platform_joints) + T[:, None, :3, 3]
    gaps = np.array([min(minimized_distance(m.base_joints[i], a[n, i], m.base_joints[j], a[n, j])
                         for i in range(6) for j in range(i + 1, 6)) for n in range(len(T))])
    clearance = 0.05
    threshold = np.median(gaps)
    lim = WorkspaceLimits(leg_diameter=threshold - clearance, clearance=clearance)
    got = check_poses(m, lim, T).violations["leg clearance"]
    want = gaps < threshold
    close = np.abs(gaps - threshold) < 1e-6
    np.testing.assert_array_equal(got[~close], want[~close])
    assert 10 < want.sum() < 30


def test_singularity_margin_matches_jacobian_condition(rng):
    m = docking_simulator()
    T = random_poses(m, 1000, rng, 1.5, np.radians(40))
    M = kinematic_jacobian(m, T)
    rho = np.mean(np.linalg.norm(m.platform_joints, axis=1))
    s = np.linalg.svd(np.concatenate([M[..., :3], M[..., 3:] / rho], axis=-1), compute_uv=False)
    cond = s[:, 0] / s[:, -1]
    limit = np.percentile(cond, 70)
    f = check_poses(m, WorkspaceLimits(max_condition=limit), T)
    np.testing.assert_array_equal(f.violations["singularity"], cond > limit)


def test_line_of_sight_cone_and_occlusion():
    m = docking_simulator()
    home = m.home[None]
    above = [0.0, 0.0, 20.0]
    assert check_poses(m, WorkspaceLimits(tracker_position=above, tracker_cone=np.radians(5)), home).ok[0]
    # tracker 45 degrees off the target axis: inside a 50 degree cone, outside a 40 degree one
    side = [10.0, 0.0, 14.0]
    assert check_poses(m, WorkspaceLimits(tracker_position=side, tracker_cone=np.radians(50)), home).ok[0]
    f = check_poses(m, WorkspaceLimits(tracker_position=side, tracker_cone=np.radians(40)), home)
    assert f.reasons(0) == ["line of sight"]
    # a tracker behind leg 1, on the line from the target through the leg's midpoint: blocked
    # only when the legs have a diameter
    a1 = m.home[:3, :3] @ m.platform_joints[0] + m.home[:3, 3]
    mid = 0.5 * (a1 + m.base_joints[0])
    target = m.home[:3, 3]
    behind = target + 3.0 * (mid - target)
    cone = np.radians(179)
    assert check_poses(m, WorkspaceLimits(tracker_position=behind, tracker_cone=cone), home).ok[0]
    f = check_poses(m, WorkspaceLimits(tracker_position=behind, tracker_cone=cone, leg_diameter=0.1), home)
    assert not f.ok[0] and f.reasons(0) == ["line of sight"]


def test_the_platform_plate_hides_a_target_from_a_tracker_below_it():
    # docking simulator: platform joints at radius 2 m in the z = 0 plane of {A}, home 4 m up;
    # a target 0.5 m above {D}, seeing every direction, and trackers under and beside the platform
    m = docking_simulator()
    rng = np.random.default_rng(5)
    T = box_poses(m, rng.uniform(0, 1, (400, 6)), 0.3, np.radians(10))
    target_d = np.array([0.0, 0.0, 0.5])
    hidden = {}
    for tracker in ([0.3, -0.2, 1.0], [5.0, 1.0, 3.0], [6.0, 0.0, 2.5]):
        lim = dict(tracker_position=tracker, target=target_d, tracker_cone=np.pi)
        plate = check_poses(m, WorkspaceLimits(**lim), T).violations["line of sight"]
        # independent: where the target -> tracker line meets the plate's plane, in {W}
        p0 = T[:, :3, :3] @ target_d + T[:, :3, 3]
        d = np.asarray(tracker) - p0
        s = np.einsum("ni,ni->n", T[:, :3, 2], T[:, :3, 3] - p0) / np.einsum("ni,ni->n", T[:, :3, 2], d)
        r = np.linalg.norm(p0 + s[:, None] * d - T[:, :3, 3], axis=1)
        expected = (s > 0) & (s < 1) & (r < 2.0)
        np.testing.assert_array_equal(plate, expected)
        assert not check_poses(m, WorkspaceLimits(**lim, platform_radius=0.0), T).violations["line of sight"].any()
        small = check_poses(m, WorkspaceLimits(**lim, platform_radius=1.5), T).violations["line of sight"]
        np.testing.assert_array_equal(small, expected & (r < 1.5))
        hidden[tracker[0]] = int(plate.sum())
    # straight under the platform every pose is hidden; from the side, about half
    assert hidden[0.3] == 400 and 100 < hidden[5.0] < 300 and 100 < hidden[6.0] < 350
    # a target on the plate's plane is not hidden by the plate itself
    on_plate = WorkspaceLimits(tracker_position=[0.3, -0.2, 1.0], target=[1.0, 0.0, 0.0], tracker_cone=np.pi)
    assert check_poses(m, on_plate, m.home[None]).ok[0]


@pytest.mark.parametrize("design", [docking_simulator, precision_hexapod])
def test_stroke_box_is_the_axis_reach(design):
    m = design()
    box = Box.default(m)
    t, r = box.translation, box.rotation
    def axis_poses(scale):
        u = 0.5 + 0.5 * scale * np.vstack([np.eye(6), -np.eye(6)])
        return box_poses(m, u, t, r)
    inner = check_poses(m, None, axis_poses(0.999)).violations["stroke"]
    outer = check_poses(m, None, axis_poses(1.001)).violations["stroke"]
    assert not inner.any()  # every pure-axis pose of the box is reachable
    assert outer[:3].any() or outer[6:9].any()  # a translation direction hits the stroke at the edge
    assert outer[3:6].any() or outer[9:].any()  # and a rotation direction does
    # the poses of the box off its axes are cut by the stroke constraint
    f = check_poses(m, None, box_poses(m, np.random.default_rng(0).uniform(0, 1, (4000, 6)), t, r))
    assert 0.02 < f.ok.mean() < 0.9


def test_summary_names_every_constraint(rng):
    m = docking_simulator()
    lim = WorkspaceLimits(base_joint_angle=np.radians(8), platform_joint_angle=np.radians(10), leg_diameter=0.3,
                          max_condition=6.0, tracker_position=[0, 0, 20.0], tracker_cone=np.radians(20))
    T = random_poses(m, 500, rng, 1.0, np.radians(25))
    f = check_poses(m, lim, T)
    assert tuple(f.violations) == CONSTRAINTS
    text = f.summary()
    for name, count in f.counts().items():
        assert f"{name} removed {count}" in text
    assert f"{int(f.ok.sum())} are feasible" in text


@pytest.mark.parametrize("kwargs, word", [
    (dict(base_joint_angle=0.0), "base_joint_angle"),
    (dict(platform_joint_angle=4.0), "platform_joint_angle"),
    (dict(leg_diameter=-1.0), "leg_diameter"),
    (dict(clearance=0.01), "clearance"),
    (dict(max_condition=0.5), "max_condition"),
    (dict(base_axes=np.zeros((6, 3))), "base_axes"),
    (dict(target_axis=[0, 0, 0]), "target_axis"),
])
def test_impossible_limits_are_rejected(kwargs, word):
    with pytest.raises(ValueError, match=word):
        WorkspaceLimits(**kwargs)


def test_stroke_box_rejects_home_outside_the_strokes():
    m = docking_simulator()
    bad = m.replace(leg_min=m.home_lengths + 0.1, leg_max=m.home_lengths + 0.5)
    with pytest.raises(HexcalError, match=r"\[legs\].min / max: the home pose itself is outside the stroke limits"):
        Box.default(bad)


def explicit_pose(model, offset):
    """The pose of box coordinates ``offset`` built by hand: Rz(az) Ry(ay) Rx(ax) R_home, t_home + d."""
    dx, dy, dz, ax, ay, az = offset
    c, s = np.cos, np.sin
    Rx = np.array([[1, 0, 0], [0, c(ax), -s(ax)], [0, s(ax), c(ax)]])
    Ry = np.array([[c(ay), 0, s(ay)], [0, 1, 0], [-s(ay), 0, c(ay)]])
    Rz = np.array([[c(az), -s(az), 0], [s(az), c(az), 0], [0, 0, 1]])
    T = np.eye(4)
    T[:3, :3] = Rz @ Ry @ Rx @ model.home[:3, :3]
    T[:3, 3] = model.home[:3, 3] + [dx, dy, dz]
    return T


def test_box_poses_match_an_explicit_construction_and_round_trip(rng):
    m = precision_hexapod()
    box = Box(0.01, np.radians(4))
    off = box.from_unit(rng.uniform(0, 1, (50, 6)))
    assert np.all(np.abs(off) <= box.half_widths)
    T = box.poses(m, off)
    np.testing.assert_allclose(T, np.stack([explicit_pose(m, o) for o in off]), rtol=0, atol=1e-15)
    R = Rotation.from_euler("xyz", off[:, 3:]).as_matrix() @ m.home[:3, :3]  # scipy's convention
    np.testing.assert_allclose(T[:, :3, :3], R, rtol=0, atol=1e-15)
    np.testing.assert_allclose(Box.coordinates(m, T), off, rtol=0, atol=1e-15)
    np.testing.assert_allclose(box.poses(m, box.from_unit(np.full((1, 6), 0.5)))[0], m.home, atol=1e-16)
    spanned = Box.spanned(m, T)
    assert spanned.translation == pytest.approx(np.abs(off[:, :3]).max(), rel=1e-12)
    assert spanned.rotation == pytest.approx(np.abs(off[:, 3:]).max(), rel=1e-12)
    # the poses that span a box are inside it, also recomputed to rounding; beyond, the excess is the distance
    redone = box.poses(m, Box.coordinates(m, T) * (1 + 1e-15))
    assert np.all(spanned.excess(m, redone) == 0.0)
    beyond = off[[0]] * 0
    beyond[0, 0], beyond[0, 4] = spanned.translation + 1e-6, spanned.rotation + 1e-5
    np.testing.assert_allclose(spanned.excess(m, box.poses(m, beyond)), [[1e-6, 1e-5]], rtol=1e-6)
    edge = box.edge_fraction(off)
    np.testing.assert_allclose(edge, np.max(np.abs(off) / box.half_widths, axis=1), rtol=1e-15)
    assert Box(0.01, 0.0).edge_fraction([[0.005, 0, 0, 0.3, 0, 0]])[0] == 0.5  # a zero-width axis is left out


def test_box_sample_is_a_seeded_sobol_sample_inside_the_strokes():
    m = precision_hexapod()
    box = Box.default(m)
    ws = box.sample(m, 500, seed=2)
    assert len(ws) == 500 and ws.box == box
    assert np.all(np.abs(ws.offsets) <= box.half_widths)
    L = joint_lengths(m, ws.platform(m))
    assert np.all(L >= m.leg_min) and np.all(L <= m.leg_max)
    np.testing.assert_array_equal(box.sample(m, 500, seed=2).offsets, ws.offsets)
    assert not np.array_equal(box.sample(m, 500, seed=3).offsets, ws.offsets)
    # the Sobol sample covers the box: every coordinate reaches past 60% of its half-width
    assert np.all(np.abs(ws.offsets / box.half_widths).max(axis=0) > 0.6)


def test_box_grid_keeps_exactly_the_grid_points_inside_the_strokes():
    m = precision_hexapod()
    box = Box(0.025, 0.25)
    g = box.grid(m, 5, tilts=True)
    axis = np.linspace(-0.025, 0.025, 5)
    expected = []
    for tilt in [np.zeros(3)] + [sgn * 0.25 * e for e in np.eye(3) for sgn in (-1, 1)]:
        for x in axis:
            for y in axis:
                for z in axis:
                    o = np.r_[x, y, z, tilt]
                    L = joint_lengths(m, explicit_pose(m, o)[None])[0]
                    if np.all(L >= m.leg_min) and np.all(L <= m.leg_max):
                        expected.append(o)
    assert 0 < len(expected) < 7 * 125  # the box's corners leave the strokes
    np.testing.assert_allclose(g.offsets, np.array(expected), atol=1e-15)
    flat = box.grid(m, 5)
    assert flat.box.rotation == 0 and np.all(flat.offsets[:, 3:] == 0)


def test_box_random_draws_angles_then_translations_and_redraws_outside_the_strokes():
    m = docking_simulator()
    box = Box(0.5, np.radians(12))
    T = box.random(m, 300, np.random.default_rng(4))
    L = joint_lengths(m, T)
    assert T.shape == (300, 4, 4) and np.all(L >= m.leg_min) and np.all(L <= m.leg_max)
    rng = np.random.default_rng(4)
    r = rng.uniform(-box.rotation, box.rotation, (600, 3))
    t = rng.uniform(-box.translation, box.translation, (600, 3))
    first = np.stack([explicit_pose(m, o) for o in np.column_stack([t, r])])
    Lf = joint_lengths(m, first)
    inside = first[np.all((Lf >= m.leg_min) & (Lf <= m.leg_max), axis=1)]
    assert len(inside) < 600  # some were redrawn
    k = min(len(inside), 300)
    np.testing.assert_allclose(T[:k], inside[:k], atol=1e-14)
    with pytest.raises(HexcalError, match="could not draw enough poses"):
        Box(5.0, 1.0).random(m, 10, np.random.default_rng(0))


@pytest.mark.parametrize("kwargs", [dict(translation=-1.0, rotation=0.1), dict(translation=0.1, rotation=np.nan)])
def test_box_rejects_negative_or_undefined_half_ranges(kwargs):
    with pytest.raises(HexcalError, match="workspace box: the (translation|rotation) half-range"):
        Box(**kwargs)


def test_default_box_overrides_one_half_range():
    m = docking_simulator()
    full = Box.default(m)
    assert Box.default(m, rotation=0.01) == Box(full.translation, 0.01)
    assert Box.default(m, 0.2, 0.01) == Box(0.2, 0.01)


LIMITS_MM = """
[limits]
base_joint_angle = 30
platform_joint_angle = 40
base_axes = [[0, 0, 2], [0, 0, 1], [0, 0, 1], [0, 0, 1], [0, 0, 1], [0, 1, 1]]
leg_diameter = 12.5
clearance = 2
max_condition = 25

[limits.tracker]
position = [100, 200, 3000]
target = [0, 0, 10]
axis = [0, 0, 1]
cone = 60
platform_radius = 120
"""


def test_limits_table_in_file_units(tmp_path):
    path = tmp_path / "model.toml"
    path.write_text(model_to_toml(precision_hexapod(), Units("mm", "deg", "XYZ")) + LIMITS_MM)
    lim = read_limits(read_model(path), path)
    assert lim.base_joint_angle == pytest.approx(np.radians(30))
    assert lim.platform_joint_angle == pytest.approx(np.radians(40))
    assert lim.leg_diameter == pytest.approx(0.0125) and lim.clearance == pytest.approx(0.002)
    assert lim.max_condition == 25
    np.testing.assert_allclose(lim.base_axes[0], [0, 0, 1])
    np.testing.assert_allclose(lim.base_axes[5], [0, np.sqrt(0.5), np.sqrt(0.5)])
    np.testing.assert_allclose(lim.tracker_position, [0.1, 0.2, 3.0])
    np.testing.assert_allclose(lim.target, [0, 0, 0.01])
    assert lim.tracker_cone == pytest.approx(np.radians(60))
    assert lim.platform_radius == pytest.approx(0.12)
    assert lim.platform_axes is None
    # no [limits] table: nothing but the strokes
    path.write_text(model_to_toml(precision_hexapod(), Units("mm", "deg", "XYZ")))
    assert read_limits(read_model(path), path).active() == ()


@pytest.mark.parametrize("text, key", [
    ("[limits]\nbase_joint_angel = 30\n", "[limits].base_joint_angel"),
    ("[limits]\nleg_diameter = 'wide'\n", "[limits].leg_diameter"),
    ("[limits]\nbase_axes = [[0, 0, 1]]\n", "[limits].base_axes"),
    ("[limits]\nplatform_joint_angle = 270\n", "[limits].platform_joint_angle"),
    ("[limits]\nclearance = 1\n", "[limits].clearance"),
    ("[limits]\nmax_condition = 0.2\n", "[limits].max_condition"),
    ("[limits.tracker]\ncone = 10\n", "[limits.tracker].position"),
    ("[limits.tracker]\nposition = [0, 0, 1]\naxis = [0, 0, 0]\n", "[limits.tracker].axis"),
    ("[limits.tracker]\nposition = [0, 0, 1]\nplatform_radius = -5\n", "[limits.tracker].platform_radius"),
    ("limits = 3\n", "[limits]"),
])
def test_bad_limits_name_the_file_and_key(tmp_path, text, key):
    path = tmp_path / "model.toml"
    body = model_to_toml(precision_hexapod(), Units("mm", "deg", "XYZ"))
    path.write_text(text + body if text.startswith("limits =") else body + text)
    with pytest.raises(InputFileError) as info:
        read_limits(read_model(path), path)
    assert str(path) in str(info.value) and key in str(info.value)


def test_angle_limits_are_checked_in_file_units(tmp_path):
    path = tmp_path / "model.toml"
    body = model_to_toml(precision_hexapod(), Units("mm", "deg", "XYZ"))
    path.write_text(body + "[limits]\nbase_joint_angle = 200\n")
    message = r"\[limits\].base_joint_angle: must be an angle above 0 and at most 180 deg, got 200"
    with pytest.raises(InputFileError, match=message):
        read_limits(read_model(path), path)
