"""The tables of the planner and of policies on task sets: the planner's statistics and one plan, evaluations,
comparisons and sweeps, set against the paper's Tables II and III."""

from __future__ import annotations

from rich.table import Table

from dualarm_sim.commands import tables

OUTCOMES = "cr / crwa / wr / nf"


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
    """A line for each run with episodes stopped by the cell, not the policy (counted as nf)."""
    return [
        f"{name}: {r['unstable_episodes']} episode(s) of a randomized cell diverged in MuJoCo (counted as nf)"
        for name, r in results.items()
        if r.get("unstable_episodes")
    ] + [
        f"{name}: {r['vision_faults']} episode(s) stopped by a vision fault: the camera did not see the block "
        f"or the goal card, where the real cell's run stops (counted as nf)"
        for name, r in results.items()
        if r.get("vision_faults")
    ]


def plan_statistics(summaries: list[dict]) -> Table:
    table = tables.columns(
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
        paper = tables.PAPER_TABLE_II[s["arch"]]
        table.add_row(
            s["arch"],
            str(s["episodes"]),
            f"{100 * s['success_rate']:.1f} %",
            f"{s['mean_moves']:.2f}",
            tables.counts(s["moves_histogram"]),
            f"{s['orientation_error_deg']['mean']:.2f} ± {s['orientation_error_deg']['std']:.2f}",
            f"{s['latency_ms']['p50']:.3f} / {s['latency_ms']['p99']:.3f}",
            f"{paper[0]} % / {paper[1]} steps (DQN)",
        )
    return table


def plan_query(plan: dict) -> Table | str:
    if not plan["found"]:
        return f"no plan within {plan['max_moves']} moves"
    table = tables.columns(
        f"Plan: {plan['n_moves']} move(s), final yaw error {plan['orientation_error_deg']:.2f} deg",
        ("move", "arm", "place at (mm)", "block yaw after (deg)"),
    )
    for i, row in enumerate(plan["moves"], 1):
        table.add_row(str(i), row["arm"], f"({row['to_mm'][0]:.0f}, {row['to_mm'][1]:.0f})", f"{row['yaw_deg']:.2f}")
    return table


def evaluation(name: str, summary: dict, optimum: dict | None, arch: str) -> Table:
    mode = f", stochastic mode '{summary['noise']}'" if summary.get("noise") else ""
    mode += ", MuJoCo physics" if summary.get("env") == "physics" else ""
    table = tables.columns(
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
    for a, (success, steps) in tables.PAPER_TABLE_II.items():
        table.add_row(f"paper Table II, arch {a} (simulation)", f"{success} %", f"{steps}", "", "")
    return table


def comparison(
    title: str, per_policy: dict, arch: str, noise_name: str, preset_name: str, perturb: float = 0.0
) -> Table:
    table = tables.columns(title, ("policy", "env", "success", "mean moves", "yaw error (deg)", OUTCOMES))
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
    success, steps = tables.PAPER_TABLE_II[arch]
    table.add_row("paper", f"Table II, arch {arch} (simulation)", f"{success} %", f"{steps}", "", "")
    success, steps, err, std = tables.PAPER_TABLE_III[arch]
    table.add_row("paper", f"Table III, arch {arch} (real cell)", f"{success} %", f"{steps}", f"{err} ± {std}", "")
    return table


def sweep(title: str, unit: str, points: list[dict]) -> Table:
    table = tables.columns(title, (f"value ({unit})", "success", "mean moves", "yaw error (deg)", OUTCOMES))
    for pt in points:
        table.add_row(f"{pt['value']:g}", *result_cells(pt))
    return table
