"""Delayed genetic regulatory network (plant_fmus/grn.py): exact shift, delayed nonlinearity, FMU."""

from __future__ import annotations

import math

import numpy as np
import pytest

from fmu_controller.fmi_build import validate_fmu
from plant_fmus.grn import GRN, H_HILL, equilibrium

from tests.support.plant_checks import (assert_problem_matches, dde_reference, initial_start_values, run_plant_fmu,
                            run_closed_loop_and_check, default_delay_accuracy)


def f(p):
    return p * p / (1.0 + p * p)


def test_problem_file_is_the_definitions_unified_form():
    assert_problem_matches(GRN, "grn.toml")


def test_nonlinearity_acts_on_the_delayed_state_only():
    m = GRN.unified_model()
    assert not np.any(m.Cq) and np.any(m.Cqd)
    np.testing.assert_array_equal(m.Cqd, np.hstack([np.zeros((3, 3)), np.eye(3)]))


def test_equilibrium_solves_the_concentration_model():
    p = GRN.physical(GRN.parameter_values())
    ms, ps = equilibrium(p)
    assert ps == pytest.approx(p["b"] / p["c"] * ms, rel=1e-14)
    assert p["a"] * ms == pytest.approx(p["alpha0"] + p["alpha"] / (1.0 + ps * ps), rel=1e-14)
    # the deviation state x = 0 is an equilibrium of the true rhs (u = w = 0)
    dx = GRN.rhs(0.0, np.zeros(6), np.zeros(6), [0.0], [0.0] * 3, GRN.constants())
    assert np.abs(dx).max() < 1e-14


def test_hill_sector_bound_is_the_largest_slope():
    assert H_HILL == pytest.approx(3.0 * math.sqrt(3.0) / 8.0)
    p = np.linspace(0.0, 100.0, 1_000_001)
    slope = 2.0 * p / (1.0 + p * p) ** 2
    assert slope.max() <= H_HILL and slope.max() == pytest.approx(H_HILL, abs=1e-8)  # grid step 1e-4


def test_chord_slopes_in_sector_for_nonnegative_protein_and_not_below():
    _, ps = equilibrium(GRN.physical(GRN.parameter_values()))
    p = np.linspace(0.0, 100.0, 1_000_001)
    p = p[np.abs(p - ps) > 1e-9]
    chord = (f(p) - f(ps)) / (p - ps)
    assert chord.min() >= 0.0 and chord.max() <= H_HILL
    # negative concentrations leave the sector (f is even): the region p >= 0 is needed
    q = np.linspace(-5.0, -1.0, 1001)
    assert ((f(q) - f(ps)) / (q - ps)).min() < 0.0
    assert GRN.sector_report(samples=20_000).holds


def test_plant_fmu_validates_clean(issue5_plant_fmu):
    assert validate_fmu(issue5_plant_fmu("grn")) == []


def test_plant_fmu_matches_independent_dde_solution(issue5_plant_fmu):
    # constant delay 0.5, inducer u = 0.2, start 0.1 above m1*; 40 s (measured 4e-12 at internal step 0.01)
    x0 = [0.1, 0.0, 0.0, 0.0, 0.0, 0.0]
    start = initial_start_values(x0, tau0=0.5, tau1=0.0)
    t, x = run_plant_fmu(issue5_plant_fmu("grn"), GRN, start, [0.2], 40.0, 0.01)
    ref = dde_reference(GRN, GRN.parameter_values(start), [0.2], x0, 40.0, t)
    assert np.abs(x - ref).max() < 1e-6


def test_plant_fmu_warns_once_when_protein_goes_negative(issue5_plant_fmu):
    # a strong negative inducer drives m1, then p1 below zero concentration: sector region left
    messages: list = []
    t, x = run_plant_fmu(issue5_plant_fmu("grn"), GRN, {}, [-3.0], 30.0, 0.01, messages)
    _, ps = equilibrium(GRN.physical(GRN.parameter_values()))
    assert x[:, 3].min() + ps < 0.0
    warnings = [m for status, m in messages if status == 1]  # fmi2Warning
    assert len(warnings) == 1 and "sector" in warnings[0]


def test_plant_fmu_does_not_warn_inside_the_region(issue5_plant_fmu):
    # a positive inducer keeps every concentration >= 0; in particular no false alarm near the
    # equilibrium where phi/xi is 0/0-like (the kernel's chord formula avoids the cancellation)
    messages: list = []
    t, x = run_plant_fmu(issue5_plant_fmu("grn"), GRN, {}, [0.3], 30.0, 0.01, messages)
    assert not [m for status, m in messages if status != 0]


def test_closed_loop_tracks_within_the_certified_gain(tmp_path):
    # protein-1 deviation steps +0.3 (0-20 s), -0.3 (20-30 s); every protein stays >= 0 (region checked)
    loop, report = run_closed_loop_and_check("grn", tmp_path, 30.0)
    # no integral action through a delayed, saturating loop: a steady offset of about 25% of the
    # step remains (measured 0.075 of 0.3); the certified L2 bound is what is guaranteed
    assert report.metrics.signals[0].max_abs_after < 0.15


def test_plant_fmu_at_default_settings_matches_reference_with_time_varying_delay(issue5_plant_fmu, open_fmu):
    # default tau(t) (vanishes periodically for tau0 = |tau1|), default internal step, inputs held over 0.1 s,
    # against tests.support.dde_oracle.solve_reference (DOP853 1e-11); measured 1.0e-7 over 40 s
    err = default_delay_accuracy(open_fmu, issue5_plant_fmu("grn"), GRN, [0.1, 0.0, 0.0, 0.0, 0.0, 0.0], 40.0, lambda s: [0.2 * math.sin(s)])
    assert err < 1e-6
