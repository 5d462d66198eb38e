"""How long reading a paper-sized results store takes, and how many object-store requests it
makes (issue 17's "before" figures): the resume scan, opening `Results`, and the dashboard's
sidebar and tab data, on local disk and on S3 (a moto server on loopback).

The store is synthetic but written by the project's own writer (results/writer.py:
`write_manifest`, `write_trial`, `write_generation_marker`) from `tune_configs/paper.yaml`:
populations x generations x (10 AMR + 2 baseline) trials of `--episodes` episode rows each,
with the default noise-free evaluations (every 20 episodes, 5 episodes each). The paper
study is the default (12 x 75 x 12 x 200: 10,800 trials, 2.16M episode rows); `--quick` is a
small one (2 populations x 4 generations) to try the script.

    python benchmarks/results_store.py --quick
    python benchmarks/results_store.py                  # the paper study (minutes)
    python benchmarks/results_store.py --populations 4 --generations 20 --where s3

Printed, never asserted. S3 requests are counted at the server (a WSGI wrapper around moto's
app), so pyarrow's C++ client and boto3 are counted alike; LIST is a ListObjects(V2) call, GET
and HEAD are per object. Nothing here is timed against a threshold.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import logging
import math
import os
import shutil
import socket
import sys
import tempfile
import threading
import time
from collections import Counter
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any
from urllib.parse import parse_qs

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from amr_ray.config import ExperimentConfig, from_dict, load_config, to_dict  # noqa: E402
from amr_ray.evolution.genetics import member_key, study_key  # noqa: E402
from amr_ray.results.schema import results_uri  # noqa: E402
from amr_ray.results.writer import (  # noqa: E402
    write_generation_marker,
    write_manifest,
    write_trial,
)

RUN_ID = "bench-000001"
BUCKET = "amr-bench"


# -- the synthetic store ---------------------------------------------------------------------
def study_config(
    storage: str, populations: int, generations: int, episodes: int
) -> ExperimentConfig:
    """tune_configs/paper.yaml with its first `populations` populations and the given size."""
    cfg = load_config(
        ROOT / "tune_configs" / "paper.yaml",
        [f"storage={storage}", "name=paper", f"ga.generations={generations}",
         f"agent.episodes={episodes}"],
    )  # fmt: skip
    data = to_dict(cfg)
    data["populations"] = data["populations"][:populations]
    return from_dict(data)


def _history(rng: Any, base: float, episodes: int) -> list[dict[str, Any]]:
    r = base + rng.normal(0.0, 1.0, episodes).cumsum() * 0.1
    return [
        {"episode": e, "return": float(r[e]), "augmented_return": float(r[e]) + 0.5,
         "steps": 50, "noise_sigma": 3.0 * (1 - e / max(1, episodes - 1)),
         "mean_abs_aug": 0.1, "critic_loss": 0.5, "actor_loss": -1.0, "wall_s": 0.02}
        for e in range(episodes)
    ]  # fmt: skip


def _evaluations(rng: Any, base: float, episodes: int, every: int, n: int) -> list[dict]:
    points = [e for e in range(every, episodes + 1, every)] if every else []
    if every and (not points or points[-1] != episodes):
        points.append(episodes)
    return [
        {"eval_index": i, "after_episode": after, "eval_episode": k, "env_seed": 2**31 + k,
         "return": float(base + rng.normal()), "steps": 50}
        for i, after in enumerate(points) for k in range(n)
    ]  # fmt: skip


def build_store(cfg: ExperimentConfig) -> tuple[str, int]:
    """Write the study's store as its driver would have; returns (results uri, trials)."""
    import numpy as np

    results = results_uri(cfg.storage, cfg.name)
    write_manifest(results, RUN_ID, to_dict(cfg))
    n = 0
    for name, pc in cfg.population_configs().items():
        exp = to_dict(pc)
        ga, agent = pc.ga, pc.agent
        rng = np.random.default_rng(pc.seed)
        parents: list[str] = []
        for g in range(ga.generations):
            fitness: dict[str, float] = {}
            for arm, count in (("amr", ga.population), ("baseline", ga.baseline_per_generation)):
                for j in range(count):
                    key = study_key(name, member_key(g, arm, j))
                    member = {
                        "key": key, "generation": g, "member": j, "arm": arm,
                        "genome": list(rng.uniform(-1, 1, 25)) if arm == "amr" else None,
                        "seed": 1000 * g + j, "parent_ids": parents if arm == "amr" else [],
                        "mutated_genes": 3 if parents and arm == "amr" else 0,
                        "population": name,
                    }  # fmt: skip
                    config = {"experiment": exp, "run_id": RUN_ID, "member": member}
                    base = -40.0 + 0.1 * g + (0.5 if arm == "amr" else 0.0)
                    history = _history(rng, base, agent.episodes)
                    evaluations = _evaluations(
                        rng, base, agent.episodes, agent.eval_every, agent.eval_episodes
                    )
                    last = {"status": "ok", "trial_done": True, "env_steps": 50 * agent.episodes,
                            "history": history, "evaluations": evaluations,
                            "node_id": "node-bench", "time_total_s": 60.0}  # fmt: skip
                    write_trial(results, config, last, tune_trial_id=f"tune-{key}")
                    fitness[key] = sum(h["return"] for h in history)
                    n += 1
            write_generation_marker(results, g, pc.trials_per_generation, name)
            amr = sorted((k for k in fitness if "-amr-" in k), key=fitness.get, reverse=True)
            parents = amr[: ga.parents]
    return results, n


# -- counting S3 requests at a moto server ---------------------------------------------------
class _Counting:
    """WSGI middleware: counts each request by kind before moto answers it."""

    def __init__(self, app: Callable) -> None:
        self.app = app
        self.counts: Counter[str] = Counter()
        self._lock = threading.Lock()

    @staticmethod
    def kind(environ: dict[str, Any]) -> str:
        method = environ["REQUEST_METHOD"]
        query = parse_qs(environ.get("QUERY_STRING", ""), keep_blank_values=True)
        path = environ.get("PATH_INFO", "/").strip("/")
        if method == "GET" and ("/" not in path or "list-type" in query or "prefix" in query):
            return "LIST"
        return method

    def __call__(self, environ: dict[str, Any], start_response: Callable) -> Any:
        with self._lock:
            self.counts[self.kind(environ)] += 1
        return self.app(environ, start_response)

    def take(self) -> dict[str, int]:
        with self._lock:
            out = dict(self.counts)
            self.counts.clear()
        return out


@contextlib.contextmanager
def moto_s3() -> Iterator[_Counting]:
    """A moto S3 server on loopback with one bucket, reached through AWS_ENDPOINT_URL (pyarrow
    and boto3 both honour it), its requests counted."""
    import boto3
    from moto.moto_server.werkzeug_app import (
        DomainDispatcherApplication,
        MotoRequestHandler,
        create_backend_app,
    )
    from werkzeug.serving import make_server

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    logging.getLogger("werkzeug").setLevel(logging.ERROR)  # one log line per request otherwise
    counting = _Counting(DomainDispatcherApplication(create_backend_app))
    server = make_server("127.0.0.1", port, counting, True, request_handler=MotoRequestHandler)
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    env = {
        "AWS_ENDPOINT_URL": f"http://127.0.0.1:{port}",
        "AWS_ACCESS_KEY_ID": "bench",
        "AWS_SECRET_ACCESS_KEY": "bench",
        "AWS_DEFAULT_REGION": "us-east-1",
        "AWS_EC2_METADATA_DISABLED": "true",
    }
    saved = {k: os.environ.get(k) for k in env}
    os.environ.update(env)
    try:
        boto3.client("s3").create_bucket(Bucket=BUCKET)
        counting.take()
        yield counting
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v
        server.shutdown()
        thread.join()


def upload(local_storage: Path, s3_storage: str) -> None:
    """The local store's files to S3 as they are (the writer's output, byte for byte)."""
    import pyarrow.fs as pafs

    s3, path = pafs.FileSystem.from_uri(s3_storage)
    pafs.copy_files(str(local_storage), path, destination_filesystem=s3, use_threads=True)


# -- what is measured ------------------------------------------------------------------------
def steps(cfg: ExperimentConfig) -> list[tuple[str, Callable[[dict], Any]]]:
    """(name, fn(state)) in the order a user meets them; `state` carries what a step made."""
    from amr_ray.results import integrity
    from amr_ray.results.aggregate import study_summary
    from amr_ray.results.query import FileCache, Results, fingerprint, list_runs
    from amr_ray.results.run_writer import ResultsWriter
    from amr_ray.service import experiment
    from amr_ray.views import dashboard_data

    results = experiment.results_path(cfg)
    first = next(iter(cfg.population_configs()))

    def resume_manifest(st: dict) -> None:
        st["manifest"] = experiment.check_store(cfg, resume=True)

    def resume_scan(st: dict) -> None:
        # the one scan: integrity.resume_hook and recorded_fitness on it, and the scan
        # handed to the writer's and the console's setup (the next two steps)
        st["recorded"] = experiment.stored_state(cfg, st["manifest"])

    def fitness_alone(st: dict) -> None:
        experiment.recorded_fitness(cfg)

    def resume_checkpoints(st: dict) -> None:
        experiment._drop_stale_checkpoints(cfg, st["recorded"])

    def resume_writer(st: dict) -> None:
        plan = st["manifest"]  # check_store's RunPlan, handed to the writer as the driver does
        ResultsWriter(results, run_id=plan.run_id, experiment=plan.recorded, plan=plan).setup()

    def resume_progress(st: dict) -> None:
        experiment._progress(cfg, st["manifest"]).setup()

    def open_results(st: dict) -> None:
        Results.open(results).close()

    def sidebar(st: dict) -> None:
        # dashboard_app.main: list_runs, then load_study for the sidebar's population
        # picker and "live" toggle (a study's state comes with its summary: the whole
        # study's run_data is no longer computed for it), through one FileCache
        cache = FileCache()
        (info,) = list_runs(cfg.storage)
        fingerprint(info.uri)
        res = Results.open(info.uri, cache)
        try:
            study_summary(res), res.progress(), res.population_status()
        finally:
            res.close()
        st["cache"] = cache

    def population(st: dict) -> None:
        st["pop"] = Results.open(results, st["cache"], first)

    def tab(fn: Callable[[Any], Any]) -> Callable[[dict], Any]:
        return lambda st: fn(st["pop"])

    def fitness(res: Any) -> None:
        res.generation_summary(), res.improvement(), res.baseline_pooled(), res.progress()

    def agents(res: Any) -> None:
        best = res.best_trial()
        if best is not None:
            res.agent(str(best["trial_id"]))

    def close(st: dict) -> None:
        st.pop("pop").close()

    return [
        ("resume: check_store (run.json)", resume_manifest),
        ("resume: stored_state (one scan: resume_hook, recorded_fitness)", resume_scan),
        ("resume: stale checkpoints", resume_checkpoints),
        ("resume: ResultsWriter.setup", resume_writer),
        ("resume: StudyProgress.setup", resume_progress),
        # each alone, without the resume's scan (what a caller outside a resume pays)
        ("alone: integrity.resume_hook", lambda st: integrity.resume_hook(results)),
        ("alone: recorded_fitness", fitness_alone),
        ("alone: StudyProgress.setup (trials/ only)", resume_progress),
        ("Results.open (whole study)", open_results),
        ("dashboard sidebar (cold cache)", sidebar),
        (f"population view: Results.open({first})", population),
        ("tab Fitness", tab(fitness)),
        ("tab Fitness: room check", tab(lambda r: dashboard_data.room_dict(r))),
        ("tab Learning curves", tab(lambda r: (r.episodes(), r.mean_curves()))),
        ("tab Trials", tab(lambda r: r.trials())),
        ("tab Genomes", tab(lambda r: (r.gene_diversity(), r.genome_matrix()))),
        ("tab Lineage", tab(lambda r: r.lineage())),
        ("tab Evaluation", tab(dashboard_data.evaluation_data)),
        ("tab Agents (best trial's actor)", tab(agents)),
        ("population view: close", close),
    ]


def measure(cfg: ExperimentConfig, counter: _Counting | None) -> list[dict[str, Any]]:
    out = []
    state: dict[str, Any] = {}
    for name, fn in steps(cfg):
        if counter is not None:
            counter.take()
        t0 = time.perf_counter()
        fn(state)
        wall = time.perf_counter() - t0
        row: dict[str, Any] = {"step": name, "seconds": round(wall, 3)}
        if counter is not None:
            got = counter.take()
            row["requests"] = sum(got.values())
            row["by_kind"] = got
        print(f"  {'s3' if counter else 'local'}: {json.dumps(row)}", file=sys.stderr, flush=True)
        out.append(row)
    return out


def _table(rows: list[dict[str, Any]], title: str) -> str:
    lines = [f"## {title}", "", "| step | s | requests | LIST / GET / HEAD / PUT |",
             "| --- | ---: | ---: | --- |"]  # fmt: skip
    for r in rows:
        k = r.get("by_kind")
        kinds = (
            " / ".join(str(k.get(x, 0)) for x in ("LIST", "GET", "HEAD", "PUT"))
            if k is not None
            else ""
        )
        lines.append(f"| {r['step']} | {r['seconds']:.2f} | {r.get('requests', '')} | {kinds} |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--populations", type=int, default=12)
    ap.add_argument("--generations", type=int, default=75)
    ap.add_argument("--episodes", type=int, default=200)
    ap.add_argument("--quick", action="store_true", help="2 populations x 4 generations")
    ap.add_argument("--where", default="local,s3", help="local, s3 or both (comma-separated)")
    ap.add_argument("--workdir", help="where the local store goes (default: a temp dir)")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    if args.quick:
        args.populations, args.generations = 2, 4
    where = {w.strip() for w in args.where.split(",") if w.strip()}
    work = Path(args.workdir or tempfile.mkdtemp(prefix="amr-bench-"))
    report: dict[str, Any] = {
        "shape": {"populations": args.populations, "generations": args.generations,
                  "trials_per_generation": 12, "episodes": args.episodes},
        "load_average": os.getloadavg(),
        "cpus": os.cpu_count(),
    }  # fmt: skip
    try:
        storage = work / "store"
        cfg = study_config(str(storage), args.populations, args.generations, args.episodes)
        t0 = time.perf_counter()
        _, n = build_store(cfg)
        report["build"] = {"trials": n, "seconds": round(time.perf_counter() - t0, 1)}
        files = [p for p in storage.rglob("*") if p.is_file()]
        report["build"]["files"] = len(files)
        report["build"]["mb"] = round(sum(p.stat().st_size for p in files) / 2**20, 1)
        print(f"built {n} trials, {len(files)} files, {report['build']['mb']} MB in "
              f"{report['build']['seconds']} s", file=sys.stderr)  # fmt: skip
        if "local" in where:
            report["local"] = measure(cfg, None)
        if "s3" in where:
            with moto_s3() as counter:
                s3_storage = f"s3://{BUCKET}/amr-ray"
                t0 = time.perf_counter()
                upload(storage, s3_storage)
                report["upload_s"] = round(time.perf_counter() - t0, 1)
                counter.take()
                s3_cfg = from_dict({**to_dict(cfg), "storage": s3_storage})
                report["s3"] = measure(s3_cfg, counter)
        report["load_average_after"] = os.getloadavg()
    finally:
        if not args.workdir:
            shutil.rmtree(work, ignore_errors=True)
    if args.json:
        print(json.dumps(report, indent=1))
        return 0
    s = report["shape"]
    print(f"# {s['populations']} populations x {s['generations']} generations x 12 trials x "
          f"{s['episodes']} episodes ({report['build']['trials']} trials, "
          f"{report['build']['files']} files, {report['build']['mb']} MB)")  # fmt: skip
    la = ", ".join(f"{x:.2f}" for x in report["load_average"])
    la2 = ", ".join(f"{x:.2f}" for x in report["load_average_after"])
    print(f"load average before {la}; after {la2}; {report['cpus']} CPUs;"
          f" store written in {report['build']['seconds']} s")  # fmt: skip
    for w in ("local", "s3"):
        if w in report:
            print()
            print(_table(report[w], "local disk" if w == "local" else "S3 (moto on loopback)"))
    if math.isfinite(report.get("upload_s", math.nan)):
        print(f"\n(upload to moto: {report['upload_s']} s, not counted)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
