"""One DDPG update of two kernels.py files, side by side in one process.

    python benchmarks/update_ab.py OLD/amr_ray/learner/kernels.py amr_ray/learner/kernels.py
    python benchmarks/update_ab.py A.py B.py --envs Reacher-v5,Ant-v5 --precision float64

Each file is loaded as a module of its own (its imports, jit.py among them, come from the
`amr_ray` Python imports) and its `_replay_update` run in a compiled loop (no Python, no
dispatch between updates) at the agent's default settings (`AgentConfig`: the paper's
batch 32, actor 30 and critic 50 hidden units, replay of 10,000, gamma, tau and learning
rates), the env's own observation and action sizes, a replay full of random rows and a
different random minibatch at every update. The two sides alternate in blocks, `--blocks`
of `--updates` each, timed in thread CPU time, so a change in the host's pace falls on both
(this VM's pace moves by up to 2x within minutes: compare the ratio, not the times across
runs). Prints per env each side's minimum and median us per update, the median of the
blocks' A/B ratios (> 1: B is faster), and whether both sides' losses after the warm-up
were the same bit for bit (a change of loop order alone keeps them).

Random replay rows matter: a branch on a unit's sign that the same rows every time make
predictable costs a mispredict on half the rows of a random minibatch (benchmarks/README.md,
"Masks as selects").
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import statistics
import sys
import time

import numba as nb
import numpy as np

from amr_ray.config import AgentConfig
from amr_ray.learner.ddpg import make_env

CFG = AgentConfig()  # the defaults: the paper's settings (SPEC.md section 1)


def load(path: str, name: str):
    spec = importlib.util.spec_from_file_location(name, path)
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module  # numba resolves the module's globals through it
    spec.loader.exec_module(module)
    return module


def update_loop(kernels):
    """A compiled loop of `kernels._replay_update` (not cached: compiled here each run)."""
    update = kernels._replay_update

    @nb.njit(nogil=True)
    def loop(n, actor, critic, actor_t, critic_t, ma, va, mc, vc, obs, actions, rewards,
             next_obs, terminated, batches, ha, hc, low, high, gamma, tau, actor_lr,
             critic_lr):  # fmt: skip
        loss = 0.0
        for t in range(n):
            idx = batches[t % batches.shape[0]]
            loss = update(
                actor, critic, actor_t, critic_t, ma, va, mc, vc, t + 1,
                obs, actions, rewards, next_obs, terminated, idx,
                ha, hc, low, high, gamma, tau, actor_lr, critic_lr,
            )[0]  # fmt: skip
        return loss

    return loop


def agent_state(kernels, env: str, dtype, seed: int = 0) -> tuple:
    """Networks, Adam moments and a random replay memory: the loop's arguments after n."""
    with make_env(env, CFG) as e:
        n_obs, n_act = e.observation_space.shape[0], e.action_space.shape[0]
        low, high = e.action_space.low.astype(dtype), e.action_space.high.astype(dtype)
    ha, hc, replay = CFG.actor_hidden, CFG.critic_hidden, CFG.buffer_size
    rng = np.random.default_rng(seed)
    actor = (0.1 * rng.standard_normal(kernels.mlp_size(n_obs, ha, n_act))).astype(dtype)
    critic = 0.1 * rng.standard_normal(kernels.mlp_size(n_obs + n_act, hc, 1))
    critic = critic.astype(dtype)
    obs = rng.standard_normal((replay, n_obs)).astype(dtype)
    next_obs = rng.standard_normal((replay, n_obs)).astype(dtype)
    actions = rng.uniform(-1.0, 1.0, (replay, n_act)).astype(dtype)
    rewards = rng.standard_normal((replay, 1)).astype(dtype)
    terminated = np.zeros((replay, 1), dtype)
    # 997 minibatches: a prime, so blocks of round sizes do not repeat them in step
    batches = rng.integers(0, replay, (997, CFG.batch_size))
    moments = [np.zeros_like(x) for x in (actor, actor, critic, critic)]
    return (actor, critic, actor.copy(), critic.copy(), *moments, obs, actions, rewards,
            next_obs, terminated, batches, ha, hc, low, high,
            CFG.gamma, CFG.tau, CFG.actor_lr, CFG.critic_lr)  # fmt: skip


def compare(loops, states, updates: int, blocks: int) -> dict:
    per_side: list[list[float]] = [[], []]
    ratios = []
    for _ in range(blocks):
        us = []
        for loop, state, times in zip(loops, states, per_side, strict=True):
            t0 = time.thread_time()
            loop(updates, *state)
            us.append(1e6 * (time.thread_time() - t0) / updates)
            times.append(us[-1])
        ratios.append(us[0] / us[1])
    return {
        "a_min_us": round(min(per_side[0]), 2),
        "a_median_us": round(statistics.median(per_side[0]), 2),
        "b_min_us": round(min(per_side[1]), 2),
        "b_median_us": round(statistics.median(per_side[1]), 2),
        "a_over_b": round(statistics.median(ratios), 3),
    }


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("a", help="kernels.py of side A (e.g. the old one)")
    p.add_argument("b", help="kernels.py of side B")
    p.add_argument("--envs", default="Reacher-v5,Swimmer-v5,HalfCheetah-v5,Ant-v5")
    p.add_argument("--precision", choices=("float32", "float64"), default="float32")
    p.add_argument("--updates", type=int, default=2000, help="updates per block")
    p.add_argument("--blocks", type=int, default=9, help="blocks per side, alternating")
    p.add_argument("--warmup", type=int, default=1500, help="updates before timing")
    p.add_argument("--json", action="store_true")
    args = p.parse_args(argv)
    dtype = np.dtype(args.precision)
    sides = [load(args.a, "update_ab_a"), load(args.b, "update_ab_b")]
    loops = [update_loop(k) for k in sides]
    for env in args.envs.split(","):
        states = [agent_state(k, env, dtype) for k in sides]
        losses = [loop(args.warmup, *state) for loop, state in zip(loops, states, strict=True)]
        out = {"env": env, "precision": args.precision, **compare(loops, states, args.updates,
               args.blocks), "same_losses": bool(losses[0] == losses[1])}  # fmt: skip
        if args.json:
            print(json.dumps(out))
        else:
            print(
                f"{env:15s} us/update A min {out['a_min_us']:7.2f} median {out['a_median_us']:7.2f}"
                f" | B min {out['b_min_us']:7.2f} median {out['b_median_us']:7.2f}"
                f" | A/B {out['a_over_b']:.3f} | same losses: {out['same_losses']}"
            )
    return 0


if __name__ == "__main__":
    sys.exit(main())
