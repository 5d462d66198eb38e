"""The driver's warm-up covers every node: on a two-node cluster whose worker node has an
empty compile cache of its own, that node's first trial loads the kernels, compiled there by
the warm-up task the driver pinned to it (service/warm_up.py), instead of compiling them.

The nodes are `ray start` processes on this machine (tests/_ray_cluster.py), each with its
own NUMBA_CACHE_DIR (learner/compile_cache.py reads it), as separate machines would have.
Each trial prints what its process compiled and loaded once its first learning step has
run; the test reads those lines from the worker node's own Ray logs. Without the warm-up
the worker node's first trial compiles (and the test fails).
"""

from __future__ import annotations

from collections.abc import Iterator

import pyarrow.parquet as pq
import pytest

from tests._ray_cluster import LocalCluster, cluster_root, running
from tests._service import small_experiment

pytestmark = [pytest.mark.e2e, pytest.mark.slow]

# one generation of 2 AMR + 1 baseline trials, learning from episode 5 of 8; a fresh actor
# per trial so that trials land on both nodes (tests/test_cluster_e2e.py says why)
RUN = [*small_experiment(1, 2, 1, 8), "ray.reuse_actors=false"]


@pytest.fixture
def cluster(tmp_path_factory: pytest.TempPathFactory) -> Iterator[LocalCluster]:
    """Overrides conftest's: a fresh cluster per test, each node with a compile cache of its
    own."""
    root = cluster_root(tmp_path_factory, "wu")
    caches = {name: str(root / f"numba-{name}") for name in ("head", "w1")}
    c = LocalCluster(
        root,
        workers=1,
        num_cpus=1,
        node_env={name: {"NUMBA_CACHE_DIR": d} for name, d in caches.items()},
    )
    with running(c):
        yield c


def _kernel_lines(cluster: LocalCluster, node_name: str, node_id: str) -> list[str]:
    """The trials' "learner kernels" lines in one node's worker logs."""
    # resolved and deduplicated: session_latest is a link to the session's directory
    logs = sorted(
        {p.resolve() for p in (cluster.root / node_name).glob("session_*/logs/worker-*.out")}
    )
    return [
        line
        for log in logs
        for line in log.read_text(errors="replace").splitlines()
        if f"on node {node_id}: learner kernels" in line
    ]


def test_worker_node_first_trial_loads_what_the_warm_up_compiled(cluster: LocalCluster) -> None:
    worker = next(n["node_id"] for n in cluster.alive_nodes() if not n["is_head_node"])
    cache = cluster.root / "numba-w1"
    assert not list(cache.rglob("*.nbi")), "the worker node's cache must start empty"

    storage = cluster.root / "storage"
    cluster.submit_run("amr-warm-up", "wu", RUN)
    status = cluster.wait_job("amr-warm-up", ("SUCCEEDED",), timeout=600)
    logs = cluster.job_logs("amr-warm-up")
    assert status == "SUCCEEDED", f"job: {status}\n{logs[-6000:]}"

    # the warm-up task compiled the kernels on the worker node, into its own cache
    assert f"warm-up of node {worker[:12]}: learner kernels compiled" in logs, logs[-6000:]
    assert str(cache) in logs
    assert len(list(cache.rglob("*.nbi"))) >= 4

    trials = [
        t
        for f in (storage / "wu" / "results" / "trials").glob("generation=*/*.parquet")
        for t in pq.read_table(f).to_pylist()
    ]
    on_worker = [t for t in trials if t["node_id"] == worker]
    assert on_worker, f"no trial ran on the worker node: {[t['node_id'] for t in trials]}"
    lines = _kernel_lines(cluster, "w1", worker)
    assert len(lines) == len(on_worker), lines
    # each trial there (its first one included) compiled nothing and loaded every kernel of
    # a learning step: an episode's first action (explore), then one call per step for the
    # rest (step.observe: the AMR features, the replay write, the update, the next action)
    for line in lines:
        assert "learner kernels compiled none; loaded explore" in line, line
        assert "observe" in line, line
