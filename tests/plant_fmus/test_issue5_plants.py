"""What every issue-5 plant must satisfy: a certified design and an FMU whose state round trip is exact.

The plant-specific checks (sector bounds, unified forms, accuracy, tracking)
stay in ``test_<plant>.py``; these are the same checks for each plant, so they
are parametrized here.
"""

from __future__ import annotations

import numpy as np
import pytest

from plant_fmus.chua_network import make_chua_network
from plant_fmus.plants import get_plant

from tests.support.plant_checks import EXAMPLES, assert_state_round_trip, closed_loop_delay_free_matrix, synthesize_and_certify

#: (problem file, FMU fixture key, plant definition factory). The network uses its smallest
#: size (N = 2, n = 6, augmented N = 8), which keeps its synthesis around a second or two.
PLANT_CASES = {
    "manipulator": ("manipulator.toml", "manipulator", lambda: get_plant("manipulator")),
    "chua": ("chua.toml", "chua", lambda: get_plant("chua")),
    "chua_network_n2": ("chua_network_n2.toml", "chua_network_n2", lambda: make_chua_network(2)),
    "grn": ("grn.toml", "grn", lambda: get_plant("grn")),
}


@pytest.fixture(scope="module", params=sorted(PLANT_CASES))
def design(request):
    from fmu_controller.problem import load_problem

    problem = load_problem(EXAMPLES / PLANT_CASES[request.param][0])
    return (problem, *synthesize_and_certify(problem))


def test_synthesised_controller_is_certified_by_theorem1(design):
    problem, result, cert = design
    assert cert.certified and cert.gamma_certified is not None
    assert cert.gamma_certified <= result.gamma * (1 + 1e-9)
    assert cert.margin > 0.0


def test_certified_closed_loop_is_stable_without_delay_and_nonlinearity(design):
    problem, result, _ = design
    assert np.linalg.eigvals(closed_loop_delay_free_matrix(problem, result.K)).real.max() < 0.0


@pytest.mark.parametrize("serialize", [False, True])
@pytest.mark.parametrize("plant", sorted(PLANT_CASES))
def test_plant_fmu_state_round_trip_is_bit_for_bit(issue5_plant_fmu, open_fmu, plant, serialize):
    # saved at 4.6 s: the delay tau(t) = tau0 + tau1 sin t is near its minimum, the history buffer is full
    _, fmu_key, definition = PLANT_CASES[plant]
    assert_state_round_trip(open_fmu, issue5_plant_fmu(fmu_key), definition(), 4.6, serialize)
