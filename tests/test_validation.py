"""Held-out validation: folds, cross-validation from a calibrator's settings (never its fitted
state), and scores against the noise."""

import numpy as np
import pytest

from hexcal.errors import IdentificationError
from hexcal.identification import Calibrator
from hexcal.kinematics import inverse_kinematics
from hexcal.simulation import measure
from hexcal.workspace import Box
from hexcal.validation import cross_validate, folds, score

SP, SO = 20e-6, np.radians(0.005)


def test_folds_partition_the_poses_evenly_and_are_seeded():
    f = folds(23, 5, seed=3)
    assert sorted(np.bincount(f).tolist()) == [4, 4, 5, 5, 5]
    assert np.array_equal(f, folds(23, 5, seed=3)) and not np.array_equal(f, folds(23, 5, seed=4))
    with pytest.raises(IdentificationError, match="2 <= K <= number of poses"):
        folds(5, 6)


def test_cross_validation_uses_the_settings_and_leaves_the_calibrator_as_it_was(paper_case):
    nominal, truth, _ = paper_case
    rng = np.random.default_rng(9)
    q = inverse_kinematics(nominal, Box(0.3, np.radians(8)).random(nominal, 60, rng))
    data = measure(truth, q, rng, sigma_position=SP, sigma_orientation=SO)
    cal = Calibrator(sigma_position=SP, sigma_orientation=SO, fixed=["leg1.offset"]).fit(nominal, data)
    before = cal.estimate_values_.copy()
    twin = Calibrator(**cal.get_params())
    assert twin.get_params() == cal.get_params() and not hasattr(twin, "model_")
    cv = cross_validate(cal, nominal, data, 4)
    assert np.array_equal(cal.estimate_values_, before)  # the fitted calibrator is not touched
    assert [f.n_train for f in cv.folds] == [45] * 4 and sorted(sum((f.test_ids for f in cv.folds), ())) == sorted(data.ids)
    # the pooled RMS is the RMS over every held-out pose
    per_fold = np.concatenate([f.errors.position for f in cv.folds])
    assert cv.pooled.rms_position == pytest.approx(np.sqrt(np.mean(per_fold**2)), rel=1e-12)
    # held-out errors: the noise (sqrt(3) SP per pose) plus the calibration's own error, well under 2x
    assert np.sqrt(3) * SP < cv.pooled.rms_position < 2 * np.sqrt(3) * SP
    # the fitted model scores its own data at the fit residuals
    assert score(cal.state_, data).rms_position == pytest.approx(cal.residuals_after_.rms_position, rel=1e-9)
