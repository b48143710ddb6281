"""The project's exception types: user mistakes the CLI reports in one line (exit code 2).

A user mistake is refused before any work starts, naming the option or the file: every option's value
where it is parsed (`arguments`), every file by its one loader, naming the file and the field (a cell, a
hyperparameter config, a noise profile, a randomization preset, a servo or camera calibration, a
checkpoint's `policy.json`); a cell whose arms share fewer than 3 hand-over points, whose links pass a small
desktop arm's range or whose grid would hold more than 4 M points is refused by every command but
`dualarm workspace`, which shows it. `tests/sim/test_cli_inputs.py` holds every subcommand to this.
"""


class DualarmError(Exception):
    """Base class: a problem with the user's input, reported without a traceback."""


class ConfigError(DualarmError):
    """A cell or hyperparameter file that is missing, malformed or out of range."""


class UnreachableError(DualarmError):
    """A requested position the arms cannot reach."""


class RefusedMoveError(DualarmError):
    """A move the cell refuses before any of it is sent (the real cell: a pulse past a servo's limits)."""


class PhysicsError(DualarmError):
    """The physics simulation went unstable."""


class ActionError(DualarmError, ValueError):
    """An action outside the env's action space."""


class ResetNeededError(DualarmError, RuntimeError):
    """An env asked to step, or for its mask, with no episode running: reset() first."""
