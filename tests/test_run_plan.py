"""The run plan (results/plan.py): run.json's one owner. Its on-disk format is the one
run.json has always had, so old stores read and new ones keep every key readers expect."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from amr_ray.config import from_dict, load_config, to_dict
from amr_ray.results.plan import ManifestError, RunPlan, manifest_bytes, parse_manifest
from amr_ray.results.schema import RUN_MANIFEST
from amr_ray.results.store import Store

DATA = Path(__file__).resolve().parents[1] / "docs" / "data"
STORES = sorted(p.parent for p in DATA.glob("*/results/run.json"))
STUDY = DATA / "grid-reacher" / "results"  # a study of four populations, written by an
# earlier version (no agent.precision in its record)
MANIFEST_KEYS = {
    "run_id", "name", "env_id", "generations", "population", "baseline_per_generation",
    "trials_per_generation", "schema_version", "created_at", "config",
}  # fmt: skip


def _study_config() -> dict:
    data = to_dict(load_config(None))
    data["name"] = "study"
    data["populations"] = [
        {"name": "a", "seed": 3},
        {"name": "b", "agent": {"episodes": 4}, "ga": {"population": 6}, "amr": {"beta": 0.5}},
    ]
    return data


def test_a_new_plan_round_trips_through_the_store(tmp_path):
    cfg = from_dict(_study_config())
    plan = RunPlan.from_config(cfg, "abc123")
    store = Store.open(str(tmp_path))
    assert plan.write(store)
    assert not RunPlan.from_config(cfg, "other").write(store)  # written once: the first kept
    back = RunPlan.read(str(tmp_path))
    assert back == plan
    assert set(back.manifest) == MANIFEST_KEYS
    assert back.run_id == "abc123" and back.name == "study" and back.is_study
    assert back.population_names() == ["a", "b"]
    # the stored bytes are the format run.json has always had
    assert store.read_bytes(RUN_MANIFEST) == manifest_bytes(plan.manifest)
    assert store.read_bytes(RUN_MANIFEST).decode().startswith('{\n  "baseline_per_generation"')


def test_populations_are_their_effective_configs():
    cfg = from_dict(_study_config())
    plan = RunPlan.from_config(cfg, "abc123")
    want = cfg.population_configs()
    for pop in plan.populations:
        own = plan.population_config(pop.name)
        assert own == want[pop.name]
        assert (pop.env, pop.seed, pop.generations, pop.trials_per_generation) == (
            own.env, own.seed, own.ga.generations, own.trials_per_generation
        )  # fmt: skip
        assert pop.trials == own.ga.generations * own.trials_per_generation
    b = plan.population("b")
    assert b is not None and b.setting("amr", "beta") == 0.5 and b.population == 6
    assert b.overrides == {"ga": {"population": 6}, "agent": {"episodes": 4}, "amr": {"beta": 0.5}}
    assert plan.population("a").seed == 3 and plan.population("a").overrides == {}
    with pytest.raises(KeyError):
        plan.population_config("c")


def test_a_plain_run_is_a_study_of_one_population_named_after_it():
    cfg = load_config(None, ["name=solo"])
    plan = RunPlan.from_config(cfg, "r1")
    assert not plan.is_study and plan.study_populations == ()
    (pop,) = plan.populations
    assert pop.name == "solo" and pop.trials_per_generation == cfg.trials_per_generation
    assert plan.population_config() == cfg == plan.population_config("solo")
    assert plan.population("any name") is pop  # its rows carry the run's (directory's) name


@pytest.mark.parametrize("results", STORES, ids=[p.parent.name for p in STORES])
def test_stores_written_by_earlier_versions_read(results):
    raw = (results / RUN_MANIFEST).read_bytes()
    plan = RunPlan.read(str(results))
    assert plan is not None and plan.manifest == json.loads(raw)
    assert manifest_bytes(plan.manifest) == raw  # rewritten byte for byte
    exp = plan.experiment()
    pops = exp.population_configs()
    for pop in plan.populations:
        own = plan.population_config(pop.name)
        assert own == pops.get(pop.name, exp)
        assert (pop.env, pop.seed, pop.generations, pop.trials_per_generation) == (
            own.env, own.seed, own.ga.generations, own.trials_per_generation
        )  # fmt: skip
    assert (plan.evaluation is not None) == _has_source_rows(results)


def _has_source_rows(results: Path) -> bool:
    """An evaluate run's trials name their source run (source_run_id): evidence apart from
    run.json of whether the store is one (its name need not end in -eval: `--name`)."""
    import pyarrow.parquet as pq

    for f in sorted((results / "trials").rglob("*.parquet")):
        t = pq.read_table(f)
        if "source_run_id" in t.column_names and t.column("source_run_id").null_count < len(t):
            return True
    return False


def test_an_old_study_record_reads_with_what_it_ran_with():
    plan = RunPlan.read(str(STUDY))
    assert "precision" not in plan.recorded["agent"]  # recorded before the field existed
    assert plan.config["agent"]["precision"] == "float64"
    assert plan.population_names() == ["text", "t2000-linear", "tutorial", "tutorial-r1"]
    assert plan.population("t2000-linear").overrides == {"agent": {"time_limit": 2000}}
    assert plan.population_config("tutorial").agent.reward_scale == 0.1


def test_a_record_missing_newer_fields_still_reads(tmp_path):
    (tmp_path / RUN_MANIFEST).write_text('{"run_id": "abc", "config": {}}')
    plan = RunPlan.read(str(tmp_path))
    assert plan.run_id == "abc" and plan.generations is None and plan.env is None
    assert not plan.is_study and plan.population(None).trials_per_generation is None
    assert plan.config == {"agent": {"precision": "float64"}}


def test_a_damaged_manifest_is_refused_in_a_few_words(tmp_path):
    assert RunPlan.read(str(tmp_path)) is None
    with pytest.raises(ManifestError, match="not valid JSON"):
        parse_manifest(b'{"run_id": "abc", trunc')
    with pytest.raises(ManifestError, match="not a JSON object"):
        parse_manifest(b"[1, 2]")
    (tmp_path / RUN_MANIFEST).write_text('{"config": {}}')
    with pytest.raises(ManifestError, match="no run_id"):
        RunPlan.read(str(tmp_path))
    assert RunPlan.read(str(tmp_path), strict=False).run_id is None  # the catalogue lists it


def test_a_grown_plan_keeps_the_record_and_takes_the_new_ga(tmp_path):
    cfg = load_config(None, ["name=solo", "ga.generations=2"])
    plan = RunPlan.from_config(cfg, "r1")
    more = load_config(None, ["name=solo", "ga.generations=5"])
    grown = plan.grown(more)
    assert grown.generations == 5 and grown.config["ga"]["generations"] == 5
    assert grown.run_id == "r1" and grown.manifest["created_at"] == plan.manifest["created_at"]
    assert plan.generations == 2  # a new plan, the old one unchanged


def test_a_population_view_of_a_study_reads_its_sizes_from_the_plan():
    from amr_ray.results.query import Results

    res = Results.open(str(STUDY))
    try:
        assert res.is_study and res.population_names()[:2] == ["text", "t2000-linear"]
        view = res.for_population("tutorial")
        info = view.info
        pop = res.info.plan.population("tutorial")
        assert (info.env_id, info.generations, info.trials_per_generation) == (
            pop.env, pop.generations, pop.trials_per_generation
        )  # fmt: skip
        assert info.population_name == "tutorial" and info.plan == res.info.plan
        view.close()
    finally:
        res.close()


# -- an evaluate run's plan (issue 17): its sizes are its spec's, not a GA section's --------
EVAL_STORES = [
    p for p in STORES if "evaluate" in json.loads((p / RUN_MANIFEST).read_text())["config"]
]


def test_docs_data_holds_evaluate_stores():
    assert len(EVAL_STORES) >= 5


@pytest.mark.parametrize("results", EVAL_STORES, ids=[p.parent.name for p in EVAL_STORES])
def test_an_old_evaluate_store_counts_from_its_spec_what_it_recorded(results):
    """Stores written while the GA section was sized to the plan (generations 1, population
    trials - N, baseline N): the counts from the spec are the recorded ones."""
    from amr_ray.analysis.evaluation import EvaluationSpec

    m = json.loads((results / RUN_MANIFEST).read_text())
    plan = RunPlan.from_manifest(m)
    spec = EvaluationSpec.from_dict(m["config"]["evaluate"]["spec"])
    n = len(spec.seeds)
    recorded_ga = m["config"]["ga"]
    pop = plan.populations[0]
    assert (pop.generations, pop.population, pop.baseline_per_generation) == (
        1, spec.trials - n, n
    )  # fmt: skip
    assert (pop.generations, pop.population, pop.baseline_per_generation) == (
        recorded_ga["generations"], recorded_ga["population"],
        recorded_ga["baseline_per_generation"],
    )  # fmt: skip
    assert pop.trials_per_generation == pop.trials == spec.trials
    top = ("generations", "population", "baseline_per_generation", "trials_per_generation")
    assert [m[k] for k in top] == [
        plan.generations, plan.population_size, plan.baseline_per_generation,
        plan.trials_per_generation,
    ]  # fmt: skip
    # the measure the searcher chooses on: the recorded (rewritten) ga.fitness, raw where
    # it says 'augmented' (one store, recorded before the rewrite and the shift sweep: its
    # plan has no sweep, so the measure chose nothing)
    recorded_fitness = recorded_ga.get("fitness", "score")
    assert plan.measure == recorded_fitness or (recorded_fitness, spec.shifts) == ("augmented", ())
    assert plan.measure != "augmented"
    # the manifest a new version would write from its record is the same but for the ga
    again = RunPlan.new(m["run_id"], m["config"], created_at=m["created_at"])
    assert again.manifest == m


def test_a_new_evaluate_plan_keeps_the_source_ga_and_sizes_from_the_spec():
    from amr_ray.analysis.evaluation import EvaluationSpec

    old = json.loads((EVAL_STORES[0] / RUN_MANIFEST).read_text())
    spec = EvaluationSpec.from_dict(old["config"]["evaluate"]["spec"])
    source_ga = {**old["config"]["ga"], "generations": 7, "population": 9, "fitness": "augmented"}
    experiment = {**old["config"], "ga": source_ga}
    plan = RunPlan.new("r2", experiment)
    assert plan.config["ga"] == source_ga  # recorded as given
    n = len(spec.seeds)
    assert (plan.generations, plan.population_size, plan.baseline_per_generation) == (
        1, spec.trials - n, n
    )  # fmt: skip
    assert plan.trials_per_generation == spec.trials == plan.total_trials
    assert plan.manifest["trials_per_generation"] == spec.trials
    assert plan.measure == "score"  # an evaluate run of an augmented GA chooses on raw scores
    ga_run = {k: v for k, v in experiment.items() if k != "evaluate"}
    assert RunPlan.new("r3", ga_run).measure == "augmented"
    assert RunPlan.new("r3", ga_run).generations == 7
