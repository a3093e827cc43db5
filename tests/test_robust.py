"""Robust loss: gross errors in 5% of the poses are flagged by id and leave the fit unaffected."""

import numpy as np
import pytest
from scipy.stats import chi2

from hexcal.frames import twist_transform
from hexcal.identification import Calibrator, prediction_errors
from hexcal.measurements import PoseMeasurements
from hexcal.simulation import measure
from test_measurement_types import SIGMA, SIGMA_O, readings, truth_state


def _corrupt(data, rng, fraction=0.05):
    n = len(data)
    bad = rng.choice(n, int(round(fraction * n)), replace=False)
    poses = np.array(data.poses)
    for k, i in enumerate(bad):
        if k % 2 == 0:  # 5 mm in a random direction
            d = rng.normal(size=3)
            poses[i, :3, 3] += 5e-3 * d / np.linalg.norm(d)
        else:  # 1 degree about a random axis
            w = rng.normal(size=3)
            poses[i] = poses[i] @ twist_transform(np.r_[0, 0, 0, np.radians(1.0) * w / np.linalg.norm(w)])
    return PoseMeasurements(data.readings, poses, data.ids), {data.ids[i] for i in bad}


@pytest.mark.parametrize("loss", ["huber", "cauchy"])
def test_outliers_are_flagged_and_the_fit_is_unaffected(loss):
    rms_clean, rms_robust, rms_plain = [], [], []
    hits = misses = false = clean_total = 0
    for seed in range(6):
        nominal, truth, rng = truth_state(800 + seed)
        data = measure(truth.model, readings(nominal, 100, rng), rng, sigma_position=SIGMA, sigma_orientation=SIGMA_O)
        dirty, bad = _corrupt(data, rng)
        test = measure(truth.model, readings(nominal, 100, rng), rng)
        kw = dict(sigma_position=SIGMA, sigma_orientation=SIGMA_O)
        clean = Calibrator(**kw).fit(nominal, data)
        robust = Calibrator(loss=loss, **kw).fit(nominal, dirty)
        plain = Calibrator(**kw).fit(nominal, dirty)
        for cal, out in ((clean, rms_clean), (robust, rms_robust), (plain, rms_plain)):
            out.append(prediction_errors(cal.model_, test)[0].rms_position)
        flagged = {o["id"] for o in robust.outliers_}
        # the blunders dominate the fit residuals; the other poses fit to the noise level
        keep = ~np.isin(np.asarray(robust.ids_), list(flagged))
        clean_fit = robust.residuals_after_.subset(keep)
        assert clean_fit.rms_position < 1.5 * SIGMA * np.sqrt(3) < robust.residuals_after_.rms_position
        # flagged: chi-square of the pose's 6 standardized residuals beyond its 1e-3 tail
        assert all(o["standardized_residual"] > np.sqrt(chi2.isf(1e-3, 6) / 6) for o in robust.outliers_)
        hits += len(flagged & bad)
        misses += len(bad - flagged)
        false += len(flagged - bad)
        clean_total += len(data) - len(bad)
        assert plain.outliers_ == []  # least squares flags nothing
    recall = hits / (hits + misses)
    assert recall >= 0.9, recall
    assert false / clean_total <= 0.02, false / clean_total
    ratio = np.sqrt(np.mean(np.square(rms_robust)) / np.mean(np.square(rms_clean)))
    assert ratio <= 1.2, ratio
    assert np.mean(rms_plain) > 10 * np.mean(rms_clean)  # and least squares is ruined


def test_clean_data_flag_almost_nothing():
    nominal, truth, rng = truth_state(900)
    data = measure(truth.model, readings(nominal, 200, rng), rng, sigma_position=SIGMA, sigma_orientation=SIGMA_O)
    cal = Calibrator(loss="cauchy", sigma_position=SIGMA, sigma_orientation=SIGMA_O).fit(nominal, data)
    assert len(cal.outliers_) <= 4
    assert 0.8 < cal.residual_scale_ < 1.2
