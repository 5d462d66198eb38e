"""DDPG with Augmented Memory Replay: the paper's Algorithm 1 for one agent.

Read this top to bottom against Algorithm 1 (and SPEC §1-§2):

    initialise actor mu, critic Q, targets mu' <- mu, Q' <- Q, replay R     DDPGAgent.__init__
    for episode e = 0 .. E-1:                                               AgentRun.run_episode
        sigma_e = noise_start + (noise_end - noise_start) * e / (E - 1)     noise_sigma
        for each step t (at most the time limit: the env's, or time_limit)  make_env
            a = clip(mu(s) + N(0, sigma^2), low, high)                      DDPGAgent.act
              (sigma = sigma_e; or, with noise_schedule exponential_update,
               noise_start * noise_decay**updates)
            s', r, terminated, truncated = env.step(a)
            r_s = reward_scale * r                     (1 in the paper's text reading)
            x = [|delta|, r_s, H(s), H(s')] with the current networks       DDPGAgent.remember
            r' = r_s + beta * A(x) (+ shift)  (A = 0 for the baseline; shift: 'shift' arm)
            store (s, a, r', s', terminated) in R
            once |R| >= learning_starts (or buffer_size: 'buffer_full'):    DDPGAgent.learn
                sample 32 transitions uniformly with replacement
                y = r' + gamma * (1 - terminated) * Q'(s', mu'(s'))
                critic: Adam step on mean (y - Q(s, a))^2
                actor:  Adam step on -mean Q(s, mu(s))
                Q' <- tau Q + (1 - tau) Q',  mu' <- tau mu + (1 - tau) mu'
              (agent.algorithm td3: twin critics, y with min(Q1', Q2') at the smoothed
               target action, the actor and targets every policy_delay updates)
        every `eval_every` episodes and after the last:                     AgentRun.evaluate
            noise-free evaluation of mu on the run's evaluation seeds       (evaluate.py)
    fitness = sum over episodes of the raw return (never r')

Everything after env.step (remember, learn, the next act) is `DDPGAgent.observe`: one call
into compiled code (step.py) for DDPG, the same arithmetic as the methods named above, which
it runs one by one for TD3, amr.freeze and `bench --profile`.

The arithmetic lives in `kernels.py` (compiled, in agent.precision: float32 by default,
float64 bit for bit as before that field existed); this module holds the algorithm's flow and
all of its state, which `state_dict`/`load_state_dict` capture exactly, so a trial restored
from a checkpoint continues bit for bit as if it had never stopped. The evaluation
(`evaluate.py`) reads the actor and nothing else: a run learns the same with or without it.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Any

import gymnasium as gym
import numpy as np

from amr_ray.config import AgentConfig, AMRConfig
from amr_ray.learner import kernels, step
from amr_ray.learner.amr import GENOME_SIZE, check_genome, transition_augmentation
from amr_ray.learner.controls import FeatureFreeze, RewardControl
from amr_ray.learner.draws import LiveState
from amr_ray.learner.evaluate import (
    SEED_SPLIT,
    EvalRecord,
    ReturnRecord,
    eval_due,
    eval_seeds,
    evaluate,
)
from amr_ray.learner.measures import eval_auc, eval_final, point_means
from amr_ray.learner.noise import noise_sigma
from amr_ray.learner.replay import ReplayBuffer

# Version of AgentRun.state_dict (a trial checkpoint). 1: unversioned (before evaluations).
CHECKPOINT_VERSION = 2

# step.observe's "no genome": the baseline
_NO_GENOME = np.empty(0)


def init_mlp(
    rng: np.random.Generator, n_in: int, n_hidden: int, n_out: int, dtype: Any = np.float64
) -> np.ndarray:
    """torch.nn.Linear's default init: every weight and bias ~ U(-1/sqrt(fan_in), +).

    Drawn in float64 whatever `dtype` (then rounded to it): the same seed starts a float32
    and a float64 learner from the same weights, and draws the same numbers after them."""
    theta = np.empty(kernels.mlp_size(n_in, n_hidden, n_out))
    w1, b1, w2, b2 = kernels.unpack(theta, n_in, n_hidden, n_out)
    for w, b, fan_in in ((w1, b1, n_in), (w2, b2, n_hidden)):
        bound = 1.0 / math.sqrt(fan_in)
        w[:] = rng.uniform(-bound, bound, size=w.shape)
        b[:] = rng.uniform(-bound, bound, size=b.shape)
    return theta.astype(dtype, copy=False)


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
        reward_shift: float = 0.0,
        control: RewardControl | None = None,
    ) -> None:
        self.cfg = cfg
        self.beta = amr.beta
        self.reward_shift = float(reward_shift)  # constant added to r' (the 'shift' arm)
        self.control = control  # an evaluate control's transform of r (learner/controls.py)
        self.control_episode = 0  # the episode the control's transitions belong to
        self.genome = None if genome is None else check_genome(genome)
        # amr.freeze: inputs of the AMR at their running mean (learner/controls.py)
        self.frozen = FeatureFreeze(amr.freeze) if amr.freeze and genome is not None else None
        self.rng = rng
        # agent.precision: the dtype of every array the kernels compute on (they compile
        # once per dtype); observations are converted to it as they arrive (AgentRun)
        self.dtype = np.dtype(cfg.precision)
        self.low = np.ascontiguousarray(low, dtype=self.dtype)
        self.high = np.ascontiguousarray(high, dtype=self.dtype)
        act_dim = self.low.shape[0]
        self.obs_dim, self.act_dim = obs_dim, act_dim
        self.actor = init_mlp(rng, obs_dim, cfg.actor_hidden, act_dim, self.dtype)
        self.critic = init_mlp(rng, obs_dim + act_dim, cfg.critic_hidden, 1, self.dtype)
        self.actor_target = self.actor.copy()
        self.critic_target = self.critic.copy()
        nets = ["actor", "critic"]
        if cfg.algorithm == "td3":  # the second critic, drawn after the first (fixed order)
            self.critic2 = init_mlp(rng, obs_dim + act_dim, cfg.critic_hidden, 1, self.dtype)
            self.critic2_target = self.critic2.copy()
            nets.append("critic2")
        self.nets = tuple(nets)
        # Adam's first (m) and second (v) moment estimates of each network
        self.adam = {
            f"{moment}_{net}": np.zeros_like(getattr(self, net))
            for net in self.nets
            for moment in ("m", "v")
        }
        # (load_state_dict writes into these arrays: the tuple stays theirs)
        self._ddpg_moments = tuple(
            self.adam[k] for k in ("m_actor", "v_actor", "m_critic", "v_critic")
        )
        self.updates = 0
        self.actor_updates = 0  # TD3's delayed policy updates (DDPG: = updates)
        self.first_update_wall: float | None = None  # time.time() when the first update ended
        self.replay = ReplayBuffer(cfg.buffer_size, obs_dim, act_dim, self.dtype)
        # observe() in one compiled call (step.py), drawing from rng's own state (draws.py);
        # TD3, amr.freeze and a generator other than NumPy's PCG64 take the four calls
        self.live_rng = LiveState.of(rng)
        self.fused = cfg.algorithm == "ddpg" and self.frozen is None and self.live_rng is not None
        self.learning_starts = cfg.learning_starts_n  # (a property: computed once here)
        genome_or_none = _NO_GENOME if self.genome is None else self.genome
        rb = self.replay
        # the minibatch's rows, drawn a step ahead by the fused step (step.observe says why)
        self._rows = np.empty(cfg.batch_size, np.int64)
        self._rows_drawn = False  # True between a step that drew the next step's rows and it
        # step.observe's arguments that stay the same for the agent's life (arrays written in
        # place, by load_state_dict too), passed as one tuple: ~25 attribute reads less a step
        self._step_fixed = (
            genome_or_none, self.beta, self.reward_shift,
            self.actor, self.critic, self.actor_target, self.critic_target, *self._ddpg_moments,
            rb.obs, rb.actions, rb.rewards, rb.next_obs, rb.terminated, self._rows,
            cfg.actor_hidden, cfg.critic_hidden, self.low, self.high,
            cfg.gamma, cfg.tau, cfg.actor_lr, cfg.critic_lr,
        )  # fmt: skip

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
        if self.frozen is not None:
            return self.frozen.augmentation(
                self.genome, (self.actor_target, self.critic, self.critic_target),
                s, a, r, s2, terminated,
                cfg.actor_hidden, cfg.critic_hidden, self.low, self.high, cfg.gamma,
            )  # fmt: skip
        return transition_augmentation(
            self.genome, self.actor_target, self.critic, self.critic_target,
            s, a, r, s2, float(terminated),
            cfg.actor_hidden, cfg.critic_hidden, self.low, self.high, cfg.gamma,
        )  # fmt: skip

    def remember(
        self, s: np.ndarray, a: np.ndarray, r: float, s2: np.ndarray, terminated: bool
    ) -> float:
        """Store the transition with r' = r + beta * A + reward_shift in replay; returns A.

        `r` is the reward as the agent sees it: the env's, times reward_scale."""
        aug = self.augment(s, a, r, s2, terminated)
        self.replay.add(s, a, self.stored_reward(r, aug), s2, terminated)
        return aug

    def stored_reward(self, r: float, aug: float) -> float:
        """r' = r + beta * A + reward_shift: what replay holds and the agent learns from
        (r transformed first by a control: (1 + k) r + shift_e)."""
        if self.control is not None:
            r = self.control.reward(r, self.control_episode)
        return r + self.beta * aug + self.reward_shift

    @property
    def ready(self) -> bool:
        return self.replay.size >= self.learning_starts

    def sigma(self) -> float:
        """The exploration noise of the next step (noise.py): of the episode, or after the
        updates so far (exponential_update)."""
        return noise_sigma(self.cfg, self.control_episode, self.updates)

    def observe(
        self, s: np.ndarray, a: np.ndarray, r: float, s2: np.ndarray, terminated: bool, last: bool
    ) -> tuple[np.ndarray | None, float, float, float | None, float | None]:
        """Everything after env.step: remember the transition (r' = r + beta * A + shift),
        learn once replay is warm, and act on s2 unless this was the episode's `last` step.
        Returns (the next action or None, A, r', critic_loss, actor_loss), a loss None when
        that network was not updated.

        One compiled call (step.py) where `fused`, i.e. DDPG without amr.freeze; otherwise, or
        with `fused` switched off (bench --profile times the parts), the four calls one by
        one. Both give the same numbers bit for bit (tests/test_learner.py)."""
        if not self.fused:
            if self._rows_drawn:  # the fused step drew this step's rows: they would be lost
                raise RuntimeError("DDPGAgent.fused was switched off within an episode")
            aug = self.remember(s, a, r, s2, terminated)
            losses: tuple[float | None, float | None] = (None, None)
            if self.ready:
                losses = self.learn()
            nxt = None if last else self.act(s2, self.sigma())
            return nxt, aug, self.stored_reward(r, aug), *losses
        rb = self.replay
        r_c = r if self.control is None else self.control.reward(r, self.control_episode)
        row = rb.reserve()
        # an update on the rows floor(u * size), with this transition in replay
        updates = self.ready
        if updates:
            self.updates += 1
            self.actor_updates += 1
        sigma, n_z = (0.0, 0) if last else (self.sigma(), self.act_dim)  # noise sigma * z
        # the next step's rows, drawn now if it is in this episode and will update
        size_next = 0 if last else min(rb.size + 1, rb.capacity)
        if size_next < self.learning_starts:
            size_next = 0
        drawn, self._rows_drawn = self._rows_drawn, size_next > 0
        # the generator's words are not in _step_fixed: a copied agent would copy them there
        # as a plain array, while its live_rng views the copied generator (draws.LiveState)
        aug, stored, closs, aloss, nxt = step.observe(
            *self._step_fixed, self.live_rng.words, self.updates, row,
            s, a, r, r_c, s2, float(terminated), updates, drawn, rb.size, sigma, n_z, size_next,
        )  # fmt: skip
        if not updates:
            return (None if last else nxt), aug, stored, None, None
        if self.first_update_wall is None:
            self.first_update_wall = time.time()
        return (None if last else nxt), aug, stored, closs, aloss

    def learn(self) -> tuple[float, float | None]:
        """One update on a uniform minibatch. Returns (critic_loss, actor_loss); the actor
        loss is None when the actor was not updated (TD3's delayed policy updates)."""
        cfg, rb = self.cfg, self.replay
        idx = rb.sample_indices(self.rng, cfg.batch_size)
        self.updates += 1
        if cfg.algorithm == "td3":
            losses = self._td3_update(idx)
        else:
            self.actor_updates += 1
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

    def _td3_update(self, idx: np.ndarray) -> tuple[float, float | None]:
        cfg, rb = self.cfg, self.replay
        # target policy smoothing, drawn after the minibatch: clip(N(0, sd^2), -c, c) in
        # units of half the action range (Fujimoto et al.'s policy_noise * max_action)
        half = 0.5 * (self.high - self.low)
        eps = self.rng.standard_normal((cfg.batch_size, self.act_dim)) * cfg.target_noise
        smoothing = np.clip(eps, -cfg.target_noise_clip, cfg.target_noise_clip) * half
        smoothing = np.asarray(smoothing, dtype=self.dtype)  # float64: the same array
        update_actor = self.updates % cfg.policy_delay == 0
        if update_actor:
            self.actor_updates += 1
        a = self.adam
        critic_loss, actor_loss = kernels.td3_update(
            self.actor, self.critic, self.critic2,
            self.actor_target, self.critic_target, self.critic2_target,
            a["m_actor"], a["v_actor"], a["m_critic"], a["v_critic"],
            a["m_critic2"], a["v_critic2"], self.updates, max(self.actor_updates, 1),
            rb.obs, rb.actions, rb.rewards, rb.next_obs, rb.terminated, idx, smoothing,
            cfg.actor_hidden, cfg.critic_hidden, self.low, self.high,
            cfg.gamma, cfg.tau, cfg.actor_lr, cfg.critic_lr, update_actor,
        )  # fmt: skip
        return critic_loss, (actor_loss if update_actor else None)

    def _param_names(self) -> tuple[str, ...]:
        return tuple(n for net in self.nets for n in (net, f"{net}_target"))

    def state_dict(self) -> dict[str, Any]:
        if self._rows_drawn:  # its uniforms are drawn and not yet used: not in any state
            raise RuntimeError("an agent's state is taken between episodes")
        return {
            **{name: getattr(self, name).copy() for name in self._param_names()},
            "adam": {k: v.copy() for k, v in self.adam.items()},
            "updates": self.updates,
            "actor_updates": self.actor_updates,
            "replay": self.replay.state_dict(),
            "rng": self.rng.bit_generator.state,
            **({"frozen": self.frozen.state_dict()} if self.frozen is not None else {}),
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        for name in self._param_names():
            getattr(self, name)[:] = state[name]
        for k, v in state["adam"].items():
            self.adam[k][:] = v
        self.updates = int(state["updates"])
        self.actor_updates = int(state.get("actor_updates", self.updates))
        self.replay.load_state_dict(state["replay"])
        self.rng.bit_generator.state = state["rng"]
        self._rows_drawn = False
        if self.frozen is not None:
            self.frozen.load_state_dict(state["frozen"])


@dataclass(frozen=True)
class EpisodeRecord(ReturnRecord):
    episode: int
    ret: float  # raw return: the score
    augmented_return: float  # sum of r' = r + beta*A (+ shift): what the agent learned from
    steps: int
    noise_sigma: float
    mean_abs_aug: float
    critic_loss: float  # means over the episode's updates; NaN before learning starts
    actor_loss: float
    wall_s: float


@dataclass
class TrialResult:
    fitness: float
    augmented_fitness: float
    episodes: int
    env_steps: int
    status: str  # "ok" | "nan"
    history: list[EpisodeRecord] = field(default_factory=list)
    eval_final: float = math.nan  # mean return of the last evaluation point (NaN: none)
    eval_auc: float = math.nan  # mean over evaluation points of their mean return
    evaluations: list[EvalRecord] = field(default_factory=list)
    # the final actor: obs_dim, act_dim, actor_hidden, action_low, action_high, actor (flat
    # parameters in kernels.py's layout)
    actor: dict[str, Any] = field(default_factory=dict)


def episode_seed(seed: int, episode: int) -> int:
    """The env reset seed of a learning episode: independent of what ran before, so restores
    match; < 2**31, so never an evaluation seed (evaluate.eval_seeds are >= 2**31)."""
    return int(np.random.SeedSequence([seed, episode]).generate_state(1)[0]) % SEED_SPLIT


def episode_limit(env_id: str, cfg: AgentConfig) -> int:
    """Steps after which an episode is truncated: the env's own limit capped at
    max_episode_steps, or agent.time_limit in its place (SPEC §3b)."""
    if cfg.time_limit != "env":
        return min(int(cfg.time_limit), cfg.max_episode_steps)
    own = gym.spec(env_id).max_episode_steps
    return min(own or cfg.max_episode_steps, cfg.max_episode_steps)


def make_env(env_id: str, cfg: AgentConfig) -> gym.Env:
    # gym.make's max_episode_steps replaces the spec's TimeLimit (truncation, not termination)
    env = gym.make(env_id, max_episode_steps=episode_limit(env_id, cfg), disable_env_checker=True)
    if not isinstance(env.action_space, gym.spaces.Box):
        raise ValueError(f"{env_id}: DDPG needs a Box action space, got {env.action_space}")
    return env


class AgentRun:
    """One agent learning for `cfg.episodes` episodes: the body of a trial.

    Iterate it (or call `run_episode`) to get one `EpisodeRecord` per episode; save and
    restore it between episodes with `state_dict`/`load_state_dict`. `seed` is the trial's
    (it seeds the networks, noise, sampling and training episodes); `eval_seed` is the
    EXPERIMENT's, from which alone the evaluation env seeds derive (shared by all members).
    """

    def __init__(
        self,
        env_id: str,
        cfg: AgentConfig,
        amr: AMRConfig,
        genome: np.ndarray | list[float] | None,
        seed: int,
        *,
        eval_seed: int = 0,
        reward_shift: float = 0.0,
        control: RewardControl | None = None,
    ) -> None:
        self.env_id = env_id
        self.cfg = cfg
        self.seed = seed
        self.eval_seed = int(eval_seed)
        self.env = make_env(env_id, cfg)
        space = self.env.action_space
        obs_dim = int(np.prod(self.env.observation_space.shape))
        g = None if genome is None else np.asarray(genome, dtype=np.float64)
        rng = np.random.default_rng(seed)
        if control is not None:
            control.check_episodes(cfg.episodes)
        self.agent = DDPGAgent(
            obs_dim, space.low, space.high, cfg, amr, g, rng, reward_shift, control
        )
        self.episode = 0
        self.env_steps = 0
        self.status = "ok"
        self.history: list[EpisodeRecord] = []
        self.eval_env: gym.Env | None = None  # its own env: the training env is untouched
        self.evaluations: list[EvalRecord] = []
        self.eval_s = 0.0  # wall time spent in evaluations

    @property
    def done(self) -> bool:
        return self.episode >= self.cfg.episodes or self.status != "ok"

    def run_episode(self) -> EpisodeRecord:
        if self.done:
            raise RuntimeError("the run is over")
        t0 = time.perf_counter()
        cfg, agent, env, e = self.cfg, self.agent, self.env, self.episode
        agent.control_episode = e
        first_sigma = agent.sigma()
        scale = cfg.reward_scale
        obs, _ = env.reset(seed=episode_seed(self.seed, e))
        dtype = agent.dtype  # the learner's precision: every row it stores and computes on
        s = np.asarray(obs, dtype=dtype).ravel()
        ret = aug_ret = abs_aug = closs = aloss = 0.0
        steps = updates = actor_updates = 0
        a = agent.act(s, first_sigma)
        while True:
            obs, r, terminated, truncated, _ = env.step(a)
            r = float(r)
            r_s = r * scale  # what the agent sees (exact at 1.0); the score stays r
            s2 = np.asarray(obs, dtype=dtype).ravel()
            last = terminated or truncated
            # remember (r' = r_s + beta * A), learn once warm, and the next action
            a, aug, stored, c, ac = agent.observe(s, a, r_s, s2, terminated, last)
            ret += r
            aug_ret += stored
            abs_aug += abs(aug)
            steps += 1
            if c is not None:
                closs += c
                updates += 1
            if ac is not None:
                aloss += ac
                actor_updates += 1
            if last:
                break
            s = s2
        nan = float("nan")
        rec = EpisodeRecord(
            episode=e,
            ret=ret,
            augmented_return=aug_ret,
            steps=steps,
            noise_sigma=first_sigma,  # the sigma of the episode's first step
            mean_abs_aug=abs_aug / steps,
            critic_loss=closs / updates if updates else nan,
            actor_loss=aloss / actor_updates if actor_updates else nan,
            wall_s=time.perf_counter() - t0,
        )
        self.episode += 1
        self.env_steps += steps
        self.history.append(rec)
        losses = (rec.critic_loss,) if updates else ()
        losses += (rec.actor_loss,) if actor_updates else ()
        if not all(math.isfinite(v) for v in (ret, aug_ret, abs_aug, *losses)):
            self.status = "nan"  # diverged: stop here, the GA counts it as failed
        elif eval_due(self.episode, self.cfg.episodes, self.cfg.eval_every):
            self.evaluate()
        return rec

    def evaluate(self) -> list[EvalRecord]:
        """One noise-free evaluation point of the current actor (evaluate.py), recorded."""
        t0 = time.perf_counter()
        if self.eval_env is None:
            self.eval_env = make_env(self.env_id, self.cfg)
        agent = self.agent
        point = self.evaluations[-1].eval_index + 1 if self.evaluations else 0
        recs = evaluate(
            self.eval_env, agent.actor, self.cfg.actor_hidden, agent.low, agent.high,
            eval_seeds(self.eval_seed, self.cfg.eval_episodes),
            eval_index=point, after_episode=self.episode,
            critic=agent.critic, critic_hidden=self.cfg.critic_hidden, gamma=self.cfg.gamma,
            reward_scale=self.cfg.reward_scale,
        )  # fmt: skip
        self.evaluations.extend(recs)
        self.eval_s += time.perf_counter() - t0
        return recs

    @property
    def last_eval_return(self) -> float | None:
        """Mean return of the evaluation point that followed the latest episode, if any."""
        if not self.evaluations or self.evaluations[-1].after_episode != self.episode:
            return None
        return point_means(self.evaluations)[-1]

    @property
    def learner_s(self) -> float:
        """Wall time in learning episodes and evaluations so far (restored ones included)."""
        return math.fsum(r.wall_s for r in self.history) + self.eval_s

    def actor_export(self) -> dict[str, Any]:
        """The current actor as plain data (the agents/ row of the results store)."""
        agent = self.agent
        return {
            "obs_dim": agent.obs_dim,
            "act_dim": agent.act_dim,
            "actor_hidden": self.cfg.actor_hidden,
            "action_low": agent.low.tolist(),
            "action_high": agent.high.tolist(),
            "actor": agent.actor.tolist(),
        }

    def __iter__(self):
        while not self.done:
            yield self.run_episode()

    def result(self) -> TrialResult:
        # math.fsum: exact, so the fitness the GA sees equals the one the writer recomputes
        return TrialResult(
            fitness=math.fsum(r.ret for r in self.history),
            augmented_fitness=math.fsum(r.augmented_return for r in self.history),
            episodes=self.episode,
            env_steps=self.env_steps,
            status=self.status,
            history=list(self.history),
            eval_final=eval_final(self.evaluations),
            eval_auc=eval_auc(self.evaluations),
            evaluations=list(self.evaluations),
            actor=self.actor_export(),
        )

    def _identity(self) -> dict[str, Any]:
        """What a checkpoint must agree on to be this agent's."""
        agent = self.agent
        return {
            "version": CHECKPOINT_VERSION,
            "env_id": self.env_id,
            "seed": self.seed,
            "eval_seed": self.eval_seed,
            "obs_dim": agent.obs_dim,
            "act_dim": agent.act_dim,
            "actor_hidden": self.cfg.actor_hidden,
            "critic_hidden": self.cfg.critic_hidden,
            "genome_size": 0 if agent.genome is None else GENOME_SIZE,
            "reward_shift": agent.reward_shift,
            "control": None if agent.control is None else agent.control.to_dict(),
            "freeze": [] if agent.frozen is None else agent.frozen.frozen.tolist(),
            "algorithm": self.cfg.algorithm,
            "precision": self.cfg.precision,
        }

    def state_dict(self) -> dict[str, Any]:
        return {
            **self._identity(),
            "episode": self.episode,
            "env_steps": self.env_steps,
            "status": self.status,
            "history": [r.to_dict() for r in self.history],
            "evaluations": [r.to_dict() for r in self.evaluations],
            "eval_s": self.eval_s,
            "agent": self.agent.state_dict(),
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore a checkpoint; a ValueError names everything in which it is not this agent's
        (version, env, seeds, shapes, genome size, reward shift, control) and nothing is
        changed."""
        want = self._identity()
        got = {**{k: state[k] for k in want if k in state}, "version": state.get("version", 1)}
        got.setdefault("precision", "float64")  # a checkpoint from before agent.precision
        diff = [f"{k} {got[k]!r} (expected {v!r})" for k, v in want.items() if got.get(k, v) != v]
        if diff:
            raise ValueError("checkpoint does not fit this agent: " + ", ".join(diff))
        self.episode = int(state["episode"])
        self.env_steps = int(state["env_steps"])
        self.status = state["status"]
        self.history = [EpisodeRecord.from_dict(d) for d in state["history"]]
        self.evaluations = [EvalRecord.from_dict(d) for d in state["evaluations"]]
        self.eval_s = float(state["eval_s"])
        self.agent.load_state_dict(state["agent"])

    def close(self) -> None:
        self.env.close()
        if self.eval_env is not None:
            self.eval_env.close()
