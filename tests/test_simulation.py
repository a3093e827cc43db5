"""Simulated campaigns: workspace poses inside their box and limits, noise of the stated size,
the truth as the stated correction, the default box, every draw seeded."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from hexcal.errors import KinematicsError
from hexcal.frames import pose_error
from hexcal.kinematics import forward_kinematics, inverse_kinematics, joint_lengths
from hexcal.model import docking_simulator
from hexcal.parameters import ParameterSpec
from hexcal.simulation import measure, random_errors, simulate_campaign
from hexcal.workspace import Box


def test_box_poses_stay_in_the_box_and_the_stroke(paper_case):
    nominal, _, _ = paper_case
    L = joint_lengths(nominal, nominal.home)
    limited = nominal.replace(leg_min=L - 0.2, leg_max=L + 0.2)
    P = Box(0.3, np.radians(6)).random(limited, 500, np.random.default_rng(0))
    assert P.shape == (500, 4, 4)
    assert np.max(np.abs(P[:, :3, 3] - nominal.home[:3, 3])) <= 0.3
    angles = Rotation.from_matrix(P[:, :3, :3] @ nominal.home[:3, :3].T).as_euler("xyz")
    assert np.max(np.abs(angles)) <= np.radians(6) + 1e-12
    legs = joint_lengths(limited, P)
    assert np.all(legs >= L - 0.2) and np.all(legs <= L + 0.2)
    again = Box(0.3, np.radians(6)).random(limited, 500, np.random.default_rng(0))
    assert np.array_equal(P, again)
    with pytest.raises(KinematicsError, match="shrink the workspace box"):
        Box(0.3, np.radians(5.0)).random(nominal.replace(leg_min=L - 1e-6, leg_max=L + 1e-6), 50, np.random.default_rng(0))


def test_measurement_noise_has_the_stated_size(paper_case):
    nominal, truth, _ = paper_case
    rng = np.random.default_rng(1)
    P = Box(0.3, 0.1).random(nominal, 4000, rng)
    q = inverse_kinematics(nominal, nominal.world_base @ P @ nominal.platform_tool)
    exact = measure(truth, q, rng)
    assert np.max(np.abs(exact.poses - forward_kinematics(truth, q).poses)) == 0.0
    noisy = measure(truth, q, rng, sigma_position=2e-5, sigma_orientation=1e-4)
    e = pose_error(noisy.poses, exact.poses)
    # 12,000 draws each: the sample standard deviations are within 3% (about 5 standard errors)
    assert np.std(e[:, :3]) == pytest.approx(2e-5, rel=0.03) and np.std(e[:, 3:]) == pytest.approx(1e-4, rel=0.03)
    assert abs(np.mean(e[:, :3])) < 5 * 2e-5 / np.sqrt(12000)


def test_campaign_truth_is_the_correction_and_errors_have_their_scale(paper_case):
    nominal, _, _ = paper_case
    camp = simulate_campaign(nominal, np.random.default_rng(2), n_poses=20, sigma_position=1e-5)
    assert np.allclose(camp.spec.difference(camp.nominal, camp.truth), camp.correction, atol=1e-12)
    assert len(camp.measurements) == 20
    y = np.array([random_errors(nominal, np.random.default_rng(s), joint=1e-3, offset=2e-3) for s in range(200)])
    names = camp.spec.names
    joints = [k for k, n in enumerate(names) if n.startswith(("base", "platform")) and "tool" not in n]
    offsets = [k for k, n in enumerate(names) if n.endswith(".offset")]
    assert np.std(y[:, joints]) == pytest.approx(1e-3, rel=0.05)
    assert np.std(y[:, offsets]) == pytest.approx(2e-3, rel=0.1)


def test_noise_free_campaign_on_the_default_box_is_the_truth_at_the_nominal_commands():
    m = docking_simulator()
    camp = simulate_campaign(m, np.random.default_rng(3), n_poses=25)
    spec = ParameterSpec.for_model(m)
    np.testing.assert_allclose(spec.difference(m, camp.truth), camp.correction, atol=1e-12)
    fk = forward_kinematics(camp.truth, camp.measurements.readings)
    np.testing.assert_allclose(camp.measurements.poses, fk.poses, atol=1e-12)
    # the commands are the nominal inverse kinematics of poses of the default box, drawn by Box.random
    rng = np.random.default_rng(3)
    random_errors(m, rng, spec=spec)
    platform = Box.default(m).random(m, 25, rng)
    expected = inverse_kinematics(m, m.world_base @ platform @ m.platform_tool)
    np.testing.assert_allclose(camp.measurements.readings, expected, rtol=0, atol=1e-12)


def test_random_truth_term_errors_have_their_default_sizes():
    from hexcal.simulation import TERM_ERRORS
    from hexcal.terms import PoseCorrection, ThermalGrowth

    m = docking_simulator()
    m = m.with_term(ThermalGrowth(np.full(6, 12e-6), 20.0)).with_term(PoseCorrection.start(m, (("elevation",), 2)))
    spec = ParameterSpec.for_model(m)
    sl = spec.slices()
    box = Box(0.01, 0.01)
    y = np.array([simulate_campaign(m, np.random.default_rng(s), n_poses=1, box=box).correction for s in range(200)])
    assert np.std(y[:, sl["thermal"]]) == pytest.approx(TERM_ERRORS["thermal"], rel=0.1)
    pc = y[:, sl["pose_correction"]].reshape(-1, 6, 2)  # rows x y z rx ry rz
    assert np.std(pc[:, :3]) == pytest.approx(TERM_ERRORS["pose_correction"]["length"], rel=0.1)
    assert np.std(pc[:, 3:]) == pytest.approx(TERM_ERRORS["pose_correction"]["angle"], rel=0.1)
    scaled = simulate_campaign(m, np.random.default_rng(0), n_poses=1, error_scale={"thermal": 0.0})
    assert np.all(scaled.correction[sl["thermal"]] == 0) and np.any(scaled.correction[sl["pose_correction"]] != 0)


def test_commands_and_truth_see_the_drawn_conditions():
    """A nominal thermal model (a known steel expansion) commands each pose at its temperature; the
    truth, with its own expansion, moves there under the same temperature."""
    from hexcal.terms import ThermalGrowth

    m = docking_simulator().with_term(ThermalGrowth(np.full(6, 12e-6), 20.0))
    camp = simulate_campaign(m, np.random.default_rng(4), n_poses=20)
    T = camp.measurements.conditions["temperature"]
    assert list(camp.measurements.conditions) == ["temperature"] and 16.0 <= T.min() < T.max() <= 24.0
    fk = forward_kinematics(camp.truth, camp.measurements.readings, conditions=camp.measurements.conditions)
    np.testing.assert_allclose(camp.measurements.poses, fk.poses, atol=1e-12)
    rng = np.random.default_rng(4)
    random_errors(m, rng, spec=camp.spec, thermal=12e-6)
    platform = Box.default(m).random(m, 20, rng)
    commanded = inverse_kinematics(m, m.world_base @ platform @ m.platform_tool, {"temperature": T})
    np.testing.assert_allclose(camp.measurements.readings, commanded, rtol=0, atol=1e-12)
    assert np.abs(commanded - inverse_kinematics(m, m.world_base @ platform @ m.platform_tool)).max() > 1e-5


def test_condition_columns_draws_and_common_terms():
    from hexcal.simulation import ConditionDraw, common_terms, condition_columns
    from hexcal.terms import LOAD_COLUMNS, LegCompliance, PoseCorrection, ThermalGrowth

    m = docking_simulator()
    assert condition_columns(m.with_term(LegCompliance(np.zeros(6)))) == LOAD_COLUMNS
    assert condition_columns(m.with_term(LegCompliance(np.zeros(6), 100.0, [0, 0, 0.5]))) == ()
    assert condition_columns(m.with_term(ThermalGrowth(np.zeros(6))), {"temperature"}) == ()
    pc = PoseCorrection.start(m, (("elevation", "temperature"), 1))
    assert condition_columns(m.with_term(pc)) == ("elevation", "temperature")
    draw = ConditionDraw(elevation=(0.1, 0.2))
    a = draw.draw(("elevation", "fx"), 9, np.random.default_rng(1))
    b = draw.draw(("elevation", "fx"), 9, np.random.default_rng(1))
    assert all(np.array_equal(a[c], b[c]) for c in a) and list(a) == ["fx", "elevation"]
    assert np.all((a["elevation"] >= 0.1) & (a["elevation"] <= 0.2))
    assert np.all(a["fx"][::2] == 0) and np.all(np.abs(a["fx"][1::2]) <= 2e4) and np.all(a["fx"][1::2] != 0)
    for bad in ({"temperature": (30, 20)}, {"load": (-1, 0)}, {"azimuth": (0, np.inf)}, {"elevation": (1,)}):
        with pytest.raises(ValueError, match="expected"):
            ConditionDraw(**bad)
    with pytest.raises(ValueError, match="cannot draw the operating condition 't1'"):
        draw.draw(("t1",), 3, np.random.default_rng(0))
    # a term one model lacks is the other's at zero; other constants are refused
    thermal = ThermalGrowth(np.full(6, 1e-5), 22.0)
    nominal, truth = common_terms(m, m.with_term(thermal))
    assert nominal.term("thermal").reference == 22.0 and np.all(nominal.term("thermal").coefficients == 0)
    np.testing.assert_array_equal(ParameterSpec.for_model(nominal).difference(nominal, truth)[-6:], np.full(6, 1e-5))
    nominal, truth = common_terms(m.with_term(thermal), m)
    assert np.all(truth.term("thermal").coefficients == 0)
    with pytest.raises(ValueError, match=r"\[terms.thermal\]: the truth's fixed constants differ"):
        common_terms(m.with_term(ThermalGrowth(np.zeros(6), 20.0)), m.with_term(thermal))
    camp = simulate_campaign(m, np.random.default_rng(2), n_poses=5, truth=m.with_term(thermal))
    assert camp.truth.term("thermal").coefficients[0, 0] == pytest.approx(1e-5, abs=1e-18)
    assert "temperature" in camp.measurements.conditions
