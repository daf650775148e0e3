"""Checks of native FMUs (``hinf-cosim validate``): sources present, libc/libm only, loads without Python.

An FMU counts as native when it has a binary and no pythonfmu
``resources/slavemodule.txt``.  For it :func:`native_problems` checks

* every source file the modelDescription (FMI 2.0 ``SourceFiles``) or
  ``sources/buildDescription.xml`` (FMI 3.0) names is in ``sources/``;
* the binary for this platform is there, and (``readelf -d``) needs no shared
  library but libc and libm and no Python symbol;
* it loads and instantiates, with a NULL resource location, in a subprocess
  started with ``env -i PATH=/usr/bin:/bin`` (a small loader compiled with
  ``$CC`` / ``cc``): no libpython, no PYTHONHOME, nothing preloaded.

A check that cannot run here (no readelf, no C compiler, another platform) is
logged at warning level and skipped; it is not reported as a problem of the FMU.
"""

from __future__ import annotations

import logging
import shutil
import subprocess
import tempfile
import zipfile
from pathlib import Path
from xml.etree import ElementTree as ET

from fmu_controller.errors import BuildError, InputError
from fmu_controller.native.build import CFLAGS, FmiVersion, find_compiler, platform_tuple, template

__all__ = ["is_native", "native_problems", "ALLOWED_LIBRARIES"]

logger = logging.getLogger(__name__)

#: Shared libraries a native FMU may need (glibc names; the dynamic loader itself is always allowed).
ALLOWED_LIBRARIES = frozenset({"libc.so.6", "libm.so.6"})
CLEAN_ENV = {"PATH": "/usr/bin:/bin"}


def is_native(names: set[str]) -> bool:
    """Whether an FMU with these archive members is native (a binary, no pythonfmu script)."""
    return "resources/slavemodule.txt" not in names and any(n.startswith("binaries/") for n in names)


def _declared_sources(z: zipfile.ZipFile, root: ET.Element, names: set[str]) -> list[str]:
    if root.get("fmiVersion", "").startswith("3"):
        if "sources/buildDescription.xml" not in names:
            return []
        build = ET.fromstring(z.read("sources/buildDescription.xml"))
        return [el.get("name", "") for el in build.iter("SourceFile")]
    return [el.get("name", "") for el in root.findall("CoSimulation/SourceFiles/File")]


def _linked_problems(binary: Path) -> list[str]:
    readelf = shutil.which("readelf")
    if readelf is None:
        logger.warning("readelf not found: the linked libraries of %s are not checked", binary.name)
        return []
    dyn = subprocess.run([readelf, "-d", str(binary)], capture_output=True, text=True, check=False).stdout
    needed = sorted(line.split("[", 1)[1].split("]", 1)[0] for line in dyn.splitlines() if "(NEEDED)" in line)
    problems = []
    extra = [lib for lib in needed if lib not in ALLOWED_LIBRARIES and not lib.startswith("ld-linux")]
    if extra:
        problems.append(f"The binary {binary.name} needs {', '.join(extra)}; expected libc and libm only.")
    syms = subprocess.run([readelf, "--dyn-syms", "-W", str(binary)], capture_output=True, text=True,
                          check=False).stdout
    python = sorted({
        parts[7].split("@")[0] for parts in (line.split() for line in syms.splitlines())
        if len(parts) >= 8 and parts[6] == "UND" and parts[7].lstrip("_").startswith("Py")
    })
    if python:
        problems.append(f"The binary {binary.name} needs Python symbols ({', '.join(python[:5])}); "
                        "expected none (no Python at run time).")
    return problems


def _load_problems(binary: Path, version: FmiVersion, token: str, tmp: Path) -> list[str]:
    try:
        cc = find_compiler()
    except InputError as exc:
        logger.warning("the load check of %s is skipped: %s", binary.name, exc)
        return []
    src = tmp / "loader.c"
    src.write_text(template("loader.c"), encoding="utf-8")
    exe = tmp / "loader"
    flags = [f for f in CFLAGS if f not in ("-shared", "-fPIC")]
    proc = subprocess.run([*cc, *flags, "-o", str(exe), str(src), "-ldl"], capture_output=True, text=True,
                          check=False)
    if proc.returncode != 0:
        logger.warning("the load check of %s is skipped: the loader does not compile: %s", binary.name,
                       proc.stderr.strip()[:500])
        return []
    try:
        run = subprocess.run([str(exe), str(binary), "3" if version is FmiVersion.FMI3 else "2", token],
                             env=CLEAN_ENV, capture_output=True, text=True, timeout=60, check=False)
    except subprocess.TimeoutExpired:
        return [f"The binary {binary.name} did not load within 60 s in a process without Python."]
    if run.returncode != 0 or run.stdout.strip() != "OK":
        detail = (run.stdout.strip() + " " + run.stderr.strip()).strip()
        return [f"The binary {binary.name} does not load and instantiate in a process without Python "
                f"(env -i PATH=/usr/bin:/bin, NULL resource location): {detail or f'exit {run.returncode}'}"]
    return []


def native_problems(path: str | Path) -> list[str]:
    """Problems of the native FMU at ``path`` (empty: clean, or not a native FMU)."""
    path = Path(path)
    problems: list[str] = []
    with zipfile.ZipFile(path) as z:
        names = set(z.namelist())
        if not is_native(names):
            return []
        root = ET.fromstring(z.read("modelDescription.xml"))
        version = FmiVersion.FMI3 if root.get("fmiVersion", "").startswith("3") else FmiVersion.FMI2
        cs = root.find("CoSimulation")
        if cs is None:
            return ["A native FMU without a CoSimulation element; expected a co-simulation FMU."]
        ident = cs.get("modelIdentifier", "")
        declared = _declared_sources(z, root, names)
        if not declared:
            problems.append("No source files are declared (FMI 2.0 SourceFiles, FMI 3.0 sources/buildDescription.xml); "
                            "expected the C source so the binary can be rebuilt on other platforms.")
        for name in declared:
            if f"sources/{name}" not in names:
                problems.append(f"Source file {name} is declared but sources/{name} is missing.")
        try:
            subdir, suffix = platform_tuple(version)
        except BuildError as exc:
            logger.warning("the binary of %s is not checked: %s", path.name, exc)
            return problems
        member = f"binaries/{subdir}/{ident}{suffix}"
        if member not in names:
            problems.append(f"No binary for this platform: {member} is missing.")
            return problems
        token = root.get("instantiationToken" if version is FmiVersion.FMI3 else "guid", "")
        with tempfile.TemporaryDirectory(prefix="hinf_native_check_") as tmp:
            tmp_dir = Path(tmp)
            binary = tmp_dir / f"{ident}{suffix}"
            binary.write_bytes(z.read(member))
            if suffix == ".so":
                problems += _linked_problems(binary)
            problems += _load_problems(binary, version, token, tmp_dir)
    return problems
