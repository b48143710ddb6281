"""The wheel's data beside the import packages: `assets/` and `checkpoints/` stay where they are in the tree
and travel in the wheel as `dualarm_sim/assets` and `dualarm_sim/checkpoints`, where an install reads them
(`dualarm_sim.config.data_dir`); the metadata and the package data globs are pyproject.toml's."""

from setuptools import find_packages, setup

DATA = {"dualarm_sim.assets": "assets", "dualarm_sim.checkpoints": "checkpoints"}

setup(
    packages=[*find_packages(include=["dualarm_sim*", "training*", "hardware*"]), *DATA],
    package_dir=DATA,
)
