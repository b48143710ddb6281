"""`dualarm demo`'s closing table: what the demo measured and wrote, part by part, in one table."""

from __future__ import annotations

from typing import Any

from rich.table import Table

Rows = list[tuple[str, str]]


def table(results: dict, s: Any) -> Table:
    """`dualarm demo`'s closing table: what was measured and written."""
    out = Table(title="dualarm demo: what was measured and written")
    out.add_column("item")
    out.add_column("value", justify="right")
    parts = _planning(results) + _robust(results) + _physics(results, s) + _perception(results, s)
    for row in parts + _deploy_and_files(results):
        out.add_row(*row)
    return out


def _planning(results: dict) -> Rows:
    """The manipulation spaces, the planner on each architecture's tasks, and the shipped DQN beside it."""
    planner, policy = results["planner"], results["arch_b_policy"]
    rows = [("|M'_m| (paper 177)", str(results["workspace"]["mutual"]))]
    for p in planner:
        rows.append((f"planner success, arch {p['arch']} ({p['episodes']} tasks)", f"{100 * p['success_rate']:.1f} %"))
        rows.append((f"planner mean moves, arch {p['arch']}", f"{p['mean_moves']:.2f}"))
        rows.append((f"planner p99 latency, arch {p['arch']}", f"{p['latency_ms']['p99']:.3f} ms"))
    if policy:
        rows.append(
            (f"shipped arch_b DQN success ({policy['episodes']} tasks)", f"{100 * policy['success_rate']:.1f} %")
        )
        rows.append(
            ("shipped arch_b DQN mean moves (planner)", f"{policy['mean_moves']:.2f} ({planner[1]['mean_moves']:.2f})")
        )
    return rows


def _robust(results: dict) -> Rows:
    """Each shipped policy noise-free and on the noise `train --randomize` trains for."""
    robust = results["robust"]
    return [
        (
            f"{name} success, noise-free / {robust['noise']} ({robust['episodes']} tasks)",
            f"{100 * run['clean']['success_rate']:.1f} % / {100 * run['noise']['success_rate']:.1f} %",
        )
        for name, run in robust["runs"].items()
    ]


def _physics(results: dict, s: Any) -> Rows:
    """The MuJoCo cell's random moves and tasks, and the closing `compare` across the envs."""
    physics = results["physics"]
    check = physics["check"]
    rows = [
        (f"physics: grasp success ({check['moves']} random moves)", f"{100 * check['grasp_success_rate']:.1f} %"),
        (
            "physics: position / yaw error, median",
            f"{check['position_error_mm']['median']:.2f} mm / {check['yaw_error_deg']['median']:.2f} deg",
        ),
        ("physics: real-time factor", f"{check['realtime_factor']:.1f} x"),
    ]
    for name, run in physics["episodes"].items():
        rows.append((f"physics: {name} success ({run['episodes']} tasks)", f"{100 * run['success_rate']:.1f} %"))
    for name, envs in results["compare"].items():
        rows.append(
            (
                f"compare: {name} success, kinematic / physics wide / perturbed ({s.compare_episodes} tasks)",
                " / ".join(
                    f"{100 * envs[k]['success_rate']:.0f} %" for k in ("kinematic", "physics_wide", "physics_perturbed")
                ),
            )
        )
    return rows


def _perception(results: dict, s: Any) -> Rows:
    """The camera calibration, the `vision-check` errors and the sensing modes' runs."""
    rows = []
    camera = results["camera"]
    if camera:
        rows.append(
            (
                "camera calibration: mount offset found (set)",
                f"{', '.join(f'{v:+.1f}' for v in camera['found_mm'])} mm "
                f"({', '.join(f'{v:+.0f}' for v in camera['offset_mm'])})",
            )
        )
    for name in ("block", "gripper", "goal"):
        pos = results["vision"][name]["position_mm"]
        rows.append(
            (
                f"vision-check: {name} position error, median ({s.vision_poses} wide scenes)",
                "-" if pos is None else f"{pos['median']:.2f} mm",
            )
        )
    for mode, run in results["sensing"].items():
        rows.append(
            (
                f"sensing {mode}: arch_b_randomized, physics wide, closed loop ({run['episodes']} tasks)",
                f"{100 * run['success_rate']:.0f} %, {run['wall_s_per_move']:.2f} s per move",
            )
        )
    return rows


def _deploy_and_files(results: dict) -> Rows:
    """The virtual deploy's run, the bring-up, and every file the demo wrote."""
    rows = []
    if results["deploy"]:
        d = results["deploy"]
        rows.append(
            (
                f"deploy --virtual --preset wide --closed-loop: arch_b_randomized ({d['episodes']} tasks)",
                f"{100 * d['success_rate']:.0f} %, {d['mean_moves']:.2f} moves",
            )
        )
    if results["bring_up"]:
        doctor, found = results["bring_up"]["doctor"], results["bring_up"]["identify"]
        rows.append(("doctor --virtual: checks passed", f"{doctor['passed']} / {doctor['checks']}"))
        rows.append(
            (
                f"identify --virtual ({found['preset']} seed {found['seed']}, {found['poses']} poses an arm): "
                "servo zero / length error, max",
                f"{found['servo_zero_error_deg_max']:.2f} deg / {found['length_error_mm_max']:.2f} mm",
            )
        )
    return rows + [("file", f) for f in results["files"]]
