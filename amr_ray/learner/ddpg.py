"""DDPG with Augmented Memory Replay: the paper's Algorithm 1 for one agent.

Read this top to bottom against Algorithm 1 (and SPEC §1-§2):

    initialise actor mu, critic Q, targets mu' <- mu, Q' <- Q, replay R     DDPGAgent.__init__
    for episode e = 0 .. E-1:                                               AgentRun.run_episode
        sigma_e = noise_start + (noise_end - noise_start) * e / (E - 1)     noise_sigma
        for each step t:
            a = clip(mu(s) + N(0, sigma_e^2), low, high)                    DDPGAgent.act
            s', r, terminated, truncated = env.step(a)
            x = [|delta|, r, H(s), H(s')] with the current networks         DDPGAgent.remember
            r' = r + beta * A(x)              (A = 0 for the baseline)
            store (s, a, r', s', terminated) in R
            once |R| >= learning_starts:                                    DDPGAgent.learn
                sample 32 transitions uniformly with replacement
                y = r' + gamma * (1 - terminated) * Q'(s', mu'(s'))
                critic: Adam step on mean (y - Q(s, a))^2
                actor:  Adam step on -mean Q(s, mu(s))
                Q' <- tau Q + (1 - tau) Q',  mu' <- tau mu + (1 - tau) mu'
    fitness = sum over episodes of the raw return (never r')

The arithmetic lives in `kernels.py` (compiled); this module holds the algorithm's flow and
all of its state, which `state_dict`/`load_state_dict` capture exactly, so a trial restored
from a checkpoint continues bit for bit as if it had never stopped.
"""

from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass, field
from typing import Any

import gymnasium as gym
import numpy as np

from amr_ray.config import AgentConfig, AMRConfig
from amr_ray.learner import kernels
from amr_ray.learner.amr import check_genome, transition_augmentation
from amr_ray.learner.replay import ReplayBuffer


def noise_sigma(cfg: AgentConfig, episode: int) -> float:
    """Exploration noise of an episode: linear from noise_start (first) to noise_end (last)."""
    if cfg.episodes == 1:
        return cfg.noise_start
    frac = episode / (cfg.episodes - 1)
    return cfg.noise_start + (cfg.noise_end - cfg.noise_start) * frac


def init_mlp(rng: np.random.Generator, n_in: int, n_hidden: int, n_out: int) -> np.ndarray:
    """torch.nn.Linear's default init: every weight and bias ~ U(-1/sqrt(fan_in), +)."""
    theta = np.empty(kernels.mlp_size(n_in, n_hidden, n_out))
    w1, b1, w2, b2 = kernels.unpack(theta, n_in, n_hidden, n_out)
    for w, b, fan_in in ((w1, b1, n_in), (w2, b2, n_hidden)):
        bound = 1.0 / math.sqrt(fan_in)
        w[:] = rng.uniform(-bound, bound, size=w.shape)
        b[:] = rng.uniform(-bound, bound, size=b.shape)
    return theta


class DDPGAgent:
    """Networks, optimiser state, replay and the AMR genome of one agent."""

    def __init__(
        self,
        obs_dim: int,
        low: np.ndarray,
        high: np.ndarray,
        cfg: AgentConfig,
        amr: AMRConfig,
        genome: np.ndarray | None,
        rng: np.random.Generator,
    ) -> None:
        self.cfg = cfg
        self.beta = amr.beta
        self.genome = None if genome is None else check_genome(genome)
        self.rng = rng
        self.low = np.ascontiguousarray(low, dtype=np.float64)
        self.high = np.ascontiguousarray(high, dtype=np.float64)
        act_dim = self.low.shape[0]
        self.actor = init_mlp(rng, obs_dim, cfg.actor_hidden, act_dim)
        self.critic = init_mlp(rng, obs_dim + act_dim, cfg.critic_hidden, 1)
        self.actor_target = self.actor.copy()
        self.critic_target = self.critic.copy()
        # Adam's first (m) and second (v) moment estimates of each network
        self.adam = {
            f"{moment}_{net}": np.zeros_like(getattr(self, net))
            for net in ("actor", "critic")
            for moment in ("m", "v")
        }
        self.updates = 0
        self.first_update_wall: float | None = None  # time.time() when the first update ended
        self.replay = ReplayBuffer(cfg.buffer_size, obs_dim, act_dim)

    def act(self, s: np.ndarray, sigma: float) -> np.ndarray:
        noise = sigma * self.rng.standard_normal(self.low.shape[0])
        return kernels.explore(self.actor, s, noise, self.cfg.actor_hidden, self.low, self.high)

    def augment(
        self, s: np.ndarray, a: np.ndarray, r: float, s2: np.ndarray, terminated: bool
    ) -> float:
        """A(|delta|, r, H(s), H(s')) with the current networks; 0 for the baseline."""
        if self.genome is None:
            return 0.0
        cfg = self.cfg
        return transition_augmentation(
            self.genome, self.actor_target, self.critic, self.critic_target,
            s, a, r, s2, float(terminated),
            cfg.actor_hidden, cfg.critic_hidden, self.low, self.high, cfg.gamma,
        )  # fmt: skip

    def remember(
        self, s: np.ndarray, a: np.ndarray, r: float, s2: np.ndarray, terminated: bool
    ) -> float:
        """Store the transition with r' = r + beta * A in replay; returns A."""
        aug = self.augment(s, a, r, s2, terminated)
        self.replay.add(s, a, r + self.beta * aug, s2, terminated)
        return aug

    @property
    def ready(self) -> bool:
        return len(self.replay) >= self.cfg.learning_starts

    def learn(self) -> tuple[float, float]:
        """One update on a uniform minibatch. Returns (critic_loss, actor_loss)."""
        cfg, rb = self.cfg, self.replay
        idx = rb.sample_indices(self.rng, cfg.batch_size)
        self.updates += 1
        losses = kernels.replay_update(
            self.actor, self.critic, self.actor_target, self.critic_target,
            self.adam["m_actor"], self.adam["v_actor"],
            self.adam["m_critic"], self.adam["v_critic"], self.updates,
            rb.obs, rb.actions, rb.rewards, rb.next_obs, rb.terminated, idx,
            cfg.actor_hidden, cfg.critic_hidden, self.low, self.high,
            cfg.gamma, cfg.tau, cfg.actor_lr, cfg.critic_lr,
        )  # fmt: skip
        if self.first_update_wall is None:
            self.first_update_wall = time.time()
        return losses

    def state_dict(self) -> dict[str, Any]:
        return {
            "actor": self.actor.copy(),
            "critic": self.critic.copy(),
            "actor_target": self.actor_target.copy(),
            "critic_target": self.critic_target.copy(),
            "adam": {k: v.copy() for k, v in self.adam.items()},
            "updates": self.updates,
            "replay": self.replay.state_dict(),
            "rng": self.rng.bit_generator.state,
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        for name in ("actor", "critic", "actor_target", "critic_target"):
            getattr(self, name)[:] = state[name]
        for k, v in state["adam"].items():
            self.adam[k][:] = v
        self.updates = int(state["updates"])
        self.replay.load_state_dict(state["replay"])
        self.rng.bit_generator.state = state["rng"]


@dataclass(frozen=True)
class EpisodeRecord:
    episode: int
    ret: float  # raw return: the score
    augmented_return: float  # sum of r' = r + beta*A: what the agent learned from
    steps: int
    noise_sigma: float
    mean_abs_aug: float
    critic_loss: float  # means over the episode's updates; NaN before learning starts
    actor_loss: float
    wall_s: float

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["return"] = d.pop("ret")
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> EpisodeRecord:
        d = dict(d)
        d["ret"] = d.pop("return")
        return cls(**d)


@dataclass
class TrialResult:
    fitness: float
    augmented_fitness: float
    episodes: int
    env_steps: int
    status: str  # "ok" | "nan"
    history: list[EpisodeRecord] = field(default_factory=list)


def episode_seed(seed: int, episode: int) -> int:
    """The env reset seed of an episode: independent of what ran before, so restores match."""
    return int(np.random.SeedSequence([seed, episode]).generate_state(1)[0])


def make_env(env_id: str, max_episode_steps: int) -> gym.Env:
    spec = gym.spec(env_id)
    limit = min(spec.max_episode_steps or max_episode_steps, max_episode_steps)
    env = gym.make(env_id, max_episode_steps=limit, disable_env_checker=True)
    if not isinstance(env.action_space, gym.spaces.Box):
        raise ValueError(f"{env_id}: DDPG needs a Box action space, got {env.action_space}")
    return env


class AgentRun:
    """One agent learning for `cfg.episodes` episodes: the body of a trial.

    Iterate it (or call `run_episode`) to get one `EpisodeRecord` per episode; save and
    restore it between episodes with `state_dict`/`load_state_dict`.
    """

    def __init__(
        self,
        env_id: str,
        cfg: AgentConfig,
        amr: AMRConfig,
        genome: np.ndarray | list[float] | None,
        seed: int,
    ) -> None:
        self.env_id = env_id
        self.cfg = cfg
        self.seed = seed
        self.env = make_env(env_id, cfg.max_episode_steps)
        space = self.env.action_space
        obs_dim = int(np.prod(self.env.observation_space.shape))
        g = None if genome is None else np.asarray(genome, dtype=np.float64)
        rng = np.random.default_rng(seed)
        self.agent = DDPGAgent(obs_dim, space.low, space.high, cfg, amr, g, rng)
        self.episode = 0
        self.env_steps = 0
        self.status = "ok"
        self.history: list[EpisodeRecord] = []

    @property
    def done(self) -> bool:
        return self.episode >= self.cfg.episodes or self.status != "ok"

    def run_episode(self) -> EpisodeRecord:
        if self.done:
            raise RuntimeError("the run is over")
        t0 = time.perf_counter()
        agent, env, e = self.agent, self.env, self.episode
        sigma = noise_sigma(self.cfg, e)
        obs, _ = env.reset(seed=episode_seed(self.seed, e))
        s = np.asarray(obs, dtype=np.float64).ravel()
        ret = aug_ret = abs_aug = closs = aloss = 0.0
        steps = updates = 0
        while True:
            a = agent.act(s, sigma)
            obs, r, terminated, truncated, _ = env.step(a)
            r = float(r)
            s2 = np.asarray(obs, dtype=np.float64).ravel()
            aug = agent.remember(s, a, r, s2, terminated)
            ret += r
            aug_ret += r + agent.beta * aug
            abs_aug += abs(aug)
            steps += 1
            if agent.ready:
                c, ac = agent.learn()
                closs += c
                aloss += ac
                updates += 1
            if terminated or truncated:
                break
            s = s2
        nan = float("nan")
        rec = EpisodeRecord(
            episode=e,
            ret=ret,
            augmented_return=aug_ret,
            steps=steps,
            noise_sigma=sigma,
            mean_abs_aug=abs_aug / steps,
            critic_loss=closs / updates if updates else nan,
            actor_loss=aloss / updates if updates else nan,
            wall_s=time.perf_counter() - t0,
        )
        self.episode += 1
        self.env_steps += steps
        self.history.append(rec)
        losses = (rec.critic_loss, rec.actor_loss) if updates else ()
        if not all(math.isfinite(v) for v in (ret, aug_ret, abs_aug, *losses)):
            self.status = "nan"  # diverged: stop here, the GA counts it as failed
        return rec

    def __iter__(self):
        while not self.done:
            yield self.run_episode()

    def result(self) -> TrialResult:
        return TrialResult(
            fitness=sum(r.ret for r in self.history),
            augmented_fitness=sum(r.augmented_return for r in self.history),
            episodes=self.episode,
            env_steps=self.env_steps,
            status=self.status,
            history=list(self.history),
        )

    def state_dict(self) -> dict[str, Any]:
        return {
            "env_id": self.env_id,
            "seed": self.seed,
            "episode": self.episode,
            "env_steps": self.env_steps,
            "status": self.status,
            "history": [r.to_dict() for r in self.history],
            "agent": self.agent.state_dict(),
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        if state["env_id"] != self.env_id or state["seed"] != self.seed:
            raise ValueError("checkpoint belongs to another agent (env or seed differ)")
        self.episode = int(state["episode"])
        self.env_steps = int(state["env_steps"])
        self.status = state["status"]
        self.history = [EpisodeRecord.from_dict(d) for d in state["history"]]
        self.agent.load_state_dict(state["agent"])

    def close(self) -> None:
        self.env.close()
