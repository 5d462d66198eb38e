"""The run plan: what a run is, as its manifest (run.json, SPEC §4) records it (issue 17).

A `RunPlan` is built from the validated config once, when a run starts (`RunPlan.new`),
written to the store once (`write`) and read back by every layer that needs to know what
the run is (`RunPlan.read`, `RunPlan.from_manifest`): the console, the readers, the report
and dashboard, export, `amr-ray evaluate`. Nobody else opens run.json or merges a study's
`populations` entries over the run's sections by hand.

A plain run is a study of one population, named after the run: `populations` always holds
at least one `PopulationPlan`, and `is_study` says whether the config listed them (only then
do member keys carry the population's name).

The on-disk format is the one run.json has always had (readers and tests depend on its
keys, and stores written by older versions must still read): a plan keeps the manifest it
was read from and writes back exactly its keys. A population's facts (env, seed, GA sizes)
are read from the record without validating it, so that a store of an older schema, or of
an env not installed here, still lists and reports; `population_config` validates.
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from datetime import UTC, datetime
from functools import cached_property
from typing import TYPE_CHECKING, Any

from amr_ray.config import POPULATION_SECTIONS, population_data, recorded_config
from amr_ray.results.schema import RUN_MANIFEST, SCHEMA_VERSION

if TYPE_CHECKING:
    from amr_ray.config import ExperimentConfig
    from amr_ray.results.store import Store

EVALUATE_KEY = "evaluate"  # run.json: config.evaluate = {source, spec} of an evaluate run


def evaluation_trials(
    genomes: int, seeds: int, shifts: int, selection_seeds: int, controls: int, freeze: int
) -> int:
    """The trials of an evaluation plan (`analysis.evaluation.EvaluationSpec.trials`): K*N
    amr + N baseline + N random + K*N shift, with a sweep V*M sweep + N bestshift, and K*N
    per logged control and per frozen input (K genomes, N seeds, V shifts, M selection
    seeds)."""
    sweep = shifts * selection_seeds + (seeds if shifts else 0)
    return (2 + controls + freeze) * genomes * seeds + 2 * seeds + sweep


def _spec_sizes(spec: Mapping[str, Any]) -> tuple[int, int] | None:
    """(trials, seeds) of a recorded evaluation spec (config.evaluate.spec); None where it
    lacks the lists that count them."""

    def n(key: str, required: bool = False) -> int | None:
        v = spec.get(key)
        if v is None and not required:
            return 0
        return len(v) if isinstance(v, list | tuple) else None

    counts = [n("genomes", True), n("seeds", True), n("shifts"), n("selection_seeds")]
    counts += [n("controls"), n("freeze")]
    if any(c is None for c in counts):
        return None
    k, seeds, shifts, sel, controls, freeze = (int(c) for c in counts)  # type: ignore[arg-type]
    return evaluation_trials(k, seeds, shifts, sel, controls, freeze), seeds


class ManifestError(ValueError):
    """run.json is there but is not a manifest; `reason` says why in a few words."""

    def __init__(self, reason: str) -> None:
        super().__init__(reason)
        self.reason = reason


def parse_manifest(data: bytes) -> dict[str, Any]:
    """run.json's bytes as a dict (ManifestError: not JSON, or not a JSON object)."""
    try:
        obj = json.loads(data)
    except ValueError as e:
        first = (str(e).strip().splitlines() or [type(e).__name__])[0][:200]
        raise ManifestError(f"not valid JSON ({first})") from None
    if not isinstance(obj, dict):
        raise ManifestError("not a JSON object")
    return obj


def manifest_bytes(manifest: Mapping[str, Any]) -> bytes:
    """How a manifest is stored: sorted keys, two-space indent, a final newline."""
    return (json.dumps(manifest, indent=2, sort_keys=True, allow_nan=False) + "\n").encode()


def _int(v: Any) -> int | None:
    return int(v) if isinstance(v, int | float) and not isinstance(v, bool) else None


@dataclass(frozen=True)
class PopulationPlan:
    """One population of a run: its name, its effective config as recorded (not validated:
    `RunPlan.population_config` validates) and its study entry (empty for a plain run)."""

    name: str
    config: Mapping[str, Any] = field(repr=False)
    # its `populations` entry as recorded ({} for a plain run's one population)
    entry: Mapping[str, Any] = field(default_factory=dict, repr=False)

    @property
    def overrides(self) -> dict[str, dict[str, Any]]:
        """The sections (ga, agent, amr) its entry sets, each with the fields it sets."""
        return {s: dict(self.entry[s]) for s in POPULATION_SECTIONS if self.entry.get(s)}

    @property
    def env(self) -> str | None:
        env = self.config.get("env")
        return str(env) if env is not None else None

    @property
    def seed(self) -> int | None:
        return _int(self.config.get("seed"))

    @property
    def evaluation_spec(self) -> Mapping[str, Any] | None:
        """An evaluate run's recorded plan (config.evaluate.spec); None for a GA run."""
        ev = self.config.get(EVALUATE_KEY)
        spec = ev.get("spec") if isinstance(ev, Mapping) else None
        return spec if isinstance(spec, Mapping) else None

    @cached_property
    def _evaluation_sizes(self) -> tuple[int, int] | None:
        """(trials, seeds) of an evaluate run's spec; None for a GA run (or a spec that does
        not count)."""
        spec = self.evaluation_spec
        return _spec_sizes(spec) if spec is not None else None

    def _ga(self, key: str) -> int | None:
        return _int((self.config.get("ga") or {}).get(key))

    @property
    def generations(self) -> int | None:
        """G: the GA's ga.generations; an evaluate run's plan is one generation."""
        if self._evaluation_sizes is not None:
            return 1
        return self._ga("generations")

    @property
    def population(self) -> int | None:
        """AMR members per generation (ga.population); of an evaluate run, its trials but
        the baselines (every arm but the baseline, one per seed)."""
        if self._evaluation_sizes is not None:
            trials, seeds = self._evaluation_sizes
            return trials - seeds
        return self._ga("population")

    @property
    def baseline_per_generation(self) -> int | None:
        """ga.baseline_per_generation; of an evaluate run, one baseline per seed."""
        if self._evaluation_sizes is not None:
            return self._evaluation_sizes[1]
        return self._ga("baseline_per_generation")

    @property
    def trials_per_generation(self) -> int | None:
        pop, base = self.population, self.baseline_per_generation
        return pop + base if pop is not None and base is not None else None

    @property
    def measure(self) -> str:
        """What the plan's searcher selects or chooses on (`ga.fitness`, a FITNESS_FIELDS
        name). An evaluate run's is raw where the GA's was `augmented`: an arm's augmented
        score holds its own shift, so the shift sweep would choose the largest shift."""
        fitness = str(self.setting("ga", "fitness", "score"))
        if self.evaluation_spec is not None and fitness == "augmented":
            return "score"
        return fitness

    @property
    def trials(self) -> int | None:
        """Every trial of the population: generations x trials per generation."""
        g, n = self.generations, self.trials_per_generation
        return g * n if g is not None and n is not None else None

    def setting(self, section: str, key: str, default: Any = None) -> Any:
        """`<section>.<key>` of its effective config (`default` where not recorded)."""
        value = (self.config.get(section) or {}).get(key)
        return default if value is None else value


@dataclass(frozen=True)
class RunPlan:
    """A run's manifest, typed. `manifest` is run.json as read (or as it is to be written);
    the other fields are views of it."""

    manifest: Mapping[str, Any] = field(repr=False)

    # -- making, reading, writing -----------------------------------------------------------
    @classmethod
    def new(
        cls, run_id: str, experiment: Mapping[str, Any], created_at: str | None = None
    ) -> RunPlan:
        """The plan of a run starting now, from its experiment dict (`config.to_dict` of the
        validated config; an evaluate run's also carries `evaluate`, its plan, from which
        its sizes come: one generation of the spec's trials, its GA section left alone)."""
        ga: Mapping[str, Any] = experiment.get("ga") or {}
        evaluation = PopulationPlan(str(experiment.get("name") or ""), experiment)
        if evaluation._evaluation_sizes is not None:
            ga = {
                "generations": evaluation.generations,
                "population": evaluation.population,
                "baseline_per_generation": evaluation.baseline_per_generation,
            }
        if created_at is None:
            created_at = datetime.now(UTC).isoformat(timespec="seconds")
        return cls(
            {
                "run_id": run_id,
                "name": experiment.get("name"),
                "env_id": experiment.get("env"),
                "generations": ga.get("generations"),
                "population": ga.get("population"),
                "baseline_per_generation": ga.get("baseline_per_generation"),
                "trials_per_generation": int(ga.get("population", 10))
                + int(ga.get("baseline_per_generation", 2)),
                "schema_version": SCHEMA_VERSION,
                "created_at": created_at,
                "config": dict(experiment),
            }
        )

    @classmethod
    def from_config(
        cls,
        cfg: ExperimentConfig,
        run_id: str,
        evaluation: Mapping[str, Any] | None = None,
    ) -> RunPlan:
        """`new` of a validated config; `evaluation`: an evaluate run's {source, spec}."""
        from amr_ray.config import to_dict

        experiment = to_dict(cfg)
        if evaluation is not None:
            experiment[EVALUATE_KEY] = dict(evaluation)
        return cls.new(run_id, experiment)

    @classmethod
    def from_manifest(cls, manifest: Mapping[str, Any]) -> RunPlan:
        return cls(dict(manifest))

    @classmethod
    def read(cls, store: Store | str, strict: bool = True) -> RunPlan | None:
        """The plan in the store's run.json; None without one. ManifestError when it is
        there but is not a manifest: not JSON, not an object, or (`strict`) no string
        run_id. Not `strict`: any JSON object (the catalogue lists what it can)."""
        from amr_ray.results.store import Store

        st = Store.open(store) if isinstance(store, str) else store
        data = st.read_bytes(RUN_MANIFEST)
        if data is None:
            return None
        manifest = parse_manifest(data)
        if strict and not isinstance(manifest.get("run_id"), str):
            raise ManifestError("no run_id")
        return cls(manifest)

    def write(self, store: Store) -> bool:
        """run.json, written once: False (the first one kept) if the store has one."""
        return bool(store.write_once(RUN_MANIFEST, manifest_bytes(self.manifest)))

    def overwrite(self, store: Store) -> None:
        """run.json replaced by this plan (a resume that grows the run: `grown`)."""
        store.overwrite(RUN_MANIFEST, manifest_bytes(self.manifest))

    def grown(self, cfg: ExperimentConfig) -> RunPlan:
        """This plan with `cfg`'s GA section (a resume with more generations)."""
        from amr_ray.config import to_dict

        return replace(
            self,
            manifest={
                **self.manifest,
                "generations": cfg.ga.generations,
                "config": {**self.config, "ga": to_dict(cfg)["ga"]},
            },
        )

    # -- the run ----------------------------------------------------------------------------
    @property
    def run_id(self) -> str | None:
        rid = self.manifest.get("run_id")
        return str(rid) if rid is not None else None

    @property
    def name(self) -> str | None:
        """The run's name as recorded (None in a record without it)."""
        name = self.manifest.get("name") or self.recorded.get("name")
        return str(name) if name else None

    @property
    def env(self) -> str | None:
        env = self.manifest.get("env_id")
        return str(env) if env is not None else None

    def _size(self, key: str) -> int | None:
        """A size at the top of run.json; an evaluate run's from its spec (stores written
        before the spec owned them recorded the same numbers: tests/test_run_plan.py)."""
        if self.evaluation is not None and not self.is_study:
            pop = self.populations[0]
            if pop._evaluation_sizes is not None:
                return {
                    "generations": pop.generations,
                    "trials_per_generation": pop.trials_per_generation,
                    "population": pop.population,
                    "baseline_per_generation": pop.baseline_per_generation,
                }[key]
        return _int(self.manifest.get(key))

    @property
    def generations(self) -> int | None:
        """The run's planned G as recorded at the top of run.json (a study: the run's ga;
        an evaluate run: 1, its spec's one generation)."""
        return self._size("generations")

    @property
    def trials_per_generation(self) -> int | None:
        return self._size("trials_per_generation")

    @property
    def population_size(self) -> int | None:
        return self._size("population")

    @property
    def baseline_per_generation(self) -> int | None:
        return self._size("baseline_per_generation")

    @property
    def measure(self) -> str:
        """What the run's searcher selects on (`PopulationPlan.measure`; a study has one)."""
        return self.populations[0].measure

    @property
    def total_trials(self) -> int:
        """Every trial the run plans, over its populations."""
        return sum(int(p.trials or 0) for p in self.populations)

    @cached_property
    def recorded(self) -> dict[str, Any]:
        """run.json's `config` exactly as stored ({} without one)."""
        cfg = self.manifest.get("config")
        return dict(cfg) if isinstance(cfg, dict) else {}

    @cached_property
    def config(self) -> dict[str, Any]:
        """The recorded config as `config.recorded_config` reads it: with what an older run
        ran with where its record lacks a field (agent.precision: float64)."""
        if "config" not in self.manifest:
            return {}
        cfg = recorded_config(self.manifest["config"])
        return cfg if isinstance(cfg, dict) else {}

    @property
    def evaluation(self) -> dict[str, Any] | None:
        """An evaluate run's record {source, spec} (config.evaluate); None for a GA run."""
        ev = self.config.get(EVALUATE_KEY)
        return dict(ev) if isinstance(ev, dict) else None

    # -- its populations --------------------------------------------------------------------
    @cached_property
    def _entries(self) -> list[dict[str, Any]]:
        pops = self.config.get("populations") or []
        return [p for p in pops if isinstance(p, dict) and p.get("name")]

    @property
    def is_study(self) -> bool:
        """The config lists `populations` (member keys then carry the population's name)."""
        return bool(self._entries)

    @cached_property
    def populations(self) -> tuple[PopulationPlan, ...]:
        """Every population in config order; a plain run's one, named after the run."""
        if not self._entries:
            return (PopulationPlan(self.name or "", self.config),)
        return tuple(
            PopulationPlan(
                str(p["name"]),
                population_data(self.config, p),
                dict(p),
            )
            for p in self._entries
        )

    @property
    def study_populations(self) -> tuple[PopulationPlan, ...]:
        """A study's populations; () for a plain run."""
        return self.populations if self.is_study else ()

    def population_names(self) -> list[str]:
        return [p.name for p in self.populations]

    def population(self, name: str | None) -> PopulationPlan | None:
        """The population called `name`. A plain run's one by any name (None too): its rows
        carry the run's name, which is its directory's where run.json lacks one."""
        if not self.is_study:
            return self.populations[0]
        return next((p for p in self.populations if p.name == name), None)

    def experiment(self) -> ExperimentConfig:
        """The recorded config, validated (ConfigError: of an older schema, or an env not
        installed here). Keys the config does not know (`evaluate`) are left out."""
        from amr_ray.config import ExperimentConfig, from_dict

        return from_dict(
            {k: v for k, v in self.config.items() if k in ExperimentConfig.model_fields}
        )

    def population_config(self, name: str | None = None) -> ExperimentConfig:
        """The validated effective config of the population `name`: what
        `ExperimentConfig.population_configs()` gives for it (a plain run's config whatever
        the name: its one population is the run, however its directory is named). KeyError:
        no such population in a study; ConfigError: the record does not validate."""
        exp = self.experiment()
        if not exp.is_study:
            return exp
        pops = exp.population_configs()
        if name not in pops:
            raise KeyError(name)
        return pops[name]

    @cached_property
    def upgraded_manifest(self) -> dict[str, Any]:
        """run.json with its config as `config` reads it (what `RunInfo.manifest` shows)."""
        m = dict(self.manifest)
        if "config" in m:
            m["config"] = recorded_config(m["config"])
        return m
