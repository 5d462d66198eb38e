"""`amr-ray bench`: the real trial loop (AMR on) for N env steps on one core, as JSON.

steps_per_s is the steady state: env steps per second over the episodes that run wholly
after learning has started (compilation and the no-learning warm-up excluded); warmup_s is
process start to the end of the first learning step: imports, the `learning_starts` steps
without learning, and any compilation or compiled-code cache loading. The compiled kernels
are cached on disk (amr_ray/learner/jit.py), so a machine's first process also pays the
compile (a few seconds) here and later ones only the loading: run `amr-ray bench` twice to
see both, or `python benchmarks/cold_start.py`.

The noise-free evaluations (agent.eval_every, agent.eval_episodes; the config's defaults
unless --eval-every/--eval-episodes) run as in a trial and are timed apart: eval_s, eval_steps,
eval_steps_per_s and eval_share (eval_s / run_s); steps_per_s counts learning episodes only.

--profile adds `profile`: the steady-state episodes' time per env step split into simulator,
act, AMR features, replay write, update and other (amr_ray/step_profile.py says what each
holds). Its timing costs each step ~1 us (five timed calls), which steps_per_s then includes.
To time the parts it runs them as four calls (DDPGAgent.observe unfused: the same numbers);
a run without --profile makes them one compiled call, so its steps_per_s is higher by what
the four dispatches and their Python cost (6-8 us a Reacher step here, benchmarks/README.md).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import resource
import sys
import time
from typing import Any

import numpy as np

from amr_ray.threads import single_thread


def process_start_time() -> float:
    """Wall-clock time at which this process started (Linux /proc), else now."""
    try:
        with open("/proc/self/stat") as f:
            start_ticks = int(f.read().rsplit(")", 1)[1].split()[19])
        with open("/proc/stat") as f:
            btime = next(int(line.split()[1]) for line in f if line.startswith("btime"))
        return btime + start_ticks / os.sysconf("SC_CLK_TCK")
    except (OSError, StopIteration, ValueError, IndexError):
        return time.time()


def step_actions(env: Any, actions: Any, seed: int, step: Any = None) -> tuple[float, int]:
    """(wall seconds, episodes ended) of stepping `env` through `actions` (drawn beforehand),
    resetting it with the trial's episode seeds whenever an episode ends: the raw simulator's
    loop, the limit the learner is measured against (benchmarks/raw_simulator.py,
    benchmarks/in_loop.py). `step` replaces env.step (a timed wrapper of it)."""
    from amr_ray.learner.ddpg import episode_seed

    step = step or env.step
    episodes = 0
    env.reset(seed=episode_seed(seed, episodes))
    t0 = time.perf_counter()
    for a in actions:
        _, _, terminated, truncated, _ = step(a)
        if terminated or truncated:
            episodes += 1
            env.reset(seed=episode_seed(seed, episodes))
    return time.perf_counter() - t0, episodes


def bench(
    env_id: str,
    steps: int,
    seed: int = 0,
    eval_every: int | None = None,
    eval_episodes: int | None = None,
    profile: bool = False,
    agent: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """One trial's learner loop on `env_id` for `steps` env steps; `agent`: agent-section
    settings (`--set agent.algorithm=td3`), validated by the caller."""
    from amr_ray.config import AgentConfig, AMRConfig
    from amr_ray.learner.ddpg import AgentRun

    single_thread()
    evals = {"eval_every": eval_every, "eval_episodes": eval_episodes}
    # The run ends at `steps` env steps, however long its episodes are (Ant's end early when
    # it falls), so the noise schedule spans `steps` episodes: sigma stays near noise_start.
    # The noise level changes no per-step cost.
    cfg = AgentConfig(
        **{
            "episodes": steps,
            **{k: v for k, v in evals.items() if v is not None},
            **(agent or {}),
        }
    )
    genome = np.random.default_rng(seed).uniform(-1.0, 1.0, 25)
    run = AgentRun(env_id, cfg, AMRConfig(), genome, seed)
    timer = None
    if profile:
        from amr_ray.step_profile import StepProfile

        timer = StepProfile(run)
    t_start = process_start_time()
    steady_steps = 0
    steady_s = 0.0
    t_run = time.time()
    while not run.done and run.env_steps < steps:
        learning_before = run.agent.updates > 0
        if timer is not None and learning_before and not steady_steps:
            timer.reset()  # the profile covers the steady-state episodes, as steps_per_s does
        rec = run.run_episode()
        if learning_before:  # the episode in which learning (and compiling) began is out
            steady_steps += rec.steps
            steady_s += rec.wall_s
    run.close()
    eval_steps = sum(r.steps for r in run.evaluations)
    run_s = time.time() - t_run
    out: dict[str, Any] = {
        "env": env_id,
        "algorithm": cfg.algorithm,
        "precision": cfg.precision,  # agent.precision: the figures depend on it
        "steps": run.env_steps,
        "steps_per_s": steady_steps / steady_s if steady_s else float("nan"),
        "warmup_s": (run.agent.first_update_wall or math.nan) - t_start,
        "run_s": run_s,
        "total_s": time.time() - t_start,
        "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
        "updates": run.agent.updates,
        "eval_every": cfg.eval_every,
        "eval_episodes": cfg.eval_episodes,
        "eval_points": len({r.eval_index for r in run.evaluations}),
        "eval_steps": eval_steps,
        "eval_s": run.eval_s,
        "eval_steps_per_s": eval_steps / run.eval_s if run.eval_s else None,
        "eval_share": run.eval_s / run_s if run_s else None,
    }
    if timer is not None:
        out["profile"] = timer.summary(steady_steps, steady_s) if steady_steps else None
    return out


def strict_json(out: dict[str, Any]) -> dict[str, Any]:
    """Non-finite figures (no learning step within --steps: no steady state, no warm-up
    end) become null, so that `--json` is JSON (which has no NaN); nested objects too."""
    return {
        k: strict_json(v)
        if isinstance(v, dict)
        else None
        if isinstance(v, float) and not math.isfinite(v)
        else v
        for k, v in out.items()
    }


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--env", default="HalfCheetah-v5", help="gymnasium env id")
    p.add_argument("--steps", type=int, default=20_000, help="environment steps to run")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument(
        "--eval-every", type=int, default=None, help="agent.eval_every (default: the config's)"
    )
    p.add_argument(
        "--eval-episodes",
        type=int,
        default=None,
        help="agent.eval_episodes (default: the config's)",
    )
    p.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="agent.KEY=VALUE",
        help="an agent setting, as in `amr-ray run --set` (e.g. agent.algorithm=td3)",
    )
    p.add_argument(
        "--profile",
        action="store_true",
        help="also print the time per env step split into simulator, act, AMR features, "
        "replay write, update and other",
    )


def _agent_overrides(env: str, overrides: list[str]) -> tuple[dict[str, Any], str | None]:
    """The agent settings of `--set agent.K=V`, validated as `run` validates them."""
    from amr_ray.config import ConfigError, apply_overrides, from_dict

    for item in overrides:
        if not item.startswith("agent."):
            return {}, f"--set {item!r}: bench takes agent.* settings only"
    try:
        data = apply_overrides({"env": env}, overrides)
        from_dict(data)
    except ConfigError as e:
        return {}, str(e)
    return dict(data.get("agent") or {}), None


def run(args: argparse.Namespace) -> int:
    from amr_ray.config import ConfigError, from_dict

    try:  # run's check of the env (registered, a Box action space with bounds, ...)
        from_dict({"env": args.env})
    except ConfigError as e:
        print(f"bench: --env: {str(e).removeprefix('config error: env: ')}", file=sys.stderr)
        return 2
    if args.steps <= 0:
        print("bench: --steps must be positive", file=sys.stderr)
        return 2
    if (args.eval_every is not None and args.eval_every < 0) or (
        args.eval_episodes is not None and args.eval_episodes < 1
    ):
        print("bench: --eval-every must be >= 0 and --eval-episodes >= 1", file=sys.stderr)
        return 2
    agent, problem = _agent_overrides(args.env, getattr(args, "overrides", []))
    if problem:
        print(f"bench: {problem}", file=sys.stderr)
        return 2
    out = bench(
        args.env, args.steps, args.seed, args.eval_every, args.eval_episodes, args.profile, agent
    )
    if args.json:
        print(json.dumps(strict_json(out), allow_nan=False))
        return 0
    profile = out.pop("profile", None)
    for k, v in out.items():
        print(f"{k:>12}: {v:.3f}" if isinstance(v, float) else f"{k:>12}: {v}")
    if args.profile:
        from amr_ray.step_profile import format_profile

        lines = format_profile(profile) if profile else [f"{'profile':>12}: none (no learning)"]
        print("\n".join(lines))
    return 0
