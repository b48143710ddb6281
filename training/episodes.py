"""From batched env steps to replay entries: whole episodes, n-step returns, hindsight goals.

Transitions are kept per task until its episode ends, then written to the
replay as n-step transitions. With hindsight experience replay (Andrychowicz
et al. 2017, the paper's suggested future work) an episode is also stored
with a goal it did reach: the kinematic rules are known, so the relabelled
episode is replayed through the same `HandoverCore` to get its rewards,
terminations and masks exactly. In the stochastic mode each step keeps the
noise draws it saw, so the relabelled episode meets the same noise, and its
goal is where a move was sent, not where the noise put the block.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from dualarm_sim.envs.core import HandoverCore, Measurement
from dualarm_sim.task.dynamics import decode_action
from dualarm_sim.task.kinematics import wrap
from dualarm_sim.task.noise import Draw, calmed, draw, is_calm
from training.replay import ReplayBuffer


class Step(NamedTuple):
    obs: np.ndarray
    action: int
    reward: float
    next_obs: np.ndarray
    next_mask: np.ndarray
    pos: int  # the true state before the step (for hindsight relabelling)
    theta: float
    arm: int
    moved: bool
    offset: np.ndarray | None = None  # stochastic mode: the block's offset before the step,
    seen: Draw | None = None  # the draw `obs` was measured with,
    draw: Draw | None = None  # and the step's own (placement, and the measurement of next_obs)


def n_step_transitions(
    rewards: np.ndarray, terminated_last: bool, n: int, gamma: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """For one episode of length L: (returns, index of the bootstrap state, discounts), each (L,).

    The bootstrap state of step t is the state after step min(t+n, L) - 1; its
    discount is gamma^steps, or 0 when the episode terminated within them.
    """
    length = len(rewards)
    t = np.arange(length)
    end = np.minimum(t + n, length)  # exclusive
    powers = gamma ** np.arange(n)
    returns = np.array([np.dot(rewards[i : end[i]], powers[: end[i] - i]) for i in range(length)], np.float32)
    discount = (gamma ** (end - t)).astype(np.float32)
    if terminated_last:
        discount[end == length] = 0.0
    return returns, end - 1, discount


def _calm(step: Step) -> bool:
    """Whether a stochastic-mode step met no noise (a calm task's, `BatchedHandoverEnv.calm_share`)."""
    assert step.draw is not None  # the stochastic mode's steps carry their draws
    return bool(is_calm(step.draw))


class EpisodeCollector:
    """Per-task episode memory for a batched env, flushed to the replay when an episode ends."""

    def __init__(
        self,
        core: HandoverCore,
        num_envs: int,
        replay: ReplayBuffer,
        gamma: float,
        n_step: int,
        her: float,
        masking: bool,
        seed: int,
        expected_final: bool = False,
        refused_reward: float | None = None,
    ):
        """`expected_final`: store architecture b's final moves in the stochastic mode with the reward
        averaged over the placement noise (`HandoverCore.expected_final_reward`), not the one drawn.
        `refused_reward`: architecture a's reward for a refused request, instead of the env's."""
        self.core, self.replay = core, replay
        self.refused_reward = refused_reward if core.arch == "a" else None
        self.expected_final = expected_final and core.stochastic and core.arch == "b"
        self.gamma, self.n_step, self.her, self.masking = gamma, n_step, her, masking
        self._rng = np.random.default_rng(seed)
        self._episodes: list[list[Step]] = [[] for _ in range(num_envs)]
        self._goals: list[tuple] = [()] * num_envs

    def shaped(self, rewards: np.ndarray, moved: np.ndarray, terminated: np.ndarray) -> np.ndarray:
        """The rewards training learns from: the env's, with a refused request's set (architecture a)."""
        if self.refused_reward is None:
            return rewards
        return np.where(~np.asarray(moved) & ~np.asarray(terminated), np.float32(self.refused_reward), rewards)

    def begin(self, which: np.ndarray, goal: np.ndarray, goal_theta: np.ndarray, goal_rel: np.ndarray) -> None:
        """Note the goal of each task whose episode starts now."""
        for i in np.flatnonzero(which):
            self._goals[i] = (int(goal[i]), float(goal_theta[i]), float(goal_rel[i]))
            self._episodes[i] = []

    def record(
        self,
        obs: np.ndarray,
        actions: np.ndarray,
        rewards: np.ndarray,
        next_obs: np.ndarray,
        next_mask: np.ndarray,
        terminated: np.ndarray,
        truncated: np.ndarray,
        moved: np.ndarray,
        states: tuple,
        draws: tuple[Draw | None, Draw | None] = (None, None),
    ) -> None:
        """One batched step; `states` are the (pos, theta, arm, offset) arrays before it, `draws` the
        draw its observations were measured with and its own (stochastic mode)."""
        pos, theta, arm, offset = states
        seen, step_draw = draws
        for i in range(len(actions)):
            noisy = {} if offset is None else {"offset": offset[i], "seen": _row(seen, i), "draw": _row(step_draw, i)}
            self._episodes[i].append(
                Step(
                    obs[i],
                    int(actions[i]),
                    float(rewards[i]),
                    next_obs[i],
                    next_mask[i],
                    int(pos[i]),
                    float(theta[i]),
                    int(arm[i]),
                    bool(moved[i]),
                    **noisy,
                )
            )
        for i in np.flatnonzero(terminated | truncated).tolist():
            self._flush(self._episodes[i], bool(terminated[i]), self._goals[i])
            if self.her > 0 and self._rng.random() < self.her:
                relabelled = self.hindsight(self._episodes[i], self._goals[i])
                if relabelled is not None:
                    self._flush(*relabelled)
            self._episodes[i] = []

    def _flush(self, episode: list[Step], terminated: bool, goal: tuple) -> None:
        if self.expected_final and terminated and not _calm(episode[-1]):  # a calm task's reward is exact
            episode = episode[:-1] + [self._averaged(episode[-1], goal)]
        obs, actions, rewards, next_obs, next_mask = (
            np.array([getattr(s, f) for s in episode]) for f in ("obs", "action", "reward", "next_obs", "next_mask")
        )
        returns, boot, discount = n_step_transitions(rewards, terminated, self.n_step, self.gamma)
        self.replay.add(obs, actions, returns, next_obs[boot], discount, next_mask[boot] if self.masking else None)

    def _averaged(self, final: Step, goal: tuple) -> Step:
        """The episode's final move with its reward averaged over the placement noise.

        A final move's drawn outcome swings its reward between +10 and a miss's cost; a Q-network
        has to average many such draws to tell a move 3 deg off the goal from one 1 deg off.
        The average is what Q-learning converges to anyway, so the optimum is the same."""
        goal_idx, goal_theta, _ = goal
        assert final.offset is not None  # the stochastic mode's steps carry it
        seen = self._measured((final.pos, final.theta, final.arm, final.offset), final.seen)
        reward = self.core.expected_final_reward(
            final.pos, final.theta, goal_idx, goal_theta, final.action, final.offset, seen
        )
        return final._replace(reward=float(reward))

    # -- hindsight ------------------------------------------------------------------------------

    def hindsight(self, episode: list[Step], goal: tuple) -> tuple[list[Step], bool, tuple] | None:
        """(steps, terminated, goal): the episode replayed towards a configuration it reached, or None.

        A goal is (index, yaw, theta_g^rel)."""
        c, ws = self.core, self.core.ws
        states = [(s.pos, s.theta, s.arm, s.offset) for s in episode]
        actions = [s.action for s in episode]
        # The state after the last step: replay the episode as it was.
        goal_idx, goal_theta, goal_rel = goal
        seen_by = [s.seen for s in episode] + [episode[-1].draw]  # the draw each state was observed with
        last, offset = c.step(
            *states[-1][:3],
            goal_idx,
            goal_theta,
            goal_rel,
            actions[-1],
            states[-1][3],
            episode[-1].draw,
            self._measured(states[-1], seen_by[-2]),
        )
        states.append((int(last.pos), float(last.theta), int(last.arm), offset))
        moved = [k for k, s in enumerate(episode) if s.moved]
        if c.arch == "b":
            if not moved:
                return None
            k = moved[self._rng.integers(len(moved))]
            if c.stochastic:  # its steps carry their draws
                pos_k, theta_k = self._sent_to(states[k], goal, actions[k], episode[k])
            else:
                pos_k, theta_k = states[k + 1][:2]
            mover, _, _ = decode_action(ws, actions[k])
            # The same pick-and-place, now called the final move to the goal it was sent to.
            new_actions = actions[:k] + [2 * len(ws.mutual) + int(mover)]
            new_goal = (int(pos_k), float(theta_k), 0.0)
        else:
            # The goal the rule would see reached at state j: the final arm's relative yaw as it was seen there.
            f = c.final_arm
            seen = [self._measured(state, by) for state, by in zip(states, seen_by, strict=True)]
            sites = [c.site(state[0]) if m[2] is None else m[2] for state, m in zip(states, seen, strict=True)]
            ready_at = [j for j in range(1, len(states)) if sites[j].reach[f]]
            if not ready_at:
                return None
            j = ready_at[self._rng.integers(len(ready_at))]
            new_goal = (goal_idx, goal_theta, float(wrap(seen[j][1] - sites[j].phi[f])))
            new_actions = actions[:j] + [0]  # the rule makes the final move from state j
        draws = [(s.seen, s.draw) for s in episode]
        if c.stochastic:  # a's final move from the last state was never made: it meets fresh noise (none: calm)
            fresh = draw(self._rng)
            draws.append((episode[-1].draw, calmed(fresh, True) if _calm(episode[-1]) else fresh))
        return (*self._replay(states[0], new_actions, new_goal, draws), new_goal)

    def _measured(self, state: tuple, by: Draw | None) -> Measurement:
        """What the camera saw of the block in `state` (pos, theta, arm, offset), measured with draw `by`."""
        pos, theta, _, offset = state
        return self.core.measure(pos, theta, offset, by)

    def _sent_to(self, state: tuple, goal: tuple, action: int, step: Step) -> tuple[int, float]:
        """(grid point, yaw) a noisy move was sent to: where it would have put the block without a
        placement error or a missed grasp.

        Architecture b's hindsight goal in the stochastic mode. The block's true landing pose would be
        a goal the replayed final move always hits, whatever its error, so the policy would learn that
        a final move several degrees off still succeeds; towards the commanded pose it succeeds only
        when its own draw keeps the yaw within the tolerance, as in the env."""
        assert step.draw is not None  # the stochastic mode's steps carry their draws
        calm = step.draw._replace(place_yaw=np.zeros_like(step.draw.place_yaw), miss=np.ones_like(step.draw.miss))
        pos, theta, arm, offset = state
        goal_idx, goal_theta, goal_rel = goal
        seen = self._measured(state, step.seen)
        tr, _ = self.core.step(pos, theta, arm, goal_idx, goal_theta, goal_rel, action, offset, calm, seen)
        return int(tr.pos), float(tr.theta)

    def _replay(self, start: tuple, actions: list[int], goal: tuple, draws: list) -> tuple[list[Step], bool]:
        """The actions from `start` towards `goal`; draws[t]: (seen, draw) of step t, as the episode met them."""
        c = self.core
        goal_idx, goal_theta, goal_rel = goal
        pos, theta, arm, offset = start
        episode, terminated = [], False
        seen = self._measured(start, draws[0][0] if c.stochastic else None)
        obs = c.encode(pos, seen, arm, goal_idx, goal_theta, goal_rel)
        for t, action in enumerate(actions):
            # A step's observation is the one its predecessor's move was measured with (`seen` of step t is
            # the draw of step t - 1), so each state is observed once.
            seen_by, step_draw = draws[t] if c.stochastic else (None, None)
            tr, new_offset = c.step(pos, theta, arm, goal_idx, goal_theta, goal_rel, action, offset, step_draw, seen)
            before = (pos, theta, arm)
            noisy = {} if offset is None else {"offset": offset, "seen": seen_by, "draw": step_draw}
            pos, theta, arm, offset = int(tr.pos), float(tr.theta), int(tr.arm), new_offset
            seen = self._measured((pos, theta, arm, offset), step_draw)
            next_obs = c.encode(pos, seen, arm, goal_idx, goal_theta, goal_rel)
            reward = float(self.shaped(np.asarray(tr.reward), np.asarray(tr.moved), np.asarray(tr.terminated)))
            episode.append(
                Step(
                    obs,
                    action,
                    reward,
                    next_obs,
                    c.seen_mask(pos, goal_idx, seen),
                    *before,
                    bool(tr.moved),
                    **noisy,
                )
            )
            obs = next_obs
            if tr.terminated:
                terminated = True
                break
        return episode, terminated


def _row(batch: Draw | None, i: int) -> Draw | None:
    """Task i's part of a batched draw."""
    return None if batch is None else Draw(*(field[i] for field in batch))
