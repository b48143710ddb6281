"""The project's exception types: user mistakes the CLI reports in one line (exit code 2)."""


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
