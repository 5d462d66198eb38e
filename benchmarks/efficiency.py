"""How much of a run's CPU time goes to learning, and where the rest goes.

Runs `amr-ray run` on a config (default: Reacher at the paper's sizes, 12 trials of 200
episodes per generation, 12 generations: ~2 minutes on 2 idle CPUs) in a fresh process and
results dir, then reads the timestamps every trial recorded (trials/ columns started_at,
learn_started_at, ended_at, received_at, learner_s, worker_pid) and prints:

- wall time of the driver process, the CPUs, the sum of learner time, and
  efficiency = learner time / (wall x CPUs);
- where the rest of wall x CPUs went, per CPU slot (trials packed onto CPU slots in the order
  they started):
  start-up      driver start -> a slot's first trial (imports, Ray, actor start, compile
                cache load), plus slots never used;
  in-trial      a trial's attempt start -> its last report, minus its learner time (env and
                agent set-up, checkpoint load and writes, reports);
  hand-over     a slot's gap from one trial's last report to the next trial's start outside
                a generation barrier (the driver takes the result, Tune reuses the actor);
  barrier idle  the part of such a gap spent waiting for the generation's last trial before
                an AMR trial of the next generation could start (the GA needs every fitness);
  driver        after a slot's last trial until the driver exits (writing, shut-down);
- the bytes the driver process wrote (/proc/self/io write_bytes, read at its exit), the final
  size of Tune's experiment state (files in <storage>/<name> outside results/ and
  checkpoints/) and the size of the results store.

Figures only, no assertions.

    python benchmarks/efficiency.py [--generations 12] [--episodes 200] [--cluster]
        [--address ADDR] [--cpus N] [--config tune_configs/reacher.yaml] [--set k=v] [--json]

`--cluster` starts the e2e tests' two-node cluster (tests/_ray_cluster.py: head + worker,
1 CPU each, own temp dir, ports and auth token), runs the driver on it and stops it.
`--address` runs the driver on an existing cluster (RAY_ADDRESS=ADDR, no --local); the CPU
count is then the cluster's (as the driver reports it) unless `--cpus` says otherwise.
"""

from __future__ import annotations

import argparse
import itertools
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
REACHER = ROOT / "tune_configs" / "reacher.yaml"

# --driver mode: the same process as `amr-ray run`, reporting its own write_bytes at exit


def _driver(argv: list[str]) -> int:
    import atexit

    out = os.environ["AMR_EFFICIENCY_IO"]

    def dump() -> None:
        io = {}
        with open("/proc/self/io") as f:
            for line in f:
                k, _, v = line.partition(":")
                io[k.strip()] = int(v)
        Path(out).write_text(json.dumps(io))

    atexit.register(dump)
    from amr_ray.cli import main

    return int(main(argv) or 0)


def _dir_bytes(path: Path, skip: tuple[str, ...] = ()) -> int:
    total = 0
    for p in path.rglob("*"):
        if p.is_file() and not any(part in skip for part in p.relative_to(path).parts):
            total += p.stat().st_size
    return total


def _slots(trials: list[dict[str, Any]], cpus: int) -> list[list[dict[str, Any]]]:
    """Pack trials onto `cpus` slots by start time (each slot runs one trial at a time)."""
    slots: list[list[dict[str, Any]]] = [[] for _ in range(cpus)]
    for t in sorted(trials, key=lambda t: t["started_at"]):
        free = [s for s in slots if not s or s[-1]["ended_at"] <= t["started_at"] + 1e-3]
        pick = min(free or slots, key=lambda s: s[-1]["ended_at"] if s else -1.0)
        pick.append(t)
    return slots


def breakdown(
    trials: list[dict[str, Any]], t_start: float, t_end: float, cpus: int
) -> dict[str, float]:
    """CPU-seconds by category; they add up to (t_end - t_start) x cpus."""
    # the time every AMR trial of generation g+1 had to wait for: generation g's last result
    # (in a study, of its own population: the barriers are per population)
    last_of: dict[tuple[Any, int], float] = {}
    for t in trials:
        g = (t.get("population"), int(t["generation"]))
        last_of[g] = max(last_of.get(g, 0.0), t["received_at"] or t["ended_at"])
    out = dict.fromkeys(("learner", "in_trial", "startup", "handover", "barrier", "driver"), 0.0)
    for slot in _slots(trials, cpus):
        if not slot:
            out["startup"] += t_end - t_start
            continue
        out["startup"] += slot[0]["started_at"] - t_start
        for prev, t in itertools.pairwise(slot):
            gap = max(0.0, t["started_at"] - prev["ended_at"])
            release = last_of.get((t.get("population"), int(t["generation"]) - 1))
            wait = 0.0
            if t["arm"] == "amr" and release is not None and release > prev["ended_at"]:
                wait = min(gap, release - prev["ended_at"])
            out["barrier"] += wait
            out["handover"] += gap - wait
        for t in slot:
            out["learner"] += t["learner_s"]
            out["in_trial"] += (t["ended_at"] - t["started_at"]) - t["learner_s"]
        out["driver"] += max(0.0, t_end - slot[-1]["ended_at"])
    return out


def measure(args: argparse.Namespace, cluster_env: dict[str, str] | None = None) -> dict[str, Any]:
    import duckdb

    with tempfile.TemporaryDirectory(prefix="amr-eff-", dir="/tmp") as d:
        name = "eff"
        sets = [
            f"ga.generations={args.generations}",
            f"agent.episodes={args.episodes}",
            *args.overrides,
        ]
        cmd = [sys.executable, __file__, "--driver", "run", str(args.config)]
        cmd += ["--storage", d, "--name", name]
        for s in sets:
            cmd += ["--set", s]
        env = (
            dict(cluster_env)
            if cluster_env
            else {k: v for k, v in os.environ.items() if k != "RAY_ADDRESS"}
        )
        env["AMR_EFFICIENCY_IO"] = io_file = f"{d}/driver_io.json"
        env["PYTHONPATH"] = os.pathsep.join(p for p in (str(ROOT), env.get("PYTHONPATH")) if p)
        if cluster_env:
            pass  # RAY_ADDRESS and the cluster's auth token are in it
        elif args.address:
            env["RAY_ADDRESS"] = args.address
        else:
            cmd.append("--local")
            env["RAY_TMPDIR"] = d
        t0 = time.time()
        lines: list[tuple[float, str]] = []  # console lines with their arrival time
        with subprocess.Popen(
            cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env
        ) as proc:
            assert proc.stdout is not None and proc.stderr is not None
            for line in proc.stdout:
                lines.append((time.time(), line.rstrip("\n")))
            err = proc.stderr.read()
        t1 = time.time()
        stdout = "\n".join(text for _, text in lines)
        if proc.returncode != 0:
            raise SystemExit(f"run failed ({proc.returncode}):\n{stdout[-3000:]}\n{err[-3000:]}")
        ready = next((t for t, text in lines if text.startswith("amr-ray: results ->")), t0)
        summary = next(
            (t for t, text in lines if "generations complete" in text and "amr-ray:" in text), t1
        )
        exp = Path(d) / name
        glob = f"{exp}/results/trials/*/*.parquet"
        rows = duckdb.sql(
            "SELECT generation, arm, population, started_at, learn_started_at, ended_at,"
            " received_at, learner_s, worker_pid, node_id, num_failures "
            "FROM read_parquet($g, hive_partitioning = true, union_by_name = true)",
            params={"g": glob},
        ).df()
        trials = rows.to_dict("records")
        io = json.loads(Path(io_file).read_text()) if Path(io_file).exists() else {}
        state_bytes = _dir_bytes(exp, skip=("results", "checkpoints"))
        results_bytes = _dir_bytes(exp / "results")
        remote = args.address or cluster_env
        cpus = args.cpus or (_cluster_cpus(stdout) if remote else 2)
    wall = t1 - t0
    parts = breakdown(trials, t0, t1, cpus)
    # pace: seconds between the completions of consecutive generations (last result in)
    done_at: dict[int, float] = {}
    for t in trials:
        g = int(t["generation"])
        done_at[g] = max(done_at.get(g, 0.0), t["received_at"] or t["ended_at"])
    ends = [done_at[g] for g in sorted(done_at)]
    pace = [b - a for a, b in itertools.pairwise(ends)]
    learner = parts["learner"]
    first = min(t["started_at"] for t in trials)
    return {
        "trials": len(trials),
        "generations": args.generations,
        "episodes": args.episodes,
        "cpus": cpus,
        "nodes": len({t["node_id"] for t in trials}),
        "wall_s": wall,
        "learner_s": learner,
        "efficiency": learner / (wall * cpus),
        "efficiency_after_startup": learner / ((t1 - first) * cpus),
        "cpu_s": {k: v for k, v in parts.items()},
        "retries": int(sum(t["num_failures"] or 0 for t in trials)),
        "driver_write_bytes": io.get("write_bytes"),
        "tune_state_bytes": state_bytes,
        "results_bytes": results_bytes,
        "driver_ready_s": ready - t0,
        "teardown_s": t1 - summary,  # after the driver's summary line: exit of Ray and Python
        "generation_wall_s": pace,
        "console_tail": stdout.strip().splitlines()[-1:],
    }


def _cluster_cpus(stdout: str) -> int:
    import re

    m = re.search(r"Ray cluster at \S+ \((\d+) CPUs\)", stdout)
    return int(m.group(1)) if m else 0


def main() -> int:
    if len(sys.argv) > 1 and sys.argv[1] == "--driver":
        return _driver(sys.argv[2:])
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", default=str(REACHER))
    # 12: a run long enough that Ray's fixed start and stop (~8 s of wall on an idle machine,
    # printed as start-up and driver) do not stand for the run; at 4 they are a quarter of it
    ap.add_argument("--generations", type=int, default=12)
    ap.add_argument("--episodes", type=int, default=200)
    ap.add_argument("--address", help="run on this Ray cluster (GCS address) instead of --local")
    ap.add_argument("--cpus", type=int, help="CPUs of the run (default 2 locally)")
    ap.add_argument("--set", dest="overrides", action="append", default=[])
    ap.add_argument("--json", action="store_true")
    ap.add_argument(
        "--cluster",
        action="store_true",
        help="on the e2e tests' 2-node cluster (tests/_ray_cluster.py: 2 nodes x 1 CPU)",
    )
    args = ap.parse_args()
    if args.cluster:
        sys.path.insert(0, str(ROOT))
        from tests._ray_cluster import LocalCluster, clean_env

        root = Path(tempfile.mkdtemp(prefix="amr-effc-", dir="/tmp"))
        cluster = LocalCluster(root, workers=1, num_cpus=1)
        try:
            cluster.start()
            r = measure(args, clean_env(cluster.token, RAY_ADDRESS=cluster.gcs_address))
        finally:
            cluster.stop()
    else:
        r = measure(args)
    if args.json:
        print(json.dumps(r))
        return 0
    total = r["wall_s"] * r["cpus"]
    print(
        f"{r['trials']} trials ({r['generations']} generations x {r['episodes']} episodes) on "
        f"{r['cpus']} CPUs, {r['nodes']} node(s), {r['retries']} retries"
    )
    print(
        f"wall {r['wall_s']:.1f} s   learner {r['learner_s']:.1f} s   "
        f"efficiency {100 * r['efficiency']:.1f}%   "
        f"(from the first trial's start: {100 * r['efficiency_after_startup']:.1f}%)"
    )
    print(f"where wall x CPUs = {total:.1f} CPU-s went:")
    labels = {
        "learner": "learning",
        "in_trial": "in-trial overhead",
        "startup": "start-up",
        "handover": "hand-over between trials",
        "barrier": "barrier idle",
        "driver": "driver (after the last trial)",
    }
    for k, label in labels.items():
        v = r["cpu_s"][k]
        print(f"  {label:<32} {v:8.1f} CPU-s  {100 * v / total:5.1f}%")
        if k == "startup":
            print(
                f"    of which driver + Ray start-up until 'results ->' "
                f"{r['driver_ready_s']:.1f} s x {r['cpus']} CPUs"
            )
        if k == "driver":
            print(
                f"    of which after the driver's summary line (process exit) "
                f"{r['teardown_s']:.1f} s x {r['cpus']} CPUs"
            )
    pace = r["generation_wall_s"]
    if len(pace) >= 2:
        k = max(1, len(pace) // 4)
        first, last = sum(pace[:k]) / k, sum(pace[-k:]) / k
        print(
            f"pace: generation wall {first:.1f} s (first {k} after generation 0) vs "
            f"{last:.1f} s (last {k}); all: {' '.join(f'{p:.1f}' for p in pace)}"
        )
    mb = 1e6
    w = r["driver_write_bytes"]
    print(
        f"driver wrote {w / mb:.1f} MB" if w is not None else "driver wrote ? (no /proc io)",
        f"| Tune experiment state {r['tune_state_bytes'] / mb:.2f} MB"
        f" | results store {r['results_bytes'] / mb:.2f} MB",
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
