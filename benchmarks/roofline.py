"""How far one DDPG update is from this core's arithmetic limit, and what issue 18's bar asks.

    python benchmarks/roofline.py
    python benchmarks/roofline.py --envs HalfCheetah-v5 --json

For each env it counts the multiply-adds of one update at the agent's default settings (the
paper's batch 32, actor 30 and critic 50 hidden units) from the env's sizes, times the
update as update_ab.py does (`kernels._replay_update` in a compiled loop, a random
minibatch at every update, thread CPU time, the minimum of `--blocks` blocks), and prints
the update's rate in multiply-adds per second beside the core's *attainable* rate in the
same dtype: a compiled loop, built as the kernels are (numba, no fastmath), of independent
multiply-adds on 2,048 values held in L1 (16 KB at float64), the best this code's style of
loop reaches (fewer values reached less here: 256 float32 values 28-41 G/s, 2,048 53).
`at_peak_us` is the update's time if every multiply-add ran at that rate: no kernel of the
same arithmetic, written this way, takes less on this core.

What is counted (B = batch, o/a = observation/action size, ha/hc = hidden units):
- forward passes: the target actor and the actor, B (o ha + ha a) each; the target critic,
  the critic and the critic on [s, mu(s)], B ((o + a) hc + hc) each;
- the critic's backward: B (hc + hc + (o + a) hc) (dW2, dz, dW1);
- the actor's backward: B (a hc + ha a + ha a + o ha) (da through the critic, dz1, dW2, dW1);
- not counted: Adam and the soft updates (~10 operations per parameter, ~2-5% of the rest),
  the ReLUs and tanh, the minibatch's gather. So the limit printed is a floor, slightly low.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from pathlib import Path

import numba as nb
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from update_ab import CFG, agent_state, update_loop

from amr_ray.learner import kernels


def update_mul_adds(n_obs: int, n_act: int, ha: int, hc: int, batch: int) -> int:
    """Multiply-adds of one DDPG update (the module docstring lists them)."""
    actor_fwd = n_obs * ha + ha * n_act
    critic_fwd = (n_obs + n_act) * hc + hc
    critic_bwd = hc + hc + (n_obs + n_act) * hc
    actor_bwd = n_act * hc + 2 * ha * n_act + n_obs * ha
    return batch * (2 * actor_fwd + 3 * critic_fwd + critic_bwd + actor_bwd)


@nb.njit(nogil=True, fastmath=False, error_model="numpy")
def _mul_adds(v, a, b, reps):
    """reps * v.size independent multiply-adds v = v a + b (each element its own chain)."""
    for _ in range(reps):
        for i in range(v.shape[0]):
            v[i] = v[i] * a + b
    return v[0]


def attainable_rate(dtype, reps: int = 20_000, blocks: int = 7) -> float:
    """Multiply-adds per second of `_mul_adds` on 2,048 values of `dtype`: the best of blocks."""
    v = np.full(2048, 0.5, dtype)
    a, b = dtype.type(0.999), dtype.type(0.0005)  # v stays near 0.5: no denormals, no inf
    _mul_adds(v, a, b, 1)
    best = 0.0
    for _ in range(blocks):
        t0 = time.thread_time()
        _mul_adds(v, a, b, reps)
        best = max(best, reps * v.size / (time.thread_time() - t0))
    return best


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--envs", default="Reacher-v5,Swimmer-v5,HalfCheetah-v5,Ant-v5")
    p.add_argument("--precision", choices=("float32", "float64"), default="float32")
    p.add_argument("--updates", type=int, default=2000, help="updates per block")
    p.add_argument("--blocks", type=int, default=7)
    p.add_argument("--json", action="store_true")
    args = p.parse_args(argv)
    dtype = np.dtype(args.precision)
    peak = attainable_rate(dtype)
    loop = update_loop(kernels)
    if not args.json:
        rate = f"{peak / 1e9:.1f} G mul-adds/s"
        print(f"attainable rate ({args.precision}, numba, no fastmath): {rate}")
    for env in args.envs.split(","):
        state = agent_state(kernels, env, dtype)
        n_obs, n_act = state[8].shape[1], state[9].shape[1]  # the replay's obs and actions
        work = update_mul_adds(n_obs, n_act, CFG.actor_hidden, CFG.critic_hidden, CFG.batch_size)
        loop(500, *state)  # compile and warm
        us = []
        for _ in range(args.blocks):
            t0 = time.thread_time()
            loop(args.updates, *state)
            us.append(1e6 * (time.thread_time() - t0) / args.updates)
        best = min(us)
        out = {
            "env": env,
            "precision": args.precision,
            "mul_adds": work,
            "update_min_us": round(best, 2),
            "update_median_us": round(statistics.median(us), 2),
            "update_rate_g": round(work / best / 1e3, 2),
            "attainable_rate_g": round(peak / 1e9, 2),
            "share_of_attainable": round(work / best / 1e3 / (peak / 1e9), 3),
            "at_peak_us": round(1e6 * work / peak, 2),
        }
        if args.json:
            print(json.dumps(out))
        else:
            print(
                f"{env:15s} {work:8,d} mul-adds | update {best:6.2f} us"
                f" ({out['update_rate_g']:5.2f} G/s, {100 * out['share_of_attainable']:4.1f}% of"
                f" attainable) | at the attainable rate {out['at_peak_us']:5.2f} us"
            )
    return 0


if __name__ == "__main__":
    sys.exit(main())
