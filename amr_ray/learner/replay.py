"""FIFO replay memory of fixed capacity, sampled uniformly with replacement (SPEC §1)."""

from __future__ import annotations

from typing import Any

import numpy as np


class ReplayBuffer:
    """A ring buffer of transitions (s, a, r', s', terminated) in preallocated arrays of the
    learner's precision (`dtype`: agent.precision).

    `rewards` holds the reward as stored for learning, i.e. the augmented r' under AMR.
    `rewards` and `terminated` are (capacity, 1) so a gathered batch is ready for the kernels.
    """

    def __init__(self, capacity: int, obs_dim: int, act_dim: int, dtype: Any = np.float64) -> None:
        self.capacity = capacity
        self.obs = np.zeros((capacity, obs_dim), dtype)
        self.actions = np.zeros((capacity, act_dim), dtype)
        self.rewards = np.zeros((capacity, 1), dtype)
        self.next_obs = np.zeros((capacity, obs_dim), dtype)
        self.terminated = np.zeros((capacity, 1), dtype)
        self.pos = 0  # next row to write: the oldest row once the buffer is full
        self.size = 0

    def __len__(self) -> int:
        return self.size

    def add(self, s: np.ndarray, a: np.ndarray, r: float, s2: np.ndarray, terminated: bool) -> None:
        i = self.pos
        self.obs[i] = s
        self.actions[i] = a
        self.rewards[i, 0] = r
        self.next_obs[i] = s2
        self.terminated[i, 0] = terminated
        self.pos = (i + 1) % self.capacity
        self.size = min(self.size + 1, self.capacity)

    def reserve(self) -> int:
        """The row the next transition goes to, counted as written (`add` without the copy:
        the caller writes it, step.observe)."""
        i = self.pos
        self.pos = (i + 1) % self.capacity
        self.size = min(self.size + 1, self.capacity)
        return i

    def sample_indices(self, rng: np.random.Generator, batch_size: int) -> np.ndarray:
        """Uniform with replacement over the filled rows: floor(u * size), u ~ U[0, 1).

        (Generator.integers costs ~6x Generator.random for a batch of 32 here.) step.observe
        applies the same rule to the same draws in compiled code.
        """
        return (rng.random(batch_size) * self.size).astype(np.int64)

    def state_dict(self) -> dict[str, Any]:
        n = self.size
        return {
            "capacity": self.capacity,
            "pos": self.pos,
            "size": n,
            # only the filled rows: a checkpoint of an early trial stays small
            "obs": self.obs[:n].copy(),
            "actions": self.actions[:n].copy(),
            "rewards": self.rewards[:n].copy(),
            "next_obs": self.next_obs[:n].copy(),
            "terminated": self.terminated[:n].copy(),
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        if state["capacity"] != self.capacity:
            raise ValueError("replay capacity differs from the checkpoint's")
        n = state["size"]
        for name in ("obs", "actions", "rewards", "next_obs", "terminated"):
            getattr(self, name)[:n] = state[name]
        self.pos, self.size = state["pos"], n
