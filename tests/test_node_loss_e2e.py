"""Node loss (issue 10): on the 2-node test cluster (tests/_ray_cluster.py, 1 CPU each) the
worker node's processes are SIGKILLed by PID while a trial runs there; the trial is retried
on the head and the job succeeds with every trial exactly once.

Deterministic: every generation-0 trial holds at episode 2 until released (fault rule
`hold_until`), so exactly one trial is held on each node when the worker node is killed.
"""

from __future__ import annotations

import contextlib
import os
import signal
import time
from pathlib import Path

import psutil
import pytest

from tests._ray_cluster import LocalCluster, cluster_root
from tests._service import arrow_table, small_experiment

pytestmark = [pytest.mark.e2e, pytest.mark.slow]

G, P, B, E = 2, 2, 1, 6
HOLD_AT = 2


def _keys(g: int) -> list[tuple[str, int, str]]:
    return [("amr", j, f"g{g:03d}-amr-{j:02d}") for j in range(P)] + [
        ("baseline", j, f"g{g:03d}-baseline-{j:02d}") for j in range(B)
    ]


def _on_node(pid: int, node_dir: Path) -> bool:
    """The process or one of its ancestors names the node's temp dir (its raylet does)."""
    try:
        proc = psutil.Process(pid)
        chain = [proc, *proc.parents()]
    except psutil.NoSuchProcess:
        return False
    for p in chain:
        with contextlib.suppress(psutil.Error):
            if str(node_dir) in " ".join(p.cmdline()):
                return True
    return False


def _node_processes(cluster: LocalCluster, node) -> list[psutil.Process]:
    """The node's `ray start`, everything below it, and every process naming the node's temp
    dir with what is below those (Ray renames its workers' titles to `ray::...`)."""
    roots = [psutil.Process(node.proc.pid)]
    roots += [p for p in cluster.own_processes() if _on_node(p.pid, node.temp_dir)]
    found: dict[int, psutil.Process] = {}
    for r in roots:
        with contextlib.suppress(psutil.NoSuchProcess):
            for p in [r, *r.children(recursive=True)]:
                found[p.pid] = p
    return list(found.values())


def test_worker_node_lost_mid_run_trials_retry_on_the_head(tmp_path_factory) -> None:
    root = cluster_root(tmp_path_factory, "nl")
    cluster = LocalCluster(root, workers=1, num_cpus=1)
    try:
        cluster.start()
        alive = cluster.alive_nodes()
        assert len(alive) == 2
        head_id = next(n["node_id"] for n in alive if n.get("is_head_node"))
        worker_node = next(n for n in cluster.nodes if n.name == "w1")

        releases = {key: root / f"release-{key}" for _, _, key in _keys(0)}
        rules = ", ".join(
            f"{{generation: 0, member: {j}, arm: {arm}, at_episode: {HOLD_AT},"
            f" hold_until: '{releases[key]}'}}"
            for arm, j, key in _keys(0)
        )
        storage = root / "storage"
        overrides = [*small_experiment(G, P, B, E), "ray.checkpoint_s=0", f"faults=[{rules}]"]
        cluster.submit_run("amr-nodeloss", "nodeloss", overrides)

        # both CPUs busy with a held trial: one on the head, one on the worker node
        deadline = time.monotonic() + 600
        reached: dict[str, int] = {}
        while len(reached) < 2:
            for key, rel in releases.items():
                f = Path(f"{rel}.reached")
                if f.exists() and f.read_text():
                    reached[key] = int(f.read_text())
            status = cluster.job_status("amr-nodeloss")
            assert status in ("PENDING", "RUNNING"), cluster.job_logs("amr-nodeloss")[-6000:]
            assert time.monotonic() < deadline, f"held: {reached}"
            time.sleep(0.5)
        on_worker = [k for k, pid in reached.items() if _on_node(pid, worker_node.temp_dir)]
        assert len(on_worker) == 1, (reached, on_worker)
        lost = on_worker[0]

        # the worker node dies: its `ray start` process group and every process of it, by PID
        victims = _node_processes(cluster, worker_node)
        assert reached[lost] in {p.pid for p in victims}
        with contextlib.suppress(ProcessLookupError):
            os.killpg(worker_node.proc.pid, signal.SIGKILL)
        for p in victims:
            with contextlib.suppress(psutil.NoSuchProcess):
                p.kill()
        psutil.wait_procs(victims, timeout=60)
        worker_node.proc.wait(timeout=60)
        cluster.nodes.remove(worker_node)  # gone: cluster.stop() must not wait for it
        for rel in releases.values():
            rel.write_text("go")

        status = cluster.wait_job("amr-nodeloss", ("SUCCEEDED",), timeout=900)
        logs = cluster.job_logs("amr-nodeloss")
        assert status == "SUCCEEDED", logs[-6000:]

        trials = arrow_table(storage / "nodeloss" / "results", "trials").to_pylist()
        by_key = {t["trial_id"]: t for t in trials}
        assert len(trials) == len(by_key) == G * (P + B), sorted(by_key)
        assert all(t["status"] == "ok" and t["episodes"] == E for t in trials)
        assert len({t["run_id"] for t in trials}) == 1
        # the trial that was on the lost node finished on the head, after a retry
        assert by_key[lost]["node_id"] == head_id, by_key[lost]
        assert by_key[lost]["num_failures"] >= 1, by_key[lost]
        # and everything after the loss ran on the head, the only node left
        assert {t["node_id"] for t in trials if t["generation"] == 1} == {head_id}
        print(f"\nnode loss: {lost} was on the worker node; retried on the head; job SUCCEEDED")
    finally:
        survivors = cluster.stop()
        assert survivors == [], survivors
