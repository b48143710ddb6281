"""How the subcommands print: rich tables on stdout, or one JSON object in --json mode; the table shapes and
cells they share, and the paper's figures their tables are set against (the planner's and the policies'
tables themselves are `evaluation_tables`)."""

from __future__ import annotations

import json
import sys
from collections.abc import Iterable

from rich.console import Console
from rich.table import Table

PAPER_MUTUAL = 177  # |M'_m| implied by Table I (354 outputs = 2 x 177)
PAPER_TABLE_II = {"a": (98.8, 2.78), "b": (71.4, 4.54)}  # success %, average steps (simulation)
PAPER_TABLE_III = {"a": (90.0, 3.67, 4.56, 4.78), "b": (72.0, 4.83, 5.15, 5.12)}  # real cell: %, steps, deg ± deg


def console() -> Console:
    """stdout for tables; wide enough when piped to a file or a log."""
    return Console() if sys.stdout.isatty() else Console(width=150)


def show(*tables: Table | str) -> None:
    """Tables (or a rich text line) on stdout."""
    out = console()
    for table in tables:
        out.print(table)


def emit_json(payload: dict) -> None:
    print(json.dumps(payload, indent=2, sort_keys=False))


def figures(title: str, rows: Iterable[tuple[str, ...]] = (), target: str | None = None) -> Table:
    """The figure / value (/ target) table the reporting commands print."""
    table = Table(title=title)
    table.add_column("figure")
    table.add_column("value", justify="right")
    if target:
        table.add_column(target, justify="right")
    for row in rows:
        table.add_row(*row)
    return table


def columns(title: str, names: tuple[str, ...], justify: str = "right") -> Table:
    table = Table(title=title)
    for name in names:
        table.add_column(name, justify=justify)  # type: ignore[arg-type]
    return table


def counts(values: dict[str, int], sep: str = " ") -> str:
    return sep.join(f"{k}:{v}" for k, v in values.items())


def median_p95(stats: dict | None) -> str:
    return "-" if stats is None else f"{stats['median']:.2f} / {stats['p95']:.2f}"


def percent(value: float | None, digits: int = 1) -> str:
    return "-" if value is None else f"{100 * value:.{digits}f} %"
