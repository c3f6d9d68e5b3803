"""``python -m rbm_addon``: the headless command line (see :mod:`rbm_addon.cli`)."""
import sys

from .cli import main

sys.exit(main())
