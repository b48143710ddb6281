"""`dualarm demo`: the main job on the embedded defaults (dualarm_sim.experiments.demo), what `make demo` runs."""

from __future__ import annotations

import argparse
import functools
from pathlib import Path
from typing import Any

from dualarm_sim import arguments
from dualarm_sim.commands import demo_hardware, demo_summary, evaluation_tables, flags, identify, progress, tables
from dualarm_sim.config import CellConfig, load_config


def add_parser(sub: argparse._SubParsersAction) -> None:
    from dualarm_sim.task.planner import DEFAULT_MAX_MOVES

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
    p.add_argument(
        "--identify-poses",
        type=arguments.Count(3, identify.MAX_POSES),
        default=6,
        help="poses per arm of the bring-up's `identify` (default 6)",
    )
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from dualarm_sim.experiments import demo

    config = load_config(args.cell)
    settings = demo.DemoSettings(
        args.episodes,
        args.seed,
        args.max_moves,
        args.physics_moves,
        args.physics_episodes,
        args.compare_episodes,
        args.vision_poses,
        identify_poses=args.identify_poses,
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
        demo_hardware.bring_up,
    )
    tables.show(demo_summary.table(results, settings))
    return 0


def shipped_policies(config: CellConfig) -> dict[str, Any]:
    """The shipped DQN policies of checkpoints/ that this checkout has (through the training package)."""
    from dualarm_sim.experiments.demo import CHECKPOINTS, SHIPPED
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
        out.print(evaluation_tables.plan_statistics(figures))
    elif part == "arch_b_policy" and figures is None:
        out.print("[yellow]no shipped policy checkpoints/arch_b; skipping its evaluation[/]")
    elif part == "arch_b_policy":
        out.print(evaluation_tables.evaluation("shipped arch_b (DQN)", figures[0], figures[1], "b"))
    elif part == "robust":
        out.print(
            f"[bold]train --randomize[/] ({figures['episodes']} tasks, noise-free / {figures['noise']}): "
            + ", ".join(
                f"{name} {100 * r['clean']['success_rate']:.1f} / {100 * r['noise']['success_rate']:.1f} %"
                for name, r in figures["runs"].items()
            )
        )
    elif part == "physics":
        for name, run_ in figures.items():
            out.print(evaluation_tables.evaluation(name, run_, figures["planner"] if name != "planner" else None, "b"))
    elif part == "compare":
        loop = " --closed-loop" if figures["closed_loop"] else ""
        out.print(
            evaluation_tables.comparison(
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
    elif part == "bring_up":
        doctor, found = figures["doctor"], figures["identify"]
        out.print(
            f"[bold]Bring-up[/] on a virtual cell: doctor {doctor['passed']}/{doctor['checks']} checks pass; "
            f"identify ({found['poses']} poses an arm, a {found['preset']} cell): servo zeros within "
            f"{found['servo_zero_error_deg_max']:.2f} deg, links and bases within "
            f"{found['length_error_mm_max']:.2f} mm of the drawn cell, {found['cell_time_s']:.0f} s of cell time"
        )
    elif part == "deploy":
        out.print(
            f"[bold]Deploy[/] on a virtual wide cell, camera-guided: {100 * figures['success_rate']:.0f} % of "
            f"{figures['episodes']} tasks, {figures['wall_time_s']:.0f} s"
        )
