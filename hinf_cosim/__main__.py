"""``python -m hinf_cosim`` runs the ``hinf-cosim`` command line."""

import sys

from hinf_cosim.cli import main

sys.exit(main())
