"""Reward controls of `amr-ray evaluate` (issue 16): what plain DDPG learns from in place of
the reward it sees, so that an evolved AMR can be compared with a transform of the reward
that has no state or transition in it.

    r' = (1 + gain) * r + shift_e        (then + beta*A + reward_shift as always)

- the affine control: `gain` = k and the constant c in the agent's `reward_shift`, fitted to
  a genome's logged trial (analysis/evaluation.py);
- the realised offset: `episode_shifts[e]` = the genome's mean beta*A in episode e of its
  logged trial, replayed as a time-varying shift.

`r` is the reward as the agent sees it (the env's times agent.reward_scale). The object is
handed to `DDPGAgent` as a hook: without one, the agent's arithmetic is untouched.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any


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
