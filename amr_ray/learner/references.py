"""Reference policies for the room check (SPEC §3b, `analysis/room.py`).

The zero-action and the uniformly random policy, run noise-free in the env on a run's
evaluation seeds, with the run's time limit; and the env's control-cost term, where its
reward is (a term that is never positive) - weight * |a|^2, which bounds any agent's score
under exploration noise.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import gymnasium as gym
import numpy as np

from amr_ray.config import AgentConfig
from amr_ray.learner.evaluate import eval_seeds


@dataclass(frozen=True)
class References:
    """Reference policies' noise-free returns on a run's evaluation seeds (per episode)."""

    zero_action: list[float]
    random_policy: list[float]
    seeds: list[int]
    episode_steps: int

    @property
    def zero_mean(self) -> float:
        return float(np.mean(self.zero_action))

    @property
    def random_mean(self) -> float:
        return float(np.mean(self.random_policy))


def control_cost(env: gym.Env) -> float | None:
    """The weight w where the env's reward is (a term <= 0) - w * |a|^2, else None.

    Known: Reacher (-w_dist * distance - w_ctrl * |a|^2) and Pendulum (-(theta^2 +
    0.1 theta_dot^2) - 0.001 u^2 with u the clipped torque, which is the action itself)."""
    u = env.unwrapped
    name = type(u).__name__
    if name == "ReacherEnv" and getattr(u, "_reward_dist_weight", 0) >= 0:
        return float(u._reward_control_weight)
    if name == "PendulumEnv":
        return 0.001
    return None


def _rollout(env: gym.Env, seed: int, policy: str, rng: np.random.Generator) -> tuple[float, int]:
    space = env.action_space
    env.reset(seed=seed)
    ret, steps = 0.0, 0
    while True:
        if policy == "zero":
            a = np.zeros(space.shape, dtype=space.dtype)
        else:
            a = rng.uniform(space.low, space.high).astype(space.dtype)
        _, r, terminated, truncated, _ = env.step(a)
        ret += float(r)
        steps += 1
        if terminated or truncated:
            return ret, steps


@functools.lru_cache(maxsize=64)
def _references(env_id: str, cfg: AgentConfig, experiment_seed: int) -> References:
    from amr_ray.learner.ddpg import make_env

    seeds = eval_seeds(experiment_seed, cfg.eval_episodes)
    env = make_env(env_id, cfg)
    try:
        zero = [_rollout(env, s, "zero", np.random.default_rng(0))[0] for s in seeds]
        rand, steps = [], 0
        for s in seeds:
            ret, steps = _rollout(env, s, "random", np.random.default_rng(s))
            rand.append(ret)
    finally:
        env.close()
    return References(zero_action=zero, random_policy=rand, seeds=seeds, episode_steps=steps)


def references(env_id: str, cfg: AgentConfig, experiment_seed: int) -> References:
    """Zero-action and random-policy returns on the run's evaluation seeds (the seeds the
    baselines' noise-free evaluations use), per episode; cached per process."""
    return _references(env_id, cfg, int(experiment_seed))


def control_model(env_id: str, cfg: AgentConfig) -> tuple[float, list[float], list[float]] | None:
    """(weight, low, high) of the env's control cost (see `control_cost`), or None."""
    from amr_ray.learner.ddpg import make_env

    env = make_env(env_id, cfg)
    try:
        w = control_cost(env)
        space = env.action_space
        return None if w is None else (w, space.low.tolist(), space.high.tolist())
    finally:
        env.close()
