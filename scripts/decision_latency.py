"""A trained policy's decision latency at batch 1 on the CPU, its observation's encoding and mask included.

    python scripts/decision_latency.py checkpoints/arch_b [--samples 2000] [--repeats 3]

Prints one JSON object: the medians (µs) of `repeats` runs of `training.policy.decision_latency_us`, each
decision of a new state right after an env step (`after_step`) and after a 1 ms pause (`after_pause`).
`dualarm bench` times a network of the same shape with untrained weights; this times the checkpoint's own.
"""

from __future__ import annotations

import argparse
import json

import numpy as np

from dualarm_sim.config import load_config
from dualarm_sim.envs import HandoverAEnv, HandoverBEnv
from training.policy import DQNPolicy, decision_latency_us


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("policy", help="a checkpoint folder")
    parser.add_argument("--samples", type=int, default=2000)
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    policy = DQNPolicy(args.policy, load_config())
    options = policy.terms.env_options()
    env = HandoverAEnv(**options) if policy.arch == "a" else HandoverBEnv(**options)
    act = policy.for_env(env)
    figures = {
        name: [round(decision_latency_us(act, env, args.samples, pause), 1) for _ in range(args.repeats)]
        for name, pause in (("after_step", 0.0), ("after_pause", 1e-3))
    }
    print(
        json.dumps({"policy": args.policy, **figures, "median": {k: float(np.median(v)) for k, v in figures.items()}})
    )


if __name__ == "__main__":
    main()
