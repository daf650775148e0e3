"""Chua's circuit in Lur'e form (plant_fmus/chua.py): unified form, sector, chaos, FMU."""

from __future__ import annotations

import numpy as np

from plant_fmus.chua import CHUA
from fmu_controller.fmi_build import validate_fmu

from tests.support.plant_checks import (assert_problem_matches, dde_reference, initial_start_values, run_plant_fmu,
                            run_closed_loop_and_check, default_delay_accuracy)


def test_problem_file_is_the_definitions_unified_form():
    assert_problem_matches(CHUA, "chua.toml")


def test_linear_part_of_h_is_in_A_and_the_rest_has_a_positive_gain():
    p = CHUA.physical(CHUA.parameter_values())
    m = CHUA.unified_model()
    assert m.A[0, 0] == -p["alpha"] * p["m1"] - p["kp"]
    assert m.Bp[0, 0] == p["alpha"] * (p["m1"] - p["m0"]) > 0  # 27/7
    # h(x)/x itself spans [m0, m1] = [-1/7, 2/7]: not a sector [0, h]
    x = np.linspace(-50.0, 50.0, 200_001)
    x = x[x != 0.0]
    sat = 0.5 * (np.abs(x + 1.0) - np.abs(x - 1.0))
    h_of_x = p["m1"] * x + (p["m0"] - p["m1"]) * sat
    assert (h_of_x / x).min() < 0.0


def test_sat_is_in_the_sector_0_1_globally():
    x = np.linspace(-50.0, 50.0, 200_001)
    x = x[x != 0.0]
    ratio = 0.5 * (np.abs(x + 1.0) - np.abs(x - 1.0)) / x
    assert ratio.min() >= 0.0 and ratio.max() <= 1.0 and ratio.max() == 1.0
    assert CHUA.sector_report(samples=20_000).holds


def test_uncontrolled_circuit_is_the_double_scroll(issue5_plant_fmu):
    # the Lur'e form with these m0, m1 has no separate -x1 term (with one, the orbit decays to 0).
    # Without the delayed loop (kp = 0, reference solver) and with it (default FMU, tau = 0.1 + 0.1 sin t)
    # the orbit from x1 = 0.1 visits both scrolls, |x1| up to about 2.2, after 20 s.
    x0 = [0.1, 0.0, 0.0]
    start = initial_start_values(x0, tau0=0.2, tau1=0.0, kp=0.0)
    t = np.linspace(0.0, 60.0, 6001)
    x = dde_reference(CHUA, CHUA.parameter_values(start), [0.0], x0, 60.0, t)
    assert x[t > 20.0, 0].max() > 1.5 and x[t > 20.0, 0].min() < -1.5
    t, x = run_plant_fmu(issue5_plant_fmu("chua"), CHUA, initial_start_values(x0), [0.0], 60.0, 0.01)
    assert x[t > 20.0, 0].max() > 1.5 and x[t > 20.0, 0].min() < -1.5


def test_plant_fmu_validates_clean(issue5_plant_fmu):
    assert validate_fmu(issue5_plant_fmu("chua")) == []


def test_plant_fmu_matches_independent_dde_solution(issue5_plant_fmu):
    # Horizon 5 s, not the CSTR's 40 s: (1) the circuit is chaotic, errors grow like exp(lambda t);
    # (2) sat has kinks at |x1| = 1 and the FMU's fixed-step RK4 steps across them with an O(h^2)
    # local error: measured against DOP853 (1e-12), the error is 3e-11 until the first crossing
    # (t ~ 1.5 s), 9e-8 after it, 1.3e-7 at 5 s and 1.2e-6 at 10 s (internal step 1e-3).
    x0 = [0.1, 0.0, 0.0]
    start = initial_start_values(x0, tau0=0.2, tau1=0.0)
    t, x = run_plant_fmu(issue5_plant_fmu("chua"), CHUA, start, [0.0], 5.0, 0.01)
    ref = dde_reference(CHUA, CHUA.parameter_values(start), [0.0], x0, 5.0, t)
    assert np.abs(x - ref).max() < 1e-6


def test_plant_fmu_never_warns_the_sector_is_global(issue5_plant_fmu):
    # 60 s of chaos crosses |x1| = 1 many times; sat is written as an exact clip, so phi/xi <= 1 exactly
    messages: list = []
    t, x = run_plant_fmu(issue5_plant_fmu("chua"), CHUA, initial_start_values([0.1, 0.0, 0.0]), [0.0], 60.0, 0.01,
                         messages)
    assert np.abs(x[:, 0]).max() > 2.0
    assert not [m for status, m in messages if status != 0]


def test_closed_loop_tracks_within_the_certified_gain(tmp_path):
    # x1 tracks 1 + sin(0.5 t) (demo_reference) for 20 s from the (unstable) origin
    loop, report = run_closed_loop_and_check("chua", tmp_path, 20.0)
    # measured: ratio 0.013 against gamma 0.106, |e| <= 0.04 after the transient
    assert report.metrics.signals[0].max_abs_after < 0.1


def test_plant_fmu_at_default_settings_matches_reference_with_time_varying_delay(issue5_plant_fmu, open_fmu):
    # default tau(t) (vanishes periodically for tau0 = |tau1|), default internal step, inputs held over 0.1 s,
    # against tests.support.dde_oracle.solve_reference (DOP853 1e-11); measured 6.3e-8 over 5 s (chaotic: see the constant-delay test for the horizon)
    err = default_delay_accuracy(open_fmu, issue5_plant_fmu("chua"), CHUA, [0.1, 0.0, 0.0], 5.0, lambda s: [0.0])
    assert err < 1e-6
