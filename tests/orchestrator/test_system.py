"""System files: parsing, and validation messages that name the broken entry."""

from __future__ import annotations

from pathlib import Path

import pytest

from orchestrator import (
    Algorithm,
    FmuFileError,
    Master,
    SystemFileError,
    load_system,
    parse_system,
    system_to_toml,
)
import tomllib


def write(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "system.toml"
    path.write_text(text, encoding="utf-8")
    return path


def base(orch_fmus, connections='["src.y -> g.u"]', g_start="", src_start="", extra="", sim=""):
    return f"""
connections = {connections}
{extra}
[simulation]
stop = 1.0
step = 0.1
{sim}
[fmus.src]
path = "{orch_fmus['OrchRamp']}"
{src_start}
[fmus.g]
path = "{orch_fmus['OrchGain']}"
{g_start}
"""


def test_a_good_file_parses(tmp_path, orch_fmus):
    spec = load_system(write(tmp_path, base(orch_fmus, sim='algorithm = "jacobi"')))
    assert [f.name for f in spec.fmus] == ["src", "g"]
    assert str(spec.connections[0]) == "src.y -> g.u"
    assert spec.simulation.algorithm is Algorithm.JACOBI
    assert spec.simulation.n_steps == 10


def test_paths_are_relative_to_the_file(tmp_path, orch_fmus):
    fmu = orch_fmus["OrchConst"]
    (tmp_path / "sub").mkdir()
    link = tmp_path / "sub" / "c.fmu"
    link.write_bytes(fmu.read_bytes())
    path = tmp_path / "sub" / "s.toml"
    path.write_text('[simulation]\nstop = 1.0\nstep = 0.5\n[fmus.c]\npath = "c.fmu"\n')
    assert load_system(path).fmus[0].path == link.resolve()


def test_round_trip_through_toml(tmp_path, orch_fmus):
    text = base(orch_fmus, g_start='start = { k = 2.0, n = 3, enabled = false, label = "a b" }',
                extra='log = ["g.y"]') + """
[metrics]
error = ["g.y"]
reference = ["src.y"]
T = 0.01
k = 8
gamma_certified = 0.5
transient = 0.2
region = { "src.y" = [0.0, 2.0] }
"""
    spec = load_system(write(tmp_path, text))
    again = parse_system(tomllib.loads(system_to_toml(spec, relative_to=tmp_path)), base_dir=tmp_path)
    assert again == spec


@pytest.mark.parametrize(("T", "written"), [
    ("0.01", "T = 0.01"),                              # T I: a number
    ("[0.01, 0.02]", "T = [0.01, 0.02]"),              # diagonal: its entries
    ("[[2.0, 0.5], [0.5, 1.0]]", "T = [[2.0, 0.5], [0.5, 1.0]]"),  # full: the matrix
])
def test_the_writer_keeps_comments_and_the_shortest_weight(tmp_path, orch_fmus, T, written):
    text = base(orch_fmus, connections='["src.y -> g.u"]', extra='log = ["g.y", "src.y"]') + f"""
[metrics]
error = ["g.y", "src.y"]
T = {T}
"""
    spec = load_system(write(tmp_path, text))
    out = system_to_toml(spec, relative_to=tmp_path, comment="first line\nsecond line")
    assert out.startswith("# first line\n# second line\nconnections = [")
    assert written in out.splitlines()
    assert parse_system(tomllib.loads(out), base_dir=tmp_path) == spec


BAD_FILES = [
    # (what, overrides for base(), expected fragments of the message)
    ("unknown top-level key", dict(extra="conections = []"), ["unknown key 'conections'", "connections"]),
    ("unknown simulation key", dict(sim="stepsize = 0.1"), ["simulation", "unknown key 'stepsize'"]),
    ("unknown fmu key", dict(g_start='paht = "x"'), ["fmus.g", "unknown key 'paht'", "path"]),
    ("unknown instance", dict(connections='["src.y -> gain.u"]'), ["connections[0]", "unknown instance 'gain'"]),
    ("bad connection syntax", dict(connections='["src.y => g.u"]'), ["connections[0]", "instance.output -> instance.input"]),
    ("bad algorithm", dict(sim='algorithm = "newton"'), ["simulation.algorithm", "'gauss-seidel'", "'newton'"]),
]


@pytest.mark.parametrize("what,kw,fragments", BAD_FILES, ids=[b[0] for b in BAD_FILES])
def test_bad_file_names_the_entry(tmp_path, orch_fmus, what, kw, fragments):
    path = write(tmp_path, base(orch_fmus, **kw))
    with pytest.raises(SystemFileError) as info:
        Master(load_system(path))
    msg = str(info.value)
    assert str(path) in msg
    for fragment in fragments:
        assert fragment in msg, msg


VALIDATION = [
    ("unknown variable", dict(connections='["src.yy -> g.u"]'), ["connections[0]", "no variable 'yy'", "did you mean 'y'"]),
    ("output to output", dict(connections='["src.y -> g.y"]'), ["causality mismatch", "g.y is an output", "expected an input"]),
    ("input as source", dict(connections='["g.u -> src.a"]', g_start="start = { u = 0.0 }"),
     ["causality mismatch", "g.u is an input", "expected an output"]),
    ("type mismatch", dict(connections='["g.count -> g.u"]'), ["type mismatch", "g.count is Integer", "g.u is Real"]),
    ("driven twice", dict(connections='["src.y -> g.u", "g.y -> g.u"]'), ["connections[1]", "driven twice", "connections[0]"]),
    ("unconnected input", dict(connections="[]"), ["fmus.g", "input 'u' is not connected", "fmus.g.start.u"]),
    ("start of unknown variable", dict(g_start="start = { kk = 1.0 }"), ["fmus.g.start.kk", "no variable 'kk'", "did you mean 'k'"]),
    ("start of an output", dict(g_start="start = { y = 1.0 }"), ["fmus.g.start.y", "an output"]),
    ("start of wrong type", dict(g_start="start = { n = 1.5 }"), ["fmus.g.start.n", "type mismatch", "Integer"]),
    ("start of a connected input", dict(g_start="start = { u = 1.0 }"), ["fmus.g.start.u", "is connected"]),
    ("unknown log variable", dict(extra='log = ["g.z"]'), ["log entry 'g.z'", "no variable 'z'"]),
]


@pytest.mark.parametrize("what,kw,fragments", VALIDATION, ids=[v[0] for v in VALIDATION])
def test_validation_against_the_fmus_names_the_entry(tmp_path, orch_fmus, what, kw, fragments):
    spec = load_system(write(tmp_path, base(orch_fmus, **kw)))
    with pytest.raises(SystemFileError) as info:
        Master(spec)
    msg = str(info.value)
    for fragment in fragments:
        assert fragment in msg, msg


def test_duplicate_instance_names(tmp_path, orch_fmus):
    text = base(orch_fmus) + f'\n[fmus.g]\npath = "{orch_fmus["OrchGain"]}"\n'
    with pytest.raises(SystemFileError, match=r"duplicate instance name 'g'.*lines \d+ and \d+"):
        load_system(write(tmp_path, text))


def test_missing_fmu_file(tmp_path, orch_fmus):
    text = base(orch_fmus).replace(str(orch_fmus["OrchGain"]), "nowhere/gain.fmu")
    with pytest.raises(FmuFileError, match=r"fmus\.g\.path: FMU file not found: .*nowhere/gain\.fmu"):
        load_system(write(tmp_path, text))


def test_not_an_fmu(tmp_path, orch_fmus):
    junk = tmp_path / "junk.fmu"
    junk.write_text("not a zip")
    text = base(orch_fmus).replace(str(orch_fmus["OrchGain"]), str(junk))
    with pytest.raises(FmuFileError, match=r"fmus\.g\.path: .*not a readable FMU"):
        Master(load_system(write(tmp_path, text)))


def test_invalid_toml(tmp_path):
    with pytest.raises(SystemFileError, match="not valid TOML"):
        load_system(write(tmp_path, "[simulation\nstop = 1"))


def test_missing_system_file(tmp_path):
    with pytest.raises(SystemFileError, match="system file not found"):
        load_system(tmp_path / "none.toml")


@pytest.mark.parametrize("sim,fragment", [
    ("stop = 0.0\nstep = 0.1", "simulation.stop: expected a time after start"),
    ("stop = 1.0\nstep = -0.1", "simulation.step: expected a positive"),
    ("stop = 1.0\nstep = 2.0", "simulation.step: expected at most"),
    ("stop = 1.0", "simulation.step: missing"),
    ('stop = "1"\nstep = 0.1', "simulation.stop: expected a finite number"),
])
def test_bad_simulation(tmp_path, orch_fmus, sim, fragment):
    text = f'[simulation]\n{sim}\n[fmus.c]\npath = "{orch_fmus["OrchConst"]}"\n'
    with pytest.raises(SystemFileError, match=fragment):
        load_system(write(tmp_path, text))


@pytest.mark.parametrize("metrics,fragment", [
    ('reference = ["src.y"]', "metrics.error: missing"),
    ('error = ["g.y"]\nreference = ["src.y"]', "metrics.k: missing"),
    ('error = ["g.y"]\nT = [[1.0, 0.0]]', r"metrics.T: expected a 1x1 matrix"),
    ('error = ["g.y"]\nT = -1.0', "metrics.T: expected a symmetric positive definite"),
    ('error = ["g.y"]\ntransient = 5.0', "metrics.transient: expected 0 <= transient < stop - start = 1"),
    ('error = ["g.y"]\nregion = { "g.y" = [2.0, 1.0] }', "expected low < high"),
    ('error = ["g.y"]\ngamma = 1.0', "metrics: unknown key 'gamma'"),
])
def test_bad_metrics(tmp_path, orch_fmus, metrics, fragment):
    with pytest.raises(SystemFileError, match=fragment):
        load_system(write(tmp_path, base(orch_fmus) + "\n[metrics]\n" + metrics + "\n"))


def test_overrides_are_validated(tmp_path, orch_fmus):
    spec = load_system(write(tmp_path, base(orch_fmus)))
    assert spec.with_simulation(stop=2.0, step=0.5).simulation.n_steps == 4
    with pytest.raises(SystemFileError, match="simulation.step"):
        spec.with_simulation(step=0.0)
