"""The method and the controller FMU -- the base every other package builds on.

The model and the method, in the paper's symbols:

* :mod:`~fmu_controller.model` -- the continuous-time unified model, eq. (1)-(2);
* :mod:`~fmu_controller.problem` -- a tracking problem (model, reference model (3), design data) and its TOML file;
* :mod:`~fmu_controller.augmented` -- the augmented system (5);
* :mod:`~fmu_controller.lmi` -- Theorem 1, Theorem 2, Corollary 1 as LMI formulations, and their numpy re-check;
* :mod:`~fmu_controller.solver` -- the one chokepoint that calls an SDP solver and maps its statuses;
* :mod:`~fmu_controller.sdp` -- the project's own interior-point solver for these LMIs (the default);
* :mod:`~fmu_controller.synthesis` -- synthesis, the EVP and certification, the entry points.

The controller as a file and as an FMU:

* :mod:`~fmu_controller.controller_file` -- the controller record and its JSON file;
* :mod:`~fmu_controller.fmi_build` -- the one builder of Python-backed FMUs (controller, plants, sources);
* :mod:`~fmu_controller.controller_fmu` -- the controller FMU; its runtime script is ``runtime/controller_slave.py``.

:mod:`~fmu_controller.errors` is the error root of the whole project.
This package imports no other first-party package.
"""
