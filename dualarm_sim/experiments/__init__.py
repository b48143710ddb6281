"""The library's jobs above the envs, each a Python API that a command calls: evaluation over task sets,
the policies they play, recordings and their overlays, plots, the Ray cluster, the workspace survey, the
vision check, the demo and the simulator's benchmarks.

It may import every layer of `dualarm_sim` below it (base, task, perception, cell, physics, envs, the
sensing model); never training or hardware (what it needs from them is passed in), nor the commands.
"""
