"""Every table and line the subcommands print: rich tables on stdout, or one JSON object in --json mode."""

from __future__ import annotations

import json
import sys
from collections.abc import Iterable

from rich.console import Console
from rich.table import Table

PAPER_MUTUAL = 177  # |M'_m| implied by Table I (354 outputs = 2 x 177)
PAPER_TABLE_II = {"a": (98.8, 2.78), "b": (71.4, 4.54)}  # success %, average steps (simulation)
PAPER_TABLE_III = {"a": (90.0, 3.67, 4.56, 4.78), "b": (72.0, 4.83, 5.15, 5.12)}  # real cell: %, steps, deg ± deg
OUTCOMES = "cr / crwa / wr / nf"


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


def result_cells(r: dict) -> tuple[str, str, str, str]:
    """An evaluation summary as table cells: success, mean moves, yaw error mean ± std, outcome counts."""
    e = r["orientation_error_deg"]
    return (
        f"{100 * r['success_rate']:.1f} %",
        f"{r['mean_moves']:.2f}",
        f"{e['mean']:.2f} ± {e['std']:.2f}",
        " / ".join(str(v) for v in r["outcomes"].values()),
    )


def unstable_lines(results: dict) -> list[str]:
    return [
        f"{name}: {r['unstable_episodes']} episode(s) of a randomized cell diverged in MuJoCo (counted as nf)"
        for name, r in results.items()
        if r.get("unstable_episodes")
    ]


def plan_statistics(summaries: list[dict]) -> Table:
    table = columns(
        "Exact minimal-move planner (closed loop, kinematic env)",
        (
            "arch",
            "episodes",
            "success",
            "mean moves",
            "moves: count",
            "yaw error (deg)",
            "latency p50 / p99 (ms)",
            "paper Table II",
        ),
    )
    for s in summaries:
        paper = PAPER_TABLE_II[s["arch"]]
        table.add_row(
            s["arch"],
            str(s["episodes"]),
            f"{100 * s['success_rate']:.1f} %",
            f"{s['mean_moves']:.2f}",
            counts(s["moves_histogram"]),
            f"{s['orientation_error_deg']['mean']:.2f} ± {s['orientation_error_deg']['std']:.2f}",
            f"{s['latency_ms']['p50']:.3f} / {s['latency_ms']['p99']:.3f}",
            f"{paper[0]} % / {paper[1]} steps (DQN)",
        )
    return table


def plan_query(plan: dict) -> Table | str:
    if not plan["found"]:
        return f"no plan within {plan['max_moves']} moves"
    table = columns(
        f"Plan: {plan['n_moves']} move(s), final yaw error {plan['orientation_error_deg']:.2f} deg",
        ("move", "arm", "place at (mm)", "block yaw after (deg)"),
    )
    for i, row in enumerate(plan["moves"], 1):
        table.add_row(str(i), row["arm"], f"({row['to_mm'][0]:.0f}, {row['to_mm'][1]:.0f})", f"{row['yaw_deg']:.2f}")
    return table


def evaluation(name: str, summary: dict, optimum: dict | None, arch: str) -> Table:
    mode = f", stochastic mode '{summary['noise']}'" if summary.get("noise") else ""
    mode += ", MuJoCo physics" if summary.get("env") == "physics" else ""
    table = columns(
        f"Evaluation on {summary['episodes']} tasks (seed {summary['seed']}{mode}), architecture {arch}",
        ("policy", "success", "mean moves", "yaw error (deg)", OUTCOMES),
    )

    def row(label: str, s: dict) -> None:
        o = s["outcomes"]
        table.add_row(
            label,
            f"{100 * s['success_rate']:.1f} %",
            f"{s['mean_moves']:.2f}",
            f"{s['orientation_error_deg']['mean']:.2f} ± {s['orientation_error_deg']['std']:.2f}",
            f"{o['cr']} / {o['crwa']} / {o['wr']} / {o['nf']}",
        )

    row(name, summary)
    if optimum is not None:
        exact = not mode  # the planner's moves are the optimum only in its own, exact model
        row("planner (optimum, same tasks)" if exact else "planner (same tasks)", optimum)
    for a, (success, steps) in PAPER_TABLE_II.items():
        table.add_row(f"paper Table II, arch {a} (simulation)", f"{success} %", f"{steps}", "", "")
    return table


def comparison(
    title: str, per_policy: dict, arch: str, noise_name: str, preset_name: str, perturb: float = 0.0
) -> Table:
    table = columns(title, ("policy", "env", "success", "mean moves", "yaw error (deg)", OUTCOMES))
    labels = {
        "kinematic": "kinematic",
        "kinematic_randomized": f"kinematic, noise '{noise_name}'",
        "physics_nominal": "physics, nominal cell",
        "physics_wide": f"physics, preset '{preset_name}'",
        "physics_perturbed": f"physics, nominal, perturbed p = {perturb:g}",
        "physics_wide_calibrated": f"physics, preset '{preset_name}', self-calibrated",
    }
    for name, results in per_policy.items():
        for key, r in results.items():
            table.add_row(name, labels[key], *result_cells(r))
    success, steps = PAPER_TABLE_II[arch]
    table.add_row("paper", f"Table II, arch {arch} (simulation)", f"{success} %", f"{steps}", "", "")
    success, steps, err, std = PAPER_TABLE_III[arch]
    table.add_row("paper", f"Table III, arch {arch} (real cell)", f"{success} %", f"{steps}", f"{err} ± {std}", "")
    return table


def sweep(title: str, unit: str, points: list[dict]) -> Table:
    table = columns(title, (f"value ({unit})", "success", "mean moves", "yaw error (deg)", OUTCOMES))
    for pt in points:
        table.add_row(f"{pt['value']:g}", *result_cells(pt))
    return table


def median_p95(stats: dict | None) -> str:
    return "-" if stats is None else f"{stats['median']:.2f} / {stats['p95']:.2f}"


def percent(value: float | None, digits: int = 1) -> str:
    return "-" if value is None else f"{100 * value:.{digits}f} %"
