"""Compile (or load from the on-disk cache) every kernel a trial or an evaluation calls.

    python -m amr_ray.learner.precompile      # prints the seconds it took and the cache dir
    python -m amr_ray.learner.precompile --require-cached   # exit 1 if anything compiled
    python -m amr_ray.learner.precompile --precision float32  # only that precision's signatures

`amr-ray run` starts it in the background while Ray starts, when this node's cache lacks
the kernels (`service/warm_up.py`), and holds the cache's compile lock meanwhile.

The Docker image runs this at build time; a worker that finds the cache (same code, same
numba, same CPU) loads it in well under a second. Calling this is never required: the
kernels compile on their first call anyway. The dummy arguments below have exactly the
types the learner passes (C-contiguous arrays of agent.precision's dtype, float64 noise and
genome, int64 indices, Python ints and floats), which is all a compiled signature depends
on; `tests/test_kernels.py` checks that a short real run adds no signature to these.
"""

from __future__ import annotations

import argparse
import contextlib
import sys
import time
from collections.abc import Iterable

import numpy as np

from amr_ray.learner import amr, compile_cache, kernels, step
from amr_ray.learner.jit import cache_dir

TRIAL_KERNELS = (
    kernels.explore,
    kernels.act,
    amr.transition_augmentation,
    kernels.replay_update,
    kernels.td3_update,  # agent.algorithm: td3
    step.observe,  # DDPGAgent.observe: the four above in one call
)


def compile_all(precisions: Iterable[str] = compile_cache.PRECISIONS) -> float:
    """Compile every kernel in TRIAL_KERNELS for the learner's argument types in each of
    `precisions` (agent.precision's values; default both, as the Docker image does), and
    mark each as warm in the cache; seconds taken. A run warms only the precisions its
    populations use: each costs a full set of signatures (about half the cold compile)."""
    t0 = time.perf_counter()
    for precision in precisions:
        _compile(np.dtype(precision))
        with contextlib.suppress(OSError):  # a read-only cache: numba's own fallback holds it
            compile_cache.warm_marker(precision).touch()
    return time.perf_counter() - t0


def _compile(dtype: np.dtype) -> None:
    n_obs, n_act, ha, hc, n = 3, 2, 4, 5, 8
    actor = np.zeros(kernels.mlp_size(n_obs, ha, n_act), dtype)
    critic = np.zeros(kernels.mlp_size(n_obs + n_act, hc, 1), dtype)
    low, high = -np.ones(n_act, dtype), np.ones(n_act, dtype)
    s, a = np.zeros(n_obs, dtype), np.zeros(n_act, dtype)
    noise = np.zeros(n_act)  # float64 in both precisions: Generator.standard_normal's
    kernels.explore(actor, s, noise, ha, low, high)
    kernels.act(actor, s, ha, low, high)
    genome = np.zeros(amr.GENOME_SIZE)  # float64 in both: the GA's genes
    amr.transition_augmentation(
        genome, actor, critic, critic, s, a, 0.0, s, 0.0, ha, hc, low, high, 0.99
    )
    moments = [np.zeros_like(x) for x in (actor, actor, critic, critic)]
    rows = [np.zeros((n, d), dtype) for d in (n_obs, n_act, 1, n_obs, 1)]
    idx = np.zeros(4, dtype=np.int64)
    kernels.replay_update(
        actor.copy(), critic.copy(), actor.copy(), critic.copy(), *moments, 1,
        *rows, idx, ha, hc, low, high, 0.99, 0.001, 1e-4, 1e-3,
    )  # fmt: skip
    kernels.td3_update(
        actor.copy(), critic.copy(), critic.copy(), actor.copy(), critic.copy(), critic.copy(),
        *moments, *moments[2:], 1, 1, *rows, idx, np.zeros((4, n_act), dtype),
        ha, hc, low, high, 0.99, 0.001, 1e-4, 1e-3, True,
    )  # fmt: skip
    rng_state = np.zeros(4, np.uint64)  # draws.LiveState's words
    step.observe(
        genome, 0.1, 0.0, actor.copy(), critic.copy(), actor.copy(), critic.copy(), *moments,
        *rows, idx, ha, hc, low, high, 0.99, 0.001, 1e-4, 1e-3,
        rng_state, 1, 0, s, a, 0.0, 0.0, s, 0.0, True, False, n, 0.1, n_act, n,
    )  # fmt: skip


def compiled_here() -> list[str]:
    """The kernels this process compiled instead of loading them from the cache."""
    return [k.py_func.__name__ for k in TRIAL_KERNELS if sum(k.stats.cache_misses.values())]


def loaded_here() -> list[str]:
    """The kernels this process loaded from the cache."""
    return [k.py_func.__name__ for k in TRIAL_KERNELS if sum(k.stats.cache_hits.values())]


def cache_report() -> str:
    """What this process did for its kernels so far, as a log line's end (a trial prints
    it: the e2e test of the cluster warm-up reads it)."""
    names = {"compiled": compiled_here(), "loaded": loaded_here()}
    return "; ".join(f"{how} {', '.join(n) if n else 'none'}" for how, n in names.items())


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m amr_ray.learner.precompile")
    parser.add_argument("--require-cached", action="store_true",
                        help="exit 1 if anything had to be compiled")  # fmt: skip
    parser.add_argument("--precision", action="append", choices=compile_cache.PRECISIONS,
                        help="only this agent.precision (repeatable; default both)")  # fmt: skip
    args = parser.parse_args(sys.argv[1:] if argv is None else argv)
    precisions = tuple(args.precision or compile_cache.PRECISIONS)
    # exclusive while it compiles: a trial starting meanwhile waits, then loads the result
    with compile_cache.compile_lock(exclusive=True, wait_s=0.0):
        seconds = compile_all(precisions)
    compiled = compiled_here()
    how = f"compiled {', '.join(compiled)}" if compiled else "all loaded from the cache"
    print(f"learner kernels ready in {seconds:.2f} s, {how} (cache: {cache_dir()})")
    if args.require_cached and compiled:
        print("precompile: --require-cached, but the cache did not have them", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
