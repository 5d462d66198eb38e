"""The run catalogue: which runs a storage root holds (`list_runs`), what each one's
plan says (`RunInfo`, from its `RunPlan`: results/plan.py reads run.json), a study
population's view of it, and a cheap fingerprint of a store's content (the dashboard
recomputes only when it changes)."""

from __future__ import annotations

import json
from dataclasses import dataclass, field, replace
from typing import Any

from amr_ray.results.plan import ManifestError, RunPlan
from amr_ray.results.schema import (
    EPISODES,
    GENERATIONS,
    RUN_MANIFEST,
    STATUS,
    TRIALS,
)
from amr_ray.results.store import Store


@dataclass(frozen=True)
class RunInfo:
    name: str
    uri: str  # the results directory
    run_id: str | None = None
    env_id: str | None = None
    generations: int | None = None  # planned G
    trials_per_generation: int | None = None
    population: int | None = None
    baseline_per_generation: int | None = None
    # the run's plan (run.json); None for a store without a readable one
    plan: RunPlan | None = field(default=None, compare=False, repr=False)
    population_name: str | None = None  # set on one population's view of a study

    @property
    def manifest(self) -> dict[str, Any]:
        """run.json with its config as `config.recorded_config` reads it ({} without)."""
        return self.plan.upgraded_manifest if self.plan is not None else {}

    @property
    def config(self) -> dict[str, Any]:
        """The recorded config as the plan reads it ({} without a readable run.json)."""
        return self.plan.config if self.plan is not None else {}

    @property
    def evaluation(self) -> dict[str, Any] | None:
        """An evaluate run's record {source, spec} (`RunPlan.evaluation`); None otherwise."""
        return self.plan.evaluation if self.plan is not None else None

    @property
    def is_study(self) -> bool:
        return self.plan is not None and self.plan.is_study

    @property
    def label(self) -> str:
        if self.is_study and self.population_name is None:
            assert self.plan is not None
            return f"{self.name} (study of {len(self.plan.populations)} populations)"
        return f"{self.name} ({self.env_id})" if self.env_id else self.name


def _read_json(store: Store, rel: str) -> dict[str, Any] | None:
    data = store.read_bytes(rel)
    if data is None:
        return None
    try:
        obj = json.loads(data)
    except ValueError:
        return None
    return obj if isinstance(obj, dict) else None


def _is_results_dir(store: Store) -> bool:
    return store.exists(RUN_MANIFEST) or store.is_dir(TRIALS)


def _run_name(store: Store, plan: RunPlan | None) -> str:
    if plan is not None and plan.manifest.get("name"):
        return str(plan.manifest["name"])
    parts = [p for p in store.root.split("/") if p]
    if len(parts) >= 2 and parts[-1] == "results":
        return parts[-2]
    return parts[-1] if parts else store.uri


def read_plan(store: Store) -> RunPlan | None:
    """The store's plan, None without a readable run.json (a damaged one is the integrity
    check's to name: `integrity.run_id_of`)."""
    try:
        return RunPlan.read(store, strict=False)
    except ManifestError:
        return None


def _run_info(store: Store) -> RunInfo:
    plan = read_plan(store)
    return RunInfo(
        name=_run_name(store, plan),
        uri=store.uri,
        run_id=plan.run_id if plan is not None else None,
        env_id=plan.env if plan is not None else None,
        generations=plan.generations if plan is not None else None,
        trials_per_generation=plan.trials_per_generation if plan is not None else None,
        population=plan.population_size if plan is not None else None,
        baseline_per_generation=plan.baseline_per_generation if plan is not None else None,
        plan=plan,
    )


def store_exists(root: str) -> bool:
    return Store.open(root).exists()


def list_runs(root: str) -> list[RunInfo]:
    """The results dirs under `root`: `root` itself, `root/results`, or `root/<name>/results`."""
    store = Store.open(root)
    if not store.exists():
        return []
    if _is_results_dir(store):
        return [_run_info(store)]
    found: list[Store] = []
    if _is_results_dir(store.child("results")):
        found.append(store.child("results"))
    for name in store.list_dirs():
        if name == "results" and found:  # `root/results` itself, found above: not twice
            continue
        for cand in (store.child(f"{name}/results"), store.child(name)):
            if _is_results_dir(cand):
                found.append(cand)
                break
    infos = [_run_info(s) for s in found]
    return sorted(infos, key=lambda r: (r.name, r.uri))


def fingerprint(uri: str) -> tuple[Any, ...]:
    """Changes whenever the store's content does (files written, trials running, state);
    not on every status.json heartbeat."""
    store = Store.open(uri)
    status = _read_json(store, STATUS) or {}
    return (
        len(store.list_files(TRIALS, ".parquet")),
        len(store.list_files(EPISODES, ".parquet")),
        len(store.list_files(GENERATIONS, ".json")),
        *(status.get(k) for k in ("state", "generation", "running", "written")),
    )


def _population_info(info: RunInfo, name: str) -> RunInfo:
    """A run's info narrowed to one population: its env and GA sizes from the plan."""
    pop = info.plan.population(name) if info.plan is not None and info.is_study else None
    if pop is None:
        return replace(info, population_name=name)
    return replace(
        info,
        env_id=pop.env or info.env_id,
        generations=pop.generations,
        population=pop.population,
        baseline_per_generation=pop.baseline_per_generation,
        trials_per_generation=pop.trials_per_generation,
        population_name=name,
    )
