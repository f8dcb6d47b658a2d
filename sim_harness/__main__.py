"""``python -m sim_harness`` = ``igsf-harness``."""

import sys

from .cli import main

sys.exit(main())
