"""Controls of `amr-ray evaluate` (issue 16) inside the learner, as hooks `DDPGAgent` takes:
without one, its arithmetic is untouched.

`RewardControl`: what plain DDPG learns from in place of the reward it sees, so that an
evolved AMR can be compared with a transform of the reward that has no state or transition
in it:

    r' = (1 + gain) * r + shift_e        (then + beta*A + reward_shift as always)

- the affine control: `gain` = k and the constant c in the agent's `reward_shift`, fitted to
  a genome's logged trial (analysis/evaluation.py);
- the realised offset: `episode_shifts[e]` = the genome's mean beta*A in episode e of its
  logged trial, replayed as a time-varying shift.

`r` is the reward as the agent sees it (the env's times agent.reward_scale).

`FeatureFreeze` (amr.freeze): AMR inputs replaced by their running mean within the trial, so
that each input's share of an AMR's effect can be measured.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from amr_ray.learner import kernels
from amr_ray.learner.amr import N_FEATURES, augmentation, features


@dataclass(frozen=True)
class RewardControl:
    gain: float = 0.0  # k of r' = (1 + k) r
    episode_shifts: tuple[float, ...] = ()  # shift of episode e; empty: none

    def __post_init__(self) -> None:
        if not all(math.isfinite(v) for v in (self.gain, *self.episode_shifts)):
            raise ValueError("a reward control must be finite")

    def reward(self, r: float, episode: int) -> float:
        """r' of a transition of `episode` (IndexError past the replayed episodes)."""
        shift = self.episode_shifts[episode] if self.episode_shifts else 0.0
        return (1.0 + self.gain) * r + shift

    def check_episodes(self, episodes: int) -> None:
        """A replayed offset must cover every episode of the run."""
        if self.episode_shifts and len(self.episode_shifts) < episodes:
            raise ValueError(
                f"a realised offset of {len(self.episode_shifts)} episodes cannot replay"
                f" {episodes} (agent.episodes)"
            )

    def to_dict(self) -> dict[str, Any]:
        return {"gain": self.gain, "episode_shifts": list(self.episode_shifts)}

    @classmethod
    def of_member(cls, member: Mapping[str, Any]) -> RewardControl | None:
        """The control a trial's member carries (`reward_gain`, `episode_shifts`); None for
        every other member, so that their agents stay exactly as they were."""
        gain = float(member.get("reward_gain") or 0.0)
        shifts = tuple(float(v) for v in member.get("episode_shifts") or ())
        if gain == 0.0 and not shifts:
            return None
        return cls(gain=gain, episode_shifts=shifts)


def affine_genome(genome: Any) -> tuple[float, RewardControl]:
    """amr.kind 'affine' (the compute-matched search baseline): a genome (c, k) is plain DDPG
    learning from r' = (1 + k) r + c, so (the agent's reward_shift c, the control of k);
    there is no network and no beta. The same transform as the affine control's."""
    c, k = (float(x) for x in genome)
    return c, RewardControl(gain=k)


class FeatureFreeze:
    """amr.freeze: the AMR network gets features `frozen` (indices of x = [|delta|, r, H(s),
    H(s')]) as their running mean over the trial's transitions so far, the current one
    included (so the first transition sees its own value), and the others as they are. The
    sums run over every transition the agent observed, in order; they are part of the
    agent's state (checkpoints)."""

    def __init__(self, frozen: list[int] | tuple[int, ...]) -> None:
        self.frozen = np.asarray(sorted(set(frozen)), dtype=np.intp)
        self.sums = np.zeros(N_FEATURES)
        self.count = 0

    def features(self, x: np.ndarray) -> np.ndarray:
        """Record x (the transition's real features) and return what the network gets."""
        self.count += 1
        self.sums += x
        out = x.copy()
        out[self.frozen] = self.sums[self.frozen] / self.count
        return out

    def augmentation(
        self,
        genome: np.ndarray,
        nets: tuple[np.ndarray, np.ndarray, np.ndarray],
        s: np.ndarray,
        a: np.ndarray,
        r: float,
        s2: np.ndarray,
        terminated: bool,
        ha: int,
        hc: int,
        low: np.ndarray,
        high: np.ndarray,
        gamma: float,
    ) -> float:
        """A of one transition with the frozen features: amr.transition_augmentation in its
        parts (the same compiled TD error, features and network)."""
        actor_t, critic, critic_t = nets
        delta = kernels.td_error(
            actor_t, critic, critic_t, s, a, r, s2, float(terminated), ha, hc, low, high, gamma
        )
        return float(augmentation(genome, self.features(features(delta, r, s, s2))))

    def state_dict(self) -> dict[str, Any]:
        return {"sums": self.sums.copy(), "count": self.count}

    def load_state_dict(self, state: Mapping[str, Any]) -> None:
        self.sums[:] = state["sums"]
        self.count = int(state["count"])
