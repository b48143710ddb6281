"""`dualarm` run as a user runs it: a subprocess from a folder of the test's, its output captured."""

from __future__ import annotations

import os
import subprocess
import sys


def dualarm(*args: str, cwd, env: dict[str, str] | None = None) -> subprocess.CompletedProcess:
    """`env`: the process's environment (default this one's); one torch thread either way: the suite's
    processes share two cores (torch's default would oversubscribe them)."""
    return subprocess.run(
        [sys.executable, "-m", "dualarm_sim.cli", *args],
        capture_output=True,
        text=True,
        cwd=cwd,
        env={**(os.environ if env is None else env), "OMP_NUM_THREADS": "1"},
    )
