"""The raw simulator's rate: the limit `amr-ray bench` is measured against (compare.py).

    python benchmarks/raw_simulator.py --env Reacher-v5 --steps 3000 --json

The same env as a trial's (`amr_ray.learner.ddpg.make_env` with the default config's
episode limit and the trial's episode reset seeds), stepped with uniform random actions
drawn before the clock starts, with no learning and no per-step sampling: env.step and the
resets are all that is timed. Prints one JSON object whose `steps_per_s` is over all `steps`
(MuJoCo has no warm-up to leave out) and whose `warmup_s` is the process start to the first
step, as `amr-ray bench` reports it.
"""

from __future__ import annotations

import argparse
import json
import resource
import sys
import time

import numpy as np

from amr_ray.bench import process_start_time, step_actions
from amr_ray.config import AgentConfig
from amr_ray.learner.ddpg import make_env
from amr_ray.threads import single_thread


def raw_rate(env_id: str, steps: int, seed: int = 0) -> dict[str, float | int | str]:
    single_thread()
    t_start = process_start_time()
    env = make_env(env_id, AgentConfig())  # bench's episode limit: the config's default
    space = env.action_space
    rng = np.random.default_rng(seed)
    actions = rng.uniform(space.low, space.high, size=(steps, *space.shape)).astype(space.dtype)
    first_step_at = time.time()
    wall, episodes = step_actions(env, actions, seed)
    env.close()
    return {
        "env": env_id,
        "steps": steps,
        "episodes": episodes,
        "steps_per_s": steps / wall,
        "warmup_s": first_step_at - t_start,
        "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
    }


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description="the raw simulator's steps/s, random actions")
    p.add_argument("--env", default="HalfCheetah-v5")
    p.add_argument("--steps", type=int, default=3000)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--json", action="store_true", help="(always JSON; accepted as bench does)")
    args = p.parse_args(argv)
    if args.steps <= 0:
        print("raw_simulator: --steps must be positive", file=sys.stderr)
        return 2
    print(json.dumps(raw_rate(args.env, args.steps, args.seed)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
