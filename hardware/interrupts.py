"""Ctrl-C held back while something must not be cut short (the arms parking), for a bounded time."""

from __future__ import annotations

import signal
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from types import FrameType


@contextmanager
def deferred_interrupts(timeout: float, on_deferred: Callable[[], None]) -> Iterator[None]:
    """For the block's first `timeout` seconds each SIGINT calls `on_deferred()` instead of raising
    KeyboardInterrupt; after them one raises it as usual. The previous handler is back on exit.

    Outside the main thread this does nothing: Python delivers signals to the main thread only, and only
    there may a handler be installed.
    """
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    t0 = time.monotonic()

    def handler(signum: int, frame: FrameType | None) -> None:
        if time.monotonic() - t0 >= timeout:
            raise KeyboardInterrupt
        on_deferred()

    previous = signal.signal(signal.SIGINT, handler)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)
