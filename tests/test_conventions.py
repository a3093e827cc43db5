"""The convention detective: it names the right fix for each convention a file leaves open, on
both built-in designs, and stays quiet on clean campaigns (noise, 1% outliers)."""

from dataclasses import replace

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from hexcal.conventions import detect, looks_like_convention_problem
from hexcal.errors import IdentificationError
from hexcal.frames import make_transform
from hexcal.identification import Calibrator
from hexcal.io.units import Units
from hexcal.model import docking_simulator, precision_hexapod
from hexcal.quality import assess
from hexcal.workspace import Box
from hexcal.simulation import simulate_campaign

# per design: campaign box and instrument (a laser tracker on the simulator, an interferometer-class
# probe on the precision positioner, with errors of its scale)
DESIGNS = {
    "docking": (docking_simulator, dict(box=Box(0.2, np.radians(5.0))), 20e-6, np.radians(0.005), None),
    "precision": (precision_hexapod, dict(box=Box(0.01, np.radians(3.0))), 1e-6, np.radians(0.002),
                  dict(joint=1e-4, offset=1e-4, frame_position=1e-3, frame_angle=1e-3)),
}


def campaign(design, seed, n=40):
    make, box, sp, so, errors = DESIGNS[design]
    camp = simulate_campaign(make(), np.random.default_rng(seed), n_poses=n, sigma_position=sp, sigma_orientation=so,
                             error_scale=errors, **box)
    return camp, lambda: Calibrator(sigma_position=sp, sigma_orientation=so)


def read_as(data, R_read=None, scale=None):
    """``data`` as a wrongly read file gives it: other rotations, or lengths times ``scale``."""
    R, p = data.poses[:, :3, :3], data.poses[:, :3, 3]
    if scale is not None:
        return replace(data, readings=data.readings * scale, poses=make_transform(R, p * scale))
    return replace(data, poses=make_transform(R_read, p))


def mistake(kind, data):
    """``(data as read, units of the file, detect keywords, expected change)`` of one mistake."""
    R = Rotation.from_matrix(data.poses[:, :3, :3])
    q = R.as_quat()  # x, y, z, w
    if kind == "w-first":  # written w, x, y, z under qx, qy, qz, qw, read as xyzw
        return (read_as(data, Rotation.from_quat(np.roll(q, 1, axis=1)).as_matrix()), Units("mm", "deg", "xyz"),
                dict(orientation="quaternion", quaternion="xyzw"), "the quaternions are w-first (scalar first)")
    if kind == "w-last":  # written x, y, z, w under qw, qx, qy, qz, read as wxyz
        return (read_as(data, Rotation.from_quat(np.roll(q, -1, axis=1)).as_matrix()), Units("mm", "deg", "xyz"),
                dict(orientation="quaternion", quaternion="wxyz"), "the quaternions are w-last (scalar last)")
    if kind == "intrinsic":  # PI-style U, V, W angles in a file declared xyz
        v = R.as_euler("XYZ", degrees=True)
        return (read_as(data, Rotation.from_euler("xyz", v, degrees=True).as_matrix()), Units("mm", "deg", "xyz"),
                dict(angles=v), "the Euler angles are intrinsic ('XYZ' instead of 'xyz')")
    if kind == "extrinsic":  # LinuxCNC-style angles in a file declared XYZ
        v = R.as_euler("xyz", degrees=True)
        return (read_as(data, Rotation.from_euler("XYZ", v, degrees=True).as_matrix()), Units("mm", "deg", "XYZ"),
                dict(angles=v), "the Euler angles are extrinsic ('xyz' instead of 'XYZ')")
    if kind == "rad-as-deg":
        v = R.as_euler("xyz")
        return (read_as(data, Rotation.from_euler("xyz", v, degrees=True).as_matrix()), Units("mm", "deg", "xyz"),
                dict(angles=v), "the angles are in rad")
    if kind == "deg-as-rad":
        v = R.as_euler("xyz", degrees=True)
        return (read_as(data, Rotation.from_euler("xyz", v).as_matrix()), Units("mm", "rad", "xyz"),
                dict(angles=v), "the angles are in deg")
    if kind == "m-as-mm":  # a file in metres for a mm model
        return read_as(data, scale=1e-3), Units("mm", "deg", "xyz"), {}, "the whole file is in m"
    if kind == "mm-as-m":  # a file in millimetres for a model in metres
        return read_as(data, scale=1e3), Units("m", "deg", "xyz"), {}, "the whole file is in mm"
    raise AssertionError(kind)


KINDS = ("w-first", "w-last", "intrinsic", "extrinsic", "rad-as-deg", "deg-as-rad", "m-as-mm", "mm-as-m")


@pytest.mark.parametrize("design", sorted(DESIGNS))
@pytest.mark.parametrize("kind", KINDS)
def test_detective_names_the_fix(design, kind):
    camp, make = campaign(design, seed=3)
    data, units, keywords, change = mistake(kind, camp.measurements)
    try:
        cal = make().fit(camp.nominal, data)
    except IdentificationError:  # no pose assembles: the detective is asked all the same
        cal = None
    if cal is not None:
        verdict = assess(cal, units)
        assert verdict.status == "failed", verdict.reasons  # the mistake does not pass as a calibration
    found = detect(cal, data, make, camp.nominal, units, **keywords)
    assert found and found[0].change == change, [f.change for f in found]
    # the alternative fits as well as the truth allows: its variance factor is that of clean data
    clean = make().fit(camp.nominal, camp.measurements)
    assert found[0].variance_factors[1] == pytest.approx(clean.variance_factor_, rel=0.3)
    if cal is not None:
        assert found[0].after < found[0].before / 3
    assert change in found[0].message(units)
    # never switched: the data as read are unchanged and the fit as read is what it was
    assert cal is None or assess(cal, units).status == "failed"


def test_detective_stays_quiet_on_clean_campaigns():
    """30 seeded campaigns of both designs (realistic noise; every third with 1% outliers of 50
    sigma, fitted by least squares): the verdict is ok without outliers, and wherever the
    detective runs (as calibrate runs it) it names nothing."""
    ran = 0
    for seed in range(30):
        design = ("docking", "precision")[seed % 2]
        camp, make = campaign(design, seed, n=100)
        data = camp.measurements
        outliers = seed % 3 == 0
        if outliers:
            rng = np.random.default_rng(1000 + seed)
            poses = data.poses.copy()
            k = rng.integers(len(data))
            poses[k, :3, 3] += 50 * DESIGNS[design][2] * rng.standard_normal(3)
            data = replace(data, poses=poses)
        units = Units("mm", "deg", "xyz")
        cal = make().fit(camp.nominal, data)
        verdict = assess(cal, units)
        if not outliers:
            assert verdict.ok, (seed, verdict.reasons)
        assert not looks_like_convention_problem(cal)
        if not verdict.ok:
            ran += 1
            angles = Rotation.from_matrix(data.poses[:, :3, :3]).as_euler("xyz", degrees=True)
            assert detect(cal, data, make, camp.nominal, units, angles=angles) == [], seed
    assert ran >= 3  # the outliers make some fits suspect: the detective did run on them
