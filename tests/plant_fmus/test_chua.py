"""Chua's circuit in Lur'e form (plant_fmus/chua.py): its unified form, its sector, the double scroll.

The checks every gallery plant shares (problem file, FMU accuracy, sector report, closed loop, ...)
are in test_gallery_plants.py.
"""

from __future__ import annotations

import numpy as np
import pytest

from plant_fmus.chua import CHUA
from tests.support.plant_checks import dde_reference, initial_start_values, run_plant_fmu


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
    assert ratio.min() >= 0.0 and ratio.max() <= 1.0 and ratio.max() == 1.0  # sector_report: test_gallery_plants


@pytest.mark.slow  # 60 s twice: the reference solver and the FMU (about 1.5 s)
def test_uncontrolled_circuit_is_the_double_scroll(gallery_plant_fmu):
    # the Lur'e form with these m0, m1 has no separate -x1 term (with one, the orbit decays to 0).
    # Without the delayed loop (kp = 0, reference solver) and with it (default FMU, tau = 0.1 + 0.1 sin t)
    # the orbit from x1 = 0.1 visits both scrolls, |x1| up to about 2.2, after 20 s.
    x0 = [0.1, 0.0, 0.0]
    start = initial_start_values(x0, tau0=0.2, tau1=0.0, kp=0.0)
    t = np.linspace(0.0, 60.0, 6001)
    x = dde_reference(CHUA, CHUA.parameter_values(start), [0.0], x0, 60.0, t)
    assert x[t > 20.0, 0].max() > 1.5 and x[t > 20.0, 0].min() < -1.5
    t, x = run_plant_fmu(gallery_plant_fmu("chua"), CHUA, initial_start_values(x0), [0.0], 60.0, 0.01)
    assert x[t > 20.0, 0].max() > 1.5 and x[t > 20.0, 0].min() < -1.5
