"""Studies, config side: the `populations` list, and study keys in the results layout."""

from __future__ import annotations

from pathlib import Path

import pytest

from amr_ray.config import ConfigError, load_config
from amr_ray.evolution.genetics import member_key, study_key
from amr_ray.results.member_id import parse_member_key, split_population
from amr_ray.results.query import Results
from amr_ray.results.schema import (
    is_hidden,
    trial_file,
)
from amr_ray.results.writer import write_trial
from tests._results_data import experiment, reports, trial_config

ROOT = Path(__file__).resolve().parents[1]
TWO = "populations=[{name: reacher-s1, seed: 1}, {name: pend, env: Pendulum-v1, seed: 2}]"


def test_no_populations_is_one_population_named_after_the_experiment():
    c = load_config(None, ["name=solo", "seed=4"])
    assert not c.is_study
    pops = c.population_configs()
    assert list(pops) == ["solo"] and pops["solo"] is c
    assert c.study_trials_per_generation == c.trials_per_generation


def test_populations_inherit_and_override():
    c = load_config(
        None,
        [
            "env=Reacher-v5",
            "seed=9",
            "agent.episodes=30",
            "ga.population=6",
            "populations=[{name: a}, {name: b, env: Pendulum-v1, seed: 2,"
            " agent: {episodes: 7}, ga: {population: 4, parents: 2}, amr: {beta: 0.5}}]",
            "faults=[{population: a, member: 1}, {member: 2}]",
        ],
    )
    assert c.is_study
    a, b = c.population_configs().values()
    assert (a.env, a.seed, a.agent.episodes, a.ga.population, a.amr.beta) == (
        "Reacher-v5", 9, 30, 6, 1.0,
    )  # fmt: skip
    assert (b.env, b.seed, b.agent.episodes, b.ga.population, b.ga.parents, b.amr.beta) == (
        "Pendulum-v1", 2, 7, 4, 2, 0.5,
    )  # fmt: skip
    # untouched fields stay the run's
    assert b.agent.actor_lr == c.agent.actor_lr and b.ga.generations == c.ga.generations
    assert not a.populations and not b.populations
    assert [f.member for f in a.faults] == [1, 2] and [f.member for f in b.faults] == [2]
    assert c.study_trials_per_generation == (6 + 2) + (4 + 2)


BAD = [
    ("populations=[{name: a, seed: 1}, {name: a, seed: 2}]", "populations[1].name: 'a' is also"),
    ("populations=[{name: a.b}]", "populations[0].name: must be"),
    ("populations=[{name: ''}]", "populations[0].name: must be"),
    ("populations=[{name: _x}]", "populations[0].name: must be"),
    ("populations=[{name: a/b}]", "populations[0].name: must be"),
    ("populations=[{seed: 1}]", "populations[0].name: Field required"),
    ("populations=[{name: a}, {name: b, env: Nope-v1}]", "populations[1].env: unknown gymnasium"),
    ("populations=[{name: a}, {name: b, seed: -1}]", "populations[1].seed:"),
    ("populations=[{name: a}, {name: b, seed: x}]", "populations[1].seed:"),
    ("populations=[{name: a}, {name: b, agent: {episodes: 0}}]", "populations[1].agent.episodes:"),
    ("populations=[{name: a}, {name: b, ga: {parents: 20}}]", "populations[1].ga.parents: must be"),
    ("populations=[{name: a}, {name: b, ga: {populaton: 2}}]", "populations[1].ga.populaton: unk"),
    ("populations=[{name: a}, {name: b, amr: {beta: .inf}}]", "populations[1].amr.beta:"),
    ("populations=[{name: a}, {name: b, ray: {num_cpus: 1}}]", "populations[1].ray: unknown key"),
    ("populations=[{name: a, seed: 3}, {name: b, seed: 3}]", "populations[1]: same env, seed"),
    ("populations=[{name: a}]\nfaults=[{population: z}]", "faults[0].population: no population"),
    ("populations={name: a}", "populations:"),
    ("populations=[{name: a}, {name: b, ga: {fitness: eval_auc}}]", "populations[1].ga.fitness:"),
]


@pytest.mark.parametrize(("text", "message"), BAD)
def test_bad_populations_name_the_field(tmp_path, text, message):
    path = tmp_path / "study.yaml"
    path.write_text(text.replace("=", ": ", 1).replace("\nfaults=", "\nfaults: ") + "\n")
    with pytest.raises(ConfigError) as e:
        load_config(path)
    line = str(e.value)
    assert "\n" not in line and line.startswith("config error: ")
    assert message in line, line


def test_fault_rule_without_study_may_name_the_run():
    assert load_config(None, ["name=solo", "faults=[{population: solo}]"]).faults
    with pytest.raises(ConfigError, match=r"faults\[0\].population"):
        load_config(None, ["name=solo", "faults=[{population: other}]"])


def test_study_keys_parse_and_are_visible_file_names():
    key = study_key("reacher-s1", member_key(3, "amr", 7))
    assert key == "reacher-s1.g003-amr-07"
    assert split_population(key) == ("reacher-s1", "g003-amr-07")
    assert split_population("g003-amr-07") == (None, "g003-amr-07")
    assert parse_member_key(key) == parse_member_key("g003-amr-07") == (3, "amr", 7)
    path = trial_file(3, key)
    assert path == "trials/generation=3/reacher-s1.g003-amr-07.parquet"
    assert not is_hidden(path)
    for bad in ("x.y.g003-amr-07", ".g003-amr-07", "a b.g003-amr-07", "a.g3-amr-7"):
        with pytest.raises(ValueError):
            parse_member_key(bad)


def test_study_keys_in_a_hive_partitioned_store(tmp_path):
    """Files named by study keys are read back with the generation from the partition."""
    exp = experiment(storage=str(tmp_path))
    results = str(tmp_path / "r")
    written = []
    for pop in ("reacher-s1", "reacher-s2"):
        for g, arm, j in ((0, "amr", 0), (1, "amr", 0), (1, "baseline", 0)):
            cfg = trial_config(exp, g, arm, j, genome=None if arm == "baseline" else [0.0] * 25,
                               parent_ids=[])  # fmt: skip
            m = cfg["member"]
            m["key"] = study_key(pop, m["key"])
            m["population"] = pop
            last = list(reports(cfg, 3))[-1]
            assert write_trial(results, cfg, last)
            assert not write_trial(results, cfg, last)  # write-once, also for study keys
            written.append((m["key"], g))
    res = Results.open(results)
    try:
        t = res.trials()
        assert sorted(zip(t.trial_id, t.generation, strict=True)) == sorted(written)
        assert set(res.episodes().trial_id) == {k for k, _ in written}
        assert list(res.generations()) == [0, 1]
    finally:
        res.close()


def test_paper_yaml_is_the_four_experiments_as_one_study():
    study = load_config(ROOT / "tune_configs" / "paper.yaml")
    pops = study.population_configs()
    assert len(pops) == 12 and study.study_trials_per_generation == 12 * 12
    for env in ("reacher", "swimmer", "halfcheetah", "ant"):
        for seed in (0, 1, 2):
            alone = load_config(ROOT / "tune_configs" / f"{env}.yaml", [f"seed={seed}"])
            mine = pops[f"{env}-s{seed}"]
            keys = {"env", "seed", "ga", "agent", "amr"}
            assert mine.model_dump(include=keys) == alone.model_dump(include=keys), env
            assert (mine.ga.generations, mine.ga.population, mine.agent.episodes) == (75, 10, 200)
