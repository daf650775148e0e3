"""The plant side of the loop: plant definitions and their FMUs, and the signal sources that drive them.

* :mod:`~plant_fmus.definition` -- what a plant is: true dynamics (a kernel), its
  unified-model form (:class:`fmu_controller.model.UnifiedModel`), parameters, delay profiles;
* one small module per plant: :mod:`~plant_fmus.cstr` (the paper's example),
  :mod:`~plant_fmus.manipulator`, :mod:`~plant_fmus.chua`, :mod:`~plant_fmus.chua_network`,
  :mod:`~plant_fmus.grn`; :mod:`~plant_fmus.plants` is their registry;
* :mod:`~plant_fmus.build` -- a plant definition as a Python-backed FMU with an internal
  delay buffer (runtime template ``runtime/plant_slave.py``);
* :mod:`~plant_fmus.sources` -- reference and noise source FMUs (``runtime/source_slave.py``).

Builds on :mod:`fmu_controller` (model, errors, the FMU builder); never on the orchestrator.
"""
