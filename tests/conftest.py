"""Shared fixtures: seeded generators and the paper's docking-simulator case."""

import numpy as np
import pytest

from hexcal.paper import paper_truth


@pytest.fixture
def rng():
    return np.random.default_rng(12345)


@pytest.fixture(scope="session")
def paper_case():
    """(nominal, truth, true correction) of the paper's case, seed 2018."""
    return paper_truth(2018)
