"""Issue 9, item 5: what the checks found in the Python-backed FMUs, fixed in ``fmi_build``.

* ``InitialUnknowns`` declare true ``dependencies``: before, none (= "every
  known"), so the controller's u seemed to depend on r and y at initialisation,
  a loop for an importer ordering the initialisation (u -> plant -> y -> u).
* Controllers and sources declare a ``DefaultExperiment`` (0 to 40 s, 1 ms: the paper's).
"""

from __future__ import annotations

from fmpy import read_model_description

from fmu_controller.fmi_build import validate_fmu


def _initial(path):
    md = read_model_description(str(path))
    return {u.variable.name: {d.name for d in u.dependencies} for u in md.initialUnknowns}, md


def test_controller_initial_unknowns_depend_on_their_inputs_only(controller_fmu):
    deps, _md = _initial(controller_fmu)
    inputs = {"x[1]", "x[2]", "r[1]", "y[1]"}
    assert deps["u[1]"] & inputs == {"x[1]", "x[2]"}
    assert deps["e[1]"] & inputs == {"y[1]"}
    for name in ("yr[1]", "xr[1]", "xr[2]"):
        assert deps[name] & inputs == set()
    assert {"K1[1,1]", "K2[1,2]", "xr0[1]"} <= deps["u[1]"]  # and on the parameters, as it truly may
    assert validate_fmu(controller_fmu) == []


def test_controller_and_sources_declare_a_default_experiment(controller_fmu, source_fmus):
    for path in [controller_fmu, *source_fmus.values()]:
        md = read_model_description(str(path))
        exp = md.defaultExperiment
        assert exp is not None, path
        assert (float(exp.startTime), float(exp.stopTime), float(exp.stepSize)) == (0.0, 40.0, 0.001)
        if path != controller_fmu:  # a source's y depends on its parameters at initialisation
            deps, _ = _initial(path)
            params = {v.name for v in md.modelVariables if v.causality == "parameter"}
            assert deps["y"] == params
        assert validate_fmu(path) == []
