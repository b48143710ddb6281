"""The hardware layer's exception types: each says what went wrong, on which port or servo, and what to do."""

from __future__ import annotations

from dualarm_sim.errors import DualarmError, RefusedMoveError


class HardwareError(DualarmError):
    """Base class: a problem with the serial link, the SSC-32 or a commanded move."""


class PortError(HardwareError):
    """The serial port cannot be used."""


class PortNotFoundError(PortError):
    """No device at the port's path (unplugged, or a wrong --port)."""


class PortBusyError(PortError):
    """Another program holds the port, or this user may not open it."""


class PortLostError(PortError):
    """The port went away while in use (cable pulled, controller reset, power lost)."""


class ReplyError(HardwareError):
    """The SSC-32 answered a query with something the protocol does not allow."""


class GarbledReplyError(ReplyError):
    """A reply of the wrong length or with bytes the query cannot return."""


class NoReplyError(ReplyError):
    """No reply, or not all of it, within the reply timeout."""


class LimitError(HardwareError, RefusedMoveError):
    """A commanded move the cell's safety limits refuse; nothing was sent."""


class PulseLimitError(LimitError):
    """A pulse outside a servo's calibrated limits (it is refused, never clamped)."""


class SpeedLimitError(LimitError):
    """A move that cannot be made within a servo's speed limit."""


class MoveTimeoutError(HardwareError):
    """The SSC-32 still reports the move in progress long after it should have ended."""
