"""Ring of N Chua circuits with delayed coupling (plant_fmus/chua_network.py)."""

from __future__ import annotations

import numpy as np
import pytest

from plant_fmus.chua import CHUA
from plant_fmus.chua_network import CHUA_NETWORK, make_chua_network, ring_coupling
from fmu_controller.errors import InputError
from fmu_controller.fmi_build import validate_fmu
from plant_fmus.plants import get_plant

from tests.support.plant_checks import (assert_problem_matches, dde_reference, initial_start_values, run_plant_fmu,
                            run_closed_loop_and_check, default_delay_accuracy)


def test_registered_network_has_three_nodes():
    assert get_plant("chua_network") is CHUA_NETWORK
    assert (CHUA_NETWORK.n, CHUA_NETWORK.m, CHUA_NETWORK.l) == (9, 3, 3)


@pytest.mark.parametrize("N, example", [(3, "chua_network.toml"), (2, "chua_network_n2.toml")])
def test_problem_file_is_the_definitions_unified_form(N, example):
    assert_problem_matches(make_chua_network(N), example)


@pytest.mark.parametrize("N", [1, 2, 3, 5])
def test_kronecker_structure(N):
    m = make_chua_network(N).unified_model()
    node = CHUA.unified_model({"kp": 0.0})
    assert m.n == 3 * N and m.L == N
    np.testing.assert_array_equal(m.A, np.kron(np.eye(N), node.A))
    np.testing.assert_array_equal(m.Bp, np.kron(np.eye(N), node.Bp))
    np.testing.assert_array_equal(m.Ad, 0.5 * np.kron(ring_coupling(N), np.diag([1.0, 0.0, 0.0])))
    G = ring_coupling(N)
    np.testing.assert_array_equal(G.sum(axis=1), np.zeros(N))  # diffusive: zero row sums
    np.testing.assert_array_equal(G, G.T)


def test_kernel_coupling_is_the_unified_Ad():
    # the scalar kernel derives N from len(x); its ring must be the same G as unified()
    for N in (1, 2, 3, 4):
        D = make_chua_network(N)
        m = D.unified_model()
        c = D.constants()
        rng = np.random.default_rng(N)
        x, xd = rng.uniform(-3, 3, 3 * N), rng.uniform(-3, 3, 3 * N)
        u, w = rng.normal(size=N), rng.normal(size=N)
        _, phi = D.nonlinearity(0.0, x, xd, u, w, c, N)
        np.testing.assert_allclose(D.rhs(0.0, x, xd, u, w, c), m.A @ x + m.Ad @ xd + m.Bp @ phi + m.Bu @ u + m.Bw @ w,
                                   rtol=0, atol=1e-12)


def test_bad_node_count_is_refused():
    with pytest.raises(InputError, match="N >= 1"):
        make_chua_network(0)


def test_sector_holds_at_every_node():
    assert make_chua_network(2).sector_report(samples=10_000).holds


def test_plant_fmu_validates_clean(issue5_plant_fmu):
    assert validate_fmu(issue5_plant_fmu("chua_network_n2")) == []
    assert validate_fmu(issue5_plant_fmu("chua_network")) == []


def test_plant_fmu_matches_independent_dde_solution(issue5_plant_fmu):
    # chaotic nodes: horizon 5 s (see test_chua); constant delay 0.2, u = (0, 0.1)
    D = make_chua_network(2)
    x0 = [0.1, 0.0, 0.0, -0.1, 0.0, 0.0]
    start = initial_start_values(x0, tau0=0.2, tau1=0.0)
    t, x = run_plant_fmu(issue5_plant_fmu("chua_network_n2"), D, start, [0.0, 0.1], 5.0, 0.01)
    ref = dde_reference(D, D.parameter_values(start), [0.0, 0.1], x0, 5.0, t)
    assert np.abs(x - ref).max() < 1e-6


def test_closed_loop_tracks_within_the_certified_gain(tmp_path):
    # N = 2 (smallest network), every node tracks 1 + sin(0.5 t) for 20 s
    loop, report = run_closed_loop_and_check("chua_network", tmp_path, 20.0, problem_file="chua_network_n2.toml")
    assert loop.n == 6
    assert max(s.max_abs_after for s in report.metrics.signals) < 0.1


def test_plant_fmu_at_default_settings_matches_reference_with_time_varying_delay(issue5_plant_fmu, open_fmu):
    # default tau(t) (vanishes periodically for tau0 = |tau1|), default internal step, inputs held over 0.1 s,
    # against tests.support.dde_oracle.solve_reference (DOP853 1e-11); measured 5.2e-7 over 5 s (chaotic nodes)
    err = default_delay_accuracy(open_fmu, issue5_plant_fmu("chua_network_n2"), make_chua_network(2), [0.1, 0.0, 0.0, -0.1, 0.0, 0.0], 5.0, lambda s: [0.0, 0.1])
    assert err < 1e-6
