"""The learner's own cost per env step, without the simulator.

    python benchmarks/learner_only.py --env Reacher-v5            # us per step, fused step
    python benchmarks/learner_only.py --env Reacher-v5 --unfused  # the four calls instead
    python benchmarks/learner_only.py --env Reacher-v5 --no-updates  # all but the update

The real trial loop (`AgentRun.run_episode`, AMR on, one update per step once learning has
started) with `env.step` replaced by a stand-in that returns stored observations: what is
timed is everything a step costs but the simulator (the act, the AMR features, the replay
write, the update, the loop's Python). Prints the median and minimum over `--episodes`
episodes of `--steps-per-episode` steps each (their `EpisodeRecord.wall_s`), after two
warm-up episodes. The share of the raw simulator's rate this leaves is raw / (raw + this).
With `--no-updates` replay never warms (learning_starts = buffer_size, past the run's
steps): the step without its update, whose difference from the default is the update's cost
in the loop.

To compare two commits, run it with each checkout first on PYTHONPATH (with this project
installed editable, the working directory alone does not choose the checkout: the JSON's
`amr_ray` says which was timed), alternating, on one core (`taskset -c 1`): the host's pace
drifts between minutes, so pairs taken close together say more than two series taken apart.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
from pathlib import Path

import numpy as np

from amr_ray.config import AgentConfig, load_config
from amr_ray.learner.ddpg import AgentRun


class _StoredObservations:
    """env.step / env.reset returning one of 64 fixed observations, reward 0.1, truncating
    every `limit` steps."""

    def __init__(self, shape: tuple[int, ...], limit: int) -> None:
        rng = np.random.default_rng(0)
        self.obs = [rng.standard_normal(shape) for _ in range(64)]
        self.limit, self.t = limit, 0

    def reset(self, seed: int | None = None):
        return self.obs[0], {}

    def step(self, action):
        self.t += 1
        return self.obs[self.t % 64], 0.1, False, self.t % self.limit == 0, {}

    def close(self) -> None:
        pass


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--env", default="Reacher-v5")
    p.add_argument("--episodes", type=int, default=15)
    p.add_argument("--steps-per-episode", type=int, default=200)
    p.add_argument("--unfused", action="store_true", help="DDPGAgent.observe's four calls")
    p.add_argument("--no-updates", action="store_true", help="replay never warms: no update")
    p.add_argument("--json", action="store_true")
    args = p.parse_args(argv)
    n = args.steps_per_episode
    if args.no_updates and (args.episodes + 2) * n >= AgentConfig().buffer_size:
        p.error("--no-updates: the run's steps must stay under the replay's size")
    cfg = load_config(
        None,
        [
            f"env={args.env}",
            f"agent.episodes={args.episodes + 2}",
            f"agent.max_episode_steps={n}",
            f"agent.learning_starts={'buffer_full' if args.no_updates else n}",
            "agent.eval_every=0",
        ],
    )
    run = AgentRun(args.env, cfg.agent, cfg.amr, [0.1] * 25, seed=1)
    obs, _ = run.env.reset(seed=0)
    run.env.close()
    run.env = _StoredObservations(np.shape(obs), n)
    if args.unfused:
        run.agent.fused = False  # an attribute older commits do not read: then always four
    run.run_episode()
    run.run_episode()  # learning starts at its first step
    us = [1e6 * rec.wall_s / rec.steps for rec in (run.run_episode() for _ in range(args.episodes))]
    import amr_ray

    out = {
        "amr_ray": str(Path(amr_ray.__file__).parent),
        "env": args.env,
        "fused": getattr(run.agent, "fused", False),
        "updates": run.agent.updates,
        "median_us_per_step": round(statistics.median(us), 2),
        "min_us_per_step": round(min(us), 2),
        "episodes": args.episodes,
        "steps_per_episode": n,
    }
    if args.json:
        print(json.dumps(out))
    else:
        print(
            f"{out['env']} {'fused' if out['fused'] else 'four calls'}: median"
            f" {out['median_us_per_step']} us/step, min {out['min_us_per_step']}"
            f" ({args.episodes} episodes of {n} steps{', no updates' if args.no_updates else ''})"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
