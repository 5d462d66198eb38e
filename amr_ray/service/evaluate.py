"""`amr-ray evaluate RESULTS`: a held-out re-run of a run's best genomes, on Tune.

    amr-ray evaluate RESULTS [--generation N] [--top K] [--seeds N] [--measure M] [--env ENV]
                             [--seed S] [--storage URI] [--name NAME] [--resume] [--local]
                             [--allow-damaged]
                             [--shifts C1,C2,... [--selection-seeds M]] [--affine] [--realised]
                             [--freeze F1,F2,...|all]
                             [--set key.path=value ...]

The top-K genomes of one generation of the source run (default: its last complete one) by a
measure (`score`, `eval_final`, `eval_auc`; default the source's `ga.fitness`) are re-run on
N trial seeds the source never used, each seed also with a baseline, a random genome (drawn
like generation 0) and, per genome, a constant reward shift equal to the mean beta*A that
genome produced in its source trial (`analysis/evaluation.py` has the plan). `--shifts`
adds a sweep of constant shifts, chosen on M selection seeds of its own and confirmed on the
N seeds; `--affine` and `--realised` add controls fitted to each genome's source trial;
`--freeze` an arm per AMR input with that input at its running mean.
`--env` runs them on another environment (transfer).

It is an ordinary amr-ray experiment, made by the same machinery as `amr-ray run`: one agent
per trial on one CPU, every trial in the results store exactly once, resumable (`--resume`,
also after the driver was killed), and it runs under `ray job submit`. Its config is the
source run's (same agent and AMR settings) with: name `<source name>-eval` and storage the
parent of the results dir it reads by default (`<storage>` of `<storage>/<dir>/results`, so
`amr-ray report <storage>` shows both; of a copied store, beside the copy, never the path
recorded in its run.json), seed `--seed`
(default the source's seed + 1: fresh evaluation env seeds too) and env `--env`; its GA
section is the source's, left alone (issue 17: the evaluation is a plan of its own kind, not
a GA sized to look like one). `--set` changes anything else (agent.*, ray.*).
The plan itself (genomes, seeds, controls) is recorded in the run's manifest
(`run.json`: config.evaluate), from which `--resume` rebuilds it: the store is the truth.
The run's sizes (one generation of the spec's trials, one baseline per seed) and the
measure its searcher chooses on are the `RunPlan`'s, read from that record
(results/plan.py), by every layer that counts trials.

A source store with damaged or missing files (the integrity checks of `amr-ray report`,
results/integrity.py) is refused in one line naming them: its top genomes cannot be known
(the best one may be the damaged trial). `--allow-damaged` evaluates the trials that are
whole and says which it could not consider (recorded in config.evaluate.source).
"""

from __future__ import annotations

import argparse
import os
import re
import sys
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

from amr_ray.config import (
    ConfigError,
    ExperimentConfig,
    apply_overrides,
    from_dict,
    to_dict,
)
from amr_ray.results.plan import EVALUATE_KEY, ManifestError, RunPlan
from amr_ray.results.schema import RUN_MANIFEST, TRIALS, eval_run_name, results_uri

DEFAULT_TOP, DEFAULT_SEEDS = 3, 20
_NEGATIVE_LIST = re.compile(r"^-\.?\d[\d.,eE+-]*$")


def _features(text: str) -> list[int]:
    """`r,hs` -> [1, 2]; `all` -> every AMR input (learner/features.py)."""
    from amr_ray.learner.features import FEATURE_NAMES, feature_index

    if text.strip() == "all":
        return list(range(len(FEATURE_NAMES)))
    try:
        items = [x.strip() for x in text.split(",") if x.strip()]
        return sorted({feature_index(int(x) if x.isdigit() else x) for x in items})
    except ValueError as e:
        raise argparse.ArgumentTypeError(str(e)) from None


def _floats(text: str) -> list[float]:
    """`-3,-2,-0.5,0.5` -> [-3.0, -2.0, -0.5, 0.5] (argparse's one-line error otherwise)."""
    try:
        return [float(x) for x in text.split(",") if x.strip()]
    except ValueError:
        msg = f"not a comma-separated list of numbers: {text!r}"
        raise argparse.ArgumentTypeError(msg) from None


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("results", metavar="RESULTS", help="the source run's results dir")
    p.add_argument("--generation", type=int, default=None, help="default: the last complete")
    p.add_argument("--top", type=int, default=None, help="genomes to re-run (default 3)")
    p.add_argument("--seeds", type=int, default=None, help="fresh trial seeds (default 20)")
    p.add_argument(
        "--measure",
        choices=("score", "eval_final", "eval_auc", "augmented"),
        default=None,
        help="what 'top' means (default: the source run's ga.fitness)",
    )
    p.add_argument(
        "--shifts",
        type=_floats,
        default=None,
        metavar="C1,C2,...",
        help="a sweep of constant reward shifts, chosen on selection seeds and confirmed on"
        " the evaluation seeds (default: the config's controls.shifts)",
    )
    p.add_argument(
        "--selection-seeds",
        type=int,
        default=None,
        help="the sweep's selection seeds (default: controls.selection_seeds, 10)",
    )
    p.add_argument(
        "--affine",
        action="store_const",
        const=True,
        default=None,
        help="add r' = (1 + k) r + c per genome, (k, c) fitted to its source trial",
    )
    p.add_argument(
        "--realised",
        action="store_const",
        const=True,
        default=None,
        help="add each genome's per-episode mean beta*A (source trial) replayed as a shift",
    )
    p.add_argument(
        "--freeze",
        type=_features,
        default=None,
        metavar="F1,F2,...",
        help="an arm per AMR input (delta, r, hs, hs2 or 0-3; 'all'): each genome with that"
        " input at its running mean (default: controls.freeze)",
    )
    # argparse reads a value like "-3,-2" as an option unless it looks like a negative number
    p._negative_number_matcher = _NEGATIVE_LIST
    p.add_argument("--env", default=None, help="another environment (transfer)")
    p.add_argument(
        "--population", default=None, help="a study's population to re-run (required for a study)"
    )
    p.add_argument("--seed", type=int, default=None, help="default: the source's seed + 1")
    p.add_argument("--storage", help="default: the source run's storage root")
    p.add_argument("--name", help="default: <source name>-eval")
    p.add_argument("--resume", action="store_true", help="continue this evaluation")
    p.add_argument(
        "--allow-damaged",
        action="store_true",
        help="evaluate a source with damaged or missing files without their trials"
        " (default: refused, naming the files)",
    )
    p.add_argument(
        "--local",
        action="store_true",
        help="embedded Ray with num_cpus=2 (ray.num_cpus if the config sets it)",
    )
    p.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="KEY.PATH=VALUE",
        help="override a config value of the evaluate run (repeatable)",
    )


@dataclass(frozen=True)
class Evaluation:
    """Everything an evaluate run needs, resolved before Ray starts."""

    cfg: ExperimentConfig  # the evaluate run's experiment (what the trials get)
    spec: Any  # analysis.evaluation.EvaluationSpec
    source: dict[str, Any]  # name, run_id, results, env_id of the source run
    plan: RunPlan | None  # the evaluate run's recorded plan (run.json) when resuming

    @property
    def manifest(self) -> Mapping[str, Any] | None:
        """The recorded run.json when resuming, None for a new evaluation."""
        return self.plan.manifest if self.plan is not None else None

    @property
    def experiment(self) -> dict[str, Any]:
        """The experiment the trials get (a plain ExperimentConfig dict)."""
        return to_dict(self.cfg)

    @property
    def manifest_config(self) -> dict[str, Any]:
        """run.json's config: the experiment plus the plan (config.evaluate)."""
        return {**self.experiment, EVALUATE_KEY: self.record()}

    def record(self) -> dict[str, Any]:
        return {"source": dict(self.source), "spec": self.spec.to_dict()}

    def run_plan(self, run_id: str = "") -> RunPlan:
        """The evaluate run's plan: the recorded one when resuming, else the one a new run
        writes (its sizes and measure come from the spec: `PopulationPlan`)."""
        if self.plan is not None:
            return self.plan
        return RunPlan.from_config(self.cfg, run_id, self.record())

    @property
    def measure(self) -> str:
        """What the searcher chooses on (the shift sweep's best shift): the plan's measure,
        raw where the source's ga.fitness was `augmented` (`PopulationPlan.measure`)."""
        return self.run_plan().measure


def _storage_root(results: str) -> str:
    """The storage an evaluation of the results dir `results` goes to by default: `<storage>`
    of `<storage>/<dir>/results`, else the parent of the results dir (a URI's query kept).
    From the path read, never from run.json: a store copied or moved elsewhere is evaluated
    beside the copy, and nothing is written beside the original."""
    base, sep, query = results.partition("?")
    if "://" not in base:
        path = os.path.abspath(os.path.expanduser(base))
        parent = os.path.dirname(path)
        return os.path.dirname(parent) if os.path.basename(path) == "results" else parent
    scheme, _, rest = base.partition("://")
    parts = [x for x in rest.split("/") if x]
    drop = 2 if parts and parts[-1] == "results" else 1
    kept = parts[: max(1, len(parts) - drop)]  # a bucket at least
    return f"{scheme}://{'/'.join(kept)}{sep}{query}"


def _study_source(
    info: Any, plan: RunPlan, population: str | None
) -> tuple[str | None, dict[str, Any]]:
    """A study's population to evaluate and its own experiment config (one line errors);
    (None, the run's config) for a single-population run."""
    names = [p.name for p in plan.study_populations]
    if not names:
        if population is not None and population != info.name:
            raise ConfigError(
                f"config error: --population: {info.uri} is one population, {info.name!r}"
            )
        return None, plan.config
    if population is None:
        raise ConfigError(
            f"config error: --population: {info.uri} is a study of {len(names)} populations"
            f" ({', '.join(names)}); name the one to re-run"
        )
    if population not in names:
        raise ConfigError(
            f"config error: --population: no population {population!r} in the study"
            f" ({', '.join(names)})"
        )
    try:
        own = plan.population_config(population)
    except ConfigError as e:
        raise ConfigError(f"config error: RESULTS: the source run's config: {e}") from None
    return population, to_dict(own)


def _source(
    results: str, population: str | None = None
) -> tuple[Any, dict[str, Any], Any, list[int], list[Any]]:
    """(RunInfo, its manifest config, trials DataFrame, complete generations, damaged files);
    of one population's (its own experiment config and trials) for a study. The damaged
    files are those `amr-ray report` names (`Results.damaged`: every table checked, and
    across tables, results/integrity.py), of this population in a study."""
    from amr_ray.results.query import Results, list_runs

    runs = list_runs(results)
    if not runs:
        raise ConfigError(f"config error: RESULTS: no results at {results}")
    if len(runs) > 1:
        raise ConfigError(
            f"config error: RESULTS: {results} holds {len(runs)} runs; pass one run's results"
            " dir (<storage>/<name>/results)"
        )
    info = runs[0]
    if info.plan is None or not isinstance(info.plan.manifest.get("config"), dict):
        raise ConfigError(f"config error: RESULTS: {info.uri} has no run manifest (run.json)")
    population, config = _study_source(info, info.plan, population)
    res = Results.open(info.uri, population=population)
    try:
        trials = res.trials()
        summary = res.generation_summary()
        damaged = _damaged_of(res.damaged, population)
    finally:
        res.close()
    if config.get(EVALUATE_KEY):
        raise ConfigError(
            f"config error: RESULTS: {info.uri} is itself an evaluate run; pass the GA run"
        )
    complete = [int(g) for g, c in zip(summary.generation, summary.complete, strict=True) if c]
    return info, config, trials, complete, damaged


def _damaged_of(damaged: Mapping[str, str], population: str | None) -> list[Any]:
    """The damaged files (integrity.Damaged) that concern `population` of a study (another
    population's trials are not candidates), or all of them."""
    from amr_ray.results.integrity import Damaged, file_key
    from amr_ray.results.member_id import population_of

    out = []
    for path, why in sorted(damaged.items()):
        parsed = file_key(path)
        if population is not None and parsed is not None:
            pop = population_of(parsed[2])
            if pop is not None and pop != population:
                continue
        out.append(Damaged(path, why))
    return out


_NAMED_FILES = 5  # a refusal names this many damaged files, then counts the rest


def _damaged_refusal(uri: str, damaged: Sequence[Any]) -> ConfigError:
    """One line: the source's damaged files, and what to do."""
    # the reasons end in what --resume of the source does: said once, at the end, here
    named = "; ".join(
        d.line(uri).removesuffix("; it is run again on --resume") for d in damaged[:_NAMED_FILES]
    )
    more = len(damaged) - _NAMED_FILES
    if more > 0:
        named += f"; and {more} more (amr-ray report RESULTS lists them)"
    n = len(damaged)
    return ConfigError(
        f"config error: RESULTS: {n} damaged or missing file{'s' if n > 1 else ''} in the"
        f" source run, so its top genomes cannot be known: {named}; `amr-ray run --resume` of"
        " the source re-runs those trials, or pass --allow-damaged to evaluate without them"
    )


def _skipped_trials(damaged: Sequence[Any]) -> list[str]:
    """The trial ids (file keys) of the damaged files: not candidates under --allow-damaged."""
    from amr_ray.results.integrity import file_key

    return sorted({k[2] for k in (file_key(d.path) for d in damaged) if k is not None})


def _source_episodes(results: str, population: str | None, trial_ids: list[str]) -> Any:
    """The source run's episodes/ rows of these trials (the logged trials of the genomes)."""
    from amr_ray.results.query import Results

    res = Results.open(results, population=population)
    try:
        return res.episodes(trial_ids=trial_ids)
    finally:
        res.close()


def _absolute(storage: str) -> str:
    return storage if "://" in storage else os.path.abspath(storage)


def plan_new(args: argparse.Namespace) -> Evaluation:
    """A new evaluation of the run at `args.results` (ConfigError: one line)."""
    from amr_ray.analysis.evaluation import (
        LOGGED_CONTROLS,
        PlanError,
        logged_controls,
        plan_spec,
        with_logged_controls,
    )
    from amr_ray.evolution.genetics import GENOME_SIZES

    population = getattr(args, "population", None)
    info, src_config, trials, complete, damaged = _source(args.results, population)
    if damaged and not getattr(args, "allow_damaged", False):
        raise _damaged_refusal(info.uri, damaged)
    skipped = _skipped_trials(damaged)
    try:
        src = from_dict(dict(src_config))
    except ConfigError as e:
        raise ConfigError(f"config error: RESULTS: the source run's config: {e}") from None
    data = to_dict(src)
    data["name"] = args.name or _default_name(src.name, population)
    data["storage"] = args.storage or _storage_root(info.uri)
    data["seed"] = src.seed + 1 if args.seed is None else int(args.seed)
    if args.env:
        data["env"] = args.env
    data["faults"] = []  # the source's test faults are not the evaluation's
    data["heldout"] = None  # nor its held-out stage (service/heldout.py): this run is one
    data = apply_overrides(data, list(args.overrides))
    data["controls"] = _controls(data.get("controls") or {}, args)
    cfg = from_dict(data)  # validates --env, --seed, --set, the controls before anything else
    measure = args.measure or str(src.ga.fitness)
    try:
        spec = plan_spec(
            trials,
            generation=args.generation,
            complete=complete,
            top=DEFAULT_TOP if args.top is None else args.top,
            seeds=DEFAULT_SEEDS if args.seeds is None else args.seeds,
            measure=measure,
            seed=cfg.seed,
            init_range=src.ga.init_range,
            reward_scale=src.agent.reward_scale,
            source_run_id=info.run_id,
            population=cfg.name,
            shifts=cfg.controls.shifts,
            selection_seeds=cfg.controls.selection_seeds,
            freeze=cfg.controls.freeze,
            top_up_to=args.top is None,
            exclude=skipped,
            genome_size=GENOME_SIZES[src.amr.kind],  # amr.kind 'affine': genomes (c, k)
        )
        requested = [c for c in LOGGED_CONTROLS if getattr(cfg.controls, c)]
        logged = logged_controls(requested, src.amr.kind)
        if logged:
            spec = with_logged_controls(
                spec,
                _source_episodes(info.uri, population, [g.trial_id for g in spec.genomes]),
                logged,
                run_episodes=cfg.agent.episodes,
                reward_scale=src.agent.reward_scale,
            )
    except PlanError as e:
        raise ConfigError(f"config error: {e}") from None
    # the GA section stays the source's: the run's sizes and measure are its plan's (RunPlan)
    cfg = cfg.model_copy(update={"storage": _absolute(cfg.storage)})
    source = {"name": info.name, "run_id": info.run_id, "results": info.uri, "env_id": src.env}
    if population is not None:
        source["population"] = population
    if len(logged) < len(requested):  # an affine genome's affine arm: for the console line
        source["controls_not_run"] = [c for c in requested if c not in logged]
    if damaged:  # --allow-damaged: what the plan could not consider, for its console lines
        source["skipped_trials"] = skipped
        source["damaged_files"] = len(damaged)
    return Evaluation(cfg=cfg, spec=spec, source=source, plan=None)


def _controls(controls: Mapping[str, Any], args: argparse.Namespace) -> dict[str, Any]:
    """The config's controls section with the command line's options in place (what the
    evaluate run records in its config)."""
    out = dict(controls)
    for option, field in _CONTROL_OPTIONS.items():
        value = getattr(args, option, None)
        if value is not None:
            out[field] = value
    return out


# command line option (argparse dest) -> controls.<field>
_CONTROL_OPTIONS = {
    "shifts": "shifts",
    "selection_seeds": "selection_seeds",
    "affine": "affine",
    "realised": "realised",
    "freeze": "freeze",
}


def _default_name(source: str, population: str | None) -> str:
    """`schema.eval_run_name`, refused in one line naming --name when it is longer than a
    name may be (a source named near the limit): else the user would read of a name they
    never gave."""
    from amr_ray.config import MAX_NAME

    name = eval_run_name(source, population)
    if len(name) > MAX_NAME:
        raise ConfigError(
            f"config error: --name: the default name {name[:20]}...-eval has {len(name)}"
            f" characters, at most {MAX_NAME}; pass a shorter --name"
        )
    return name


# options that define the plan: on --resume they must be absent or equal to the recorded ones
_PLAN_OPTIONS = (
    "generation", "top", "seeds", "measure", "shifts", "selection_seeds", "affine", "realised",
    "freeze",
)  # fmt: skip


def plan_resume(args: argparse.Namespace, plan: RunPlan) -> Evaluation:
    """The recorded evaluation of `plan` (the evaluate run's run.json)."""
    from amr_ray.analysis.evaluation import EvaluationSpec

    # a record without agent.precision ran at float64 and continues so (recorded_config)
    config = dict(plan.config)
    record = config.pop(EVALUATE_KEY, None)
    if not isinstance(record, dict) or "spec" not in record:
        raise ConfigError("config error: --resume: this run is not an evaluate run")
    spec = EvaluationSpec.from_dict(record["spec"])
    # --affine / --realised as asked (the config), not as run: an affine source's plan runs
    # no affine arm (logged_controls)
    asked = config.get("controls") or {}
    recorded = {
        "generation": spec.generation,
        "top": spec.top,
        "seeds": len(spec.seeds),
        "measure": spec.measure,
        "shifts": list(spec.shifts),
        "selection_seeds": len(spec.selection_seeds) if spec.shifts else None,
        **{c: bool(asked.get(c)) or c in spec.controls for c in ("affine", "realised")},
        "freeze": list(spec.freeze),
    }
    changed = [
        f"--{k.replace('_', '-')}"
        for k in _PLAN_OPTIONS
        if getattr(args, k, None) is not None and getattr(args, k) != recorded[k]
    ]
    if args.env and args.env != config.get("env"):
        changed.append("--env")
    if args.seed is not None and args.seed != config.get("seed"):
        changed.append("--seed")
    if changed:
        raise ConfigError(
            f"config error: --resume: {', '.join(changed)} differ from the recorded evaluation"
        )
    # what may change on resume: how, not what, is computed
    allowed = [o for o in args.overrides if o.split("=", 1)[0].split(".")[0] in _RESUME_FREE]
    if len(allowed) != len(args.overrides):
        raise ConfigError("config error: --resume: only ray.* and faults may be --set")
    cfg = from_dict(apply_overrides(config, allowed))
    if args.storage:
        cfg = cfg.model_copy(update={"storage": _absolute(args.storage)})
    return Evaluation(cfg=cfg, spec=spec, source=dict(record.get("source") or {}), plan=plan)


_RESUME_FREE = ("ray", "faults")


def _read_plan(results: str) -> RunPlan | None:
    """The evaluate run's recorded plan; ConfigError (one line) for a damaged run.json."""
    try:
        return RunPlan.read(results)
    except ManifestError:
        raise ConfigError(
            f"results error: {results}/{RUN_MANIFEST}: damaged run manifest"
        ) from None


def resolve(args: argparse.Namespace) -> Evaluation:
    """The evaluation to run: new (refusing to overwrite) or the recorded one (--resume)."""
    from amr_ray.results.store import Store

    if args.resume:
        # the evaluate run is found by --name/--storage, or by the defaults from the source
        name, storage = args.name, args.storage
        if name is None or storage is None:
            from amr_ray.results.query import list_runs

            runs = list_runs(args.results)
            if len(runs) == 1:
                name = name or eval_run_name(runs[0].name, getattr(args, "population", None))
                storage = storage or _storage_root(runs[0].uri)
        if name is None or storage is None:
            raise ConfigError("config error: --resume: pass --name and --storage of the run")
        results = results_uri(_absolute(storage), name)
        plan = _read_plan(results)
        if plan is None:
            raise ConfigError(f"config error: --resume: no evaluate run {name!r} at {results}")
        ev = plan_resume(args, plan)
        return ev if ev.cfg.storage == _absolute(storage) else _with_storage(ev, storage)
    ev = plan_new(args)
    results = results_uri(ev.cfg.storage, ev.cfg.name)
    store = Store.open(results)
    if store.exists(RUN_MANIFEST) or store.list_files(TRIALS, ".parquet"):
        raise ConfigError(
            f"config error: name: {results} holds the results of experiment {ev.cfg.name!r}; "
            "pass --resume to continue it or choose another --name"
        )
    return ev


def _with_storage(ev: Evaluation, storage: str) -> Evaluation:
    cfg = ev.cfg.model_copy(update={"storage": _absolute(storage)})
    return Evaluation(cfg=cfg, spec=ev.spec, source=ev.source, plan=ev.plan)


def describe(ev: Evaluation) -> Sequence[str]:
    from amr_ray.analysis.evaluation import FREEZE_ARMS

    s = ev.spec
    frozen = [FREEZE_ARMS[i] for i in s.freeze]
    return [
        f"amr-ray: {'resuming' if ev.manifest else 'starting'} evaluation {ev.cfg.name!r} of run"
        f" {ev.source.get('name')!r} (run_id {s.source_run_id}) on {ev.cfg.env}: generation"
        f" {s.generation}, top {len(s.genomes)} by {s.measure}, {len(s.seeds)} fresh seeds"
        f" x (AMR + shift{''.join(' + ' + c for c in (*s.controls, *frozen))} per genome,"
        " baseline,"
        f" random{', best shift' if s.shifts else ''})"
        + (
            f" + {len(s.shifts)} shifts x {len(s.selection_seeds)} selection seeds"
            if s.shifts
            else ""
        )
        + f" = {s.trials} trials of {ev.cfg.agent.episodes} episodes",
        *(
            f"amr-ray:   genome #{g.rank} {g.trial_id} ({s.measure} {g.value:.2f},"
            f" reward shift {g.reward_shift:+.4f}/step"
            + (
                f", affine k {g.affine_gain:+.4f} c {g.affine_shift:+.4f}"
                if g.affine_gain is not None and g.affine_shift is not None
                else ""
            )
            + ")"
            for g in s.genomes
        ),
        *(
            f"amr-ray: controls.{c}: not run, an affine genome's affine fit is the genome itself"
            " (its trials would be the AMR arm's)"
            for c in ev.source.get("controls_not_run") or []
        ),
        *_skipped_line(ev.source),
    ]


def _skipped_line(source: Mapping[str, Any]) -> list[str]:
    """--allow-damaged: one line naming the source trials the plan could not consider."""
    n = source.get("damaged_files")
    if not n:
        return []
    trials = [str(t) for t in source.get("skipped_trials") or []]
    return [
        f"amr-ray: --allow-damaged: {n} damaged or missing file{'s' if n > 1 else ''} in the"
        f" source run; not considered: "
        + (
            f"trial{'s' if len(trials) > 1 else ''} {', '.join(trials)} (their genomes)"
            if trials
            else "no trial (stray files only)"
        )
    ]


def _write_manifest(ev: Evaluation) -> str:
    """run.json of a new evaluate run (with the plan); the recorded run id on resume."""
    return str(_start_plan(ev).run_id)


def _start_plan(ev: Evaluation) -> RunPlan:
    """The plan the run's layers are handed: a new run's, written to run.json now (once),
    or the recorded one on resume."""
    import uuid

    from amr_ray.results.writer import write_plan

    if ev.plan is not None:
        return ev.plan
    plan = ev.run_plan(uuid.uuid4().hex[:12])
    write_plan(results_uri(ev.cfg.storage, ev.cfg.name), plan)
    return plan


def run(args: argparse.Namespace) -> int:
    """The evaluate run on Tune, through `amr-ray run`'s machinery (service/experiment.py),
    with the evaluation's plan, manifest and console."""
    import time

    from amr_ray.results.lease import LeaseError
    from amr_ray.service import experiment as svc
    from amr_ray.service import preflight

    t0 = time.monotonic()
    try:
        ev = resolve(args)
    except (ConfigError, ValueError) as e:  # ValueError: a damaged trial file
        return svc.refuse(e)
    try:
        preflight.check_storage(ev.cfg)
        held = svc.take_lease(ev.cfg, resume=bool(args.resume))
    except (ConfigError, ValueError) as e:
        return svc.refuse(e)
    except LeaseError as e:
        print(e, file=sys.stderr)
        return 2
    except OSError as e:
        code = svc.refuse_full(ev.cfg, e)
        if code is None:
            raise
        return code
    with held:
        return _run_leased(args, t0)


def _run_leased(args: argparse.Namespace, t0: float) -> int:
    """`run` once this driver holds the lease of the evaluate run."""
    from amr_ray.service import experiment as svc

    try:
        ev = resolve(args)  # again: what the store says now that no other driver writes it
        recorded = svc.stored_state(ev.cfg, ev.plan)
    except (ConfigError, ValueError) as e:  # ValueError: a damaged trial file
        return svc.refuse(e)

    def searcher(run: RunPlan) -> Any:
        from amr_ray.analysis.evaluation import EvaluationPlan
        from amr_ray.evolution.searcher import PlanSearcher

        plan = EvaluationPlan(ev.spec)
        return PlanSearcher(plan, str(run.run_id), recorded=recorded, measure=run.measure)

    def announce(where: str) -> list[str]:
        stored = f"; {len(recorded)} already in the store" if ev.manifest else ""
        return [*describe(ev), f"amr-ray: on {where}{stored}"]

    return svc.launch(
        ev.cfg,
        local=args.local,
        t0=t0,
        recorded=recorded,
        write_manifest=lambda: _start_plan(ev),
        searcher=searcher,
        announce=announce,
    )


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="amr-ray evaluate", description=__doc__.splitlines()[0])
    add_arguments(parser)
    return run(parser.parse_args(argv))
