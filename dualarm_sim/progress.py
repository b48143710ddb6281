"""How a long job reports how far it is: a `Progress` the caller passes in (the CLI's a rich bar).

A job opens one bar per stretch of work, `with progress(total, label) as tick:`, and calls `tick()` for
one more unit, or `tick(completed, live)` for where it stands, with a live text. Library functions take
`progress=quiet` by default, so a script calling them prints nothing.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from contextlib import AbstractContextManager, contextmanager

Tick = Callable[..., None]  # tick(completed: int | None = None, live: str = "")
Progress = Callable[[int, str], AbstractContextManager[Tick]]  # (total, label) -> a bar whose value is its tick


def _ignore(completed: int | None = None, live: str = "") -> None:
    return None


@contextmanager
def quiet(total: int, label: str) -> Iterator[Tick]:
    """No bar: the tick does nothing."""
    yield _ignore
