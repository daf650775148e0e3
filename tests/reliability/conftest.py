"""Helpers of the reliability suite: the ``hinf-cosim`` executable, small loops, a slow-to-stop FMU."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

from tests.support.closed_form_fmus import _HEADER, declare_dependencies

HINF_COSIM = Path(sys.executable).with_name("hinf-cosim")

#: y = t; fmi2Terminate first creates the file ``started`` names, sleeps ``delay`` s, then appends
#: "<instance> terminated at t = ..." to ``trace``: a cleanup long enough to be interrupted on purpose.
SLOW_STOP = """
class OrchSlowStop(Fmi2Slave):
    def __init__(self, **kw):
        super().__init__(**kw)
        self.y = 0.0
        self.t = 0.0
        self.delay = 0.0
        self.started = ""
        self.trace = ""
        self.register_variable(Real("y", causality=Fmi2Causality.output))
        _param(self, "delay")
        _param(self, "started", String)
        _param(self, "trace", String)
    def do_step(self, t, h):
        self.t = t + h
        self.y = self.t
        return True
    def terminate(self):
        import time
        if self.started:
            open(self.started, "w").close()
        end = time.monotonic() + self.delay
        while time.monotonic() < end:
            time.sleep(0.01)
        if self.trace:
            with open(self.trace, "a") as fh:
                fh.write(f"{self.instance_name} terminated at t = {self.t:g}\\n")
"""


@pytest.fixture(scope="session")
def slow_stop_fmu(tmp_path_factory) -> Path:
    from pythonfmu.builder import FmuBuilder

    dest = tmp_path_factory.mktemp("slow_stop")
    script = dest / "OrchSlowStop.py"
    script.write_text(textwrap.dedent(_HEADER) + textwrap.dedent(SLOW_STOP), encoding="utf-8")
    fmu = Path(FmuBuilder.build_FMU(script, dest=dest))
    declare_dependencies(fmu, {"y": ()})
    return fmu


def loop_system(path: Path, fmus: dict, slow_stop: Path, *, stop: float = 400.0, step: float = 0.001,
                delay: float = 0.0) -> Path:
    """const -> integrator (int.y = t exactly) beside a slow-stopping FMU; traces in path's directory."""
    d = path.parent
    path.write_text(f"""
connections = ["c.y -> int.u"]
[simulation]
stop = {stop}
step = {step}
[fmus.c]
path = "{fmus['OrchConst']}"
[fmus.int]
path = "{fmus['OrchIntegrator']}"
[fmus.slow]
path = "{slow_stop}"
start = {{ delay = {delay}, started = "{d / 'terminating'}", trace = "{d / 'trace.txt'}" }}
[metrics]
error = ["int.y"]
""", encoding="utf-8")
    return path


class Cli:
    """``hinf-cosim`` in a subprocess with its own TMPDIR (to see the extracted FMU directories)."""

    def __init__(self, tmp: Path):
        self.tmpdir = tmp / "tmpdir"
        self.tmpdir.mkdir()
        self.env = {**os.environ, "TMPDIR": str(self.tmpdir), "PYTHONUNBUFFERED": "1"}

    def start(self, *args: str, cwd: Path | None = None) -> subprocess.Popen:
        return subprocess.Popen([str(HINF_COSIM), *args], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                text=True, env=self.env, cwd=cwd)

    def run(self, *args: str, timeout: float = 120, cwd: Path | None = None) -> subprocess.CompletedProcess:
        return subprocess.run([str(HINF_COSIM), *args], capture_output=True, text=True, env=self.env,
                              timeout=timeout, cwd=cwd)

    def extracted(self) -> list[str]:
        """FMU directories the master extracted and did not remove."""
        return sorted(p.name for p in self.tmpdir.iterdir() if p.name.startswith("hinf-cosim-"))


@pytest.fixture
def cli(tmp_path) -> Cli:
    return Cli(tmp_path)


def wait_running(out: Path, proc: subprocess.Popen, timeout: float = 60.0) -> dict:
    """Wait until summary.json says "running" and a first row is on disk."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        assert proc.poll() is None, proc.communicate()
        try:
            summary = json.loads((out / "summary.json").read_text())
        except (OSError, ValueError):
            summary = None
        if summary and summary["status"] == "running" and (out / "results.csv").stat().st_size > 0:
            return summary
        time.sleep(0.02)
    raise AssertionError("the run did not start")


def assert_one_line(err: str, *fragments: str) -> str:
    """stderr holds no traceback and exactly one line of the command's own (``hinf-cosim ...``), which
    carries every fragment (log lines, ``WARNING name: ...``, may surround it); returns that line."""
    assert "Traceback" not in err, err
    own = [line for line in err.splitlines() if line.startswith("hinf-cosim ")]
    assert len(own) == 1, err
    for f in fragments:
        assert f in own[0], (f, err)
    return own[0]
