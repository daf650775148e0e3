"""Registry of plant definitions: name -> :class:`~plant_fmus.definition.PlantDefinition`.

Entries are ``"module:attribute"`` strings imported on first use, so adding a
plant is one line here plus its module, and importing this registry imports no
plant.

A plant whose *structure* has a size (the network's number of nodes changes
the number of states, so it cannot be an FMU parameter) is also listed in
:data:`SIZED` with the factory that makes the definition for a given size:
``get_plant("chua_network", size=5)``.

A plant module may define ``demo_reference() -> dict``, the closed-loop
scenario of ``hinf-cosim demo --plant NAME`` (:func:`demo_scenario`).  Its keys
(plain data; :mod:`hinf_cosim.plant_demo` reads them):

``tracking``
    reference model ``Ar``, ``Br``, ``Cr`` and design ``T``, ``k``, optional
    ``gamma``.  ``Cr`` is the row of ONE output and ``T`` a scalar weight: every
    plant output tracks the same reference, so the problem stacks ``Cr`` l times
    and uses ``T I_l``; ``examples/<plant>.toml`` is generated from it
    (``python -m hinf_cosim.examples write``; a test fails when the file drifts).
    The paper's reference model and design data are ``fmu_controller.paper.tracking()``.
``nonlinearity``
    one line for the gallery table.
``reference``
    source ``kind`` and ``params`` of :class:`plant_fmus.sources.SourceSpec`.
``noise``
    ``amplitude`` and ``period`` of the uniform noise on every disturbance input.
``stop``, ``step``, ``transient``
    horizon, communication step, and the seconds left out of the
    "after transient" metrics.
``plant_start``
    start values of the plant FMU.
``region``
    ``{"plant.x[i]": [low, high]}`` boxes the run reports on.
"""

from __future__ import annotations

import importlib
import operator

from fmu_controller.errors import InputError
from plant_fmus.definition import PlantDefinition

__all__ = ["PLANTS", "SIZED", "plant_names", "get_plant", "size_option", "default_size", "demo_scenario"]

#: name -> "module:attribute" of its PlantDefinition.
PLANTS: dict[str, str] = {
    "cstr": "plant_fmus.cstr:CSTR",
    "manipulator": "plant_fmus.manipulator:MANIPULATOR",
    "chua": "plant_fmus.chua:CHUA",
    "chua_network": "plant_fmus.chua_network:CHUA_NETWORK",
    "grn": "plant_fmus.grn:GRN",
}

#: Plants with a structural size: name -> (what the size counts, "module:factory", default size);
#: ``factory(size) -> PlantDefinition``; the registered definition is ``factory(default size)``.
SIZED: dict[str, tuple[str, str, int]] = {
    "chua_network": ("nodes", "plant_fmus.chua_network:make_chua_network", 3),
}


def plant_names() -> tuple[str, ...]:
    """Registered plant names, sorted."""
    return tuple(sorted(PLANTS))


def _load(target: str):
    module_name, attr = target.split(":")
    return getattr(importlib.import_module(module_name), attr)


def _check_name(name: str) -> str:
    if name not in PLANTS:
        raise InputError(f"unknown plant {name!r}; expected one of {', '.join(plant_names())}")
    return PLANTS[name]


def size_option(name: str) -> str | None:
    """What the structural size of plant ``name`` counts (e.g. ``"nodes"``), or None if it has none."""
    _check_name(name)
    return SIZED[name][0] if name in SIZED else None


def default_size(name: str) -> int | None:
    """The structural size of the registered definition of ``name`` (None: the plant has none)."""
    _check_name(name)
    return SIZED[name][2] if name in SIZED else None


def get_plant(name: str, size: int | None = None) -> PlantDefinition:
    """The definition registered as ``name``.

    Parameters
    ----------
    name
        Registered plant name.
    size
        Structural size for plants listed in :data:`SIZED` (``chua_network``:
        the number of nodes N, n = 3N states); None gives the registered
        definition (default size).

    Raises
    ------
    InputError
        If there is no such plant (the message lists the valid names), or a
        size is given for a plant without one, or the size is not valid.
    """
    target = _check_name(name)
    if size is not None:
        if name not in SIZED:
            sized = ", ".join(f"{k} ({v[0]})" for k, v in sorted(SIZED.items()))
            raise InputError(f"plant {name!r} has no structural size; only {sized} take one, got size {size!r}")
        try:
            count = operator.index(size)
        except TypeError:
            count = 0
        if isinstance(size, bool) or count < 1:
            raise InputError(f"{name}: expected a number of {SIZED[name][0]} >= 1 (an integer), got {size!r}")
        target = SIZED[name][1]
        definition = _load(target)(count)
    else:
        definition = _load(target)
    if not isinstance(definition, PlantDefinition):
        raise TypeError(f"{target} is not a PlantDefinition")
    return definition


def demo_scenario(name: str) -> dict:
    """The closed-loop demo scenario of plant ``name``: its module's ``demo_reference()``.

    Raises
    ------
    InputError
        If there is no such plant or its module defines no demo scenario.
    """
    module_name = _check_name(name).split(":")[0]
    fn = getattr(importlib.import_module(module_name), "demo_reference", None)
    if fn is None:
        with_demo = [p for p in plant_names()
                     if hasattr(importlib.import_module(PLANTS[p].split(":")[0]), "demo_reference")]
        raise InputError(f"plant {name!r} has no demo scenario (demo_reference() in {module_name}); "
                         f"plants with one: {', '.join(with_demo)}")
    return fn()
