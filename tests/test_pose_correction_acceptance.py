"""The operating-condition pose correction in simulation: a telescope's secondary-mirror hexapod (the
precision design) whose tool frame sags with elevation. With the term in the truth a geometric fit
leaves a clear held-out error, the extended fit's intervals cover the planted coefficients and its
held-out error is the Cramer-Rao prediction; with the term absent, selection by cross-validation
rejects it.

The sag: a quadratic in the elevation (15 to 90 deg; x = elevation / 90 deg), 20 um and 20 urad per
unit of x and of x^2 on each axis, the size of the gravity flexure of a metre-class telescope's top
end that observatories correct with look-up tables; measured with an interferometric probe (1 um,
0.001 deg), 40 poses each at its own elevation."""

import numpy as np
import pytest

from hexcal.identification import Calibrator, prediction_errors
from hexcal.identification.gauge import apply_gauge
from hexcal.kinematics import inverse_kinematics
from hexcal.model import precision_hexapod
from hexcal.parameters import ParameterSpec
from hexcal.selection import select_terms
from hexcal.simulation import measure, random_errors
from hexcal.terms import PoseCorrection
from hexcal.workspace import Box

SIGMA_P, SIGMA_O = 1e-6, np.radians(0.001)
ELEVATIONS = (15.0, 90.0)  # deg
SAG = 20e-6  # m and rad per unit of each monomial
TERM = {"pose_correction": (("elevation",), 2)}


def planted(term=True):
    """Nominal model with a zero order-2 elevation correction, and a truth with geometric errors and
    (when ``term``) the sag (seed fixed)."""
    base = precision_hexapod()
    h = float(base.home[2, 3])
    nominal = base.with_term(PoseCorrection.start(base, TERM["pose_correction"]))
    spec = ParameterSpec.for_model(nominal)
    rng = np.random.default_rng(7)
    y = random_errors(nominal, rng, joint=1e-3 * h, offset=1e-3 * h, frame_position=2.5e-3 * h, frame_angle=5e-3, spec=spec)
    y[spec.slices()["pose_correction"]] = rng.normal(0, SAG, 12) if term else 0.0
    return base, nominal, spec.apply(nominal, y)


def campaign(base, nominal, truth, seed, n=40):
    """``n`` measured poses and 200 test poses, each at an elevation of the range."""
    rng = np.random.default_rng(seed)
    sets = []
    for count, sigma in ((n, (SIGMA_P, SIGMA_O)), (200, (0.0, 0.0))):
        P = Box(0.075 * float(base.home[2, 3]), np.radians(8)).random(base, count, rng)
        cond = {"elevation": np.radians(rng.uniform(*ELEVATIONS, count))}
        q = inverse_kinematics(nominal, P, cond)
        sets.append(measure(truth, q, rng, sigma_position=sigma[0], sigma_orientation=sigma[1], conditions=cond))
    return sets


@pytest.mark.slow
def test_planted_correction_is_recovered_at_the_cramer_rao_bound():
    base, nominal, truth = planted()
    truth_in_gauge = apply_gauge(nominal, truth, ["base", "platform"])
    mse, crb, geometric, z = [], [], [], []
    for seed in range(30):
        data, test = campaign(base, nominal, truth, seed)
        cal = Calibrator(sigma_position=SIGMA_P, sigma_orientation=SIGMA_O).fit(nominal, data)
        err, _ = prediction_errors(cal.model_, test)
        cov = cal.predicted_covariance(test.readings, conditions=test.conditions)
        mse.append(np.mean(err.position**2))
        crb.append(np.mean(np.trace(cov[:, :3, :3], axis1=1, axis2=2)))
        sl = cal.spec_.slices()["pose_correction"]
        z.append(((cal.correction_ - cal.spec_.difference(nominal, truth_in_gauge)) / cal.std_)[sl])
        geo = Calibrator(sigma_position=SIGMA_P, sigma_orientation=SIGMA_O).fit(base, data)
        geometric.append(np.mean(prediction_errors(geo.model_, test)[0].position ** 2))
    ratio = np.sqrt(np.mean(mse) / np.mean(crb))
    assert 0.9 <= ratio <= 1.1, ratio
    coverage = np.mean(np.abs(np.array(z)) <= 1.959964)
    assert 0.90 <= coverage <= 0.98, coverage
    assert np.sqrt(np.mean(geometric) / np.mean(crb)) > 3.0, np.sqrt(np.mean(geometric) / np.mean(crb))


@pytest.mark.slow
def test_selection_rejects_an_absent_term_and_keeps_a_present_one():
    base, nominal, truth = planted(term=False)
    settings = Calibrator(sigma_position=SIGMA_P, sigma_orientation=SIGMA_O)
    candidates = ({}, TERM)
    chosen = [select_terms(settings, base, campaign(base, nominal, truth, 100 + s)[0], candidates, k=6, seed=s).terms
              for s in range(20)]
    assert sum(c == {} for c in chosen) >= 19, chosen
    _, _, with_term = planted()
    for s in range(3):
        sel = select_terms(settings, base, campaign(base, nominal, with_term, 200 + s)[0], candidates, k=6, seed=s)
        assert sel.terms == TERM, [(c.label, c.gain, c.std) for c in sel.candidates]
