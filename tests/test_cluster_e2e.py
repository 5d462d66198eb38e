"""`amr-ray run` as a Ray job on a real two-node Ray cluster on this machine.

Head and worker are `ray start --head` / `ray start --address` processes with 1 CPU each,
private ports, temp dirs and auth token (tests/_ray_cluster.py). The experiment is submitted
exactly as deploy/README.md says: `ray job submit --working-dir <repo> --runtime-env
deploy/runtime_env.yaml -- amr-ray run tune_configs/smoke.yaml --storage <shared> --name <n>`.
Both nodes share this machine's disk, so a tmp path is shared storage here.

1. a run to SUCCEEDED: every trial exactly once, trials on both nodes;
2. a second run, `ray job stop`ped once the first trials are written (the supervisor must
   stop it with SIGINT, from the runtime env), resubmitted with `--resume` to SUCCEEDED:
   nothing lost, nothing duplicated, nothing rewritten, one run_id;
3. the cluster's process groups are killed and no process naming our temp dir survives.
"""

from __future__ import annotations

import hashlib
import time
from pathlib import Path

import pytest

from tests._ray_cluster import LocalCluster
from tests._service import arrow_table, faults, hold_rule, small_experiment, visible_files

pytestmark = [pytest.mark.e2e, pytest.mark.slow]


# 2 generations x (2 AMR + 1 baseline) x 10 episodes: small enough for 2 cores.
G, P, B, E = 2, 2, 1, 10
SMALL = small_experiment(G, P, B, E)
# Run 1 checks that trials spread over both nodes. With actor reuse (the default) Tune hands a
# finished trial's warm actor to the next trial instead of waiting for a new actor on the
# other node, so trials of a few seconds can all land on one node; a fresh actor per trial
# makes the spread deterministic.
SPREAD = [*SMALL, "ray.reuse_actors=false"]
# The stop/resume run (default actor reuse) is longer, so that the stop lands mid-experiment.
G2, E2 = 3, 100
LONGER = [*SMALL, f"ga.generations={G2}", f"agent.episodes={E2}", "ray.checkpoint_s=0.5"]


def _wait(cluster: LocalCluster, sid: str, want: str, timeout: float) -> None:
    status = cluster.wait_job(sid, (want,), timeout)
    assert status == want, (
        f"job {sid}: {status}, wanted {want}\n--- job logs ---\n{cluster.job_logs(sid)[-6000:]}"
    )


def _digests(results: Path) -> dict[str, str]:
    return {
        p.relative_to(results).as_posix(): hashlib.sha256(p.read_bytes()).hexdigest()
        for t in ("trials", "episodes")
        for p in visible_files(results, t)
    }


def _check_complete(
    results: Path, generations: int, episodes: int, nodes: set[str], spread: bool
) -> None:
    trials = arrow_table(results, "trials").to_pylist()
    n = generations * (P + B)
    assert len(trials) == n, f"{len(trials)} trial rows, wanted {n}"
    ids = [(t["generation"], t["member"], t["arm"]) for t in trials]
    assert len(set(ids)) == n, "a (generation, member, arm) appears twice"
    assert len({t["trial_id"] for t in trials}) == n
    assert {g for g, _, _ in ids} == set(range(generations))
    assert sorted(a for g, _, a in ids if g == 0) == ["amr"] * P + ["baseline"] * B
    assert all(t["status"] == "ok" for t in trials), [t["error"] for t in trials]
    assert all(t["episodes"] == episodes for t in trials)
    assert len({t["run_id"] for t in trials}) == 1, "one run across stop and resume"
    where = {t["node_id"] for t in trials}
    assert where <= nodes, f"trials ran on {where}, cluster nodes are {nodes}"
    if spread:
        assert where == nodes, f"trials ran on {where} only; cluster nodes are {nodes}"
    eps = arrow_table(results, "episodes").to_pylist()
    keys = [(e["trial_id"], e["episode"]) for e in eps]
    assert len(keys) == len(set(keys)) == n * episodes, "episodes lost or duplicated"


def _wait_for_file(cluster: LocalCluster, sid: str, path: Path, timeout: float) -> None:
    """Wait for a state of the job (a file a held trial writes), not for a time."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if path.exists():
            return
        status = cluster.job_status(sid)
        assert status in ("PENDING", "RUNNING"), (
            f"job {sid} is {status} before {path.name}\n{cluster.job_logs(sid)[-6000:]}"
        )
        time.sleep(0.5)
    pytest.fail(f"no {path.name} within {timeout}s\n{cluster.job_logs(sid)[-6000:]}")


def test_job_submit_stop_resume_on_two_nodes(cluster: LocalCluster) -> None:
    t0 = time.monotonic()
    nodes = cluster.node_ids()
    assert len(nodes) == 2
    storage = cluster.root / "storage"

    # 1. a whole experiment as a job
    cluster.submit_run("amr-e2e-a", "e2e-a", SPREAD)
    _wait(cluster, "amr-e2e-a", "SUCCEEDED", timeout=600)
    logs = cluster.job_logs("amr-e2e-a")
    assert "Ray cluster at" in logs, "the driver must join the cluster, not start its own Ray"
    _check_complete(storage / "e2e-a" / "results", G, E, nodes, spread=True)
    t1 = time.monotonic()

    # 2. stop mid-way, resume, and nothing is lost or duplicated
    results = storage / "e2e-b" / "results"
    # a deterministic hold: g001-amr-00 waits at episode 5 until `release` exists, so the
    # stop lands mid-experiment whatever the machine's speed
    release = cluster.root / "release"
    hold = faults(hold_rule(release, "generation: 1, member: 0", at_episode=5))
    cluster.submit_run("amr-e2e-b1", "e2e-b", [*LONGER, hold])
    _wait_for_file(cluster, "amr-e2e-b1", Path(f"{release}.reached"), timeout=600)
    cluster.stop_job("amr-e2e-b1")
    _wait(cluster, "amr-e2e-b1", "STOPPED", timeout=240)
    sup = cluster.supervisor_log("amr-e2e-b1")
    assert "terminated gracefully with SIGINT" in sup, (
        "RAY_JOB_STOP_SIGNAL from the runtime env did not reach the supervisor, or the "
        f"driver did not exit within RAY_JOB_STOP_WAIT_TIME_S:\n{sup[-3000:]}"
    )
    before = _digests(results)
    n_before = len(visible_files(results, "trials"))
    assert 0 < n_before < G2 * (P + B), (
        f"{n_before} trials written by the stop: it did not land mid-experiment"
    )

    release.write_text("go")
    cluster.submit_run("amr-e2e-b2", "e2e-b", [*LONGER, hold], "--resume")
    _wait(cluster, "amr-e2e-b2", "SUCCEEDED", timeout=600)
    assert "resuming 'e2e-b'" in cluster.job_logs("amr-e2e-b2")
    _check_complete(results, G2, E2, nodes, spread=False)
    after = _digests(results)
    changed = {k for k, v in before.items() if after.get(k) != v}
    assert not changed, f"files rewritten or removed by the resume: {sorted(changed)}"
    t2 = time.monotonic()

    # 3. stop exactly what we started
    survivors = cluster.stop()
    assert survivors == [], f"processes outlived their `ray start` process groups: {survivors}"
    assert cluster.own_processes() == []
    print(
        f"\ncluster e2e: run {t1 - t0:.0f}s, stop+resume {t2 - t1:.0f}s, "
        f"{n_before} of {G2 * (P + B)} trials written before the stop"
    )
