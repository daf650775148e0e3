"""One-link manipulator (plant_fmus/manipulator.py): unified form, sector, FMU."""

from __future__ import annotations

import math

import numpy as np
import pytest

from fmu_controller.fmi_build import validate_fmu
from plant_fmus.manipulator import MANIPULATOR, sector_bound

from tests.support.plant_checks import (assert_problem_matches, dde_reference, initial_start_values, run_plant_fmu,
                            run_closed_loop_and_check, default_delay_accuracy)


def test_problem_file_is_the_definitions_unified_form():
    assert_problem_matches(MANIPULATOR, "manipulator.toml")


def test_unified_form_from_parameters():
    # closed form of the module docstring at M = 1, l = 1, g = 9.81, D = 2, J = 1, rho = 0.5
    m = MANIPULATOR.unified_model()
    np.testing.assert_array_equal(m.A, [[0.0, 1.0], [-9.81, -1.0]])
    np.testing.assert_array_equal(m.Ad, [[0.0, 0.0], [0.0, -1.0]])
    np.testing.assert_array_equal(m.Bp, [[0.0], [9.81]])
    assert (m.d, m.mu) == (0.2, 0.1)


def test_sin_alone_is_not_a_sector_nonlinearity_globally():
    # why the loop transformation: sin(q)/q dips to cos(q0) = -0.2172 at |q| = 4.4934 > pi
    q = np.linspace(-20.0, 20.0, 400_001)
    q = q[q != 0.0]
    ratio = np.sin(q) / q
    assert ratio.min() == pytest.approx(-0.21723362821, abs=1e-9)
    inside = np.abs(q) <= math.pi
    assert ratio[inside].min() >= 0.0 and ratio[inside].max() <= 1.0


def test_loop_transformed_sector_is_global_and_tight():
    h = sector_bound()
    assert h == pytest.approx(1.2172336282112, abs=1e-11)  # 1 - cos(q0), tan q0 = q0
    q = np.concatenate([np.linspace(-60.0, 60.0, 1_200_001), [4.493409457909064, -4.493409457909064]])
    q = q[q != 0.0]
    ratio = (q - np.sin(q)) / q
    assert ratio.min() >= 0.0
    assert ratio.max() <= h
    assert ratio.max() >= h - 1e-11  # attained at q0: the bound is not loose


def test_framework_sector_report_holds():
    report = MANIPULATOR.sector_report(samples=20_000)
    assert report.holds, report


def test_plant_fmu_validates_clean(issue5_plant_fmu):
    assert validate_fmu(issue5_plant_fmu("manipulator")) == []


def test_plant_fmu_matches_independent_dde_solution(issue5_plant_fmu):
    # constant delay tau = 0.2 (method of steps, DOP853 at 1e-12); u = 1 N m, q(s) = 0.5 on [-0.2, 0]
    x0 = [0.5, 0.0]
    start = initial_start_values(x0, tau0=0.2, tau1=0.0)
    t, x = run_plant_fmu(issue5_plant_fmu("manipulator"), MANIPULATOR, start, [1.0], 40.0, 0.01)
    ref = dde_reference(MANIPULATOR, MANIPULATOR.parameter_values(start), [1.0], x0, 40.0, t)
    # RK4 at the default internal step 0.01: measured 1.2e-8; the issue-3 bar is 1e-6
    assert np.abs(x - ref).max() < 1e-6


def test_plant_fmu_never_warns_the_sector_is_global(issue5_plant_fmu):
    # a large torque spins the arm through many turns (|q| >> pi): no region warning, as the
    # loop-transformed sector holds for every q
    messages: list = []
    t, x = run_plant_fmu(issue5_plant_fmu("manipulator"), MANIPULATOR, {}, [30.0], 10.0, 0.01, messages)
    assert np.abs(x[:, 0]).max() > 10.0
    assert not [m for status, m in messages if status != 0]


def test_closed_loop_tracks_within_the_certified_gain(tmp_path):
    # staircase 1, 2 rad (demo_reference) for 20 s; bound: see run_closed_loop_and_check
    loop, report = run_closed_loop_and_check("manipulator", tmp_path, 20.0)
    e = report.metrics.signals[0]
    # measured: ratio 0.034 against gamma 0.135; steady offset (no integral action) about 0.1 rad at q = 2
    assert e.max_abs_after < 0.2


def test_plant_fmu_at_default_settings_matches_reference_with_time_varying_delay(issue5_plant_fmu, open_fmu):
    # default tau(t) (vanishes periodically for tau0 = |tau1|), default internal step, inputs held over 0.1 s,
    # against tests.support.dde_oracle.solve_reference (DOP853 1e-11); measured 6.0e-7 (internal step 0.01; 1.5e-7 at 0.005: second order, from the held-input kinks and the vanishing delay)
    err = default_delay_accuracy(open_fmu, issue5_plant_fmu("manipulator"), MANIPULATOR, [0.5, 0.0], 40.0, lambda s: [math.sin(s)])
    assert err < 1e-6
