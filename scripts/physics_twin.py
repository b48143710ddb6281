"""The physics env on the tasks and the true cell of a virtual deploy: how far deploy's figure is from the simulator's.

    python scripts/physics_twin.py LOG.jsonl --policy checkpoints/arch_b_randomized [--preset wide --seed S]

LOG is `dualarm deploy --virtual [--preset P --seed S] --log LOG.jsonl`'s log. Its episodes' starts and goals
are played in `HandoverPhysicsBEnv` with the same true cell (the variation `--preset`/`--seed` draw, as deploy
draws it) and camera-guided moves, sensing through rendered frames (what deploy's perception sees); prints
one JSON object: episodes, success rate, mean moves.
"""

from __future__ import annotations

import argparse
import json
import math

import numpy as np

from dualarm_sim.config import load_config
from dualarm_sim.envs.physics import HandoverPhysicsBEnv
from dualarm_sim.envs.tasks import Tasks
from dualarm_sim.experiments.policies import resolve
from dualarm_sim.physics import headless_rendering
from dualarm_sim.physics.randomization import Variation
from dualarm_sim.task.workspace import workspace_for
from hardware.deploy.settings import DeploySettings
from training.policy import DQNPolicy


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("log")
    p.add_argument("--policy", required=True)
    p.add_argument("--preset", default=None)
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args()
    headless_rendering()
    cell = load_config()
    ws = workspace_for(cell)
    episodes = [r for r in map(json.loads, open(args.log, encoding="utf-8")) if r["event"] == "episode"]
    choice = resolve(args.policy, cell, load_checkpoint=DQNPolicy)
    truth = DeploySettings(virtual=True, preset=args.preset, seed=args.seed).truth() if args.preset else None
    assert truth is None or isinstance(truth, Variation)  # a preset draws a Variation, never a CellConfig
    env = HandoverPhysicsBEnv(**choice.terms.env_options(), randomize=truth, sensing="rendered", closed_loop=True)
    act = choice.make(env)

    def near(mm: list[float]) -> int:
        return ws.nearest(1e-3 * np.array(mm))

    outcomes, moves = [], []
    for k, e in enumerate(episodes):
        task = Tasks(
            np.array([near(e["start_mm"])]),
            np.array([math.radians(e["start_deg"])]),
            np.array([near(e["goal_mm"])]),
            np.array([math.radians(e["goal_deg"])]),
        )
        obs, info = env.reset(seed=k, options={"task": task})
        done = False
        while not done:
            obs, _, terminated, truncated, info = env.step(int(act(obs, info)))
            done = terminated or truncated
        outcomes.append(info["outcome"])
        moves.append(info["moves"])
    print(
        json.dumps(
            {
                "episodes": len(outcomes),
                "success_rate": outcomes.count("cr") / len(outcomes),
                "mean_moves": float(np.mean(moves)),
            }
        )
    )


if __name__ == "__main__":
    main()
