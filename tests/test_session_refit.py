"""A new day: the session refit (frame, offsets, per-session gains), cross-fitted over its poses."""

import numpy as np
import pytest

from hexcal.errors import IdentificationError, InputFileError
from hexcal.frames import twist_transform
from hexcal.identification import Calibrator
from hexcal.io.measurement_file import model_file_settings
from hexcal.kinematics import inverse_kinematics
from hexcal.measurements import PoseMeasurements
from hexcal.model import precision_hexapod
from hexcal.workspace import Box
from hexcal.targets import measure_sessions
from hexcal.validation import cross_fit_session, folds, refit_session, score
from test_measurement_types import SIGMA, SIGMA_O, readings, truth_state

GAIN = 1e-6  # m per encoder count
SIGMA_L = 1e-5  # m, leg-length noise of the new day's readings
N, K = 60, 5
PER_SESSION = ("world_base", "offsets", "gains")
# the implicit formulation with the noise in the legs: the mocap poses are taken as exact
SETTINGS = {"formulation": "implicit", "sigma_position": 1e-9, "sigma_orientation": 1e-9, "sigma_leg": SIGMA_L}


def calibrated_model():
    """The precision hexapod read by encoders zeroed 2 mm below home (the geometry from day 1, exact)."""
    m = precision_hexapod()
    return m.replace(readings="encoder", leg_gains=np.full(6, GAIN), leg_offsets=m.home_lengths - 2e-3)


def new_day(model, seed, n=N):
    """The model of a new day (planted frame, offset and gain changes) and its measurements: exact
    mocap poses, leg readings with SIGMA_L of length noise, and the planted noise itself."""
    rng = np.random.default_rng(seed)
    day = model.replace(world_base=model.world_base @ twist_transform(rng.normal(0, [1e-3] * 3 + [2e-3] * 3)),
                        leg_offsets=model.leg_offsets + rng.normal(0, 2e-4, 6),
                        leg_gains=model.leg_gains * (1 + rng.normal(0, 2e-3, 6)))
    T = day.world_base @ Box(0.01, np.radians(3)).random(model, n, rng) @ day.platform_tool
    noise = rng.normal(0, SIGMA_L, (n, 6))
    q = inverse_kinematics(day, T) + noise / day.leg_gains
    return day, PoseMeasurements(q, T), noise


def leg_residuals(model, q, T):
    """Actual minus inverse-kinematics lengths ``(n, 6)``, from the joint positions directly."""
    A = np.linalg.inv(model.world_base) @ T @ np.linalg.inv(model.platform_tool)
    p = np.einsum("nij,kj->nki", A[:, :3, :3], model.platform_joints) + A[:, None, :3, 3]
    return model.leg_gains * q + model.leg_offsets - np.linalg.norm(p - model.base_joints, axis=-1)


def session_jacobian(day, data, step=1e-7):
    """Central differences ``(6n, 18)`` of the leg residuals in the new day's frame twist (right
    factor of T_B^W), leg offsets and gains (gains stepped in units of 1e-6 of themselves)."""
    def at(y):
        m = day.replace(world_base=day.world_base @ twist_transform(y[:6]), leg_offsets=day.leg_offsets + y[6:12],
                        leg_gains=day.leg_gains * (1 + 1e-6 * y[12:]))
        return leg_residuals(m, data.readings, data.poses).ravel()
    cols = []
    for k in range(18):
        e = np.zeros(18)
        e[k] = step
        cols.append((at(e) - at(-e)) / (2 * step))
    return np.column_stack(cols)


def test_cross_fitted_error_matches_the_predicted_out_of_sample_error_of_the_session_refit():
    """For each simulated new day: the cross-fitted leg residuals against the linearised out-of-sample
    residuals of the same noise (fold f: e_f - J_f J_-f^+ e_-f), to 1 %; over seeds, the mean
    cross-fitted square against its expectation sigma^2 (1 + sum_f tr(J_f (J_-f^T J_-f)^-1 J_f^T) / 6n),
    to 5 % (3 standard errors of 20 seeds). The in-sample refit is about 10 % below it."""
    model = calibrated_model()
    cross, expected, in_sample = [], [], []
    for seed in range(20):
        day, data, noise = new_day(model, 9000 + seed)
        cv = cross_fit_session(model, data, PER_SESSION, K, seed, **SETTINGS)
        assert len(cv.folds) == K and sum(f.n_train for f in cv.folds) == (K - 1) * N
        J, e = session_jacobian(day, data), noise.ravel()
        fold_of = np.repeat(folds(N, K, seed), 6)
        linear, trace = [], 0.0
        for f in range(K):
            te, tr = fold_of == f, fold_of != f
            linear.append(e[te] - J[te] @ np.linalg.lstsq(J[tr], e[tr], rcond=None)[0])
            trace += np.trace(J[te] @ np.linalg.solve(J[tr].T @ J[tr], J[te].T))
        mse = np.mean(cv.pooled.legs**2)
        assert mse == pytest.approx(np.mean(np.concatenate(linear) ** 2), rel=0.01)
        cross.append(mse)
        expected.append(SIGMA_L**2 * (1 + trace / (6 * N)))
        in_sample.append(np.mean(score(refit_session(model, data, PER_SESSION, **SETTINGS).state_, data).legs ** 2))
    ratio = np.mean(cross) / np.mean(expected)
    assert 0.95 <= ratio <= 1.05, ratio
    assert np.mean(in_sample) / np.mean(expected) < 0.93  # the optimism the cross-fit removes


def test_the_session_refit_recovers_the_new_days_gains_within_their_predicted_sigma():
    model = calibrated_model()
    z = []
    for seed in range(10):
        day, data, _ = new_day(model, 9100 + seed)
        cal = refit_session(model, data, PER_SESSION, **SETTINGS)
        idx = [cal.names_.index(f"leg{i}.gain") for i in range(1, 7)]
        assert cal.identifiable_[idx].all() and not cal.fixed_[idx].any()
        z.append((cal.model_.leg_gains - day.leg_gains) / cal.std_[idx])
        assert np.all(cal.fixed_[[cal.names_.index(n) for n in ("base1.x", "platform6.z", "platform_tool.rz")]])
    z = np.concatenate(z)
    assert np.all(np.abs(z) < 4), z
    assert 0.75 <= np.sqrt(np.mean(z**2)) <= 1.3, np.sqrt(np.mean(z**2))  # 60 z-scores: chi ~ 1 +- 0.1


def test_per_session_gains_recover_planted_gain_changes_within_their_predicted_sigma():
    """Two days, geometry calibrated on both: day b's gain shifts against the planted ones."""
    z = []
    for seed in range(8):
        nominal, truth, rng = truth_state(9200 + seed, sessions=("a", "b"), gains=True)
        truth = truth.replace(session_gains=np.vstack([np.zeros(6), truth.model.leg_gains * rng.normal(0, 2e-3, 6)]))
        q = readings(nominal, 80, rng)
        data = measure_sessions(truth, q, ["a", "b"] * 40, rng, sigma_position=SIGMA, sigma_orientation=SIGMA_O)
        cal = Calibrator(sigma_position=SIGMA, sigma_orientation=SIGMA_O, per_session=PER_SESSION).fit(nominal, data)
        idx = [cal.names_.index(f"session.b.leg{i}.gain_shift") for i in range(1, 7)]
        assert cal.identifiable_[idx].all() and cal.spec_.units[idx[0]] == "gain"
        assert len(cal.names_) == 60 + 18 and cal.rank_ == 66  # the 12 gauge directions only
        z.append((cal.state_.session_gains[1] - truth.session_gains[1]) / cal.std_[idx])
        assert cal.variance_factor_ < 1.5
    z = np.concatenate(z)
    assert np.all(np.abs(z) < 4), z
    assert 0.7 <= np.sqrt(np.mean(z**2)) <= 1.35, np.sqrt(np.mean(z**2))  # 48 z-scores


def test_without_the_gains_a_new_day_with_changed_gains_is_worse_held_out():
    model = calibrated_model()
    day, data, _ = new_day(model, 9300)
    with_gains = cross_fit_session(model, data, PER_SESSION, K, **SETTINGS).pooled.rms_legs
    without = cross_fit_session(model, data, ("world_base", "offsets"), K, **SETTINGS).pooled.rms_legs
    assert with_gains < 1.1 * SIGMA_L and without > 1.3 * with_gains


def test_per_session_gains_need_a_spread_of_readings_in_every_session():
    model = calibrated_model()
    _, data, _ = new_day(model, 9400, n=20)
    q = np.array(data.readings)
    q[:, 2] = q[0, 2]  # leg 3 did not move this day
    flat = PoseMeasurements(q, data.poses)
    with pytest.raises(IdentificationError, match=r"leg 3 reads .* in all 20 poses of session '1'.*spread"):
        refit_session(model, flat, PER_SESSION, **SETTINGS)
    refit_session(model, flat, ("world_base", "offsets"), **SETTINGS)  # gains held: no spread needed
    with pytest.raises(IdentificationError, match="readings are lengths"):
        refit_session(precision_hexapod(), data, PER_SESSION)
    nominal, truth, rng = truth_state(9401, sessions=("a", "b"))  # readings in length units
    two = measure_sessions(truth, readings(nominal, 20, rng), ["a", "b"] * 10, rng, sigma_position=SIGMA)
    with pytest.raises(IdentificationError, match="per_session 'gains'"):
        Calibrator(per_session=PER_SESSION).fit(nominal, two)
    with pytest.raises(IdentificationError, match="per_session"):
        refit_session(model, data, ("world_base", "tool"))


def test_a_session_with_too_few_poses_for_the_folds_is_named():
    model = calibrated_model()
    _, data, _ = new_day(model, 9500, n=12)
    two = PoseMeasurements(data.readings, data.poses, None, ["x"] * 11 + ["y"])
    with pytest.raises(IdentificationError, match="session 'y' has no pose left to fit"):
        cross_fit_session(model, two, ("offsets",), 3, **SETTINGS)


def test_the_model_file_may_ask_for_per_session_gains():
    ps = model_file_settings({"sessions": {"per_session": ["world_base", "offsets", "gains"]}}, "m.toml")["per_session"]
    assert ps == PER_SESSION
    with pytest.raises(InputFileError, match=r"m.toml.*\[sessions\].per_session.*'gains'"):
        model_file_settings({"sessions": {"per_session": ["offsets", "scale"]}}, "m.toml")
