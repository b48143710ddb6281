"""`dualarm demo`: the main job on the embedded defaults (dualarm_sim.demo), what `make demo` runs."""

from __future__ import annotations

import argparse
import functools
from pathlib import Path
from typing import Any

from rich.table import Table

from dualarm_sim import arguments
from dualarm_sim.commands import demo_hardware, flags, progress, tables
from dualarm_sim.config import CellConfig, load_config


def add_parser(sub: argparse._SubParsersAction) -> None:
    from dualarm_sim.planner import DEFAULT_MAX_MOVES

    p = sub.add_parser("demo", help="the main job on the embedded defaults (what `make demo` runs)")
    flags.common(p, json_flag=False)
    p.add_argument("--out", type=arguments.output_folder, default=Path("demo_out"))
    p.add_argument("--episodes", type=flags.EPISODES, default=1000)
    p.add_argument("--seed", type=arguments.seed, default=0)
    p.add_argument("--max-moves", type=flags.MAX_MOVES, default=DEFAULT_MAX_MOVES)
    p.add_argument("--physics-moves", type=flags.EPISODES, default=20, help="random moves of the physics check")
    p.add_argument("--physics-episodes", type=flags.EPISODES, default=10, help="tasks run in the MuJoCo cell")
    p.add_argument("--compare-episodes", type=flags.EPISODES, default=3, help="tasks of the closing `compare`")
    p.add_argument("--vision-poses", type=flags.EPISODES, default=10, help="scenes of the closing `vision-check`")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from dualarm_sim import demo

    config = load_config(args.cell)
    settings = demo.DemoSettings(
        args.episodes,
        args.seed,
        args.max_moves,
        args.physics_moves,
        args.physics_episodes,
        args.compare_episodes,
        args.vision_poses,
    )
    results = demo.run(
        config,
        Path(args.out),
        settings,
        shipped_policies(config),
        demo_hardware.calibrate_camera,
        progress.for_args(args),
        functools.partial(show_part, settings),
        demo_hardware.deploy_virtual,
    )
    tables.show(summary(results, settings))
    return 0


def shipped_policies(config: CellConfig) -> dict[str, Any]:
    """The shipped DQN policies of checkpoints/ that this checkout has (through the training package)."""
    from dualarm_sim.demo import CHECKPOINTS, SHIPPED
    from training.policy import DQNPolicy

    return {
        name: DQNPolicy(CHECKPOINTS / name, config) for name in SHIPPED if (CHECKPOINTS / name / "policy.pt").exists()
    }


def show_part(s: Any, part: str, figures: Any) -> None:
    """Each part of the demo, shown as it finishes."""
    out = tables.console()
    if part == "workspace":
        out.print(
            f"[bold]Manipulation spaces[/]: M'_L {figures['left']}, M'_R {figures['right']}, "
            f"M'_m {figures['mutual']} (paper {tables.PAPER_MUTUAL}), M' {figures['union']}"
        )
    elif part == "planner":
        out.print(tables.plan_statistics(figures))
    elif part == "arch_b_policy" and figures is None:
        out.print("[yellow]no shipped policy checkpoints/arch_b; skipping its evaluation[/]")
    elif part == "arch_b_policy":
        out.print(tables.evaluation("shipped arch_b (DQN)", figures[0], figures[1], "b"))
    elif part == "physics":
        for name, run_ in figures.items():
            out.print(tables.evaluation(name, run_, figures["planner"] if name != "planner" else None, "b"))
    elif part == "compare":
        loop = " --closed-loop" if figures["closed_loop"] else ""
        out.print(
            tables.comparison(
                f"dualarm compare{loop} on {s.compare_episodes} tasks (seed {s.seed})",
                figures["runs"],
                "b",
                figures["noise"],
                figures["preset"],
                figures["perturb"],
            )
        )
    elif part == "camera":
        out.print(
            f"[bold]Camera calibration[/] (virtual cell, camera {tuple(figures['offset_mm'])} mm off): found "
            f"{figures['found_mm']} mm from {figures['marks']} marks, {figures['rms_px']:.3f} px RMS"
        )
    elif part == "vision":
        out.print(
            "[bold]Perception[/] on rendered frames of a wide cell, after calibration: "
            + ", ".join(
                f"{name} {v['position_mm']['median']:.2f} mm" for name, v in figures.items() if v["position_mm"]
            )
        )
    elif part == "sensing":
        out.print(
            "[bold]Sensing[/] (arch_b_randomized, wide physics, closed loop): "
            + ", ".join(
                f"{mode} {100 * r['success_rate']:.0f} % at {r['wall_s_per_move']:.2f} s per move"
                for mode, r in figures.items()
            )
        )
    elif part == "deploy":
        out.print(
            f"[bold]Deploy[/] on a virtual wide cell, camera-guided: {100 * figures['success_rate']:.0f} % of "
            f"{figures['episodes']} tasks, {figures['wall_time_s']:.0f} s"
        )


def summary(results: dict, s: Any) -> Table:
    """`dualarm demo`'s closing table: what was measured and written."""
    sizes, planner, policy, physics = (
        results["workspace"],
        results["planner"],
        results["arch_b_policy"],
        results["physics"],
    )
    table = Table(title="dualarm demo: what was measured and written")
    table.add_column("item")
    table.add_column("value", justify="right")
    table.add_row("|M'_m| (paper 177)", str(sizes["mutual"]))
    for p in planner:
        table.add_row(f"planner success, arch {p['arch']} ({p['episodes']} tasks)", f"{100 * p['success_rate']:.1f} %")
        table.add_row(f"planner mean moves, arch {p['arch']}", f"{p['mean_moves']:.2f}")
        table.add_row(f"planner p99 latency, arch {p['arch']}", f"{p['latency_ms']['p99']:.3f} ms")
    if policy:
        table.add_row(
            f"shipped arch_b DQN success ({policy['episodes']} tasks)", f"{100 * policy['success_rate']:.1f} %"
        )
        table.add_row(
            "shipped arch_b DQN mean moves (planner)", f"{policy['mean_moves']:.2f} ({planner[1]['mean_moves']:.2f})"
        )
    check = physics["check"]
    table.add_row(
        f"physics: grasp success ({check['moves']} random moves)", f"{100 * check['grasp_success_rate']:.1f} %"
    )
    table.add_row(
        "physics: position / yaw error, median",
        f"{check['position_error_mm']['median']:.2f} mm / {check['yaw_error_deg']['median']:.2f} deg",
    )
    table.add_row("physics: real-time factor", f"{check['realtime_factor']:.1f} x")
    for name, run in physics["episodes"].items():
        table.add_row(f"physics: {name} success ({run['episodes']} tasks)", f"{100 * run['success_rate']:.1f} %")
    for name, envs in results["compare"].items():
        table.add_row(
            f"compare: {name} success, kinematic / physics wide / perturbed ({s.compare_episodes} tasks)",
            " / ".join(
                f"{100 * envs[k]['success_rate']:.0f} %" for k in ("kinematic", "physics_wide", "physics_perturbed")
            ),
        )
    camera = results["camera"]
    if camera:
        table.add_row(
            "camera calibration: mount offset found (set)",
            f"{', '.join(f'{v:+.1f}' for v in camera['found_mm'])} mm "
            f"({', '.join(f'{v:+.0f}' for v in camera['offset_mm'])})",
        )
    for name in ("block", "gripper", "goal"):
        pos = results["vision"][name]["position_mm"]
        table.add_row(
            f"vision-check: {name} position error, median ({s.vision_poses} wide scenes)",
            "-" if pos is None else f"{pos['median']:.2f} mm",
        )
    for mode, run in results["sensing"].items():
        table.add_row(
            f"sensing {mode}: arch_b_randomized, physics wide, closed loop ({run['episodes']} tasks)",
            f"{100 * run['success_rate']:.0f} %, {run['wall_s_per_move']:.2f} s per move",
        )
    if results["deploy"]:
        d = results["deploy"]
        table.add_row(
            f"deploy --virtual --preset wide --closed-loop: arch_b_randomized ({d['episodes']} tasks)",
            f"{100 * d['success_rate']:.0f} %, {d['mean_moves']:.2f} moves",
        )
    for f in results["files"]:
        table.add_row("file", f)
    return table
