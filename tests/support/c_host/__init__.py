"""The tests' native FMI 2.0 host (``host.c``): compile it, run it in a clean environment.

The host is compiled by the test that needs it with ``$CC`` (else ``cc``) and
run with ``env -i PATH=/usr/bin:/bin``: no Python, no PYTHONHOME, no
LD_PRELOAD, so an FMU that needs libpython fails to load in it.
"""

from __future__ import annotations

import os
import shlex
import shutil
import subprocess
import zipfile
from dataclasses import dataclass
from pathlib import Path
from xml.etree import ElementTree as ET

HOST_SOURCE = Path(__file__).with_name("host.c")
CLEAN_ENV = {"PATH": "/usr/bin:/bin"}


def compiler() -> list[str] | None:
    """``$CC`` or ``cc`` as an argv, or None when there is none."""
    cc = os.environ.get("CC", "").strip()
    argv = shlex.split(cc) if cc else ["cc"]
    return argv if shutil.which(argv[0]) else None


def build_host(out_dir: Path) -> Path:
    """Compile host.c into ``out_dir/host`` and return its path."""
    exe = Path(out_dir) / "host"
    argv = [*compiler(), "-std=c99", "-O2", "-Wall", "-o", str(exe), str(HOST_SOURCE), "-ldl", "-lm"]
    subprocess.run(argv, check=True, capture_output=True, text=True)
    return exe


@dataclass(frozen=True)
class ExtractedFmu:
    """An FMU unpacked for the host: its binary, GUID and value references by name."""

    binary: Path
    guid: str
    vr: dict[str, int]


def extract_fmu(fmu: Path, out_dir: Path) -> ExtractedFmu:
    """Unzip ``fmu`` into ``out_dir`` and read what the host needs."""
    out_dir = Path(out_dir)
    with zipfile.ZipFile(fmu) as z:
        z.extractall(out_dir)
    root = ET.parse(out_dir / "modelDescription.xml").getroot()
    ident = root.find("CoSimulation").get("modelIdentifier")
    vr = {sv.get("name"): int(sv.get("valueReference")) for sv in root.iter("ScalarVariable")}
    return ExtractedFmu(out_dir / "binaries" / "linux64" / f"{ident}.so", root.get("guid"), vr)


def run_host(host: Path, *args: str | int | Path, env: dict[str, str] | None = None,
             timeout: float = 120.0) -> subprocess.CompletedProcess:
    """Run the host with a clean environment (or ``env``); never raises on its exit status."""
    return subprocess.run([str(host), *map(str, args)], env=CLEAN_ENV if env is None else env,
                          capture_output=True, text=True, timeout=timeout, check=False)


def parse(stdout: str, kind: str) -> dict[str, str]:
    """The ``CHECK``/``RESULT`` lines of the host's stdout as ``{name: value}``."""
    out = {}
    for line in stdout.splitlines():
        parts = line.split(maxsplit=2)
        if len(parts) == 3 and parts[0] == kind:
            out[parts[1]] = parts[2]
    return out
