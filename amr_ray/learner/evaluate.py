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
"""

from __future__ import annotations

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


def run_policy(
    env: gym.Env,
    actor: np.ndarray,
    actor_hidden: int,
    low: np.ndarray,
    high: np.ndarray,
    seed: int,
) -> tuple[float, int]:
    """One episode of a = clip(mu(s), low, high) from env.reset(seed=seed): (return, steps)."""
    zero = np.zeros(low.shape[0])  # sigma = 0: the noise term of DDPGAgent.act, drawn as 0
    obs, _ = env.reset(seed=seed)
    s = np.asarray(obs, dtype=np.float64).ravel()
    ret, steps = 0.0, 0
    while True:
        a = kernels.explore(actor, s, zero, actor_hidden, low, high)
        obs, r, terminated, truncated, _ = env.step(a)
        ret += float(r)
        steps += 1
        if terminated or truncated:
            return ret, steps
        s = np.asarray(obs, dtype=np.float64).ravel()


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
) -> list[EvalRecord]:
    """One evaluation point: the actor (a copy: nothing here can touch the learner) on `seeds`."""
    frozen = actor.copy()
    out = []
    for i, seed in enumerate(seeds):
        ret, steps = run_policy(env, frozen, actor_hidden, low, high, seed)
        out.append(EvalRecord(eval_index, after_episode, i, int(seed), ret, steps))
    return out
