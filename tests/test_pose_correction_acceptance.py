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
from term_simulation import assert_recovered, campaign, planted_truth, recovery

from hexcal.identification import Calibrator
from hexcal.model import precision_hexapod
from hexcal.selection import select_terms
from hexcal.terms import PoseCorrection

SIGMA_P, SIGMA_O = 1e-6, np.radians(0.001)
ELEVATIONS = (15.0, 90.0)  # deg
SAG = 20e-6  # m and rad per unit of each monomial
TERM = {"pose_correction": (("elevation",), 2)}


def planted(term=True):
    """Nominal model with a zero order-2 elevation correction, and a truth with geometric errors and
    (when ``term``) the sag (seed fixed)."""
    base = precision_hexapod()
    nominal = base.with_term(PoseCorrection.start(base, TERM["pose_correction"]))
    draw = (lambda rng: rng.normal(0, SAG, 12)) if term else None
    return base, nominal, planted_truth(nominal, "pose_correction", draw)


def elevations(rng, count):
    """Each pose at its own elevation of the range (rad)."""
    return {"elevation": np.radians(rng.uniform(*ELEVATIONS, count))}


@pytest.mark.slow
def test_planted_correction_is_recovered_at_the_cramer_rao_bound():
    base, nominal, truth = planted()
    assert_recovered(*recovery(base, nominal, truth, SIGMA_P, SIGMA_O, "pose_correction", elevations))


@pytest.mark.slow
def test_selection_rejects_an_absent_term_and_keeps_a_present_one():
    base, nominal, truth = planted(term=False)
    settings = Calibrator(sigma_position=SIGMA_P, sigma_orientation=SIGMA_O)
    candidates = ({}, TERM)
    chosen = [select_terms(settings, base, campaign(base, nominal, truth, SIGMA_P, SIGMA_O, 100 + s, elevations)[0], candidates, k=6, seed=s).terms
              for s in range(20)]
    assert sum(c == {} for c in chosen) >= 19, chosen
    _, _, with_term = planted()
    for s in range(3):
        sel = select_terms(settings, base, campaign(base, nominal, with_term, SIGMA_P, SIGMA_O, 200 + s, elevations)[0], candidates, k=6, seed=s)
        assert sel.terms == TERM, [(c.label, c.gain, c.std) for c in sel.candidates]
