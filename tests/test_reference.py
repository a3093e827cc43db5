"""The calibration figures stay put: the reference cases (tests/reference_cases.py) fitted now give
the estimates, standard deviations and ranks stored from the reference code.

The tolerances are those of the same code on other hardware, not of a changed algorithm: numpy's
SIMD paths and OpenBLAS's kernels differ by rounding between CPU families, and a fit magnifies that
rounding by its conditioning. Measured on the stored references refitted on another machine than
the one that stored them (an AMD EPYC with AVX2, numpy 2.4.6, OpenBLAS 0.3.31): estimates within
3.5e-9 relative, standard deviations within 7.3e-9, every rank the same. The iteration counts are
not compared: where the last steps of a fit change the cost only at rounding level (the implicit
formulation, the Huber loss's reweighting), their number differs between such machines (9 against 4
in one case) while the estimates agree as above."""

from pathlib import Path

import numpy as np
import pytest
from reference_cases import cases, fitted

REFERENCE = np.load(Path(__file__).parent / "data" / "identification_reference.npz")
CASES = cases()


@pytest.mark.parametrize("name", sorted(CASES))
def test_estimates_match_the_reference(name):
    nominal, data, cal = CASES[name]
    now = fitted(cal.fit(nominal, data))
    ref = {key: REFERENCE[f"{name}/{key}"] for key in now}
    assert int(now["rank"]) == int(ref["rank"])
    # the standard deviations are the diagonal of a pseudo-inverse, which amplifies rounding-level
    # changes of the state by the squared condition number
    for key, rtol in (("estimate", 1e-8), ("std", 1e-7)):
        a, b = now[key], ref[key]
        assert np.array_equal(np.isnan(a), np.isnan(b))
        ok = ~np.isnan(b)
        # relative to each entry, and to the vector's size for entries that are (near) zero
        err = np.abs(a[ok] - b[ok]) / np.maximum(np.abs(b[ok]), np.max(np.abs(b[ok])) * 1e-3)
        assert np.max(err) <= rtol, (key, float(np.max(err)))


def test_reference_covers_every_fit_path():
    kinds = {name.split("-")[-1] for name in CASES}
    assert {"lm", "paper", "huber", "implicit", "sessions", "points"} <= kinds
    assert len([n for n in CASES if n.startswith("noisy-")]) == 30
