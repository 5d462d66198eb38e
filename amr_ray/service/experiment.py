"""`amr-ray run`: validate the config, start or join Ray, run (or resume) the GA on Tune.

Where Ray comes from:
- `--local`: an embedded Ray with `ray.init(num_cpus=2)` (the 2-core test mode), or
  `ray.num_cpus` where the config sets it;
- under `ray job submit` (the job supervisor sets RAY_ADDRESS to the cluster's GCS for the
  entrypoint): join that cluster;
- otherwise: an embedded local Ray with `ray.num_cpus` (default: all cores).

Where things are written: the results store at `<storage>/<name>/results` (SPEC §4), the
trials' checkpoint files at `<storage>/<name>/checkpoints/`, and Tune's experiment state
under `<storage>/<name>/`. `storage` is a local path or a URI pyarrow.fs understands; on a
multi-node cluster it must be shared (s3://, gs://, or an NFS path), because trials
checkpoint to it from whichever node they run on.

The results store is the source of truth; Tune's experiment state is never restored. Every
invocation builds a fresh Tuner whose searcher replays the fitness recorded in the store
into the GA (deterministic given config and fitness), so it hands out exactly the trials not
in the store, each continuing from its own checkpoint where one is intact. `--resume` of an
experiment whose Tune state is damaged, empty or gone is therefore no different from any
other, and a trial file that went missing is simply run again.
"""

from __future__ import annotations

import argparse
import contextlib
import logging
import os
import signal
import sys
import time
import uuid
from collections.abc import Callable, Mapping
from typing import Any

from amr_ray.config import (
    ConfigError,
    ExperimentConfig,
    from_dict,
    load_run_config,
    resume_config,
    to_dict,
)
from amr_ray.results import integrity
from amr_ray.results.plan import ManifestError, RunPlan
from amr_ray.results.schema import RUN_MANIFEST, TRIALS, results_uri
from amr_ray.service import preflight
from amr_ray.service.checkpoints import checkpoints_uri

# Tune's own per-trial CSV/JSON/TensorBoard loggers are not used: results go to Parquet.
_TUNE_ENV = {
    "TUNE_DISABLE_AUTO_CALLBACK_LOGGERS": "1",
    # Tune's experiment state is a cache we never restore from (the store is the truth):
    # snapshot it rarely. Trial checkpoints are our own files, so none forces a snapshot.
    "TUNE_GLOBAL_CHECKPOINT_S": "3600",
    "TUNE_MAX_PENDING_TRIALS_PG": "64",
    "RAY_AIR_NEW_OUTPUT": "0",
}


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("config", help="experiment YAML (see tune_configs/)")
    p.add_argument(
        "--local",
        action="store_true",
        help="embedded Ray with num_cpus=2 (ray.num_cpus if the config sets it)",
    )
    p.add_argument("--resume", action="store_true", help="continue the experiment of this name")
    p.add_argument(
        "--start-or-resume",
        action="store_true",
        help="for automation (a RayJob re-applied or retried): start the experiment if the "
        "store holds no run of this name, else continue it (--resume's checks apply)",
    )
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


LOCAL_CPUS = 2  # --local: the 2-core test mode


def local_cpus(cfg: ExperimentConfig) -> int:
    """The CPUs of `--local`'s embedded Ray: `ray.num_cpus` when the config sets it (honoured,
    not silently dropped), else LOCAL_CPUS."""
    return cfg.ray.num_cpus or LOCAL_CPUS


def _init_ray(cfg: ExperimentConfig, local: bool) -> str:
    import ray

    common: dict[str, Any] = {"log_to_driver": False, "configure_logging": False}
    if local:
        n = local_cpus(cfg)
        ray.init(address="local", num_cpus=n, include_dashboard=False, **common)
        return f"local Ray (num_cpus={n})"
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


# -- the store decides: new run, resume, refuse -----------------------------------------------
# Config fields that may differ on --resume: they change how, not what, is computed.
_RESUME_FREE = ("storage", "ray", "faults")


def _flat(d: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    out: dict[str, Any] = {}
    for k, v in d.items():
        path = f"{prefix}{k}"
        if isinstance(v, Mapping):
            out.update(_flat(v, f"{path}."))
        else:
            out[path] = v
    return out


def config_changes(old: Mapping[str, Any], new: ExperimentConfig) -> list[str]:
    """Fields of `new` that differ from the run's recorded config, except those that may
    change on resume (`_RESUME_FREE`) and ga.generations when it grows."""
    with contextlib.suppress(ConfigError):  # fill in defaults the recorded config may lack
        old = to_dict(from_dict(dict(old)))
    a, b = _flat(old), _flat(to_dict(new))
    # the held-out stage's fault rules too (tests); its plan fields are checked by evaluate
    free = lambda k: k.split(".")[0] in _RESUME_FREE or k == "heldout.faults"  # noqa: E731
    diff = sorted(k for k in a.keys() | b.keys() if not free(k) and a.get(k) != b.get(k))
    g_old, g_new = a.get("ga.generations"), b.get("ga.generations")
    if "ga.generations" in diff and isinstance(g_old, int) and g_new > g_old:
        diff.remove("ga.generations")  # more generations: evolve it further
    return diff


def resumed(cfg: ExperimentConfig) -> ExperimentConfig:
    """`cfg` for a resume: with what the run ran with where its record predates a field
    (`config.resume_config`: a run.json without agent.precision continues at float64)."""
    plan = read_plan(cfg)
    out = resume_config(cfg, plan.manifest.get("config") if plan is not None else None)
    if out is not cfg:
        print(
            "amr-ray: the run was recorded before agent.precision existed; it continues at "
            f"{out.agent.precision}, the precision it ran with",
            file=sys.stderr,
        )
    return out


def read_plan(cfg: ExperimentConfig) -> RunPlan | None:
    """The run's plan (its run.json), None if there is none; ConfigError (one line) for a
    damaged one."""
    from amr_ray.results.store import Store

    store = Store.open(results_path(cfg))
    try:
        return RunPlan.read(store)
    except ManifestError:
        raise ConfigError(
            f"results error: {store.path(RUN_MANIFEST)}: damaged run manifest"
        ) from None


def check_store(cfg: ExperimentConfig, resume: bool) -> RunPlan | None:
    """What the store says about this run, before anything starts: the plan of the run to
    resume (None for a new run). Refuses (ConfigError, one line) a new run over a store
    holding results, a --resume of nothing, and a --resume with a changed config."""
    from amr_ray.results.store import Store

    plan = read_plan(cfg)
    path = results_path(cfg)
    if not resume:
        if plan is not None or Store.open(path).list_files(TRIALS, ".parquet"):
            raise ConfigError(
                f"config error: name: {path} holds the results of experiment {cfg.name!r}; "
                "pass --resume to continue it or choose another --name"
            )
        return None
    if plan is None:
        raise ConfigError(f"config error: --resume: no experiment {cfg.name!r} at {path}")
    changed = config_changes(plan.config, cfg)
    if changed:
        raise ConfigError(
            f"config error: --resume: the config differs from the run's in {', '.join(changed)}"
            " (only ga.generations may grow)"
        )
    return plan


def recorded_fitness(
    cfg: ExperimentConfig, scan: Any = None, measure: str | None = None
) -> dict[str, float]:
    """The GA fitness of every trial in the store, by member key (-inf for failed ones).
    `scan`: the resume's `integrity.StoreScan` (its rows, not the files read again);
    `measure`: the plan's (`RunPlan.measure`), default the config's ga.fitness."""
    from amr_ray.evolution.genetics import as_fitness
    from amr_ray.evolution.searcher import MEASURE_FIELDS
    from amr_ray.results.writer import read_trial_values

    if measure is None:
        measure = str(getattr(cfg.ga, "fitness", "score"))
    field = MEASURE_FIELDS.get(measure, "fitness")
    rows = read_trial_values(results_path(cfg), field, scan)
    return {
        k: as_fitness(r["value"]) if r["status"] == "ok" else float("-inf") for k, r in rows.items()
    }


def _drop_stale_checkpoints(cfg: ExperimentConfig, done: Mapping[str, float]) -> None:
    """Checkpoints of trials already in the store (a kill between the write and the delete)."""
    from amr_ray.service.checkpoints import Checkpoints

    ckpts = Checkpoints.open(checkpoints_uri(cfg.storage, cfg.name))
    for key in ckpts.stored_keys():
        if key in done:
            ckpts.delete(key)


def _write_manifest(cfg: ExperimentConfig, plan: RunPlan | None) -> RunPlan:
    """run.json for a new run (its plan, from the validated config); on a resume with more
    generations, the plan grown to the new size. The plan the run's layers are handed."""
    from amr_ray.results.store import Store
    from amr_ray.results.writer import write_plan

    if plan is None:
        new = RunPlan.from_config(cfg, uuid.uuid4().hex[:12])
        write_plan(results_path(cfg), new)
        return new
    if plan.manifest.get("generations") != cfg.ga.generations:
        plan = plan.grown(cfg)
        plan.overwrite(Store.open(results_path(cfg)))
    return plan


def build_tuner(
    cfg: ExperimentConfig,
    run: RunPlan | str,
    recorded: Mapping[str, float],
    searcher: Any = None,
) -> tuple[Any, Any]:
    """A fresh Tuner whose searcher continues from the store's `recorded` fitness, and its
    ResultsCallback (whose `full` says whether a full disk stopped the run).

    `run`: the run's plan (`RunPlan`, built once at its start: its sizes count the trials for
    the writer, the console and Tune), or a run id (the plan is then `cfg`'s).
    `searcher`: another plan's PlanSearcher (`amr-ray evaluate`); default the GA's."""
    from ray import tune

    from amr_ray.evolution.searcher import EvolutionSearcher
    from amr_ray.service.progress import ConsoleProgress
    from amr_ray.service.results_callback import ResultsCallback, StorageStop
    from amr_ray.service.trial import amr_trial

    plan = run if isinstance(run, RunPlan) else RunPlan.from_config(cfg, run)
    run_id = str(plan.run_id)
    # the trials run in Ray workers: they get the experiment dict (one object-store copy),
    # not the plan, and each takes its population's config from it (service/trial.py)
    experiment = to_dict(cfg)
    trainable = tune.with_resources(
        tune.with_parameters(amr_trial, experiment=experiment), {"cpu": cfg.ray.cpus_per_trial}
    )
    if searcher is None:
        searcher = EvolutionSearcher(cfg, run_id=run_id, recorded=recorded)
    results = ResultsCallback(
        results_path(cfg),
        run_id=run_id,
        experiment=experiment,
        checkpoints=checkpoints_uri(cfg.storage, cfg.name),
        plan=plan,
    )

    # the console runs after the results callback, and reads from it whether the storage
    # filled up: a trial it could not write is not shown as done
    def halted() -> bool:
        return results.full is not None

    callbacks = [
        results,
        _progress(cfg, plan, halted)
        or ConsoleProgress(
            int(plan.generations or 0),
            int(plan.trials_per_generation or 0),
            results=results_path(cfg),
            halted=halted,
        ),
    ]
    tuner = tune.Tuner(
        trainable,
        tune_config=tune.TuneConfig(
            search_alg=searcher,
            num_samples=-1,  # the searcher says when the GA is over (Searcher.FINISHED)
            max_concurrent_trials=_trials_at_once(plan),  # all of a study's
            reuse_actors=cfg.ray.reuse_actors,
            trial_name_creator=trial_name,
            trial_dirname_creator=trial_name,
        ),
        run_config=tune.RunConfig(
            name=cfg.name,
            storage_path=cfg.storage,
            failure_config=tune.FailureConfig(max_failures=cfg.ray.max_failures),
            callbacks=callbacks,
            stop=StorageStop(results),
            verbose=0,
        ),
    )
    return tuner, results


def _trials_at_once(plan: RunPlan) -> int:
    """A generation's trials, of every population of a study (Tune's max_concurrent)."""
    return sum(int(p.trials_per_generation or 0) for p in plan.populations)


class _Stop:
    """SIGTERM stops like SIGINT: Tune's SIGINT handler ends the run cleanly (state saved,
    status.json 'stopped'); the exit code is then 143."""

    def __init__(self) -> None:
        self.terminated = False

    def install(self) -> None:
        def on_term(signum: int, frame: Any) -> None:
            self.terminated = True
            signal.raise_signal(signal.SIGINT)

        signal.signal(signal.SIGTERM, on_term)


# The exit code of a run stopped by a full disk (EX_IOERR of sysexits.h), after one line
# naming the path and what to free (README); status.json says `stopped`, --resume continues.
EXIT_STORAGE_FULL = 74


def _mount_point(path: str) -> str:
    p = os.path.abspath(path)
    while not os.path.ismount(p):
        p = os.path.dirname(p)
    return p


def _size(n: float) -> str:
    for unit in ("B", "KiB", "MiB", "GiB", "TiB"):
        if n < 1024 or unit == "TiB":
            return f"{n:.0f} {unit}" if unit == "B" else f"{n:.1f} {unit}"
        n /= 1024
    return f"{n:.1f} TiB"


def storage_full_line(cfg: ExperimentConfig, e: OSError, *, started: bool = True) -> str:
    """The one line of a run stopped (or, `started` False, refused before it wrote anything)
    by a full disk: the file it could not write and where to free space (the run's own files
    are what --resume continues from: not those)."""
    import shutil

    what = e.filename or experiment_path(cfg)
    reason = e.strerror or "no space left"
    if "://" not in cfg.storage:
        try:
            mount = _mount_point(cfg.storage)
            where = f" on {mount} ({_size(shutil.disk_usage(mount).free)} free)"
        except OSError:
            where = f" on the filesystem of {cfg.storage}"
    else:
        where = f" at {cfg.storage}"
    then = (
        f", not in {experiment_path(cfg)} (the run continues from it), then run the same"
        " command with --resume"
        if started
        else ", then run the command again"
    )
    return f"amr-ray: storage full: could not write {what} ({reason}); free space{where}{then}"


def refuse_full(cfg: ExperimentConfig, e: BaseException) -> int | None:
    """A full disk met before the run starts (preflight, the lease): its one line and exit
    code; None for any other error."""
    full = _full_error(e)
    if full is None:
        return None
    print(storage_full_line(cfg, full, started=False), file=sys.stderr, flush=True)
    return EXIT_STORAGE_FULL


def _full_error(e: BaseException) -> OSError | None:
    """The full-disk error behind `e` (itself, or what Tune wrapped), else None."""
    from amr_ray.results.store import is_full

    seen: BaseException | None = e
    while seen is not None:
        if isinstance(seen, OSError) and is_full(seen):
            return seen
        seen = seen.__cause__ or seen.__context__
    return None


def refuse(e: Exception) -> int:
    """A refusal before anything starts: one line on stderr, exit 2."""
    print(e if isinstance(e, ConfigError) else f"results error: {e}", file=sys.stderr)
    return 2


def stored_state(cfg: ExperimentConfig, plan: RunPlan | None) -> dict[str, float]:
    """The recorded fitness of a run to continue (none for a new run), once damaged or
    foreign trial files are set aside. Raises ValueError for a damaged trial file."""
    path = results_path(cfg)
    integrity.withdraw(path)  # no scan of an earlier run in this process is taken
    if plan is None:
        return {}
    # one scan of the store serves the integrity check, the recorded fitness and, through
    # the hand-over, the writer's and the console's counts (read once: issue 17)
    scan = integrity.StoreScan.read(path)
    integrity.resume_hook(path, scan)  # damaged/foreign trial files: named, moved aside
    recorded = recorded_fitness(cfg, scan, plan.measure)  # what the run's searcher replays
    integrity.hand_over(scan)
    return recorded


def launch(
    cfg: ExperimentConfig,
    *,
    local: bool,
    t0: float,
    recorded: Mapping[str, float],
    write_manifest: Callable[[], str],
    searcher: Callable[[str], Any] | None = None,
    announce: Callable[[str], list[str]],
) -> int:
    """Start Ray, run the plan on Tune to its end (or a stop) and print the summary.

    `write_manifest()` writes run.json once (a new run) and gives the run's plan, handed to
    the layers that count its trials (writer, console, Tune, the last line); `searcher(plan)`
    the plan's searcher (default the GA's); `announce(where)` the console lines to print
    before the first trial."""
    for k, v in _TUNE_ENV.items():
        os.environ.setdefault(k, v)
    # With the auto loggers off, Tune's ResultGrid finds no result.json per trial and says
    # so for every trial; the results are in the Parquet store instead.
    logging.getLogger("ray.tune.analysis.experiment_analysis").setLevel(logging.ERROR)
    # Tune's advice on a stop ("Resume experiment with: Tuner.restore(...)") is not ours:
    # --resume rebuilds from the results store (the console says so).
    logging.getLogger("ray.tune.tune").setLevel(logging.ERROR)
    from amr_ray.service import warm_up

    # only the precisions the run's trials use: each is a full set of signatures to compile
    precisions = tuple(sorted({pc.agent.precision for pc in cfg.population_configs().values()}))
    compiling = warm_up.start(precisions)  # overlaps Ray's start-up; trials wait if they must
    stop = _Stop()
    where = _init_ray(cfg, local)
    stop.install()  # after ray.init, which installs its own handlers
    full: OSError | None = None
    run: RunPlan | None = None
    try:
        preflight.exit_if_cluster_refuses(cfg)
        warming = warm_up.start_nodes(precisions)  # the cluster's other nodes, meanwhile
        run = write_manifest()
        _drop_stale_checkpoints(cfg, recorded)
        plan = searcher(run) if searcher is not None else None
        tuner, results = build_tuner(cfg, run, recorded, searcher=plan)
        for line in announce(where):
            print(line, flush=True)
        for line in warm_up.report(warming):  # before any trial starts on those nodes
            print(line, flush=True)
        print(f"amr-ray: results -> {results_path(cfg)}", flush=True)
        tuner.fit()
        full = results.full
    except Exception as e:
        # a full disk before the trials (run.json, Tune's own files): the same one line
        full = _full_error(e)
        if full is None:
            raise
    finally:
        import ray

        ray.shutdown()
        if compiling is not None:
            compiling.wait()  # long done by now, but never left a zombie
    if full is not None:
        from amr_ray.results.store import Store

        # --resume needs the run's manifest: without one (its write failed) the run never began
        began = Store.open(results_path(cfg)).exists(RUN_MANIFEST)
        print(storage_full_line(cfg, full, started=began), file=sys.stderr, flush=True)
        _finish(cfg, time.monotonic() - t0, stopped_line=False, plan=run)
        return EXIT_STORAGE_FULL
    code = _finish(cfg, time.monotonic() - t0, plan=run)
    return 143 if stop.terminated and code else code


def take_lease(cfg: ExperimentConfig, *, resume: bool) -> Any:
    """The run lease of `<storage>/<name>` (results/lease.py), taken before the store is
    read; raises LeaseError (one line) when another live driver holds it. A resume waits
    for a fresh lease to show whether its driver is alive (a SIGKILLed one's goes stale)."""
    from amr_ray.results import lease

    return lease.acquire(experiment_path(cfg), wait=resume)


# -- studies ---------------------------------------------------------------------------------
def _progress(
    cfg: ExperimentConfig, plan: RunPlan, halted: Callable[[], bool] | None = None
) -> Any:
    """A study's console (per population, sized by the plan), or None for a single one."""
    if not plan.is_study:
        return None
    from amr_ray.results.writer import plan_populations
    from amr_ray.service.study_progress import StudyProgress

    return StudyProgress(plan_populations(plan), results=results_path(cfg), halted=halted)


def _study_lines(cfg: ExperimentConfig, resumed: bool, where: str, stored: int) -> list[str]:
    pops = cfg.population_configs()
    total = sum(c.ga.generations * c.trials_per_generation for c in pops.values())
    lines = [
        f"amr-ray: {'resuming' if resumed else 'starting'} study {cfg.name!r}: {len(pops)}"
        f" populations, {total} trials, up to {cfg.study_trials_per_generation} at once, on"
        f" {where}" + (f"; {stored} already in the store" if resumed else "")
    ]
    for name, c in pops.items():
        lines.append(
            f"amr-ray:   {name}: {c.env}, seed {c.seed}, {c.ga.generations} generations x"
            f" ({c.ga.population} AMR + {c.ga.baseline_per_generation} baseline) trials of"
            f" {c.agent.episodes} episodes"
        )
    return lines


def _finish_study(
    cfg: ExperimentConfig, wall_s: float, stopped_line: bool = True, plan: RunPlan | None = None
) -> int:
    from amr_ray.results.query import Results
    from amr_ray.results.writer import plan_populations

    # population -> its planned generations: the plan's, else the config's
    pops = (
        {n: g for n, (g, _) in plan_populations(plan).items()}
        if plan is not None
        else {n: c.ga.generations for n, c in cfg.population_configs().items()}
    )
    res = Results.open(results_path(cfg))
    try:
        trials = res.trials()
        done = {}
        for name in pops:
            view = res.for_population(name)
            try:
                done[name] = view.progress()["generations_complete"]
            finally:
                view.close()
    finally:
        res.close()
    finished = sum(1 for n, g in pops.items() if done.get(n, 0) >= g)
    ok = int((trials.status == "ok").sum()) if len(trials) else 0
    learner = float(trials["learner_s"].sum()) if len(trials) else 0.0
    print(
        f"amr-ray: {finished}/{len(pops)} populations complete: {ok} trials ok,"
        f" {len(trials) - ok} failed, in {wall_s:.0f}s ({learner:.0f}s of it learning);"
        f" results at {results_path(cfg)}",
        flush=True,
    )
    if finished < len(pops):
        if not stopped_line:
            return 130
        print(
            "amr-ray: stopped before the end; run the same command with --resume to continue",
            file=sys.stderr,
        )
        return 130
    return 0


def _finish(
    cfg: ExperimentConfig,
    wall_s: float,
    *,
    stopped_line: bool = True,
    plan: RunPlan | None = None,
) -> int:
    """The console's last line (stdout) and the exit code; `stopped_line`: say on stderr how
    to continue a run stopped before its end (a full disk says it in its own line). `plan`:
    the run's (its planned generations; None: the config's, a run that never began)."""
    from amr_ray.results.query import Results

    if cfg.is_study:
        return _finish_study(cfg, wall_s, stopped_line, plan)
    planned = int(plan.generations or 0) if plan is not None else cfg.ga.generations

    res = Results.open(results_path(cfg))
    try:
        prog = res.progress()
        trials = res.trials()
    finally:
        res.close()
    done = prog["generations_complete"]
    learner = float(trials["learner_s"].sum()) if len(trials) else 0.0
    print(
        f"amr-ray: {done}/{planned} generations complete: {prog['ok']} trials ok, "
        f"{prog['failed']} failed, in {wall_s:.0f}s ({learner:.0f}s of it learning); "
        f"results at {results_path(cfg)}",
        flush=True,
    )
    if done < planned:
        if stopped_line:
            print(
                "amr-ray: stopped before the end; run the same command with --resume to continue",
                file=sys.stderr,
            )
        return 130
    return 0
