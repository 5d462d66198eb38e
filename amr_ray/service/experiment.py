"""`amr-ray run`: validate the config, start or join Ray, run (or resume) the GA on Tune.

Where Ray comes from:
- `--local`: an embedded Ray with `ray.init(num_cpus=2)` (the 2-core test mode);
- under `ray job submit` (the job supervisor sets RAY_ADDRESS to the cluster's GCS for the
  entrypoint): join that cluster;
- otherwise: an embedded local Ray with `ray.num_cpus` (default: all cores).

Where things are written: Tune's experiment state under `<storage>/<name>/` and the results
store at `<storage>/<name>/results` (SPEC §4). `storage` is a local path or a URI pyarrow.fs
understands; on a multi-node cluster it must be shared (s3://, gs://, or an NFS path),
because trials checkpoint to it from whichever node they run on.
"""

from __future__ import annotations

import argparse
import logging
import os
import sys
import time
import uuid
from typing import Any

from amr_ray.config import ConfigError, ExperimentConfig, load_run_config, to_dict
from amr_ray.results import integrity
from amr_ray.results.schema import results_uri
from amr_ray.service import preflight

# Tune's own per-trial CSV/JSON/TensorBoard loggers are not used: results go to Parquet.
_TUNE_ENV = {
    "TUNE_DISABLE_AUTO_CALLBACK_LOGGERS": "1",
    # every checkpoint forces an experiment snapshot (num_to_keep=1): wanted, for --resume
    "TUNE_WARN_EXCESSIVE_EXPERIMENT_CHECKPOINT_SYNC_THRESHOLD_S": "0",
    "TUNE_MAX_PENDING_TRIALS_PG": "64",
    "RAY_AIR_NEW_OUTPUT": "0",
}


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("config", help="experiment YAML (see tune_configs/)")
    p.add_argument("--local", action="store_true", help="embedded Ray with num_cpus=2")
    p.add_argument("--resume", action="store_true", help="continue the experiment of this name")
    p.add_argument("--storage", help="results/experiment root: a path or URI (s3://...)")
    p.add_argument("--name", help="experiment name (default: the config's name)")
    p.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="KEY.PATH=VALUE",
        help="override a config value, e.g. --set ga.generations=3 (repeatable)",
    )


def resolve_config(args: argparse.Namespace) -> ExperimentConfig:
    # --name and --storage literally (not through YAML: '2024' stays a string, '#' stays)
    cfg = load_run_config(args.config, args.overrides, name=args.name, storage=args.storage)
    if "://" not in cfg.storage:
        # Tune needs an absolute local path; the driver's cwd is not the workers'.
        cfg = cfg.model_copy(update={"storage": os.path.abspath(cfg.storage)})
    return cfg


def experiment_path(cfg: ExperimentConfig) -> str:
    """Tune's experiment directory: `<storage>/<name>` (a URI's query string kept last)."""
    base, sep, query = cfg.storage.partition("?")
    return f"{base.rstrip('/')}/{cfg.name}{sep}{query}"


def results_path(cfg: ExperimentConfig) -> str:
    return results_uri(cfg.storage, cfg.name)


def _cluster_address() -> str | None:
    """The cluster to join: RAY_ADDRESS as `ray job submit` sets it for its entrypoint (a GCS
    address). An http:// address is the job server's, exported for the `ray job` CLI: it
    means no cluster for this process to join."""
    addr = os.environ.get("RAY_ADDRESS", "")
    return addr if addr and not addr.startswith(("http://", "https://")) else None


def _init_ray(cfg: ExperimentConfig, local: bool) -> str:
    import ray

    common: dict[str, Any] = {"log_to_driver": False, "configure_logging": False}
    if local:
        ray.init(address="local", num_cpus=2, include_dashboard=False, **common)
        return "local Ray (num_cpus=2)"
    addr = _cluster_address()
    if addr:
        ray.init(address=addr, **common)
        return f"Ray cluster at {addr} ({int(ray.cluster_resources().get('CPU', 0))} CPUs)"
    # address="local": never join a cluster that `ray start` left running on this machine
    ray.init(address="local", num_cpus=cfg.ray.num_cpus, include_dashboard=False, **common)
    return f"embedded Ray ({int(ray.cluster_resources().get('CPU', 0))} CPUs)"


def trial_name(trial: Any) -> str:
    """Trials are named by their member key (g003-amr-07), not by their whole config."""
    key = (trial.config or {}).get("member", {}).get("key", "trial")
    return f"{key}_{trial.trial_id}"


def build_tuner(cfg: ExperimentConfig, resume: bool) -> tuple[Any, bool]:
    """A new Tuner, or the restored one when `resume` and a state exists; and if restored."""
    from ray import tune

    from amr_ray.evolution.searcher import EvolutionSearcher
    from amr_ray.results.writer import ResultsCallback
    from amr_ray.service.actor_cache import keep_actors_warm
    from amr_ray.service.progress import ConsoleProgress
    from amr_ray.service.trial import amr_trial

    if cfg.ray.reuse_actors:
        keep_actors_warm(cfg.trials_per_generation)
    trainable = tune.with_resources(amr_trial, {"cpu": cfg.ray.cpus_per_trial})
    path = experiment_path(cfg)
    if resume and tune.Tuner.can_restore(path):
        return tune.Tuner.restore(path, trainable, resume_unfinished=True), True

    run_id = uuid.uuid4().hex[:12]
    searcher = EvolutionSearcher(cfg, run_id=run_id)
    callbacks = [
        searcher.observer(),
        ResultsCallback(results_path(cfg), run_id=run_id, experiment=to_dict(cfg)),
        ConsoleProgress(cfg.ga.generations, cfg.trials_per_generation, results=results_path(cfg)),
    ]
    tuner = tune.Tuner(
        trainable,
        tune_config=tune.TuneConfig(
            search_alg=searcher,
            num_samples=-1,  # the searcher says when the GA is over (Searcher.FINISHED)
            max_concurrent_trials=cfg.trials_per_generation,
            reuse_actors=cfg.ray.reuse_actors,
            trial_name_creator=trial_name,
            trial_dirname_creator=trial_name,
        ),
        run_config=tune.RunConfig(
            name=cfg.name,
            storage_path=cfg.storage,
            failure_config=tune.FailureConfig(max_failures=cfg.ray.max_failures),
            checkpoint_config=tune.CheckpointConfig(num_to_keep=1),
            callbacks=callbacks,
            verbose=0,
        ),
    )
    return tuner, False


def check_fresh(cfg: ExperimentConfig, resume: bool) -> None:
    """Refuse to start a new run over an existing one (before anything starts)."""
    from ray.tune import Tuner

    path = experiment_path(cfg)
    if not resume and Tuner.can_restore(path):
        raise ConfigError(
            f"config error: name: an experiment {cfg.name!r} exists at {path}; "
            "pass --resume to continue it or choose another --name"
        )


def run(args: argparse.Namespace) -> int:
    t0 = time.monotonic()
    try:
        cfg = resolve_config(args)
        preflight.check_storage(cfg)
        check_fresh(cfg, args.resume)
        if args.resume:  # damaged/foreign trial files: named, moved to _damaged/, re-run
            integrity.resume_hook(results_path(cfg))
    except ConfigError as e:
        print(e, file=sys.stderr)
        return 2
    for k, v in _TUNE_ENV.items():
        os.environ.setdefault(k, v)

    # With the auto loggers off, Tune's ResultGrid finds no result.json per trial and says
    # so for every trial; the results are in the Parquet store instead.
    logging.getLogger("ray.tune.analysis.experiment_analysis").setLevel(logging.ERROR)
    where = _init_ray(cfg, args.local)
    try:
        preflight.exit_if_cluster_refuses(cfg)
        tuner, resumed = build_tuner(cfg, args.resume)
        total = cfg.ga.generations * cfg.trials_per_generation
        print(
            f"amr-ray: {'resuming' if resumed else 'starting'} {cfg.name!r} on {cfg.env}: "
            f"{cfg.ga.generations} generations x ({cfg.ga.population} AMR + "
            f"{cfg.ga.baseline_per_generation} baseline) = {total} trials of "
            f"{cfg.agent.episodes} episodes, on {where}",
            flush=True,
        )
        print(f"amr-ray: results -> {results_path(cfg)}", flush=True)
        grid = tuner.fit()
    finally:
        import ray

        ray.shutdown()
    return _finish(cfg, grid, time.monotonic() - t0)


def _finish(cfg: ExperimentConfig, grid: Any, wall_s: float) -> int:
    from amr_ray.results.query import Results

    res = Results.open(results_path(cfg))
    try:
        prog = res.progress()
        trials = res.trials()
    finally:
        res.close()
    done = prog["generations_complete"]
    learner = float(trials["learner_s"].sum()) if len(trials) else 0.0
    print(
        f"amr-ray: {done}/{cfg.ga.generations} generations complete: {prog['ok']} trials ok, "
        f"{prog['failed']} failed, in {wall_s:.0f}s ({learner:.0f}s of it learning); "
        f"results at {results_path(cfg)}",
        flush=True,
    )
    if done < cfg.ga.generations:
        print(
            "amr-ray: stopped before the end; run the same command with --resume to continue",
            file=sys.stderr,
        )
        return 130
    return 0
