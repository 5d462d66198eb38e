"""Noise-free evaluation of an actor (issue 8): what the agent can do, not what it explores.

An evaluation point runs the current actor mu for `eval_episodes` episodes with sigma = 0
(a = clip(mu(s) + 0, low, high)): no noise is drawn, nothing is written to replay, no
update is made, and it runs on its own env instance, so the learning run's state (networks,
optimisers, replay, RNG stream, training env) is exactly what it was before; a run with
evaluation learns bit for bit as one without.

Seeds (docs/contracts.md): the evaluation env seeds come from the EXPERIMENT seed only, so
every member and arm of a run is evaluated on the same episodes (they pair), and the same
list is used at every evaluation point (the curve compares like with like). Training
episode seeds are < 2**31 (`ddpg.episode_seed`), evaluation seeds >= 2**31: disjoint by
construction.

Learning diagnostics of each evaluation episode (issue 16; they tell optimism from shaping):
- `q0`: the critic's Q(s0, mu(s0)) at the episode's first state, and `discounted_return`:
  sum_t gamma^t * reward_scale * r_t of the episode (the reward as the agent sees it, without
  beta*A or any shift). q0 - discounted_return is the critic's over (+) or under (-)
  estimate of the noise-free policy's return; a learned offset (a shift c, a mean beta*A)
  shows in it as about c / (1 - gamma). The episode ends at the time limit, which the critic
  does not see as terminal: the truncated tail is gamma^T of the rest (0.9^50 ~ 0.005).
- `saturation`: the share of action components within 1% of the action range of a bound
  (|tanh| > 0.98 in the actor's output layer), over the episode's steps.
NaN where not computed (no critic given, or records from before them).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass
from typing import Any, Self

import gymnasium as gym
import numpy as np

from amr_ray.learner import kernels
from amr_ray.learner.measures import eval_auc, eval_final, point_means

__all__ = [
    "EvalRecord",
    "eval_auc",
    "eval_due",
    "eval_final",
    "eval_seeds",
    "evaluate",
    "point_means",
    "run_policy",
]

SEED_SPLIT = 2**31  # training episode seeds are below, evaluation seeds at or above
_EVAL_STREAM = 0x4556414C  # "EVAL": keeps this stream apart from any other SeedSequence use


def eval_seeds(experiment_seed: int, n: int) -> list[int]:
    """The env seeds of an evaluation point's `n` episodes, all in [2**31, 2**32)."""
    words = np.random.SeedSequence([experiment_seed, _EVAL_STREAM]).generate_state(n)
    return [SEED_SPLIT + int(w) % SEED_SPLIT for w in words]


def eval_due(episodes_done: int, total_episodes: int, eval_every: int) -> bool:
    """Whether an evaluation point follows learning episode `episodes_done` (1-based)."""
    if eval_every <= 0 or episodes_done <= 0:
        return False
    return episodes_done % eval_every == 0 or episodes_done == total_episodes


class ReturnRecord:
    """A dataclass record whose raw return is `ret` here and `return` in its dict, as in the
    results store's columns (`return` is a Python keyword)."""

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)  # type: ignore[call-overload]  # every subclass is a dataclass
        d["return"] = d.pop("ret")
        return d

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> Self:
        d = dict(d)
        d["ret"] = d.pop("return")
        return cls(**d)


@dataclass(frozen=True)
class EvalRecord(ReturnRecord):
    """One evaluation episode: the fields of the results store's evaluations/ minus the ids."""

    eval_index: int  # 0, 1, ... : which evaluation point of the trial
    after_episode: int  # learning episodes done before it
    eval_episode: int  # 0 .. eval_episodes-1 within the point
    env_seed: int
    ret: float  # raw return, sigma 0
    steps: int
    q0: float = math.nan  # critic's Q(s0, mu(s0))
    discounted_return: float = math.nan  # sum_t gamma^t reward_scale r_t
    saturation: float = math.nan  # share of action components at a bound


def run_policy(
    env: gym.Env,
    actor: np.ndarray,
    actor_hidden: int,
    low: np.ndarray,
    high: np.ndarray,
    seed: int,
) -> tuple[float, int]:
    """One episode of a = clip(mu(s), low, high) from env.reset(seed=seed): (return, steps)."""
    ep = policy_episode(env, actor, actor_hidden, low, high, seed)
    return ep.ret, ep.steps


@dataclass(frozen=True)
class PolicyEpisode:
    s0: np.ndarray  # the first observation
    ret: float  # raw return
    steps: int
    discounted_return: float  # sum_t gamma^t * reward_scale * r_t
    saturation: float  # share of action components within 1% of the range of a bound


SATURATED = 0.98  # |tanh| beyond it: within 1% of the action range of a bound


def policy_episode(
    env: gym.Env,
    actor: np.ndarray,
    actor_hidden: int,
    low: np.ndarray,
    high: np.ndarray,
    seed: int,
    *,
    gamma: float = 1.0,
    reward_scale: float = 1.0,
) -> PolicyEpisode:
    """One episode of a = clip(mu(s), low, high) from env.reset(seed=seed), with its
    discounted return and its actor saturation."""
    zero = np.zeros(low.shape[0])  # sigma = 0: the noise term of DDPGAgent.act, drawn as 0
    half, mid = (high - low) / 2.0, (high + low) / 2.0
    obs, _ = env.reset(seed=seed)
    s0 = s = np.asarray(obs, dtype=actor.dtype).ravel()  # the learner's precision
    ret = disc = 0.0
    discount = 1.0
    steps = saturated = 0
    while True:
        a = kernels.explore(actor, s, zero, actor_hidden, low, high)
        saturated += int(np.count_nonzero(np.abs((a - mid) / half) > SATURATED))
        obs, r, terminated, truncated, _ = env.step(a)
        ret += float(r)
        disc += discount * reward_scale * float(r)
        discount *= gamma
        steps += 1
        if terminated or truncated:
            return PolicyEpisode(s0, ret, steps, disc, saturated / (steps * low.shape[0]))
        s = np.asarray(obs, dtype=actor.dtype).ravel()


def evaluate(
    env: gym.Env,
    actor: np.ndarray,
    actor_hidden: int,
    low: np.ndarray,
    high: np.ndarray,
    seeds: Sequence[int],
    *,
    eval_index: int,
    after_episode: int,
    critic: np.ndarray | None = None,
    critic_hidden: int = 0,
    gamma: float = 1.0,
    reward_scale: float = 1.0,
) -> list[EvalRecord]:
    """One evaluation point: the actor (a copy: nothing here can touch the learner) on `seeds`;
    with the critic, also the learning diagnostics (q0; see the module's docstring)."""
    frozen = actor.copy()
    out = []
    for i, seed in enumerate(seeds):
        ep = policy_episode(
            env, frozen, actor_hidden, low, high, seed, gamma=gamma, reward_scale=reward_scale
        )
        q0 = math.nan
        if critic is not None:
            a0 = kernels.act(frozen, ep.s0, actor_hidden, low, high)
            x = np.concatenate([ep.s0, a0]).reshape(1, -1)
            q0 = float(kernels.critic_forward(critic, x, critic_hidden)[2][0, 0])
        rec = EvalRecord(
            eval_index, after_episode, i, int(seed), ep.ret, ep.steps,
            q0, ep.discounted_return, ep.saturation,
        )  # fmt: skip
        out.append(rec)
    return out
