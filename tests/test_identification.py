"""Identification: the paper's case to rounding level, rank 42, gauge, and statistics vs Cramer-Rao."""

import numpy as np
import pytest

from hexcal.errors import IdentificationError
from hexcal.frames import transform_from_vector
from hexcal.identification import Calibrator, apply_gauge, prediction_errors
from hexcal.kinematics import forward_kinematics, inverse_kinematics
from hexcal.measurements import PoseMeasurements
from hexcal.io.units import Units
from hexcal.paper import paper_readings
from hexcal.quality import assess
from hexcal.simulation import measure
from hexcal.workspace import Box

SIGMA_P, SIGMA_O = 20e-6, np.radians(0.005)


def held_out_data(nominal, truth, rng, n=200):
    P = Box(0.3, np.radians(8)).random(nominal, n, rng)
    return measure(truth, inverse_kinematics(nominal, P), rng)


@pytest.mark.parametrize("method", ["lm", "paper"])
def test_paper_case_noise_free(method, paper_case, rng):
    nominal, truth, _ = paper_case
    data = measure(truth, paper_readings(nominal), rng)
    cal = Calibrator(method=method).fit(nominal, data)
    assert cal.rank_ == 42 and len(cal.names_) == 54
    assert cal.converged_ and cal.n_iter_ <= 6
    assert len(cal.unidentifiable_) == 12
    base = [u["parameters"] for u in cal.unidentifiable_ if any(p.startswith("world_base") for p in u["parameters"])]
    plat = [u["parameters"] for u in cal.unidentifiable_ if any(p.startswith("platform_tool") for p in u["parameters"])]
    assert len(base) == len(plat) == 6
    assert all(any(p.startswith("base") for p in ps) for ps in base)
    assert all(any(p.startswith("platform") and not p.startswith("platform_tool") for p in ps) for ps in plat)
    errors, _ = prediction_errors(cal.model_, held_out_data(nominal, truth, rng))
    assert errors.max_position <= 1e-9
    assert errors.max_orientation <= 1e-9
    assert cal.history_[0]["iteration"] == 0 and cal.history_[0]["rmspe"] > 0.1
    assert cal.history_[-1]["rmspe"] < 1e-12


def test_gauge_changes_no_prediction_and_removes_rigid_offsets(paper_case, rng):
    nominal, truth, _ = paper_case
    data = measure(truth, paper_readings(nominal), rng)
    fixed = Calibrator(gauge="nominal").fit(nominal, data)
    free = Calibrator(gauge="none").fit(nominal, data)
    test = held_out_data(nominal, truth, rng, 50)
    a = forward_kinematics(fixed.model_, test.readings).poses
    b = forward_kinematics(free.model_, test.readings).poses
    assert np.max(np.abs(a - b)) < 1e-12
    for joints, ref in ((fixed.model_.base_joints, nominal.base_joints), (fixed.model_.platform_joints, nominal.platform_joints)):
        d = joints - ref
        assert np.max(np.abs(d.sum(axis=0))) < 1e-12
        assert np.max(np.abs(np.cross(ref - ref.mean(axis=0), d).sum(axis=0))) < 1e-12
    assert fixed.identifiable_.all() and np.all(np.isfinite(fixed.std_))
    # without a gauge only the leg offsets are individually identifiable
    assert [n for n, ok in zip(free.names_, free.identifiable_) if ok] == [f"leg{i}.offset" for i in range(1, 7)]


def _noisy_fit(nominal, truth, seed, n=40):
    rng = np.random.default_rng(seed)
    P = Box(0.3, np.radians(8)).random(nominal, n, rng)
    data = measure(truth, inverse_kinematics(nominal, P), rng, sigma_position=SIGMA_P, sigma_orientation=SIGMA_O)
    cal = Calibrator(sigma_position=SIGMA_P, sigma_orientation=SIGMA_O).fit(nominal, data)
    return cal, rng


def test_held_out_error_matches_cramer_rao_and_intervals_cover(paper_case):
    nominal, truth, _ = paper_case
    truth_in_gauge = apply_gauge(nominal, truth, ["base", "platform"])
    mse_p, mse_o, crb_p, crb_o, z = [], [], [], [], []
    for seed in range(30):
        cal, rng = _noisy_fit(nominal, truth, seed)
        assert assess(cal, Units()).status == "ok", assess(cal, Units()).reasons  # a clean campaign
        test = held_out_data(nominal, truth, rng)
        err, _ = prediction_errors(cal.model_, test)
        cov = cal.predicted_covariance(test.readings)
        mse_p.append(np.mean(err.position**2))
        mse_o.append(np.mean(err.orientation**2))
        crb_p.append(np.mean(np.trace(cov[:, :3, :3], axis1=1, axis2=2)))
        crb_o.append(np.mean(np.trace(cov[:, 3:, 3:], axis1=1, axis2=2)))
        z.append((cal.correction_ - cal.spec_.difference(nominal, truth_in_gauge)) / cal.std_)
    ratio_p = np.sqrt(np.mean(mse_p) / np.mean(crb_p))
    ratio_o = np.sqrt(np.mean(mse_o) / np.mean(crb_o))
    assert 0.9 <= ratio_p <= 1.1, ratio_p
    assert 0.9 <= ratio_o <= 1.1, ratio_o
    coverage = np.mean(np.abs(np.array(z)) <= 1.959964)
    assert 0.90 <= coverage <= 0.98, coverage


def test_fit_residual_rms_matches_degrees_of_freedom(paper_case):
    nominal, truth, _ = paper_case
    fits = [_noisy_fit(nominal, truth, seed, n=60)[0] for seed in range(10)]
    factors = [cal.variance_factor_ for cal in fits]
    assert 0.85 <= np.mean(factors) <= 1.15
    assert all(assess(cal, Units()).ok for cal in fits)


def test_fixed_parameters_stay_nominal_and_anchor_the_frame(paper_case, rng):
    nominal, truth, _ = paper_case
    P = Box(0.3, 0.1).random(nominal, 40, rng)
    data = measure(truth, inverse_kinematics(nominal, P), rng)
    cal = Calibrator(fixed=["base*"]).fit(nominal, data)
    assert np.array_equal(cal.model_.base_joints, nominal.base_joints)
    k = cal.names_.index("base2.y")
    assert cal.fixed_[k] and cal.std_[k] == 0 and not cal.identifiable_[k]
    assert cal.identifiable_[cal.names_.index("world_base.rx")]  # anchored by the fixed joints
    assert cal.rank_ == 54 - 18 - 6
    with pytest.raises(IdentificationError, match="no parameter matches"):
        Calibrator(fixed=["basis*"]).fit(nominal, data)


def test_too_few_poses_is_an_error(paper_case, rng):
    nominal, truth, _ = paper_case
    data = measure(truth, paper_readings(nominal)[:6], rng)
    with pytest.raises(IdentificationError, match="at least 7 poses"):
        Calibrator().fit(nominal, data)


def test_unreachable_poses_are_excluded_by_id(paper_case, rng):
    nominal, truth, _ = paper_case
    good = measure(truth, paper_readings(nominal), rng)
    readings = np.vstack([good.readings, np.full(6, 0.1)])
    poses = np.concatenate([good.poses, good.poses[:1]])
    data = PoseMeasurements(readings, poses, [f"p{i}" for i in range(10)])
    cal = Calibrator().fit(nominal, data)
    assert cal.excluded_ == ("p9",) and cal.n_poses_ == 9 and len(cal.ids_) == 9


@pytest.mark.parametrize("method", ["lm", "paper"])
def test_instrument_far_from_the_base_frame(method, paper_case, rng):
    """A tracker 3.7 m away and rotated by 2 rad: the closed-form frame alignment puts the
    iteration near the solution, which is then reached to rounding level."""
    nominal, truth, _ = paper_case
    truth = truth.replace(world_base=transform_from_vector([3.0, -2.0, 1.0, 0.5, 2.0, -1.0]) @ truth.world_base)
    P = Box(0.3, 0.1).random(nominal, 30, rng)
    data = measure(truth, inverse_kinematics(nominal, P), rng)
    cal = Calibrator(method=method).fit(nominal, data)
    assert cal.converged_ and cal.n_iter_ <= 8
    assert cal.history_[0]["rmspe"] > 1.0 and cal.alignment_.rms_position < 0.05
    assert cal.residuals_after_.max_position < 1e-9 and cal.residuals_after_.max_orientation < 1e-9


@pytest.mark.parametrize("setting, value", [("method", "newton"), ("gauge", "free"), ("sigma_position", -1.0),
                                            ("max_iter", 0)])
def test_bad_settings(setting, value, paper_case, rng):
    nominal, truth, _ = paper_case
    data = measure(truth, paper_readings(nominal), rng)
    with pytest.raises(IdentificationError, match=setting):
        Calibrator(**{setting: value}).fit(nominal, data)
