"""Item 4 of issue 10: extreme numbers, bad problem files, solver exceptions and size guards, through the
``hinf-cosim`` executable: the exit code, one line naming the entry and the bound, no traceback."""

from __future__ import annotations

import math
import re
from pathlib import Path

import pytest

from tests.reliability.conftest import assert_one_line

ROOT = Path(__file__).resolve().parents[2]
CSTR = ROOT / "examples" / "cstr.toml"
PAPER_GAINS = "-142.4924 -157.075 581.1610 17.8439"


def _edit(tmp_path: Path, pattern: str, replacement: str, name: str = "p.toml") -> Path:
    text, count = re.subn(pattern, replacement, CSTR.read_text(encoding="utf-8"), count=1, flags=re.M)
    assert count == 1, pattern
    out = tmp_path / name
    out.write_text(text, encoding="utf-8")
    return out


_EXTREME = [
    (r"^A  = \[\[-1\.25", "A = [[-1e300", "plant.A"),
    (r"^Bu = \[\[0\.0\], \[0\.3\]\]", "Bu = [[0.0], [1e300]]", "plant.Bu"),
    (r"^H  = \[16\.0\]", "H = [1e300]", "plant.H"),
    (r"^d  = 0\.2", "d = 1e300", "plant.d"),
    (r"^T     = 0\.01", "T = 1e300", "design.T"),
    (r"^k     = 8\.0", "k = 1e300", "design.k"),
    (r"^k     = 8\.0", "k = 1e-300", "design.k"),
]
_EXTREME_IDS = ["A", "Bu", "H", "d", "T", "k", "k-tiny"]


@pytest.mark.parametrize(("pattern", "replacement", "entry"), _EXTREME, ids=_EXTREME_IDS)
def test_extreme_numbers_are_refused_by_the_loader(tmp_path, pattern, replacement, entry):
    from fmu_controller.errors import InputError
    from fmu_controller.problem import load_problem

    with pytest.raises(InputError, match=re.escape(entry)) as info:
        load_problem(_edit(tmp_path, pattern, replacement))
    assert "1e+12" in str(info.value) and "supported range" in str(info.value)


@pytest.mark.slow
@pytest.mark.parametrize(("pattern", "replacement", "entry"), _EXTREME, ids=_EXTREME_IDS)
def test_extreme_finite_numbers_in_a_problem_file_are_refused_at_load(cli, tmp_path, pattern, replacement, entry):
    path = _edit(tmp_path, pattern, replacement)
    res = cli.run("certify", str(path), "--gains", PAPER_GAINS)
    assert res.returncode == 2, res.stderr
    assert_one_line(res.stderr, entry, "1e+12", "supported range")


@pytest.mark.slow
@pytest.mark.parametrize(("args", "fragments"), [
    (["--gains", "-1e300 -157.075 581.1610 17.8439"], ["--gains", "1e+12", "supported range"]),
    (["--k", "1e300", "--gains", PAPER_GAINS], ["--k", "1e+12"]),
    (["--gamma", "1e300", "--gains", PAPER_GAINS], ["--gamma", "supported range"]),
], ids=["gains", "k", "gamma"])
def test_extreme_numbers_on_the_command_line_are_refused(cli, args, fragments):
    res = cli.run("certify", str(CSTR), *args)
    assert res.returncode == 2, res.stderr
    assert "Traceback" not in res.stderr
    assert all(f in res.stderr for f in fragments), res.stderr


@pytest.mark.slow
def test_synthesize_refuses_an_extreme_k_before_any_work(cli):
    res = cli.run("synthesize", str(CSTR), "--k", "1e300")
    assert res.returncode == 2
    assert_one_line(res.stderr, "--k", "1e+12")


@pytest.mark.slow
@pytest.mark.parametrize("kind", ["not-utf8", "directory", "device", "deep-nesting", "deep-inline-tables"])
def test_bad_problem_files_are_refused(cli, tmp_path, kind):
    if kind == "not-utf8":
        path = tmp_path / "bad.toml"
        path.write_bytes(b"[plant]\nA = \"\xff\xfe\"\n")
        fragment = "UTF-8"
    elif kind == "directory":
        path = tmp_path
        fragment = "a directory"
    elif kind == "device":
        path = Path("/dev/zero")  # would be read for ever
        fragment = "not a regular file"
    elif kind == "deep-nesting":
        path = tmp_path / "deep.toml"
        path.write_text("[plant]\nA = " + "[" * 100000 + "]" * 100000 + "\n", encoding="utf-8")
        fragment = "nested too deeply"
    else:
        path = tmp_path / "deep.toml"
        path.write_text("[plant]\nA = " + "{a = " * 100000 + "1" + "}" * 100000 + "\n", encoding="utf-8")
        fragment = "nested too deeply"
    res = cli.run("certify", str(path), "--gains", PAPER_GAINS)
    assert res.returncode == 2, res.stderr
    assert_one_line(res.stderr, fragment)


@pytest.mark.slow
def test_solver_exceptions_become_solver_failed_with_the_solvers_message(monkeypatch, capsys):
    """With the load-time bound lifted, 1e300 gains reach the solvers: SCS raises "allocation error", the
    chokepoint maps it to a failed status, and the command says "solver failed" (exit 1) with that message."""
    import fmu_controller.model as model
    from hinf_cosim.cli import main

    monkeypatch.setattr(model, "ENTRY_MAX", math.inf)
    code = main(["certify", str(CSTR), "--gains", "-1e300 -157.075 581.1610 17.8439"])
    err = capsys.readouterr().err
    assert code == 1
    line = assert_one_line(err, "solver failed")
    assert "ScsWork allocation error" in line or "solver_error" in line, line


def test_the_chokepoint_never_raises_on_a_solver_exception(monkeypatch):
    import cvxpy as cp

    from fmu_controller import lmi
    from fmu_controller.augmented import augment
    from fmu_controller.problem import load_problem
    from fmu_controller.solver import Solver, SolveStatus, solve_formulation

    form = lmi.corollary1(augment(load_problem(CSTR)))
    for exc in (ValueError("Problem data contains NaN or Inf"), MemoryError(), OverflowError("x")):
        def boom(*_a, exc=exc, **_k):
            raise exc
        monkeypatch.setattr(cp.Problem, "solve", boom)
        out = solve_formulation(form, Solver.SCS)
        assert out.status is SolveStatus.FAILED
        assert type(exc).__name__ in out.message


def test_a_large_synthesis_is_announced_before_it_starts(caplog):
    """n = 60: 9858 unknowns, far more than a minute by the model; n = 10 (about 6 s measured) is not announced."""
    import logging

    from fmu_controller import lmi, synthesis
    from fmu_controller.augmented import augment
    from tests.support.problems import random_problem

    small = lmi.theorem2(augment(random_problem(10)))
    large = lmi.theorem2(augment(random_problem(60)))
    assert synthesis.predicted_seconds(small) < 10
    assert synthesis.predicted_seconds(large) > 60 * 10
    with caplog.at_level(logging.WARNING, logger="fmu_controller.synthesis"):
        synthesis._warn_if_slow(large, "a synthesis")
        synthesis._warn_if_slow(small, "a synthesis")
    warned = [r.getMessage() for r in caplog.records]
    assert len(warned) == 1 and "predicted to take about" in warned[0] and "9858 unknowns" in warned[0]


@pytest.mark.slow
def test_chua_network_nodes_are_bounded(cli, tmp_path):
    res = cli.run("build-plant", "chua_network", "--nodes", "100000", "-o", str(tmp_path / "x.fmu"))
    assert res.returncode == 2
    assert_one_line(res.stderr, "at most 500 nodes", "100000")
    assert not (tmp_path / "x.fmu").exists()


@pytest.mark.slow
def test_plant_delay_is_bounded_by_the_history_memory(cli, tmp_path):
    res = cli.run("build-plant", "cstr", "--param", "tau0=24990", "-o", str(tmp_path / "x.fmu"))
    assert res.returncode == 2
    assert_one_line(res.stderr, "tau0", "256 MiB", "expected tau0 + |tau1| <=")
    assert not (tmp_path / "x.fmu").exists()


def test_plant_fmu_refuses_a_delay_set_at_run_time_beyond_the_bound(cstr_fmu, open_fmu):
    """The same bound inside the FMU, for a start value a master sets: an error, doStep discarded."""
    h = open_fmu(cstr_fmu).init(tau0=24990.0)
    assert h.step_status(0.0, 0.01) == 2
    assert any("256 MiB" in m for _s, m in h.messages), h.messages
