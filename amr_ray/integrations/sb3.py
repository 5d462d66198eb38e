"""An evolved AMR in Stable-Baselines3: `AMRReplayBuffer` for SB3's DDPG and TD3 (docs/sb3.md).

    genome = load_genome("results/halfcheetah/results")          # or an `amr-ray export` dir
    model = TD3("MlpPolicy", env, replay_buffer_class=AMRReplayBuffer,
                replay_buffer_kwargs=genome.buffer_kwargs())     # {"genome": [...25], "beta": b}
    model.learn(100_000, callback=AMRCallback())

Each transition SB3 adds is augmented as amr-ray's learner does it (SPEC §2,
`amr_ray.learner.ddpg.DDPGAgent.remember`): x = [|delta|, r, H(s), H(s')] with

    delta = r + gamma * (1 - terminated) * Q'_1(s', mu'(s')) - Q_1(s, a)

taken with the model's current critic and its target actor and target critics at the moment
the transition is added, gamma the model's; terminated excludes time-limit truncation as
gymnasium defines it (SB3's `TimeLimit.truncated`, the same mask SB3's own critic target
uses); r is the env's reward times `reward_scale` (the learner's `agent.reward_scale`, 1 by
default), and the reward stored is r' = r + beta * A(x). For TD3 this is what amr-ray's
TD3 learner (`agent.algorithm: td3`) computes: the first critic and its target (the critic
TD3's actor follows), no target smoothing noise, so a genome evolved there sees here the
features it was evolved on.
H is the entropy of softmax of the raw (unnormalised) observation, r the env's reward.

SB3 works in its own action space: the buffer holds actions scaled to [-1, 1] and the
networks take and give those, so delta is computed there, as SB3's critic sees it.

Why a callback: SB3 builds the replay buffer in `_setup_model` before the policy, so the
buffer cannot be handed the networks when it is made. `AMRCallback` attaches the model to the
buffer in `init_callback`, which `learn()` runs before the first transition; calling
`model.replay_buffer.attach(model)` once does the same without a callback. An unattached
buffer refuses to add (a silent A = 0 would be plain TD3 under another name). The buffer
reads the networks through `model.policy` at every add, so `set_parameters` is seen; it does
not pickle the model (`save_replay_buffer` stays small): attach again after loading it.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.callbacks import BaseCallback

from amr_ray.integrations.genome import StoredGenome, load_genome
from amr_ray.learner.amr import batch_augmentation, batch_features, check_genome

__all__ = ["AMRCallback", "AMRReplayBuffer", "StoredGenome", "load_genome"]


class AMRReplayBuffer(ReplayBuffer):
    """SB3's `ReplayBuffer` that stores r' = r + beta * A(x) in place of r (see the module).

    Besides SB3's arrays it keeps, per stored transition, the env's reward (`raw_rewards`,
    before reward_scale) and A (`augmentations`, float64), so that scores can stay raw as
    amr-ray's do.
    """

    def __init__(
        self,
        buffer_size: int,
        observation_space: spaces.Space,
        action_space: spaces.Space,
        device: th.device | str = "auto",
        n_envs: int = 1,
        optimize_memory_usage: bool = False,
        handle_timeout_termination: bool = True,
        *,
        genome: Any,
        beta: float = 1.0,
        reward_scale: float = 1.0,
    ) -> None:
        if not isinstance(observation_space, spaces.Box):
            raise ValueError(
                f"AMRReplayBuffer: observations must be a Box, got {observation_space}"
            )
        if not isinstance(action_space, spaces.Box):
            raise ValueError(f"AMRReplayBuffer: actions must be a Box, got {action_space}")
        super().__init__(
            buffer_size,
            observation_space,
            action_space,
            device=device,
            n_envs=n_envs,
            optimize_memory_usage=optimize_memory_usage,
            handle_timeout_termination=handle_timeout_termination,
        )
        self.genome = check_genome(genome)
        self.beta = float(beta)
        if not np.isfinite(self.beta):
            raise ValueError("AMRReplayBuffer: beta must be finite")
        self.reward_scale = float(reward_scale)
        if not (np.isfinite(self.reward_scale) and self.reward_scale > 0):
            raise ValueError("AMRReplayBuffer: reward_scale must be > 0")
        self.raw_rewards = np.zeros((self.buffer_size, self.n_envs), dtype=np.float32)
        self.augmentations = np.zeros((self.buffer_size, self.n_envs), dtype=np.float64)
        self._model: BaseAlgorithm | None = None

    def attach(self, model: BaseAlgorithm) -> None:
        """Take the TD error from `model`'s networks (DDPG, TD3 or a subclass)."""
        policy = getattr(model, "policy", None)
        missing = [n for n in ("critic", "critic_target", "actor_target") if not hasattr(policy, n)]
        if missing:
            raise TypeError(
                f"AMRReplayBuffer: {type(model).__name__}'s policy has no {', '.join(missing)}; "
                "it needs a deterministic actor with target networks (DDPG, TD3)"
            )
        if model.get_vec_normalize_env() is not None:
            # the buffer holds raw observations and rewards, the networks see normalised
            # ones: the features and the TD error would be on different scales
            raise ValueError("AMRReplayBuffer: VecNormalize is not supported")
        self._model = model

    def td_errors(
        self, obs: np.ndarray, next_obs: np.ndarray, action: np.ndarray, reward: np.ndarray,
        terminated: np.ndarray,
    ) -> np.ndarray:  # fmt: skip
        """delta (n,) of n transitions with the attached model's current networks."""
        if self._model is None:
            raise RuntimeError(
                "AMRReplayBuffer is not attached to a model: pass callback=AMRCallback() to "
                "learn(), or call model.replay_buffer.attach(model)"
            )
        policy, gamma = self._model.policy, float(self._model.gamma)
        with th.no_grad():
            s, a, s2 = (self.to_torch(x) for x in (obs, action, next_obs))
            q = policy.critic.q1_forward(s, a)
            q_next = policy.critic_target.q1_forward(s2, policy.actor_target(s2))
        q = q.reshape(-1).cpu().numpy().astype(np.float64)
        q_next = q_next.reshape(-1).cpu().numpy().astype(np.float64)
        return reward + gamma * (1.0 - terminated) * q_next - q

    def add(
        self,
        obs: np.ndarray,
        next_obs: np.ndarray,
        action: np.ndarray,
        reward: np.ndarray,
        done: np.ndarray,
        infos: list[dict[str, Any]],
    ) -> None:
        n = self.n_envs
        # what SB3 will store, in its dtypes: the networks see exactly what they learn from
        s = np.asarray(obs, dtype=self.observations.dtype).reshape(n, *self.obs_shape)
        s2 = np.asarray(next_obs, dtype=self.observations.dtype).reshape(n, *self.obs_shape)
        a = np.asarray(action, dtype=self.actions.dtype).reshape(n, self.action_dim)
        raw = np.asarray(reward, dtype=np.float64).reshape(n)
        r = raw * self.reward_scale  # what the agent sees, as the learner's r_s; exact at 1
        terminated = np.asarray(done, dtype=np.float64).reshape(n)
        if self.handle_timeout_termination:
            truncated = np.array([info.get("TimeLimit.truncated", False) for info in infos])
            terminated = terminated * (1.0 - truncated)
        delta = self.td_errors(s, s2, a, r, terminated)
        aug = batch_augmentation(self.genome, batch_features(delta, r, s, s2))
        self.raw_rewards[self.pos] = raw
        self.augmentations[self.pos] = aug
        super().add(obs, next_obs, action, r + self.beta * aug, done, infos)

    def __getstate__(self) -> dict[str, Any]:
        state = self.__dict__.copy()
        state["_model"] = None  # the model pickles itself; re-attach after loading
        return state


class AMRCallback(BaseCallback):
    """Attaches the model to its `AMRReplayBuffer` when `learn()` starts (see the module)."""

    def _init_callback(self) -> None:
        buffer = self.model.replay_buffer
        if not isinstance(buffer, AMRReplayBuffer):
            raise TypeError(
                "AMRCallback: the model's replay buffer is a "
                f"{type(buffer).__name__}; use replay_buffer_class=AMRReplayBuffer"
            )
        buffer.attach(self.model)

    def _on_step(self) -> bool:
        return True
