"""One-link manipulator (plant_fmus/manipulator.py): its unified form and its loop-transformed sector.

The checks every gallery plant shares (problem file, FMU accuracy, sector report, closed loop, ...)
are in test_gallery_plants.py.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from plant_fmus.manipulator import MANIPULATOR, sector_bound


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
