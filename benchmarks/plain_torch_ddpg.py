"""Plain eager-PyTorch DDPG: the baseline that ``amr-ray bench`` is compared against.

This is DDPG written the way a typical researcher writes it (SPEC.md section 1 settings):
``nn.Sequential`` networks, ``copy.deepcopy`` targets, a numpy ring buffer, one Adam update of
critic then actor then targets per environment step. No batching tricks, no compilation, no
custom kernels: it is meant to be the honest "what would I get without amr-ray" number.

    python benchmarks/plain_torch_ddpg.py --env HalfCheetah-v5 --steps 3000 --json

Timing (all wall clock):
- ``warmup_s``: process start -> the first learning step (interpreter start, imports, env
  construction, filling the buffer with ``learning_starts`` transitions).
- ``steps_per_s``: steady state, env steps per second over the learning phase after skipping the
  first ``learning_starts + steady_skip`` steps (default 1000 + 200).
- ``total_s``: process start -> end of the loop.
- ``peak_rss_mb``: ``resource.getrusage(RUSAGE_SELF).ru_maxrss / 1024`` (Linux reports KiB).
"""

# Taken before any third-party import so that warmup_s/total_s include the import cost.
import time

_SCRIPT_TOP = time.time()


def _process_start_time() -> tuple[float, str]:
    """Wall-clock time at which this process was started (exec), and how it was obtained.

    Linux: /proc/self/stat field 22 is the start time in clock ticks since boot; comparing it
    to CLOCK_BOOTTIME gives the process age, so interpreter start-up is included. Falls back to
    the time taken at the top of this script.
    """
    import os

    try:
        with open("/proc/self/stat") as f:
            stat = f.read()
        # The command name (field 2) may contain spaces: split after its closing parenthesis.
        fields = stat[stat.rindex(")") + 2 :].split()
        start_ticks = int(fields[19])  # field 22 overall; fields[0] is field 3
        age = time.clock_gettime(time.CLOCK_BOOTTIME) - start_ticks / os.sysconf("SC_CLK_TCK")
        now = time.time()
        if 0.0 <= age < 300.0 and now - age <= _SCRIPT_TOP:
            return now - age, "proc"
    except (OSError, ValueError, IndexError, AttributeError):
        pass
    return _SCRIPT_TOP, "script_top"


_PROCESS_START, _PROCESS_START_SOURCE = _process_start_time()

import argparse  # noqa: E402
import copy  # noqa: E402
import json  # noqa: E402
import math  # noqa: E402
import resource  # noqa: E402
import sys  # noqa: E402

import gymnasium as gym  # noqa: E402
import numpy as np  # noqa: E402
import torch  # noqa: E402
from torch import nn  # noqa: E402

_AFTER_IMPORTS = time.time()
torch.set_num_threads(1)

# SPEC.md section 1
ACTOR_HIDDEN = 30
CRITIC_HIDDEN = 50
ACTOR_LR = 1e-3
CRITIC_LR = 2e-3
GAMMA = 0.9
TAU = 0.01
BATCH_SIZE = 32
BUFFER_SIZE = 10_000
NOISE_START = 3.0
MAX_EPISODE_STEPS = 2000


class Actor(nn.Module):
    def __init__(self, obs_dim: int, act_dim: int, low: np.ndarray, high: np.ndarray):
        super().__init__()
        self.net = nn.Sequential(
            nn.Linear(obs_dim, ACTOR_HIDDEN),
            nn.ReLU(),
            nn.Linear(ACTOR_HIDDEN, act_dim),
            nn.Tanh(),
        )
        self.register_buffer("scale", torch.as_tensor((high - low) / 2.0, dtype=torch.float32))
        self.register_buffer("bias", torch.as_tensor((high + low) / 2.0, dtype=torch.float32))

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return self.net(obs) * self.scale + self.bias


class Critic(nn.Module):
    def __init__(self, obs_dim: int, act_dim: int):
        super().__init__()
        self.net = nn.Sequential(
            nn.Linear(obs_dim + act_dim, CRITIC_HIDDEN),
            nn.ReLU(),
            nn.Linear(CRITIC_HIDDEN, 1),
        )

    def forward(self, obs: torch.Tensor, act: torch.Tensor) -> torch.Tensor:
        return self.net(torch.cat([obs, act], dim=-1))


class ReplayBuffer:
    """FIFO ring buffer in numpy; uniform sampling with replacement."""

    def __init__(self, obs_dim: int, act_dim: int, capacity: int, rng: np.random.Generator):
        self.capacity = capacity
        self.rng = rng
        self.obs = np.zeros((capacity, obs_dim), dtype=np.float32)
        self.act = np.zeros((capacity, act_dim), dtype=np.float32)
        self.rew = np.zeros((capacity, 1), dtype=np.float32)
        self.next_obs = np.zeros((capacity, obs_dim), dtype=np.float32)
        self.terminated = np.zeros((capacity, 1), dtype=np.float32)
        self.ptr = 0
        self.size = 0

    def add(self, obs, act, rew, next_obs, terminated) -> None:
        self.obs[self.ptr] = obs
        self.act[self.ptr] = act
        self.rew[self.ptr] = rew
        self.next_obs[self.ptr] = next_obs
        self.terminated[self.ptr] = terminated
        self.ptr = (self.ptr + 1) % self.capacity
        self.size = min(self.size + 1, self.capacity)

    def sample(self, batch_size: int):
        idx = self.rng.integers(0, self.size, size=batch_size)
        return (
            torch.as_tensor(self.obs[idx]),
            torch.as_tensor(self.act[idx]),
            torch.as_tensor(self.rew[idx]),
            torch.as_tensor(self.next_obs[idx]),
            torch.as_tensor(self.terminated[idx]),
        )


def soft_update(target: nn.Module, source: nn.Module, tau: float) -> None:
    with torch.no_grad():
        for tp, sp in zip(target.parameters(), source.parameters(), strict=True):
            tp.mul_(1.0 - tau).add_(sp, alpha=tau)


def parse_args(argv=None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--env", default="Reacher-v5")
    p.add_argument("--steps", type=int, default=10_000, help="environment steps in total")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--learning-starts", type=int, default=1000)
    p.add_argument(
        "--episodes",
        type=int,
        default=None,
        help="episodes E of the noise schedule (default: steps / episode length, at least 2)",
    )
    p.add_argument(
        "--steady-skip",
        type=int,
        default=200,
        help="learning steps excluded from steps_per_s as warm-up",
    )
    p.add_argument("--json", action="store_true", help="print one JSON object and nothing else")
    return p.parse_args(argv)


def main(argv=None) -> int:
    args = parse_args(argv)
    torch.manual_seed(args.seed)
    rng = np.random.default_rng(args.seed)

    spec = gym.spec(args.env)
    limit = min(spec.max_episode_steps or MAX_EPISODE_STEPS, MAX_EPISODE_STEPS)
    env = gym.make(args.env, max_episode_steps=limit)
    obs_dim = env.observation_space.shape[0]
    act_dim = env.action_space.shape[0]
    low = env.action_space.low.astype(np.float32)
    high = env.action_space.high.astype(np.float32)
    episodes = args.episodes or max(2, math.ceil(args.steps / limit))

    actor = Actor(obs_dim, act_dim, low, high)
    critic = Critic(obs_dim, act_dim)
    actor_target = copy.deepcopy(actor)
    critic_target = copy.deepcopy(critic)
    actor_opt = torch.optim.Adam(actor.parameters(), lr=ACTOR_LR)
    critic_opt = torch.optim.Adam(critic.parameters(), lr=CRITIC_LR)
    buffer = ReplayBuffer(obs_dim, act_dim, BUFFER_SIZE, rng)

    obs, _ = env.reset(seed=args.seed)
    env.action_space.seed(args.seed)
    episode = 0
    episode_return = 0.0
    returns: list[float] = []
    sigma = NOISE_START
    critic_loss = actor_loss = float("nan")
    updates = 0
    t_first_learn = None
    steady_start_step = args.learning_starts + args.steady_skip
    t_steady = None

    for step in range(args.steps):
        if step == steady_start_step:
            t_steady = time.time()

        with torch.no_grad():
            mu = actor(torch.as_tensor(obs, dtype=torch.float32)).numpy()
        action = np.clip(mu + rng.normal(0.0, sigma, size=act_dim), low, high).astype(np.float32)

        next_obs, reward, terminated, truncated, _ = env.step(action)
        buffer.add(obs, action, reward, next_obs, float(terminated))
        episode_return += float(reward)
        obs = next_obs

        if buffer.size >= args.learning_starts:
            if t_first_learn is None:
                t_first_learn = time.time()
            s, a, r, s2, term = buffer.sample(BATCH_SIZE)

            with torch.no_grad():
                y = r + GAMMA * (1.0 - term) * critic_target(s2, actor_target(s2))
            q = critic(s, a)
            c_loss = nn.functional.mse_loss(q, y)
            critic_opt.zero_grad()
            c_loss.backward()
            critic_opt.step()

            a_loss = -critic(s, actor(s)).mean()
            actor_opt.zero_grad()
            a_loss.backward()
            actor_opt.step()

            soft_update(critic_target, critic, TAU)
            soft_update(actor_target, actor, TAU)
            critic_loss = c_loss.item()
            actor_loss = a_loss.item()
            updates += 1

        if terminated or truncated:
            returns.append(episode_return)
            episode_return = 0.0
            episode += 1
            sigma = max(0.0, NOISE_START * (1.0 - episode / (episodes - 1)))
            obs, _ = env.reset()

    t_end = time.time()
    env.close()

    steady_steps = args.steps - steady_start_step
    if t_steady is not None and steady_steps > 0 and t_end > t_steady:
        steps_per_s = steady_steps / (t_end - t_steady)
        steady_def = f"steps {steady_start_step}..{args.steps}"
    elif t_first_learn is not None:
        # Too short a run for the warm-up skip: fall back to the whole learning phase.
        steady_steps = args.steps - args.learning_starts
        steps_per_s = steady_steps / max(t_end - t_first_learn, 1e-9)
        steady_def = f"steps {args.learning_starts}..{args.steps} (run too short to skip)"
    else:
        steady_steps = args.steps
        steps_per_s = args.steps / max(t_end - _SCRIPT_TOP, 1e-9)
        steady_def = "no learning phase: whole loop"

    result = {
        "impl": "plain_torch",
        "env": args.env,
        "steps": args.steps,
        "steps_per_s": round(steps_per_s, 2),
        "steady_state": steady_def,
        "steady_steps": steady_steps,
        "warmup_s": None if t_first_learn is None else round(t_first_learn - _PROCESS_START, 3),
        "total_s": round(t_end - _PROCESS_START, 3),
        "peak_rss_mb": round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, 1),
        "process_start_source": _PROCESS_START_SOURCE,
        "imports_s": round(_AFTER_IMPORTS - _PROCESS_START, 3),
        "updates": updates,
        "episodes_done": episode,
        "episodes_schedule": episodes,
        "mean_return_last_10": (round(float(np.mean(returns[-10:])), 3) if returns else None),
        "last_critic_loss": None if math.isnan(critic_loss) else round(critic_loss, 5),
        "last_actor_loss": None if math.isnan(actor_loss) else round(actor_loss, 5),
        "torch": torch.__version__,
        "torch_threads": torch.get_num_threads(),
        "seed": args.seed,
    }
    if args.json:
        print(json.dumps(result))
    else:
        for k, v in result.items():
            print(f"{k:>22}: {v}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
