"""The application layer of hinf-cosim: the ``hinf-cosim`` command line and the demos.

This package sits above the three library packages and is the only place that
wires them together:

* :mod:`fmu_controller` -- the method (unified model, LMIs, certificates) and
  the controller FMU, plus what every FMU build shares (:mod:`fmu_controller.fmi_build`)
  and the error root (:mod:`fmu_controller.errors`);
* :mod:`plant_fmus` -- plant definitions (true dynamics and unified-model form)
  and the plant and signal-source FMUs; builds on :mod:`fmu_controller`;
* :mod:`orchestrator` -- the fmpy-based master; imports neither of the others.

:mod:`hinf_cosim.cli` holds the entry point, :mod:`hinf_cosim.commands` one
module per subcommand, :mod:`hinf_cosim.demo` and :mod:`hinf_cosim.plant_demo`
the paper's example and the gallery plants end to end; :mod:`hinf_cosim.examples`
generates ``examples/*.toml`` (``python -m hinf_cosim.examples write`` / ``check``).
"""
