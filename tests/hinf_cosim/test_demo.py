"""``hinf-cosim demo`` end to end on a short horizon: every artefact it promises is written."""

from __future__ import annotations

import json

import numpy as np
import pytest

from hinf_cosim.cli import main
from orchestrator import read_csv

RUNS = [f"k{k}-{g}-{r}" for k in (8, 15) for g in ("designed", "optimal", "paper") for r in ("sine", "staircase")]
pytestmark = pytest.mark.slow  # every test reads the one demo run (about 9 s: synthesis, 12 co-simulations, plots)


@pytest.fixture(scope="module")
def demo(tmp_path_factory):
    cwd = tmp_path_factory.mktemp("demo_cwd")
    with pytest.MonkeyPatch.context() as mp:
        mp.chdir(cwd)
        code = main(["demo", "--stop", "1.0", "--step", "0.002"])
    return cwd, code


def test_demo_writes_into_the_working_directory_and_succeeds(demo, capsys):
    cwd, code = demo
    assert code == 0
    assert (cwd / "hinf-cosim-demo").is_dir()


@pytest.mark.parametrize("name", [
    "report.md", "metrics.md", "metrics.json", "certification.md", "certification.json", "synthesis.json",
    "demo.json", "fig2_sine_output.png", "fig3_sine_error.png", "fig4_staircase_output.png",
    "fig5_staircase_error.png", "paper_gains_comparison.png", "fmus/cstr.fmu", "fmus/sine.fmu",
    "fmus/staircase.fmu", "fmus/noise.fmu", "controllers/k8-designed.json", "fmus/controller-k15-paper.fmu",
])
def test_demo_artefact(demo, name):
    path = demo[0] / "hinf-cosim-demo" / name
    assert path.is_file() and path.stat().st_size > 0, name


def test_every_run_has_its_system_file_and_results(demo):
    out = demo[0] / "hinf-cosim-demo"
    metrics = json.loads((out / "metrics.json").read_text())
    assert [r["run"] for r in metrics] == RUNS
    for run in metrics:
        d = out / "runs" / run["run"]
        for name in ("system.toml", "results.csv", "summary.json", "signals.png", "errors.png"):
            assert (d / name).is_file(), (run["run"], name)
        assert run["status"] == "completed"
        names, data = read_csv(d / "results.csv")
        assert data[-1, 0] == pytest.approx(1.0) and "ctrl.e[1]" in names
        assert run["metrics"]["signals"]["ctrl.e[1]"]["rms"] > 0


def test_designed_gains_certify_no_worse_than_designed(demo):
    """Theorem 2 at gamma implies Theorem 1 at a level no larger (SPEC.md section 5)."""
    controllers = json.loads((demo[0] / "hinf-cosim-demo" / "synthesis.json").read_text())
    assert len(controllers) == 6
    for c in controllers:
        if c["gains"] != "paper":
            assert c["status"] == "certified"
            assert c["gamma_certified"] <= c["gamma_design"] * (1 + 1e-6)
    cert = json.loads((demo[0] / "hinf-cosim-demo" / "certification.json").read_text())
    assert [r["k"] for r in cert] == [8, 15]
    assert all(isinstance(r["certified_at_gamma"], bool) for r in cert)


def test_a_demo_system_file_reruns(demo, tmp_path):
    out = demo[0] / "hinf-cosim-demo"
    run = out / "runs" / "k8-paper-sine"
    assert main(["run", str(run / "system.toml"), "-o", str(tmp_path / "again"), "--no-plots"]) == 0
    _, a = read_csv(run / "results.csv")
    _, b = read_csv(tmp_path / "again" / "results.csv")
    np.testing.assert_array_equal(a, b)  # same FMUs, same noise seed: the same run


def test_demo_native_controller_reproduces_the_python_backed_loop(demo):
    """The k = 8 design exported both ways; its sine loop rerun with native FMUs agrees sample by sample.

    The bound (1e-11 relative + 1e-12 of the signal's size) is the demo's own, from the 12 digits of
    results.csv; here it is re-applied to the two files, so a demo that claimed agreement wrongly fails.
    """
    from tests.support.c_host import compiler

    out = demo[0] / "hinf-cosim-demo"
    native = json.loads((out / "demo.json").read_text())["native"]
    if compiler() is None:
        assert "skipped" in native and "CC" in native["skipped"]
        pytest.skip("no C compiler: the demo skips the native comparison, as checked")
    assert (out / "fmus" / "controller-k8-designed-native.fmu").is_file()
    assert native["agree"] is True and native["compared_with"] == "k8-designed-sine"
    names_py, py = read_csv(out / "runs" / "k8-designed-sine" / "results.csv")
    names_c, c = read_csv(out / native["dir"] / "results.csv")
    assert names_py == names_c and py.shape == c.shape
    for j, name in enumerate(names_py):
        bound = 1e-11 * np.abs(py[:, j]) + 1e-12 * max(1.0, np.max(np.abs(py[:, j])))
        assert np.all(np.abs(py[:, j] - c[:, j]) <= bound), name
    assert "## Native FMUs" in (out / "report.md").read_text()
