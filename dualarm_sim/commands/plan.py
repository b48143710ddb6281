"""`dualarm plan`: the exact minimal-move planner, one query or a task set's statistics."""

from __future__ import annotations

import argparse

from dualarm_sim import arguments
from dualarm_sim.commands import evaluation_tables, flags, progress, tables
from dualarm_sim.config import load_config
from dualarm_sim.errors import DualarmError


def add_parser(sub: argparse._SubParsersAction) -> None:
    from dualarm_sim.task.planner import DEFAULT_MAX_MOVES

    p = sub.add_parser("plan", help="the exact minimal-move planner: one query, or --episodes N statistics")
    flags.common(p)
    p.add_argument("--episodes", type=flags.EPISODES, default=1000)
    p.add_argument("--seed", type=arguments.seed, default=0)
    p.add_argument("--arch", choices=("a", "b"), default="b")
    p.add_argument("--max-moves", type=flags.MAX_MOVES, default=DEFAULT_MAX_MOVES, help="move cap of the search")
    p.add_argument("--start", type=flags.POSE, metavar="X,Y,DEG", help="one query: start position (mm) and yaw (deg)")
    p.add_argument("--goal", type=flags.POSE, metavar="X,Y,DEG", help="one query: goal position (mm) and yaw (deg)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from dualarm_sim.experiments import report
    from dualarm_sim.task import planner

    if args.start or args.goal:
        if not (args.start and args.goal):
            raise DualarmError("a single query needs both --start and --goal")
        result = planner.query(
            load_config(args.cell), flags.pose(args.start), flags.pose(args.goal), args.arch, args.max_moves
        )
        if args.json:
            tables.emit_json(result)
        elif not result["found"]:
            print(evaluation_tables.plan_query(result))
        else:
            tables.show(evaluation_tables.plan_query(result))
        return 0
    summary = report.planner_statistics(
        load_config(args.cell), args.arch, args.episodes, args.seed, args.max_moves, progress.for_args(args)
    )
    if args.json:
        tables.emit_json(summary)
    else:
        tables.show(evaluation_tables.plan_statistics([summary]))
    return 0
