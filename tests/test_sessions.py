"""Sessions: per-session world frames and leg offsets, geometry shared."""

import numpy as np
import pytest

from hexcal.errors import IdentificationError
from hexcal.identification import Calibrator, apply_gauge
from hexcal.planning import suggest_poses
from hexcal.measurements import PoseMeasurements
from hexcal.targets import measure_sessions
from test_measurement_types import SIGMA, SIGMA_O, readings, truth_state

JOINTS = [f"{kind}{i}.{c}" for i in range(1, 7) for kind in ("base", "platform") for c in "xyz"]


def _joint_errors(cal, truth_model, nominal):
    truth_in_gauge = apply_gauge(nominal, truth_model, ["base", "platform"])
    idx = [cal.names_.index(n) for n in JOINTS]
    est = cal.estimate_values_[idx]
    ref = cal.spec_.reference_values(cal.state_.replace(model=truth_in_gauge))[idx]
    return est - ref, cal.std_[idx]


def test_two_sessions_with_rehoming_recover_geometry_like_one_session_of_twice_the_poses():
    n = 30
    two, one, std_two, std_one = [], [], [], []
    for seed in range(12):
        nominal, truth, rng = truth_state(600 + seed, sessions=("day1", "day2"))
        q = readings(nominal, 2 * n, rng)
        data2 = measure_sessions(truth, q, ["day1"] * n + ["day2"] * n, rng, sigma_position=SIGMA,
                                 sigma_orientation=SIGMA_O)
        cal2 = Calibrator(sigma_position=SIGMA, sigma_orientation=SIGMA_O).fit(nominal, data2)
        assert cal2.sessions_ == ("day1", "day2") and cal2.rank_ == 42 + 12
        assert "session.day2.world_shift.rx" in cal2.names_ and "session.day2.leg6.offset_shift" in cal2.names_
        # the session shifts are recovered too
        shift = cal2.state_.session_offsets[1]
        assert np.all(np.abs(shift - truth.session_offsets[1]) < 5 * cal2.std_[-6:])
        data1 = measure_sessions(truth, q, ["day1"] * (2 * n), rng, sigma_position=SIGMA, sigma_orientation=SIGMA_O)
        cal1 = Calibrator(sigma_position=SIGMA, sigma_orientation=SIGMA_O).fit(nominal, data1)
        for cal, err, std in ((cal2, two, std_two), (cal1, one, std_one)):
            e, s = _joint_errors(cal, truth.model, nominal)
            err.append(e)
            std.append(s)
    ratio = np.sqrt(np.mean(np.square(two)) / np.mean(np.square(one)))
    predicted = np.sqrt(np.mean(np.square(std_two)) / np.mean(np.square(std_one)))
    assert 0.85 <= ratio <= 1.15, ratio
    assert 1.0 <= predicted <= 1.15, predicted


def test_ignoring_a_rehoming_is_much_worse():
    nominal, truth, rng = truth_state(700, sessions=("day1", "day2"))
    q = readings(nominal, 60, rng)
    data = measure_sessions(truth, q, ["day1"] * 30 + ["day2"] * 30, rng, sigma_position=SIGMA, sigma_orientation=SIGMA_O)
    good = Calibrator(sigma_position=SIGMA, sigma_orientation=SIGMA_O).fit(nominal, data)
    merged = PoseMeasurements(data.readings, data.poses, data.ids)  # one session: shifts not modelled
    bad = Calibrator(sigma_position=SIGMA, sigma_orientation=SIGMA_O).fit(nominal, merged)
    assert good.variance_factor_ < 1.5
    assert bad.variance_factor_ > 100 * good.variance_factor_


def test_user_chooses_the_per_session_parameters():
    nominal, truth, rng = truth_state(701, sessions=("a", "b"))
    truth = truth.replace(session_world=np.stack([np.eye(4)] * 2))  # the tracker did not move
    q = readings(nominal, 40, rng)
    data = measure_sessions(truth, q, ["a", "b"] * 20, rng, sigma_position=SIGMA, sigma_orientation=SIGMA_O)
    cal = Calibrator(sigma_position=SIGMA, sigma_orientation=SIGMA_O, per_session=["offsets"]).fit(nominal, data)
    assert not any("world_shift" in n for n in cal.names_)
    assert sum("offset_shift" in n for n in cal.names_) == 6 and cal.rank_ == 48
    assert cal.variance_factor_ < 1.5
    with pytest.raises(IdentificationError, match="per_session"):
        Calibrator(per_session=["tool"]).fit(nominal, data)


def test_a_session_whose_poses_all_fail_is_dropped_with_them():
    """Session A's readings are in the wrong unit (forward kinematics fails for all of them): the fit
    uses session B alone, as if A had never been measured, instead of keeping dead parameters."""
    nominal, truth, rng = truth_state(640, sessions=("B",))
    q = readings(nominal, 40, rng)
    data = measure_sessions(truth, q, ["B"] * 40, rng, sigma_position=SIGMA, sigma_orientation=SIGMA_O)
    bad = PoseMeasurements(np.vstack([q[:5] * 1000.0, data.readings]), np.concatenate([data.poses[:5], data.poses]),
                           ids=[f"a{k}" for k in range(5)] + list(data.ids), sessions=["A"] * 5 + ["B"] * 40)
    cal = Calibrator(sigma_position=SIGMA, sigma_orientation=SIGMA_O).fit(nominal, bad)
    alone = Calibrator(sigma_position=SIGMA, sigma_orientation=SIGMA_O).fit(nominal, data)
    assert cal.excluded_ == tuple(f"a{k}" for k in range(5)) and cal.sessions_ == ("B",)
    assert cal.names_ == alone.names_ and cal.rank_ == 42 and np.all(np.isfinite(cal.std_[~cal.fixed_]))
    np.testing.assert_allclose(cal.estimate_values_, alone.estimate_values_, rtol=0, atol=1e-12)


def test_fixing_every_parameter_is_a_clear_error():
    nominal, truth, rng = truth_state(641)
    data = measure_sessions(truth, readings(nominal, 10, rng), ["1"] * 10, rng)
    with pytest.raises(IdentificationError, match="every parameter is fixed"):
        Calibrator(fixed=("*",)).fit(nominal, data)


def test_a_one_pose_session_gets_no_pose_advice_that_could_not_help():
    """One pose cannot fix a session's 12 shifts, and poses drawn for no session show none of
    them: the fit names the unseen combinations but suggests no poses (it used to list arbitrary
    ones)."""
    nominal, truth, rng = truth_state(642, sessions=("A", "B"))
    q = readings(nominal, 41, rng)
    data = measure_sessions(truth, q, ["A"] * 40 + ["B"], rng, sigma_position=SIGMA, sigma_orientation=SIGMA_O)
    cal = Calibrator(sigma_position=SIGMA, sigma_orientation=SIGMA_O).fit(nominal, data)
    assert cal.rank_ == 42 + 6  # the one pose gives 6 of session B's 12 shifts
    lost = [u for u in cal.unidentifiable_ if u["description"].startswith("unobservable combination")]
    assert lost and all(any(p.startswith("session.B.") for p in u["parameters"]) for u in lost)
    assert suggest_poses(cal, data) is None
