"""`dualarm_sim.cli`: the old name of the command line, kept for `python -m dualarm_sim.cli` and imports.

The command line is the package `dualarm_sim.commands` (one module per subcommand).
"""

import sys

from dualarm_sim.commands import build_parser, main

__all__ = ["build_parser", "main"]

if __name__ == "__main__":
    sys.exit(main())
