"""Compile the learner's kernels on every node at run start, so that the first trials load them.

A node with an empty compile cache (a fresh machine or container, new kernels) would have
each of its first trials compile the kernels for a few seconds, all at once.

- The driver's own node: `start` runs `python -m amr_ray.learner.precompile` in the
  background as the driver begins. Ray's own start-up mostly waits on processes, so the
  compile overlaps it, and a trial that starts before it is done waits for it on the
  cache's compile lock (learner/compile_cache.py), then loads the result. With a warm cache
  this costs one directory listing.
- Every other alive node of a cluster: `start_nodes` sends one task pinned to each
  (NodeAffinitySchedulingStrategy, no CPU, in a worker of its own that exits after it) that
  compiles the kernels into that node's cache, or loads them when the cache has them, and
  the driver waits for them (`report`) before the first trial starts. The wait overlaps the
  driver's own set-up (the manifest, the Tuner); on a warm cluster it is one worker start
  per node, in parallel. A node that joins later compiles on its first trials (or loads
  what its image carries).
"""

from __future__ import annotations

import os
import subprocess
import sys
import time
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

import amr_ray
from amr_ray.learner import compile_cache

# A node's warm-up not done by then (a slow or stuck node) is not waited for any longer: its
# trials wait for it on the compile lock if it holds it, else compile for themselves.
WAIT_S = compile_cache.LOCK_WAIT_S


def start(precisions: tuple[str, ...] = compile_cache.PRECISIONS) -> subprocess.Popen[bytes] | None:
    """The background compile of `precisions` (the run's agent.precision values), or None
    when the cache already has them."""
    if compile_cache.is_warm(precisions):
        return None
    root = str(Path(amr_ray.__file__).resolve().parents[1])  # this copy of the code
    path = os.environ.get("PYTHONPATH")
    env = {**os.environ, "PYTHONPATH": root + (os.pathsep + path if path else "")}
    try:
        return subprocess.Popen(
            [
                sys.executable,
                "-m",
                "amr_ray.learner.precompile",
                *(f"--precision={p}" for p in precisions),
            ],
            stdin=subprocess.DEVNULL,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
            env=env,
        )
    except OSError:
        return None  # the trials compile for themselves


def warm_this_node(precisions: tuple[str, ...] = compile_cache.PRECISIONS) -> dict[str, Any]:
    """A node's warm-up (the body of its task): compile or load every trial kernel there in
    `precisions`, holding the compile lock meanwhile; what was compiled and how long it took."""
    from amr_ray.learner import precompile

    t0 = time.perf_counter()
    # exclusive: a trial starting meanwhile waits, then loads; another compiler on this node
    # (an earlier run's) is waited for, and its result loaded
    with compile_cache.compile_lock(exclusive=True):
        precompile.compile_all(precisions)
    return {
        "compiled": precompile.compiled_here(),
        "seconds": time.perf_counter() - t0,
        "cache_dir": str(compile_cache.cache_dir()),
    }


def other_nodes(nodes: Iterable[Mapping[str, Any]], here: str | None) -> list[str]:
    """Ids of the alive nodes in `ray.nodes()` other than the driver's (`here`)."""
    return [n["NodeID"] for n in nodes if n.get("Alive") and n["NodeID"] != here]


Pending = list[tuple[str, Any]]  # (node id, ObjectRef of its warm-up)


def start_nodes(precisions: tuple[str, ...] = compile_cache.PRECISIONS) -> Pending:
    """One warm-up task pinned to each alive node but the driver's (which `start` covers),
    for `precisions`."""
    import ray
    from ray.util.scheduling_strategies import NodeAffinitySchedulingStrategy

    here = ray.get_runtime_context().get_node_id()
    # num_cpus=0: it runs even where trials of another run hold every CPU; max_calls=1: its
    # worker exits after it instead of idling with numba loaded
    task = ray.remote(num_cpus=0, max_calls=1, max_retries=0)(warm_this_node)
    return [
        (
            node,
            task.options(
                scheduling_strategy=NodeAffinitySchedulingStrategy(node, soft=False)
            ).remote(precisions),
        )
        for node in other_nodes(ray.nodes(), here)
    ]


def report(pending: Pending, wait_s: float = WAIT_S) -> list[str]:
    """Wait (up to `wait_s`) for the warm-ups; one console line per node."""
    import ray

    if not pending:
        return []
    refs = [ref for _, ref in pending]
    ready, _ = ray.wait(refs, num_returns=len(refs), timeout=wait_s)
    done = {ref.hex() for ref in ready}
    lines = []
    for node, ref in pending:
        head = f"amr-ray: warm-up of node {node[:12]}:"
        if ref.hex() not in done:
            lines.append(f"{head} not done after {wait_s:.0f} s; its trials go on without it")
            continue
        try:
            out = ray.get(ref)
        except Exception as e:  # a node lost meanwhile, a worker that failed to start
            lines.append(f"{head} failed ({type(e).__name__}); its trials compile for themselves")
            continue
        how = (
            f"compiled {', '.join(out['compiled'])}" if out["compiled"] else "loaded from its cache"
        )
        lines.append(f"{head} learner kernels {how} in {out['seconds']:.1f} s ({out['cache_dir']})")
    return lines
