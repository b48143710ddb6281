"""`python -m dualarm_sim.commands`: the `dualarm` command."""

import sys

from dualarm_sim.commands import main

sys.exit(main())
