"""Fixtures for the synthesis tests: canonical problems (tests/support/problems.py)."""

from __future__ import annotations

import pytest

from fmu_controller.problem import TrackingProblem, load_problem
from tests.support.problems import CSTR_TOML


@pytest.fixture(scope="session")
def cstr() -> TrackingProblem:
    return load_problem(CSTR_TOML)
