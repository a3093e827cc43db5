"""Shared pieces of the model terms' acceptance simulations (tests/test_terms_acceptance.py,
tests/test_pose_correction_acceptance.py): a planted truth, a seeded campaign with its operating
conditions, and the recovery figures compared with the Cramer-Rao prediction."""

import numpy as np

from hexcal.identification import Calibrator, prediction_errors
from hexcal.identification.gauge import apply_gauge
from hexcal.kinematics import inverse_kinematics
from hexcal.parameters import ParameterSpec
from hexcal.simulation import measure, random_errors
from hexcal.workspace import Box


def planted_truth(nominal, name, draw):
    """A truth of ``nominal`` with seeded geometric errors and the term ``name``'s coefficients
    ``draw(rng)`` (zero when ``draw`` is None); seed fixed."""
    h = float(nominal.home[2, 3])
    spec = ParameterSpec.for_model(nominal)
    rng = np.random.default_rng(7)
    y = random_errors(nominal, rng, joint=1e-3 * h, offset=1e-3 * h, frame_position=2.5e-3 * h, frame_angle=5e-3, spec=spec)
    y[spec.slices()[name]] = 0.0 if draw is None else draw(rng)
    return spec.apply(nominal, y)


def campaign(base, nominal, truth, sp, so, seed, conditions=None, n=40):
    """``n`` noisy measured poses and 200 noise-free test poses of the box of +/- 7.5 % of the home
    height and 8 deg, commanded by the nominal inverse kinematics; ``conditions(rng, count)`` draws
    each set's operating conditions."""
    rng = np.random.default_rng(seed)
    box = Box(0.075 * float(base.home[2, 3]), np.radians(8))
    sets = []
    for count, sigma in ((n, (sp, so)), (200, (0.0, 0.0))):
        P = box.random(base, count, rng)
        cond = None if conditions is None else conditions(rng, count)
        q = inverse_kinematics(nominal, P, cond)
        sets.append(measure(truth, q, rng, sigma_position=sigma[0], sigma_orientation=sigma[1], conditions=cond))
    return sets


def recovery(base, nominal, truth, sp, so, name, conditions=None, seeds=30):
    """Over ``seeds`` campaigns: the extended fit's held-out RMS position error over the Cramer-Rao
    prediction, the share of the term's coefficients inside their 95% intervals, and the geometric
    fit's held-out RMS position error over the same prediction."""
    truth_in_gauge = apply_gauge(nominal, truth, ["base", "platform"])
    mse, crb, geometric, z = [], [], [], []
    for seed in range(seeds):
        data, test = campaign(base, nominal, truth, sp, so, seed, conditions)
        cal = Calibrator(sigma_position=sp, sigma_orientation=so).fit(nominal, data)
        err, _ = prediction_errors(cal.model_, test)
        cov = cal.predicted_covariance(test.readings, conditions=test.conditions)
        mse.append(np.mean(err.position**2))
        crb.append(np.mean(np.trace(cov[:, :3, :3], axis1=1, axis2=2)))
        sl = cal.spec_.slices()[name]
        z.append(((cal.correction_ - cal.spec_.difference(nominal, truth_in_gauge)) / cal.std_)[sl])
        geo = Calibrator(sigma_position=sp, sigma_orientation=so).fit(base, data)
        geometric.append(np.mean(prediction_errors(geo.model_, test)[0].position ** 2))
    coverage = np.mean(np.abs(np.array(z)) <= 1.959964)
    return np.sqrt(np.mean(mse) / np.mean(crb)), coverage, np.sqrt(np.mean(geometric) / np.mean(crb))


def assert_recovered(ratio, coverage, geometric):
    """The extended fit at the Cramer-Rao prediction with intervals that cover, and the geometric
    fit unable to absorb the term: its held-out error is several times the bound."""
    assert 0.9 <= ratio <= 1.1, ratio
    assert 0.90 <= coverage <= 0.98, coverage
    assert geometric > 3.0, geometric
