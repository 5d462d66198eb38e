"""A study as a Ray job on the real two-node test cluster (tests/_ray_cluster.py: head and
worker with 1 CPU each, private ports and temp dirs): both populations complete, every trial
exactly once per population, and the trials ran on both nodes."""

from __future__ import annotations

import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from tests._ray_cluster import LocalCluster
from tests._service import small_experiment

pytestmark = [pytest.mark.e2e, pytest.mark.slow]

G, P, B, E = 2, 2, 1, 10
POPS = {"ra": ("Reacher-v5", 1), "rb": ("Reacher-v5", 2)}
STUDY = [
    *small_experiment(G, P, B, E),
    # a fresh actor per trial: trials spread over the nodes deterministically (see
    # tests/test_cluster_e2e.py)
    "ray.reuse_actors=false",
    "populations=["
    + ", ".join(f"{{name: {n}, env: {e}, seed: {s}}}" for n, (e, s) in POPS.items())
    + "]",
]


def test_study_job_uses_both_nodes(cluster: LocalCluster) -> None:
    nodes = cluster.node_ids()
    assert len(nodes) == 2
    storage = cluster.root / "storage"
    cluster.submit_run("amr-study-1", "study", STUDY)
    status = cluster.wait_job("amr-study-1", ("SUCCEEDED",), 900)
    logs = cluster.job_logs("amr-study-1")
    assert status == "SUCCEEDED", logs[-6000:]
    assert "Ray cluster at" in logs and "starting study 'study': 2 populations" in logs
    results = storage / "study" / "results"
    files = sorted(p for p in (results / "trials").glob("generation=*/*.parquet"))
    rows = pa.concat_tables([pq.read_table(f) for f in files], promote_options="default")
    trials = rows.to_pylist()
    assert len(trials) == len(POPS) * G * (P + B)
    assert len({t["trial_id"] for t in trials}) == len(trials)
    for pop in POPS:
        mine = [t for t in trials if t["population"] == pop]
        assert len(mine) == G * (P + B) and all(t["trial_id"].startswith(f"{pop}.") for t in mine)
    assert all(t["status"] == "ok" for t in trials), [t["error"] for t in trials]
    where = {t["node_id"] for t in trials}
    assert where == nodes, f"trials ran on {where} only; cluster nodes are {nodes}"
    survivors = cluster.stop()
    assert survivors == [], survivors
