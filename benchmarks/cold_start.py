"""Cold start: the first trial on a fresh worker with an EMPTY compile cache, against a warm one.

    python benchmarks/cold_start.py                    # local processes, then a Ray job
    python benchmarks/cold_start.py --skip-cluster     # local only
    python benchmarks/cold_start.py --repeats 3 --steps 10000 --env Reacher-v5 --json

A "trial" is `amr-ray bench`'s trial loop (AMR on, one update per step after
learning_starts), timed from the start of its process (local) or of its Ray task to its end:
imports, compiling or loading the learner kernels, and all the steps.

1. local: a fresh process with NUMBA_CACHE_DIR an empty directory (cold), then a fresh
   process with the same directory, which the first one filled (warm). `--repeats` pairs,
   each cold one with a new empty directory.
2. Ray job: a one-node cluster like the e2e tests' (tests/_ray_cluster.py: its own temp dir,
   ports and token; stopped by its own process groups, never `ray stop`). Job 1 is submitted
   with `--working-dir` (a copy of amr_ray/ and this file) and NUMBA_CACHE_DIR an empty
   directory (its runtime env); it runs the trial as a Ray task in a fresh worker process
   (`max_calls=1`) twice: cold, then warm. Job 2 ships the same code plus one unrelated file,
   so Ray unpacks it at another path (as any edit to a working tree does), and runs one
   trial: the cache is keyed by the kernels' content, not their path, so it finds what job 1
   compiled.

3. a whole run, `amr-ray run` (Reacher, 1 generation of 12 trials of 50 episodes): its first
   trial (by start time, from the results store's started_at/ended_at) and the driver's wall
   time, first with an empty cache and then warm. The driver compiles the kernels in the
   background while Ray starts (amr_ray/service/warm_up.py), so its first trials load them.
   Locally (`--local`, 2 CPUs), and as `ray job submit --working-dir` jobs on the one-node
   cluster (1 CPU): job A with an empty cache, then job B with the code at a new path.

Prints figures only (never asserts a time).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

HERE = Path(__file__).resolve().parent
REPO = HERE.parent
MARK = "COLD_START_JSON "


# -- one trial ---------------------------------------------------------------------------------
def trial(env_id: str, steps: int) -> dict:
    """The bench trial, timed from this call (imports included) to its end: wall seconds
    (trial_s) and this process's CPU seconds (cpu_s; what the wall time would be on an idle
    core: compiling is single-threaded)."""
    t0, c0 = time.time(), time.process_time()
    import amr_ray
    import amr_ray.bench

    try:
        from amr_ray.learner.jit import cache_dir
    except ImportError:  # a version before the content-keyed cache: numba's own
        cache_dir = lambda: "numba's default"  # noqa: E731

    # warmup_s from the start of this trial, not of the (maybe long-lived) process
    amr_ray.bench.process_start_time = lambda: t0
    out = amr_ray.bench.bench(env_id, steps)
    out["trial_s"] = time.time() - t0
    out["cpu_s"] = time.process_time() - c0
    out["code"] = str(Path(amr_ray.__file__).parent)
    out["cache_dir"] = str(cache_dir())
    return out


def local_trial(env_id: str, steps: int, cache: Path) -> dict:
    """`trial` in a fresh python process with NUMBA_CACHE_DIR=cache; process wall included."""
    env = {
        **os.environ,
        "NUMBA_CACHE_DIR": str(cache),
        "PYTHONPATH": os.pathsep.join(
            x for x in (str(REPO), os.environ.get("PYTHONPATH", "")) if x
        ),
    }
    t0 = time.perf_counter()
    r = subprocess.run(
        [sys.executable, str(Path(__file__).resolve()), "--inner-trial", env_id, str(steps)],
        env=env,
        capture_output=True,
        text=True,
        check=True,
    )
    wall = time.perf_counter() - t0
    (line,) = [ln for ln in r.stdout.splitlines() if ln.startswith(MARK)]
    out = json.loads(line[len(MARK) :])
    out["process_wall_s"] = wall
    return out


# -- a whole run ----------------------------------------------------------------------------------
RUN_SETS = ("ga.generations=1", "agent.episodes=50")


def run_argv(storage: Path, name: str, local: bool) -> list[str]:
    argv = ["-m", "amr_ray", "run", "tune_configs/reacher.yaml", "--storage", str(storage)]
    argv += ["--name", name, *(["--local"] if local else [])]
    for s in RUN_SETS:
        argv += ["--set", s]
    return argv


def first_trial(results: Path) -> dict:
    """The run's first trial (by start) from its store: wall seconds, and the count."""
    import duckdb

    rows = duckdb.sql(
        f"SELECT started_at, ended_at FROM read_parquet('{results}/trials/**/*.parquet',"
        " union_by_name=true) ORDER BY started_at"
    ).fetchall()
    return {"first_trial_s": rows[0][1] - rows[0][0], "trials": len(rows)}


def local_run(cache: Path, storage: Path, name: str) -> dict:
    """`amr-ray run --local` with NUMBA_CACHE_DIR=cache, in a fresh process."""
    env = {**os.environ, "NUMBA_CACHE_DIR": str(cache)}
    env["PYTHONPATH"] = os.pathsep.join(x for x in (str(REPO), env.get("PYTHONPATH", "")) if x)
    env.pop("RAY_ADDRESS", None)
    t0 = time.perf_counter()
    subprocess.run(
        [sys.executable, *run_argv(storage, name, local=True)],
        env=env, cwd=REPO, capture_output=True, text=True, check=True,
    )  # fmt: skip
    return {"run_s": time.perf_counter() - t0, **first_trial(storage / name / "results")}


def cluster_run_jobs(timeout: float) -> dict:
    """Job A (empty cache) then job B (code at a new path) of `amr-ray run` on a one-node
    cluster; each job's run wall is its driver's, from submission to SUCCEEDED."""
    out: dict = {}
    with one_node_cluster("amr-cr-") as (cluster, root, renv):
        storage = root / "store"
        for name, extra in (("runA", None), ("runB", "an unrelated edit\n")):
            wd = stage(root / f"wd-{name}", extra)
            shutil.copytree(REPO / "tune_configs", wd / "tune_configs")
            sid = f"cold-start-{name}-{os.getpid()}"
            t0 = time.perf_counter()
            cluster.submit(
                sid,
                ["python", *run_argv(storage, name, local=False)],
                working_dir=str(wd),
                runtime_env=str(renv),
            )
            status = cluster.wait_job(sid, ("SUCCEEDED", "FAILED", "STOPPED"), timeout)
            wall = time.perf_counter() - t0
            if status != "SUCCEEDED":
                raise RuntimeError(f"{sid}: {status}\n{cluster.job_logs(sid)[-3000:]}")
            out[name] = {"run_s": wall, **first_trial(storage / name / "results")}
    return out


def run_row(label: str, cold: dict, warm: dict) -> str:
    def cells(key: str) -> str:
        return f"{cold[key]:8.2f} {warm[key]:8.2f} {cold[key] - warm[key]:+8.2f}"

    return f"{label:<46} | {cells('first_trial_s')} | {cells('run_s')}"


# -- inside the Ray job --------------------------------------------------------------------------
def job_main(env_id: str, steps: int, n: int) -> None:
    import ray

    ray.init()  # the job's cluster (RAY_ADDRESS)
    task = ray.remote(num_cpus=1, max_calls=1)(trial)  # max_calls=1: a new worker per task
    runs = []
    for _ in range(n):
        t0 = time.time()
        r = ray.get(task.remote(env_id, steps))
        r["task_wall_s"] = time.time() - t0
        runs.append(r)
    print(MARK + json.dumps(runs), flush=True)


def stage(dst: Path, extra: str | None) -> Path:
    """A working dir: amr_ray/ and this file (and an unrelated file when `extra`)."""
    shutil.copytree(REPO / "amr_ray", dst / "amr_ray", ignore=shutil.ignore_patterns("__pycache__"))
    (dst / "benchmarks").mkdir()
    shutil.copy2(Path(__file__).resolve(), dst / "benchmarks" / "cold_start.py")
    if extra:
        (dst / "NOTES.txt").write_text(extra)
    return dst


@contextlib.contextmanager
def one_node_cluster(prefix: str) -> Iterator[tuple[Any, Path, Path]]:
    """A started one-node, 1-CPU cluster (tests/_ray_cluster.py) in a new temp dir, and a
    runtime env file whose NUMBA_CACHE_DIR is an empty directory there (every job's workers
    use it: one node, one disk). Stopped by its own process groups, the dir removed."""
    sys.path.insert(0, str(REPO))
    from tests._ray_cluster import MAX_TEMP_DIR, LocalCluster

    root = Path(tempfile.mkdtemp(prefix=prefix, dir="/tmp"))
    assert len(str(root / "head")) <= MAX_TEMP_DIR
    cache = root / "numba-cache"
    cache.mkdir()
    renv = root / "runtime_env.yaml"
    renv.write_text(json.dumps({"env_vars": {"NUMBA_CACHE_DIR": str(cache)}}))
    cluster = LocalCluster(root, workers=0, num_cpus=1)
    try:
        cluster.start()
        yield cluster, root, renv
    finally:
        survivors = cluster.stop()
        if survivors:
            print(f"cluster: killed survivors {survivors}", file=sys.stderr)
        shutil.rmtree(root, ignore_errors=True)


def cluster_runs(env_id: str, steps: int, timeout: float) -> dict:
    out: dict = {}
    with one_node_cluster("amr-cs-") as (cluster, root, renv):
        for name, extra, n in (("job1", None, 2), ("job2", "an unrelated edit\n", 1)):
            wd = stage(root / f"wd-{name}", extra)
            sid = f"cold-start-{name}-{os.getpid()}"
            cluster.submit(
                sid,
                ["python", "benchmarks/cold_start.py", "--inner-job", env_id, str(steps), str(n)],
                working_dir=str(wd),
                runtime_env=str(renv),
            )
            status = cluster.wait_job(sid, ("SUCCEEDED",), timeout)
            logs = cluster.job_logs(sid)
            if status != "SUCCEEDED":
                raise RuntimeError(f"{sid}: {status}\n{logs[-3000:]}")
            (line,) = [ln for ln in logs.splitlines() if ln.startswith(MARK)]
            out[name] = json.loads(line[len(MARK) :])
    return out


# -- report ----------------------------------------------------------------------------------------
def row(label: str, cache: str, cold: dict | None, warm: dict | None) -> str:
    def cells(key: str, spec: str = "8.2f") -> str:
        c = f"{cold[key]:{spec}}" if cold else "n/a"
        w = f"{warm[key]:{spec}}" if warm else "n/a"
        d = f"{cold[key] - warm[key]:+{spec}}" if cold and warm else "n/a"
        return f"{c:>8} {w:>8} {d:>8}"

    return (
        f"{label:<32} {cache:<26} | {cells('trial_s')} | {cells('cpu_s')} | "
        f"{cells('warmup_s')} | {cells('peak_rss_mb', '6.0f')}"
    )


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if argv and argv[0] == "--inner-trial":
        print(MARK + json.dumps(trial(argv[1], int(argv[2]))), flush=True)
        return 0
    if argv and argv[0] == "--inner-job":
        job_main(argv[1], int(argv[2]), int(argv[3]))
        return 0
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--env", default="Reacher-v5")
    p.add_argument("--steps", type=int, default=10_000)
    p.add_argument("--repeats", type=int, default=1, help="local cold/warm pairs")
    p.add_argument("--skip-cluster", action="store_true")
    p.add_argument("--timeout", type=float, default=900.0, help="per job, seconds")
    p.add_argument("--json", action="store_true")
    args = p.parse_args(argv)

    pairs = []
    for _ in range(args.repeats):
        with tempfile.TemporaryDirectory(prefix="amr-cs-cache-") as d:
            cold = local_trial(args.env, args.steps, Path(d))
            warm = local_trial(args.env, args.steps, Path(d))
        pairs.append((cold, warm))
    jobs = None if args.skip_cluster else cluster_runs(args.env, args.steps, args.timeout)
    with tempfile.TemporaryDirectory(prefix="amr-cs-run-") as d:
        runs = [local_run(Path(d) / "cache", Path(d) / "store", n) for n in ("cold", "warm")]
    run_jobs = None if args.skip_cluster else cluster_run_jobs(args.timeout)

    if args.json:
        print(json.dumps({"local": pairs, "cluster": jobs, "runs": runs, "run_jobs": run_jobs}))
        return 0
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    print(
        f"cold start: {args.env}, {args.steps} steps (amr-ray bench's trial), "
        f"load average {load:.1f} on {os.cpu_count()} CPUs"
    )
    head = f"{'first':>8} {'warm':>8} {'diff':>8}"
    groups = [f"{g:^26}" for g in ("trial wall s", "trial CPU s", "warmup_s", "peak RSS MB")]
    print(f"{'':<32} {'':<26} | " + " | ".join(groups))
    print(f"{'':<32} {'compile cache':<26} | " + " | ".join([head] * 4))
    print("-" * 146)
    for i, (cold, warm) in enumerate(pairs):
        print(row(f"local process #{i + 1}", "empty -> first one's", cold, warm))
    if len(pairs) > 1:
        d = [c["trial_s"] - w["trial_s"] for c, w in pairs]
        print(f"local: first - warm trial wall s, median of {len(d)}: {statistics.median(d):+.2f}")
    if jobs:
        c, w = jobs["job1"]
        print(row("ray job 1, --working-dir", "empty -> first one's", c, w))
        (j2,) = jobs["job2"]
        print(row("ray job 2, code at a new path", "as job 1 left it", j2, w))
        print(f"  job 1 code: {c['code']}\n  job 2 code: {j2['code']}")
        print(f"  kernels cache: {c['cache_dir']}")
    print()
    print(f"a whole run: amr-ray run tune_configs/reacher.yaml --set {' --set '.join(RUN_SETS)}")
    head3 = f"{'first':>8} {'warm':>8} {'diff':>8}"
    print(f"{'':<46} | {'first trial wall s':^26} | {'run wall s (jobs: 2 s polls)':^26}")
    print(f"{'compile cache':<46} | {head3} | {head3}")
    print("-" * 103)
    print(run_row("--local: empty -> as the first run left it", *runs))
    if run_jobs:
        print(run_row("job A --working-dir, empty -> job B, new path", run_jobs["runA"],
                      run_jobs["runB"]))  # fmt: skip
    return 0


if __name__ == "__main__":
    sys.exit(main())
