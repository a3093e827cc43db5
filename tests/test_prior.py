"""Gaussian priors (MAP fit): the estimate and covariance are the Gaussian posterior's, computed in
closed form from the unregularised fit; an infinitely wide prior changes nothing; a prior that fixes
what the data cannot see is reported as such, never as identified by the data."""

import itertools

import numpy as np
import pytest

from hexcal.identification import Calibrator, GaussianPrior, build_problem
from hexcal.kinematics import forward_kinematics, inverse_kinematics
from hexcal.model import docking_simulator, precision_hexapod
from hexcal.parameters import ParameterSpec
from hexcal.simulation import measure, random_errors
from hexcal.terms import reading_nonlinearity
from hexcal.workspace import Box

SP, SO = 1e-6, np.radians(0.001)
GEOMETRY = ("world_base.*", "platform_tool.*", "base*", "platform*")  # held: the rest is linear in the data


def posterior(ml, prior_mean, prior_sigma, index):
    """Closed-form Gaussian posterior from the unregularised fit ``ml`` (estimate and covariance of
    the free parameters) and independent priors on ``index``: ``C = (C_ml^-1 + P)^-1``,
    ``mu = C (C_ml^-1 mu_ml + P mu_0)``."""
    free = ~ml.fixed_
    Ci = np.linalg.inv(ml.covariance_[np.ix_(free, free)])
    P = np.zeros(len(Ci))
    pos = np.cumsum(free) - 1
    P[pos[index]] = prior_sigma**-2
    mu0 = np.zeros(len(Ci))
    mu0[pos[index]] = prior_mean
    C = np.linalg.inv(Ci + np.diag(P))
    return C @ (Ci @ ml.estimate_values_[free] + P * mu0), C


@pytest.fixture(scope="module")
def short_strokes():
    """The precision hexapod measured over a small workspace (leg gains barely seen), encoder
    readings, geometry known: only offsets and gains are fitted, and the leg residuals of the
    implicit formulation are linear in them."""
    base = precision_hexapod().replace(readings="encoder")
    rng = np.random.default_rng(11)
    truth = base.replace(leg_offsets=base.leg_offsets + rng.normal(0, 50e-6, 6),
                         leg_gains=base.leg_gains * (1 + rng.normal(0, 2e-4, 6)))
    P = Box(0.002, np.radians(0.5)).random(base, 40, rng)
    data = measure(truth, inverse_kinematics(base, P), rng, sigma_position=SP, sigma_orientation=SO)
    return base, truth, data


def test_map_is_the_closed_form_gaussian_posterior(short_strokes):
    base, truth, data = short_strokes
    # linear: Gauss-Newton lands on the solution in one step, to rounding
    settings = dict(formulation="implicit", sigma_position=SP, sigma_orientation=SO, fixed=GEOMETRY, method="paper")
    ml = Calibrator(**settings).fit(base, data)
    gains = [ml.names_.index(f"leg{i}.gain") for i in range(1, 7)]
    assert np.all(ml.std_[gains] > 0.2 * base.leg_gains[0] * 2e-4)  # weakly observable: std near the error size
    sigma = base.leg_gains * 1e-4
    mean = base.leg_gains * (1 + np.array([1, -1, 2, 0, -2, 1]) * 1e-4)
    prior = GaussianPrior([f"leg{i}.gain" for i in range(1, 7)], sigma, mean)
    cal = Calibrator(prior=prior, **settings).fit(base, data)
    mu, C = posterior(ml, mean, sigma, gains)
    free = ~cal.fixed_
    assert cal.converged_ and np.max(np.abs(mu - ml.estimate_values_[free]) / np.sqrt(np.diag(C))) > 0.3  # it moved
    # to a millionth of the posterior standard deviation (offsets and gains are correlated ~1 - 1e-4 on
    # strokes of +/- 2 mm: the closed form's inverses lose about 8 digits)
    assert np.max(np.abs(cal.estimate_values_[free] - mu) / np.sqrt(np.diag(C))) < 1e-6
    assert np.allclose(cal.covariance_[np.ix_(free, free)], C, rtol=1e-9, atol=1e-12 * np.abs(C).max())
    assert cal.rank_ == ml.rank_ == int(free.sum()) and cal.prior_rank_ == cal.rank_  # data identify them all
    assert cal.identifiable_[free].all() and not cal.prior_determined_.any() and not cal.prior_directions_
    assert list(cal.prior_.index) == gains


def test_map_of_a_weak_term_is_the_linearised_posterior():
    """A reading nonlinearity of order 3 on short strokes, fitted with the whole geometry: the MAP
    estimate is the Gaussian posterior of the fit's linearisation, within a small fraction of its
    standard deviation."""
    base = docking_simulator()
    h = float(base.home[2, 3])
    nominal = base.with_term(reading_nonlinearity(base, 3))
    spec = ParameterSpec.for_model(nominal)
    rng = np.random.default_rng(5)
    y = random_errors(nominal, rng, joint=1e-3 * h, offset=1e-3 * h, frame_position=2e-3 * h, frame_angle=5e-3,
                      spec=spec)
    y[spec.slices()["nonlinearity"]] = rng.normal(0, 2e-5 * h, 12)
    truth = spec.apply(nominal, y)
    P = Box(0.075 * h, np.radians(8)).random(base, 60, rng)
    data = measure(truth, inverse_kinematics(nominal, P), rng, sigma_position=20e-6,
                   sigma_orientation=np.radians(0.005))
    settings = dict(sigma_position=20e-6, sigma_orientation=np.radians(0.005), gauge="none",
                    fixed=("world_base.*", "platform_tool.*"))
    ml = Calibrator(**settings).fit(nominal, data)
    c3 = [ml.names_.index(f"leg{i}.nonlinearity.c3") for i in range(1, 7)]
    sigma = np.full(6, 0.5) * ml.std_[c3]
    prior = GaussianPrior([ml.names_[k] for k in c3], sigma, np.zeros(6))
    cal = Calibrator(prior=prior, **settings).fit(nominal, data)
    mu, C = posterior(ml, np.zeros(6), sigma, c3)
    free = ~cal.fixed_
    std = np.sqrt(np.diag(C))
    assert np.max(np.abs(cal.estimate_values_[free] - mu) / std) < 0.01
    assert np.max(np.abs(cal.std_[free] / std - 1)) < 0.01
    assert np.max(np.abs(cal.estimate_values_[c3] - ml.estimate_values_[c3]) / ml.std_[c3]) > 0.3  # the prior pulled
    # linearised at the estimate, by central differences of the residuals (not the fit's Jacobian), the
    # closed-form posterior step (J^T J + P)^-1 (J^T r + P (theta0 - theta)) is zero, and (J^T J + P)^-1 is
    # the reported covariance
    problem = build_problem(nominal, data, cal)
    r = problem.residuals.evaluate(cal.state_).r
    J = []
    for k in np.flatnonzero(free):
        dy = np.zeros(cal.spec_.size)
        dy[k] = 1e-7
        plus = problem.residuals.evaluate(cal.spec_.apply(cal.state_, dy)).r
        minus = problem.residuals.evaluate(cal.spec_.apply(cal.state_, -dy)).r
        J.append(-(plus - minus) / 2e-7)  # r is measured minus predicted
    J = np.array(J).T
    pos = np.cumsum(free)[c3] - 1
    P = np.zeros(J.shape[1])
    P[pos] = sigma**-2
    H = J.T @ J + np.diag(P)
    rhs = J.T @ r
    rhs[pos] += (0.0 - cal.estimate_values_[c3]) / sigma**2
    step = np.linalg.solve(H, rhs)
    Hi = np.linalg.inv(H)
    assert np.max(np.abs(step) / np.sqrt(np.diag(Hi))) < 1e-4
    assert np.allclose(cal.covariance_[np.ix_(free, free)], Hi, rtol=1e-4, atol=1e-4 * np.abs(Hi).max())


@pytest.mark.parametrize("formulation", ["forward", "implicit"])
def test_an_infinitely_wide_prior_changes_nothing(formulation):
    base = docking_simulator()
    h = float(base.home[2, 3])
    nominal = base.with_term(reading_nonlinearity(base, 2))
    spec = ParameterSpec.for_model(nominal)
    rng = np.random.default_rng(2)
    truth = spec.apply(nominal, random_errors(nominal, rng, joint=1e-3 * h, offset=1e-3 * h, frame_position=2e-3 * h,
                                              frame_angle=5e-3, spec=spec))
    data = measure(truth, inverse_kinematics(nominal, Box(0.075 * h, np.radians(8)).random(base, 40, rng)), rng,
                   sigma_position=20e-6, sigma_orientation=np.radians(0.005))
    settings = dict(sigma_position=20e-6, sigma_orientation=np.radians(0.005), formulation=formulation)
    plain = Calibrator(**settings).fit(nominal, data)
    names = [n for n in plain.names_ if n.startswith(("base", "leg"))]
    wide = Calibrator(prior=GaussianPrior(names, np.full(len(names), 1e9)), **settings).fit(nominal, data)
    ok = plain.identifiable_
    assert wide.rank_ == plain.rank_ == wide.prior_rank_
    assert np.max(np.abs(wide.correction_ - plain.correction_)[ok] / plain.std_[ok]) < 1e-6
    assert np.allclose(wide.std_[ok], plain.std_[ok], rtol=1e-6)
    assert np.isclose(wide.variance_factor_, plain.variance_factor_, rtol=1e-6)
    assert [u["description"] for u in wide.unidentifiable_] == [u["description"] for u in plain.unidentifiable_]


def test_a_prior_fixes_what_the_data_cannot_see_and_says_so():
    """Each leg read at two strut lengths only: its offset, gain and quadratic coefficient cannot be
    told apart (one lost direction per leg). A prior on the coefficients fixes the six directions;
    the data's rank and identifiability stay what they were, and the coefficients are reported as
    determined by the prior with the prior's standard deviation."""
    base = precision_hexapod().replace(readings="encoder")
    nominal = base.with_term(reading_nonlinearity(base, 2))
    rng = np.random.default_rng(4)
    lengths = inverse_kinematics(base, base.home)[0]
    q = np.array(list(itertools.product(*[(-1, 1)] * 6))) * 0.004 + lengths  # 64 poses, two lengths per leg
    readings = (q - base.leg_offsets) / base.leg_gains
    truth = nominal.replace(leg_offsets=nominal.leg_offsets + rng.normal(0, 20e-6, 6))
    fk = forward_kinematics(truth, readings)
    assert fk.all_converged
    from hexcal.measurements import PoseMeasurements

    poses = fk.poses.copy()
    poses[:, :3, 3] += rng.normal(0, SP, (64, 3))
    data = PoseMeasurements(readings, poses)
    settings = dict(sigma_position=SP, sigma_orientation=SO, formulation="implicit")
    plain = Calibrator(**settings).fit(nominal, data)
    names = [f"leg{i}.nonlinearity.c2" for i in range(1, 7)]
    cal = Calibrator(prior=GaussianPrior(names, np.full(6, 5e-6)), **settings).fit(nominal, data)
    c2 = [cal.names_.index(n) for n in names]
    assert cal.rank_ == plain.rank_ and cal.prior_rank_ == cal.rank_ + 6
    assert not plain.identifiable_[c2].any() and not cal.identifiable_[c2].any()
    assert cal.prior_determined_[c2].all() and np.all(np.isfinite(cal.std_[c2])) and np.all(np.isnan(plain.std_[c2]))
    assert np.allclose(cal.std_[c2], 5e-6, rtol=1e-6)  # the data say nothing of a coefficient alone
    assert len(cal.prior_directions_) == 6 and len(cal.unidentifiable_) == len(plain.unidentifiable_) - 6
    assert all(d["description"].startswith("determined by the prior, not seen by the data")
               for d in cal.prior_directions_)
    assert {n for d in cal.prior_directions_ for n in d["parameters"]} >= set(names)
    assert not cal.prior_gauge_


def test_a_prior_stands_in_for_equations_the_poses_do_not_give():
    """Three poses (18 equations) cannot calibrate the 42 identifiable combinations; with a prior on
    the 42 leg parameters they can, and the data's rank says how little they see."""
    from hexcal.errors import IdentificationError

    base = docking_simulator()
    rng = np.random.default_rng(6)
    data = measure(base, inverse_kinematics(base, Box(0.2, np.radians(5)).random(base, 3, rng)), rng,
                   sigma_position=20e-6, sigma_orientation=np.radians(0.005))
    with pytest.raises(IdentificationError, match="3 usable poses give 18 equations, fewer than the 42"):
        Calibrator().fit(base, data)
    names = [n for n in ParameterSpec.for_model(base).names if not n.startswith(("world_base", "platform_tool"))]
    cal = Calibrator(prior=GaussianPrior(names, np.full(len(names), 1e-3))).fit(base, data)
    assert cal.converged_ and cal.rank_ == 18 and cal.prior_rank_ == 54 and np.all(np.isfinite(cal.std_))


def test_prior_settings_are_checked():
    with pytest.raises(ValueError, match="sigma of 'leg1.gain' must be a finite positive number"):
        GaussianPrior(["leg1.gain"], [-1.0])
    with pytest.raises(ValueError, match="given twice"):
        GaussianPrior(["leg1.gain", "leg1.gain"], [1.0, 1.0])
    from hexcal.errors import IdentificationError

    with pytest.raises(IdentificationError, match="expected a GaussianPrior"):
        Calibrator(prior={"leg1.gain": 1.0}).fit(docking_simulator(), None)


def test_a_tolerance_prior_on_the_joints_pins_the_gauge_and_says_so():
    """Priors on every joint (a tolerance file as prior) fix the 12 rigid motions no data can see:
    the data's rank stays, the gauge motions are listed as set by the prior (not applied), every
    parameter is still identified by the data up to them, and the verdict is not made suspect."""
    from hexcal.io.units import Units
    from hexcal.quality import assess

    base = docking_simulator()
    h = float(base.home[2, 3])
    spec = ParameterSpec.for_model(base)
    rng = np.random.default_rng(8)
    truth = spec.apply(base, random_errors(base, rng, joint=1e-3 * h, offset=1e-3 * h, frame_position=2e-3 * h,
                                           frame_angle=5e-3, spec=spec))
    data = measure(truth, inverse_kinematics(base, Box(0.075 * h, np.radians(8)).random(base, 60, rng)), rng,
                   sigma_position=20e-6, sigma_orientation=np.radians(0.005))
    settings = dict(sigma_position=20e-6, sigma_orientation=np.radians(0.005))
    plain = Calibrator(**settings).fit(base, data)
    joints = [n for n in plain.names_ if n.startswith(("base", "platform")) and not n.startswith("platform_tool")]
    cal = Calibrator(prior=GaussianPrior(joints, np.full(len(joints), 1e-3 * h)), **settings).fit(base, data)
    assert cal.rank_ == plain.rank_ == 42 and cal.prior_rank_ == 54
    assert set(cal.prior_gauge_) == {"base", "platform"} and len(cal.prior_directions_) == 12
    assert not cal.unidentifiable_ and len(plain.unidentifiable_) == 12
    assert np.array_equal(cal.identifiable_, plain.identifiable_) and np.all(np.isfinite(cal.std_))
    assert not cal.prior_determined_.any()
    units = Units("mm", "deg", "xyz")
    assert assess(plain, units).status == "ok" and assess(cal, units).status == "ok"
    # the data's part is hardly changed (the prior shrinks weakly seen combinations a little): the same
    # predictions to a fraction of the noise
    from hexcal.identification import prediction_errors

    test = measure(truth, inverse_kinematics(base, Box(0.075 * h, np.radians(8)).random(base, 50, rng)), rng)
    a, _ = prediction_errors(plain.model_, test)
    b, _ = prediction_errors(cal.model_, test)
    assert np.max(np.abs(a.position - b.position)) < 0.25 * 20e-6
