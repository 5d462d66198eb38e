"""The run catalogue: which runs a storage root holds (`list_runs`), what each one's
run.json says (`RunInfo`), a study population's view of it, and a cheap fingerprint of a
store's content (the dashboard recomputes only when it changes)."""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from typing import Any

from amr_ray.config import recorded_config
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
    manifest: dict[str, Any] = field(default_factory=dict, compare=False, repr=False)
    population_name: str | None = None  # set on one population's view of a study

    @property
    def label(self) -> str:
        pops = _study_populations(self.manifest)
        if pops and self.population_name is None:
            return f"{self.name} (study of {len(pops)} populations)"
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


def _run_name(store: Store, manifest: dict[str, Any]) -> str:
    if manifest.get("name"):
        return str(manifest["name"])
    parts = [p for p in store.root.split("/") if p]
    if len(parts) >= 2 and parts[-1] == "results":
        return parts[-2]
    return parts[-1] if parts else store.uri


def _run_info(store: Store) -> RunInfo:
    m = _read_json(store, RUN_MANIFEST) or {}
    if "config" in m:  # with what an older run ran with where its record lacks a field
        m = {**m, "config": recorded_config(m["config"])}

    def num(key: str) -> int | None:
        v = m.get(key)
        return int(v) if isinstance(v, int | float) else None

    return RunInfo(
        name=_run_name(store, m),
        uri=store.uri,
        run_id=m.get("run_id"),
        env_id=m.get("env_id"),
        generations=num("generations"),
        trials_per_generation=num("trials_per_generation"),
        population=num("population"),
        baseline_per_generation=num("baseline_per_generation"),
        manifest=m,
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


def _study_populations(manifest: dict[str, Any]) -> list[dict[str, Any]]:
    pops = (manifest.get("config") or {}).get("populations") or []
    return [p for p in pops if isinstance(p, dict) and p.get("name")]


def _population_entry(manifest: dict[str, Any], name: str) -> dict[str, Any] | None:
    return next((p for p in _study_populations(manifest) if p["name"] == name), None)


def _population_info(info: RunInfo, name: str) -> RunInfo:
    """A run's info narrowed to one population: its env and GA sizes from the manifest."""
    from dataclasses import replace

    entry = _population_entry(info.manifest, name)
    if entry is None:
        return replace(info, population_name=name)
    cfg = info.manifest.get("config") or {}
    ga = {**(cfg.get("ga") or {}), **(entry.get("ga") or {})}

    def num(key: str) -> int | None:
        v = ga.get(key)
        return int(v) if isinstance(v, int | float) else None

    pop, base = num("population"), num("baseline_per_generation")
    return replace(
        info,
        env_id=entry.get("env") or cfg.get("env") or info.env_id,
        generations=num("generations"),
        population=pop,
        baseline_per_generation=base,
        trials_per_generation=pop + base if pop is not None and base is not None else None,
        population_name=name,
    )
