"""The output-directory policy (hinf_cosim.outputs), in process: what counts as an earlier output, what is refused."""

from __future__ import annotations

import json

import pytest

from fmu_controller.errors import InputError
from hinf_cosim.outputs import MARKER, check_output_dir, check_output_file, is_previous_output


def test_new_and_empty_directories_pass_and_nothing_is_created(tmp_path):
    target = check_output_dir(tmp_path / "a" / "b")
    assert not (tmp_path / "a").exists() and not target.exists
    assert target.prepare() == tmp_path / "a" / "b"
    assert (tmp_path / "a" / "b" / MARKER).is_file()
    empty = tmp_path / "empty"
    empty.mkdir()
    assert check_output_dir(empty).exists
    assert list(empty.iterdir()) == []  # the probe file is gone


@pytest.mark.parametrize("name,content,previous", [
    (MARKER, "", MARKER),
    ("summary.json", json.dumps({"format": "hinf-cosim-run", "status": "running"}), "summary.json"),
    ("demo.json", json.dumps({"format": "hinf-cosim-demo"}), "demo.json"),
    ("summary.json", json.dumps({"format": "something-else"}), None),
    ("summary.json", "not json", None),
])
def test_what_counts_as_an_earlier_output(tmp_path, name, content, previous):
    (tmp_path / name).write_text(content)
    assert is_previous_output(tmp_path) == previous


def test_earlier_output_replaced_whole_only_with_overwrite(tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    (out / MARKER).write_text("")
    (out / "old.png").write_text("x")
    (out / "runs").mkdir()
    (out / "runs" / "a.csv").write_text("x")
    outside = tmp_path / "outside.txt"
    outside.write_text("keep")
    (out / "link").symlink_to(outside)
    with pytest.raises(InputError, match="pass --overwrite"):
        check_output_dir(out)
    check_output_dir(out, overwrite=True).prepare()
    assert sorted(p.name for p in out.iterdir()) == [MARKER]
    assert outside.read_text() == "keep"


def test_overwrite_refused_when_an_input_is_inside(tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    (out / MARKER).write_text("")
    (out / "system.toml").write_text("")
    with pytest.raises(InputError, match="would delete this command's input"):
        check_output_dir(out, overwrite=True, protect=[out / "system.toml"])


def test_refusals(tmp_path):
    afile = tmp_path / "afile"
    afile.write_text("x")
    link = tmp_path / "link"
    link.symlink_to(tmp_path)
    busy = tmp_path / "busy"
    busy.mkdir()
    (busy / "notes.txt").write_text("x")
    cases = [
        (afile, "exists and is not a directory"),
        (afile / "x", "is not a directory"),
        (link, "is a symlink"),
        (busy, "is not empty and holds no earlier hinf-cosim output"),
        ("", "expected a directory name"),
    ]
    for path, message in cases:
        with pytest.raises(InputError, match=message):
            check_output_dir(path, overwrite=True)


def test_output_files(tmp_path):
    assert check_output_file(None) is None
    assert check_output_file(tmp_path / "c.json") == tmp_path / "c.json"
    (tmp_path / "target.json").write_text("{}")
    (tmp_path / "link.json").symlink_to(tmp_path / "target.json")
    for path, message in [
        (tmp_path, "is a directory"),
        (tmp_path / "link.json", "is a symlink"),
        (tmp_path / "missing" / "c.json", "does not exist"),
        (tmp_path / "target.json" / "c.json", "is not a directory"),
        ("/proc/c.json", "cannot write in /proc"),
    ]:
        with pytest.raises(InputError, match=message):
            check_output_file(path)
