"""Normal equations: the chunked sums equal the whole Jacobian's, the column scaling gives unit
columns, and the cache returns the last assembly only for the very same state and weights."""

import numpy as np

from hexcal.identification import CHUNK, Calibrator, NormalEquations, build_problem
from hexcal.kinematics import inverse_kinematics
from hexcal.simulation import measure
from hexcal.workspace import Box


def test_chunked_assembly_equals_the_whole_and_is_cached(paper_case):
    nominal, truth, _ = paper_case
    rng = np.random.default_rng(6)
    n = CHUNK + 300  # two blocks
    q = inverse_kinematics(nominal, Box(0.3, 0.1).random(nominal, n, rng))
    data = measure(truth, q, rng, sigma_position=2e-5, sigma_orientation=1e-4)
    cal = Calibrator(sigma_position=2e-5, sigma_orientation=1e-4, fixed=["leg1.offset"])
    problem = build_problem(nominal, data, cal)
    res, state, ev, free = problem.residuals, problem.start, problem.start_eval, problem.free
    w = rng.uniform(0.2, 1.0, n)
    eqs = NormalEquations.rescaled(res, problem.spec, free, state, ev, w)
    A, g = eqs(state, ev, w)
    J = res.jacobian(problem.spec, state, ev, 0, n)[:, free] * np.sqrt(w[res.group])[:, None] / eqs.scale
    assert np.allclose(A, J.T @ J, rtol=1e-10, atol=1e-10 * np.abs(A).max())
    assert np.allclose(g, J.T @ (ev.r * np.sqrt(w[res.group])), rtol=1e-10, atol=1e-10 * np.abs(g).max())
    assert np.allclose(np.diag(A), 1.0, rtol=1e-12)  # unit-norm scaled columns at the start
    assert eqs(state, ev, w)[0] is A  # cached
    fresh = eqs(state, ev, w.copy())[0]  # other weights (even if equal): assembled again
    assert fresh is not A and np.allclose(fresh, A, rtol=1e-12, atol=1e-14)
    # a step in scaled coordinates maps to parameter units, fixed parameters untouched
    z = rng.normal(size=int(free.sum()))
    dy = eqs.correction(z)
    assert dy[~free].tolist() == [0.0] and np.allclose(dy[free] * eqs.scale, z)
    assert np.allclose(eqs.to_parameters() @ z, dy)
