"""What the single and the batched envs share: the task rules, bound to one cell.

Both envs keep their state as arrays (one task, or N) and step it through
`HandoverCore`, so they cannot drift apart.

With a noise profile (the stochastic mode, `--randomize`) the block lies off
the grid: its state adds an `offset` (..., 2) from the grid point `pos` it was
placed at, each step takes a `noise.Draw`, and the observation is the
camera's noisy measurement. Without one, offsets and draws are None and every
position is a grid point.

Every decision is made on that measurement (`Measurement`), as on the physics
and the real cell: which moves are feasible, architecture a's rule, where the
gripper goes. The truth only moves the block and scores the episode.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from dualarm_sim.config import ARMS, CellConfig, load_config
from dualarm_sim.envs.observations import Encoder
from dualarm_sim.task import dynamics
from dualarm_sim.task.dynamics import Index, Value
from dualarm_sim.task.kinematics import angle_error, base_yaw, wrap
from dualarm_sim.task.noise import Draw, NoiseProfile, load_noise_profile
from dualarm_sim.task.workspace import Workspace, reach_map, workspace_for

ARCHS = ("a", "b")
# Looks at a fresh start before the env leaves it seen out of reach: with the shipped profiles' 0.7-1 mm of
# sensor noise the worst point on M''s edge is seen out of it 31-38 % of the time, so 20 failed looks are ~1e-8.
FIRST_LOOKS = 20


# What the envs take for a cell and a noise profile: the object, a TOML file's path, or None (cell.toml; no noise).
ConfigSource = CellConfig | str | Path | None
NoiseSource = NoiseProfile | str | Path | None

# What the camera saw of the block: (xy, yaw, site); the site is None for a block on its grid point, seen exactly.
Measurement = tuple[np.ndarray, Any, dynamics.Site | None]


def resolve_config(config: ConfigSource) -> CellConfig:
    return config if isinstance(config, CellConfig) else load_config(config)


def resolve_noise(noise: NoiseSource) -> NoiseProfile | None:
    return noise if noise is None or isinstance(noise, NoiseProfile) else load_noise_profile(noise)


@dataclass(frozen=True)
class PolicyTerms:
    """What a policy plays by beyond the cell: its observation encoding and, for architecture a, the
    margin (rad) of the rule that makes its final move. A checkpoint carries both, and every env the
    policy plays in is built with them (`env_options`), in the simulator as on the real cell."""

    encoding: str = "raw"
    final_margin: float = 0.0

    @property
    def final_margin_deg(self) -> float:
        return math.degrees(self.final_margin)

    def env_options(self) -> dict[str, Any]:
        """An env constructor's keywords; the margin only where there is one (b's envs take none)."""
        return {"encoding": self.encoding, **({"final_margin": self.final_margin} if self.final_margin else {})}


def arm_index(name: str | int) -> int:
    if isinstance(name, (int, np.integer)) and name in (0, 1):
        return int(name)
    if name in ARMS:
        return ARMS.index(name)
    raise ValueError(f"unknown arm {name!r}; choose 'left' or 'right'")


@dataclass(frozen=True, eq=False)
class HandoverCore:
    ws: Workspace
    rules: dynamics.Rules
    arch: str
    encoder: Encoder
    cell: CellConfig
    final_arm: int | None = None  # architecture a only
    noise: NoiseProfile | None = None  # the stochastic mode's profile

    @classmethod
    def build(
        cls,
        config: ConfigSource,
        arch: str,
        encoding: str = "raw",
        final_robot: str | int | None = None,
        max_steps: int | None = None,
        orientation_cost: float | None = None,
        noise: NoiseProfile | str | Path | None = None,
        final_margin: float = 0.0,
    ) -> HandoverCore:
        """`final_margin` (rad): architecture a's rule fires only this far inside the tolerance."""
        if arch not in ARCHS:
            raise ValueError(f"unknown architecture {arch!r}; choose 'a' or 'b'")
        if final_margin and arch != "a":
            raise ValueError(
                "a final-move margin is architecture a's rule; architecture b's policy makes the final move"
            )
        cell = resolve_config(config)
        overrides: dict[str, float] = {"final_margin": float(final_margin)}
        if max_steps is not None:
            overrides["max_steps"] = int(max_steps)
        if orientation_cost is not None:
            overrides["orientation_cost"] = float(orientation_cost)
        rules = dynamics.Rules.from_config(cell, **overrides)
        ws = workspace_for(cell)
        final_arm = arm_index(final_robot if final_robot is not None else "left") if arch == "a" else None
        return cls(
            ws=ws,
            rules=rules,
            arch=arch,
            final_arm=final_arm,
            cell=cell,
            noise=resolve_noise(noise),
            encoder=Encoder(ws, arch, encoding, rules.period),
        )

    @property
    def n_actions(self) -> int:
        return dynamics.n_actions(self.ws, self.arch)

    def goal_rel(self, goal: Index, goal_theta: Value) -> Any:
        """theta_g^rel: the goal yaw relative to the final arm (architecture a's target)."""
        if self.arch == "b":
            return np.zeros_like(goal_theta)
        return wrap(goal_theta - self.ws.phi[self.final_arm, goal])

    @property
    def stochastic(self) -> bool:
        return self.noise is not None

    def site(self, pos: Index, offset: np.ndarray | None = None) -> dynamics.Site:
        """Each arm's gripper yaw and reach where the block lies: on its grid point, or off it by `offset`."""
        if offset is None:
            return dynamics.at_points(self.ws, pos)
        xy = self.ws.points[pos] + offset
        return dynamics.Site(np.stack([base_yaw(self.ws.base_xy[arm], xy) for arm in (0, 1)]), reach_map(self.cell)(xy))

    def step(
        self,
        pos: Index,
        theta: Value,
        arm: Index,
        goal: Index,
        goal_theta: Value,
        goal_rel: Value,
        action: Index,
        offset: Any = None,
        draw: Draw | None = None,
        seen: Measurement | None = None,
    ) -> tuple[dynamics.Transition, np.ndarray | None]:
        """One move. With a noise profile it is decided on `seen` (what the observation was made of,
        `measure`'s) and made where the block truly lies, and `draw` sets where it lands. Returns the
        new offset too."""
        if not self.stochastic:
            return self.apply(pos, theta, arm, goal, goal_theta, goal_rel, action), None
        noise, drawn = self.noise, draw
        assert noise is not None and drawn is not None and seen is not None  # the stochastic mode's
        _, seen_theta, site = seen
        assert site is not None  # the stochastic mode's measurements lie off the grid
        true_phi = self.site(pos, offset).phi

        def yaw_error(mover: Any, turn: Any) -> Any:
            # The rules carry the yaw it saw by the turn it saw; the block turns from its true yaw by its
            # true turn, off by the draw's placement error at that turn's sigma.
            true_turn = wrap(turn + dynamics.for_arm(site.phi - true_phi, mover))
            error = noise.placement_std(mover, true_turn, drawn.tail)[1] * drawn.place_yaw
            return wrap(theta - seen_theta + true_turn - turn) + error

        tr = self.apply(pos, seen_theta, arm, goal, goal_theta, goal_rel, action, site, yaw_error)
        tr = tr._replace(theta=dynamics.select(tr.moved, tr.theta, theta))  # a refused move turns nothing
        landed = noise.placement_std(tr.arm, 0.0)[0][..., None] * drawn.place_xy
        offset_before = offset
        offset = np.where(np.asarray(tr.moved)[..., None], landed, offset)
        missed = np.asarray(tr.moved) & (drawn.miss < noise.miss_probability(tr.arm))
        if not missed.any():
            return tr, offset
        return self._missed(tr, missed, pos, theta, offset, offset_before)

    def _missed(
        self,
        tr: dynamics.Transition,
        missed: np.ndarray,
        pos: Index,
        theta: Value,
        offset: np.ndarray,
        offset_before: Any,
    ) -> tuple[dynamics.Transition, np.ndarray]:
        """`tr` where the `missed` moves left the block where it lay: a missed final move is crwa,
        and architecture b's reward for it the worst orientation error's."""
        r = self.rules
        select = dynamics.select
        final_miss = missed & tr.terminated
        reward = tr.reward if self.arch == "a" else select(final_miss, r.missed_final_reward, tr.reward)
        tr = tr._replace(
            pos=select(missed, pos, tr.pos),
            theta=select(missed, theta, tr.theta),
            reward=reward,
            outcome=select(final_miss, dynamics.CRWA, tr.outcome),
        )
        return tr, np.where(np.asarray(missed)[..., None], offset_before, offset)

    def expected_final_reward(
        self,
        pos: int,
        theta: float,
        goal: int,
        goal_theta: float,
        action: int,
        offset: np.ndarray,
        seen: Measurement,
    ) -> float:
        """Architecture b's reward for the final move `action`, decided on `seen`, from this true state
        (one task, the stochastic mode), averaged over the profile's placement noise instead of drawn from it."""
        assert self.noise is not None and seen[2] is not None  # the stochastic mode's
        r, true_site = self.rules, self.site(pos, offset)
        arm, _, _, feasible = dynamics.move_b(self.ws, pos, action, goal, seen[2])
        if not feasible:
            return r.infeasible_reward
        turn = float(dynamics.base_turn(self.ws, arm, pos, goal, true_site))
        residual = float(wrap(dynamics.carry(self.ws, arm, pos, goal, theta, true_site) - goal_theta, r.period))
        hit, outside = self.noise.yaw_outcome(int(arm), turn, residual, r.tolerance)
        placed = r.success_reward * hit - r.orientation_cost * outside
        missed = float(self.noise.miss_probability(arm))
        return (1.0 - missed) * placed + missed * r.missed_final_reward

    def move(
        self, pos: Index, theta: Value, goal: Index, goal_rel: Value, action: Index, site: dynamics.Site | None = None
    ) -> dynamics.Move:
        """The pick-and-place an action asks for (after architecture a's rule)."""
        if self.arch == "a":
            assert self.final_arm is not None  # architecture a has one
            return dynamics.move_a(self.ws, self.rules, self.final_arm, pos, theta, goal, goal_rel, action, site)
        return dynamics.move_b(self.ws, pos, action, goal, site)

    def apply(
        self,
        pos: Index,
        theta: Value,
        arm: Index,
        goal: Index,
        goal_theta: Value,
        goal_rel: Value,
        action: Index,
        site: dynamics.Site | None = None,
        yaw_error: dynamics.YawError | None = None,
    ) -> dynamics.Transition:
        """The task's rules for one step, the block at `site` and its placement off by `yaw_error`."""
        if self.arch == "a":
            assert self.final_arm is not None
            return dynamics.step_a(
                self.ws, self.rules, self.final_arm, pos, theta, arm, goal, goal_rel, action, site, yaw_error
            )
        return dynamics.step_b(self.ws, self.rules, pos, theta, arm, goal, goal_theta, action, site, yaw_error)

    def measure(
        self, pos: Index, theta: Value, offset: np.ndarray | None = None, draw: Draw | None = None
    ) -> Measurement:
        """What the camera sees: (xy, yaw, site) of the block, with the profile's sensor noise.

        On its grid point (offset None) the site is None, the grid's own."""
        if offset is None:
            return self.ws.points[pos], theta, None
        if not self.stochastic:
            return self.ws.points[pos] + offset, theta, self.site(pos, offset)
        assert self.noise is not None and draw is not None
        sensor = self.noise.sensor
        seen = offset + sensor.position_std_mm * 1e-3 * draw.sense_xy
        return (
            self.ws.points[pos] + seen,
            wrap(theta + np.radians(sensor.yaw_std_deg) * draw.sense_yaw),
            self.site(pos, seen),
        )

    def first_look(
        self,
        pos: Index,
        theta: Value,
        goal: Index,
        offset: Any,
        draw: Draw,
        seen: Measurement,
        fresh: Any,
        new_draw: Callable[[], Draw | None],
    ) -> tuple[Draw, Measurement]:
        """(draw, measurement) the `fresh` starts are observed with: `draw` and what it `seen`, but where a
        start is seen out of every arm's reach, its sensing drawn again (from `new_draw`) until it is not.

        A start is a point of M', and `deploy`, which will not start from a block it sees out of reach,
        asks for it to be put back; here it is put back where it was and the camera looks again."""
        for _ in range(FIRST_LOOKS):
            again = np.asarray(fresh) & ~self.seen_mask(pos, goal, seen).any(axis=-1)
            if not again.any():
                break
            d = new_draw()
            assert d is not None  # the stochastic mode draws
            draw = draw._replace(
                sense_xy=np.where(again[..., None], d.sense_xy, draw.sense_xy),
                sense_yaw=np.where(again, d.sense_yaw, draw.sense_yaw),
            )
            seen = self.measure(pos, theta, offset, draw)
        return draw, seen

    def encode(
        self, pos: Index, measured: Measurement, arm: Index, goal: Index, goal_theta: Value, goal_rel: Value
    ) -> np.ndarray:
        """The observation of a measurement (xy, yaw, site) of the block placed at grid point `pos`."""
        xy, seen_theta, site = measured
        if site is None and self.encoder.encoding == "relative":  # the raw encoding reads no site
            site = dynamics.at_points(self.ws, pos)
        if self.arch == "a":
            return self.encoder.encode_a(xy, site, seen_theta, goal_rel, arm)
        return self.encoder.encode_b(xy, site, seen_theta, goal, goal_theta, arm)

    def orientation_error(
        self, pos: Index, theta: Value, goal_theta: Value, goal_rel: Value, offset: np.ndarray | None = None
    ) -> Any:
        """Yaw error, radians: of the block now (b), or of the final move made from here (a)."""
        if self.arch == "a":
            f = self.final_arm
            phi = self.ws.phi[f, pos] if offset is None else self.site(pos, offset).phi[f]
            return angle_error(theta - phi, goal_rel, self.rules.period)
        return angle_error(theta, goal_theta, self.rules.period)

    def settled_outcome(self, tr: dynamics.Transition, placement_error: float, fallen: bool = False) -> int:
        """The outcome of a move a real (or simulated) cell made, from where the block settled: `nf` for a
        block on its side; `crwa` for a final move that put it down more than one grid spacing (m,
        `placement_error`) from the goal; else the rules' own. (A block seen where no arm reaches it ends
        the episode as the env looks at it, `stranded`.)"""
        if fallen:
            return dynamics.NF
        if tr.terminated and int(tr.outcome) == dynamics.CR and placement_error > self.ws.spacing:
            return dynamics.CRWA
        return int(tr.outcome)

    @staticmethod
    def stranded(terminated: Any, mask: np.ndarray) -> Any:
        """Running states no action leaves, from their masks: the block was seen (off the grid, in the
        stochastic mode) where no arm reaches it. Every env ends them as `nf`, the physics env's outcome for them."""
        return ~np.asarray(terminated, bool) & ~np.asarray(mask).any(axis=-1)

    def seen_mask(self, pos: Index, goal: Index, seen: Measurement) -> np.ndarray:
        """The moves a controller can ask for: from where it saw the block (`measure`'s), to `goal`."""
        return dynamics.feasible_actions(self.ws, self.arch, pos, goal, seen[2])
