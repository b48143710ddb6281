"""The command line's progress bars: rich on a terminal's stderr, silent in --json mode or when piped."""

from __future__ import annotations

import argparse
from collections.abc import Iterator
from contextlib import AbstractContextManager, contextmanager

from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

from dualarm_sim import progress as library
from dualarm_sim.progress import Tick


@contextmanager
def bar(total: int, label: str, quiet: bool = False) -> Iterator[Tick]:
    """A rich bar of `total` units; its tick takes one more unit, or `completed` units, with a live text."""
    err = Console(stderr=True)
    if quiet or not err.is_terminal:
        with library.quiet(total, label) as tick:
            yield tick
        return
    columns = (
        TextColumn(label),
        BarColumn(),
        MofNCompleteColumn(),
        TextColumn("{task.fields[live]}"),
        TimeRemainingColumn(),
    )
    with Progress(*columns, console=err, transient=True) as rich_bar:
        task = rich_bar.add_task(label, total=total, live="")

        def tick(completed: int | None = None, live: str = "") -> None:
            if completed is None:
                rich_bar.update(task, advance=1, live=live)
            else:
                rich_bar.update(task, completed=completed, live=live)

        yield tick


def for_args(args: argparse.Namespace) -> library.Progress:
    """The library's `Progress` for a command: bars unless --json."""
    quiet = bool(getattr(args, "json", False))

    def progress(total: int, label: str) -> AbstractContextManager[Tick]:
        return bar(total, label, quiet)  # looked up at each call: a test may stand in for `bar`

    return progress
