"""`dualarm bench`: this machine's performance figures (dualarm_sim.experiments.bench)."""

from __future__ import annotations

import argparse

from dualarm_sim.commands import flags, tables


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("bench", help="performance figures of this machine")
    flags.common(p)
    p.add_argument("--quick", action="store_true", help="a tenth of the samples (a smoke run)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from dualarm_sim.experiments.bench import run_all
    from training import bench as training_bench

    f = {**run_all(args.cell, quick=args.quick), **training_bench.run_all(args.cell, quick=args.quick)}
    if args.json:
        tables.emit_json(f)
        return 0
    tables.show(
        tables.figures(
            "dualarm bench (this machine)",
            [
                ("single env step, median", f"{f['env_step_us']:.1f} µs", "≤ 30 µs"),
                ("batched env at 4096", f"{f['batched_steps_per_s'] / 1e6:.2f} M steps/s", "≥ 1 M steps/s"),
                ("planner query p50", f"{f['planner_p50_ms']:.3f} ms", ""),
                ("planner query p99", f"{f['planner_p99_ms']:.3f} ms", "≤ 2 ms"),
                ("training, improved_b on CPU", f"{f['train_steps_per_s']:,.0f} env steps/s", ""),
                (
                    "policy decision, batch 1, CPU, encoding and mask included",
                    f"{f['decision_latency_us']:.0f} µs",
                    "≤ 30 µs",
                ),
                ("the same, each after a 1 ms pause", f"{f['decision_latency_after_pause_us']:.0f} µs", ""),
                (
                    "policy decision, a busy loop on every core",
                    f"{f['decision_latency_loaded_us']:.0f} µs ({f['decision_latency_load_ratio']:.1f} x idle)",
                    "≤ 2 x idle",
                ),
                ("physics pick-and-place, one core", f"{f['physics_realtime_factor']:.1f} x real time", "≥ 25 x"),
                ("physics steps", f"{f['physics_steps_per_s']:,.0f} steps/s", ""),
                (
                    "a wide cell's move, closed loop, model sensing",
                    f"{f['sensing_model_move_s']:.2f} s ({f['sensing_model_move_cpu_s']:.2f} s CPU)",
                    "",
                ),
                (
                    "the same, rendered sensing (calibration included)",
                    f"{f['sensing_rendered_move_s']:.2f} s ({f['sensing_rendered_move_cpu_s']:.2f} s CPU)",
                    "",
                ),
                (
                    "rendered / model, per move",
                    f"{f['sensing_rendered_to_model']:.1f} x ({f['sensing_rendered_to_model_cpu']:.1f} x in CPU time)",
                    "≤ 2 x",
                ),
                ("a wide cell's camera calibration", f"{f['camera_calibration_s']:.2f} s", "≤ 0.5 s"),
            ],
            target="target",
        )
    )
    return 0
