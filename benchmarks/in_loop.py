"""Where a learning step's time goes beside the simulator, with the fused step as trials run it.

    python benchmarks/in_loop.py --env Reacher-v5
    PYTHONPATH=/path/to/other/checkout python benchmarks/in_loop.py --env Reacher-v5 --json

`amr-ray bench --profile` splits a step into its parts, but to time them it runs the four
calls (DDPGAgent.observe unfused); this times the step a trial runs, one compiled call,
cutting it in two only: `env.step` and the rest. In one process, round after round, it runs
the raw simulator (the same env, uniform random actions drawn beforehand, as
raw_simulator.py) and then a real `AgentRun` learning (AMR on, one update per step, after
learning has started) for `--steps` env steps each, timing each `env.step` in both, so:

- `raw_us`: the raw loop's wall time per step, resets included (raw_simulator.py's rate);
- `raw_sim_us` and `sim_us`: `env.step` alone, in the raw loop and in the learning loop
  (their ratio, `sim_ratio`, is what the learner's work around the simulator costs it);
- `step_us`: the learning loop's wall time per step (EpisodeRecord.wall_s), resets included;
- `rest_us` = step_us - sim_us: the learner and the loop's Python;
- `share` = raw_us / step_us: the learner's share of the raw rate (compare.py's ours/raw).

Each figure is the median over `--rounds` rounds; a round's raw and learning runs are
seconds apart, so a change in the host's pace falls on both. The timer around `env.step`
costs both loops the same ~0.1 us a call. The `amr_ray` timed is whichever Python imports
(its path is in the output): put another checkout first on PYTHONPATH to time that one.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from pathlib import Path

import numpy as np

from amr_ray.bench import step_actions
from amr_ray.config import load_config
from amr_ray.learner.ddpg import AgentRun, make_env
from amr_ray.threads import single_thread


class _Timed:
    """`fn` with the seconds spent in it summed."""

    def __init__(self, fn) -> None:
        self.fn, self.seconds, self.calls = fn, 0.0, 0

    def __call__(self, *args):
        t0 = time.perf_counter()
        out = self.fn(*args)
        self.seconds += time.perf_counter() - t0
        self.calls += 1
        return out


def _raw_round(env, actions: np.ndarray, seed: int) -> tuple[float, float]:
    """(wall us per step with resets, env.step us per step) of stepping `actions`."""
    step = _Timed(env.step)
    wall, _ = step_actions(env, actions, seed, step)
    return 1e6 * wall / len(actions), 1e6 * step.seconds / step.calls


def measure(env_id: str, steps: int, rounds: int, seed: int = 0) -> dict:
    single_thread()
    cfg = load_config(None, [f"env={env_id}", "agent.episodes=100000", "agent.eval_every=0"])
    run = AgentRun(env_id, cfg.agent, cfg.amr, [0.1] * 25, seed=seed + 1)
    step = _Timed(run.env.step)
    run.env.step = step
    while run.agent.updates == 0:  # past learning_starts, and the kernels compiled or loaded
        run.run_episode()
    run.run_episode()
    raw_env = make_env(env_id, cfg.agent)
    space = raw_env.action_space
    rng = np.random.default_rng(seed)
    per_round = []
    for _ in range(rounds):
        actions = rng.uniform(space.low, space.high, (steps, *space.shape)).astype(space.dtype)
        raw_us, raw_sim_us = _raw_round(raw_env, actions, seed)
        step.seconds, step.calls = 0.0, 0
        n = wall = 0.0
        while n < steps:
            rec = run.run_episode()
            n += rec.steps
            wall += rec.wall_s
        sim_us, step_us = 1e6 * step.seconds / step.calls, 1e6 * wall / n
        per_round.append(
            {
                "raw_us": raw_us,
                "raw_sim_us": raw_sim_us,
                "sim_us": sim_us,
                "step_us": step_us,
                "rest_us": step_us - sim_us,
                "sim_ratio": sim_us / raw_sim_us,
                "share": raw_us / step_us,
            }
        )
    raw_env.close()
    run.close()
    import amr_ray

    return {
        "amr_ray": str(Path(amr_ray.__file__).parent),
        "env": env_id,
        "fused": run.agent.fused,
        "steps_per_round": steps,
        "rounds": rounds,
        **{k: round(statistics.median(r[k] for r in per_round), 3) for k in per_round[0]},
        "per_round": per_round,
    }


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--env", default="Reacher-v5")
    p.add_argument("--steps", type=int, default=2000, help="env steps per round and side")
    p.add_argument("--rounds", type=int, default=6)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--json", action="store_true")
    args = p.parse_args(argv)
    if args.steps <= 0 or args.rounds <= 0:
        print("in_loop: --steps and --rounds must be positive", file=sys.stderr)
        return 2
    out = measure(args.env, args.steps, args.rounds, args.seed)
    if args.json:
        print(json.dumps(out))
    else:
        print(
            f"{out['env']} ({'fused step' if out['fused'] else 'four calls'}), median of"
            f" {out['rounds']} rounds of {out['steps_per_round']} steps, us per step: raw"
            f" {out['raw_us']:.1f} (env.step {out['raw_sim_us']:.1f});"
            f" learning {out['step_us']:.1f}"
            f" = env.step {out['sim_us']:.1f} (x{out['sim_ratio']:.2f} its raw cost)"
            f" + rest {out['rest_us']:.1f}; share of raw {100 * out['share']:.0f}%"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
