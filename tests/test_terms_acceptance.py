"""The model terms in simulation: the reading nonlinearity on both built-in designs, the axial leg
compliance on the docking simulator under its payload, the thermal growth on the precision hexapod
over a thermal cycle. With the term in the truth a geometric fit
leaves a clear held-out error, the extended fit's intervals cover the planted coefficients and its
held-out error is the Cramer-Rao prediction; with the term absent, selection by cross-validation
rejects it."""

import numpy as np
import pytest
from term_simulation import assert_recovered, campaign, planted_truth, recovery

from hexcal.identification import Calibrator
from hexcal.model import docking_simulator, precision_hexapod
from hexcal.selection import default_candidates, select_terms
from hexcal.terms import LOAD_COLUMNS, LegCompliance, ThermalGrowth, reading_nonlinearity

# (design, position noise m, orientation noise rad): laser tracker on the simulator, interferometric
# probe on the precision hexapod
CASES = {"docking": (docking_simulator, 20e-6, np.radians(0.005)),
         "precision": (precision_hexapod, 1e-6, np.radians(0.001))}


def planted(design, sp, term=True):
    """Nominal model with a zero order-2 nonlinearity, and a truth with geometric errors and (when
    ``term``) coefficients of about 50 position sigmas (seed fixed)."""
    base = design()
    nominal = base.with_term(reading_nonlinearity(base, 2))
    draw = (lambda rng: rng.normal(0, 50 * sp, 6)) if term else None
    return base, nominal, planted_truth(nominal, "nonlinearity", draw)


@pytest.mark.slow
@pytest.mark.parametrize("case", list(CASES))
def test_planted_nonlinearity_is_recovered_at_the_cramer_rao_bound(case):
    design, sp, so = CASES[case]
    base, nominal, truth = planted(design, sp)
    assert_recovered(*recovery(base, nominal, truth, sp, so, "nonlinearity"))


@pytest.mark.slow
@pytest.mark.parametrize("case", list(CASES))
def test_selection_rejects_an_absent_term_and_keeps_a_present_one(case):
    design, sp, so = CASES[case]
    base, nominal, truth = planted(design, sp, term=False)
    settings = Calibrator(sigma_position=sp, sigma_orientation=so)
    chosen = [select_terms(settings, base, campaign(base, nominal, truth, sp, so, 100 + s)[0], k=6, seed=s).terms
              for s in range(20)]
    assert sum(c == {} for c in chosen) >= 19, chosen
    _, _, with_term = planted(design, sp)
    for s in range(3):
        sel = select_terms(settings, base, campaign(base, nominal, with_term, sp, so, 200 + s)[0], k=6, seed=s)
        assert sel.terms == {"nonlinearity": 2}, [(c.label, c.gain, c.std) for c in sel.candidates]


# Axial leg compliance on the docking simulator: a 4 t docking mechanism (centre of mass 0.8 m above
# {D}, off its axis) on hydraulic legs of 3..8e-9 m/N (a 125 mm bore cylinder's two oil columns, hoses
# and structure in series), laser-tracker noise; half the poses carry a docking contact load from
# the simulator's force sensor (up to 20 kN and 20 kN m, columns fx..mz), so that the leg forces
# change more than the payload's weight shifting between the legs would make them.
PAYLOAD = dict(mass=4000.0, centre_of_mass=[0.15, -0.1, 0.8])
CONTACT = 2e4  # N, and N m


def contact_loads(rng, n):
    w = rng.uniform(-CONTACT, CONTACT, (n, 6))
    w[: n // 2] = 0.0
    return dict(zip(LOAD_COLUMNS, w.T))


def planted_compliance(term=True):
    """Nominal docking simulator with its payload and zero compliance, and a truth with geometric
    errors and (when ``term``) compliances of 3..8e-9 m/N (seed fixed)."""
    base = docking_simulator()
    nominal = base.with_term(LegCompliance(np.zeros((6, 1)), **PAYLOAD))
    draw = (lambda rng: rng.uniform(3e-9, 8e-9, 6)) if term else None
    return base, nominal, planted_truth(nominal, "compliance", draw)


@pytest.mark.slow
def test_planted_compliance_is_recovered_at_the_cramer_rao_bound():
    """The geometric fit cannot absorb the stretch under the changing loads."""
    _, sp, so = CASES["docking"]
    base, nominal, truth = planted_compliance()
    assert_recovered(*recovery(base, nominal, truth, sp, so, "compliance", contact_loads))


@pytest.mark.slow
def test_selection_rejects_an_absent_compliance_and_keeps_a_present_one():
    """``--terms auto``'s candidates on a model with a payload and data with load columns: none,
    the nonlinearity of order 2 and 3, compliance alone and with each."""
    _, sp, so = CASES["docking"]
    base, nominal, truth = planted_compliance(term=False)
    settings = Calibrator(sigma_position=sp, sigma_orientation=so)
    chosen = []
    for s in range(20):
        data = campaign(base, nominal, truth, sp, so, 100 + s, contact_loads)[0]
        candidates = default_candidates(nominal, data)
        assert len(candidates) == 6
        chosen.append(select_terms(settings, nominal, data, candidates, k=6, seed=s).terms)
    assert sum("compliance" not in c for c in chosen) >= 19, chosen
    _, _, with_term = planted_compliance()
    for s in range(3):
        data = campaign(base, nominal, with_term, sp, so, 200 + s, contact_loads)[0]
        sel = select_terms(settings, nominal, data, default_candidates(nominal, data), k=6, seed=s)
        assert sel.terms == {"compliance": None}, [(c.label, c.gain, c.std) for c in sel.candidates]


# Thermal growth on the precision hexapod: legs of 10..25e-6 1/K (steel to aluminium) over a thermal
# cycle of +/- 4 K about the model's 20 degC during the campaign (one temperature column), probe noise.
def thermal_cycle(rng, n):
    phase = 2 * np.pi * np.arange(n) / n + rng.uniform(0, 2 * np.pi)
    return {"temperature": 20.0 + 4.0 * np.sin(phase) + rng.normal(0, 0.2, n)}


def planted_thermal(term=True):
    base = precision_hexapod()
    nominal = base.with_term(ThermalGrowth(np.zeros((6, 1)), 20.0))
    draw = (lambda rng: rng.uniform(10e-6, 25e-6, 6)) if term else None
    return base, nominal, planted_truth(nominal, "thermal", draw)


@pytest.mark.slow
def test_planted_thermal_growth_is_recovered_at_the_cramer_rao_bound():
    _, sp, so = CASES["precision"]
    base, nominal, truth = planted_thermal()
    assert_recovered(*recovery(base, nominal, truth, sp, so, "thermal", thermal_cycle))


@pytest.mark.slow
def test_selection_rejects_an_absent_thermal_growth_and_keeps_a_present_one():
    _, sp, so = CASES["precision"]
    base, nominal, truth = planted_thermal(term=False)
    settings = Calibrator(sigma_position=sp, sigma_orientation=so)
    chosen = []
    for s in range(20):
        data = campaign(base, nominal, truth, sp, so, 100 + s, thermal_cycle)[0]
        chosen.append(select_terms(settings, base, data, default_candidates(base, data), k=6, seed=s).terms)
    assert sum("thermal" not in c for c in chosen) >= 19, chosen
    _, _, with_term = planted_thermal()
    for s in range(3):
        data = campaign(base, nominal, with_term, sp, so, 200 + s, thermal_cycle)[0]
        sel = select_terms(settings, base, data, default_candidates(base, data), k=6, seed=s)
        assert sel.terms == {"thermal": None}, [(c.label, c.gain, c.std) for c in sel.candidates]
