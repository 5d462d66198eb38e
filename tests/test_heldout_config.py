"""The `heldout:` section (issue 16), config and driver side, without Ray: validated before
anything starts, one line naming the field; the evaluate command line each replicate's
held-out run gets; what may change on --resume."""

from __future__ import annotations

import pytest

from amr_ray.config import ConfigError, load_config
from amr_ray.service import heldout
from amr_ray.service.experiment import config_changes

STUDY = "populations=[{name: s1, seed: 1}, {name: s2, seed: 2}]"


def test_no_heldout_by_default_and_a_run_stays_what_it_was():
    c = load_config(None)
    assert c.heldout is None
    assert heldout.describe(c) == []


@pytest.mark.parametrize(
    ("sets", "message"),
    [
        (["heldout={top: 11}"], "config error: heldout.top: 11 genomes, but the run has 10 AMR"),
        (["heldout={seeds: 0}"], "config error: heldout.seeds: Input should be greater"),
        (["heldout={top: 1, measure: best}"], "config error: heldout.measure: Input should be"),
        (["heldout={tops: 1}"], "config error: heldout.tops: unknown key"),
        (
            [STUDY, "heldout={faults: [{population: s3}]}"],
            "config error: heldout.faults[0].population: no population named 's3'",
        ),
    ],
)
def test_bad_heldout_is_one_line_naming_the_field(sets, message):
    with pytest.raises(ConfigError) as e:
        load_config(None, sets)
    assert str(e.value).startswith(message) and "\n" not in str(e.value)


def test_a_study_population_too_small_for_top_is_named():
    sets = [
        STUDY.replace(
            "seed: 2}", "seed: 2, ga: {population: 2, parents: 2, baseline_per_generation: 1}}"
        ),
        "heldout={top: 3}",
    ]
    with pytest.raises(ConfigError, match=r"heldout.top: 3 genomes, but population 's2' has 2"):
        load_config(None, sets)


def test_each_replicate_gets_its_own_heldout_faults():
    c = load_config(None, [STUDY, "heldout={faults: [{population: s2, hold_until: /x}]}"])
    own = c.population_configs()
    assert own["s1"].heldout.faults == []
    assert [f.hold_until for f in own["s2"].heldout.faults] == ["/x"]
    assert own["s2"].heldout.faults[0].population is None


def test_the_evaluate_command_line_of_each_replicate(tmp_path):
    c = load_config(None, [STUDY, f"storage={tmp_path}", "name=hs",
                           "heldout={top: 2, seeds: 5, measure: eval_final}"])  # fmt: skip
    stages = heldout.stages(c)
    assert [p for p, _ in stages] == ["s1", "s2"]
    new = heldout.evaluate_args(c, "s2", stages[1][1], resume=False, local=True)
    assert new.results == f"{tmp_path}/hs/results" and new.population == "s2"
    assert (new.top, new.seeds, new.measure, new.resume, new.local) == (2, 5, "eval_final",
                                                                        False, True)  # fmt: skip
    assert new.overrides == ["faults=[]"] and new.name is None  # evaluate's default name
    assert heldout.eval_name(c, "s2") == "hs-s2-eval"
    # a resume names no plan option (evaluate refuses any that differ from the record)
    again = heldout.evaluate_args(c, "s2", stages[1][1], resume=True, local=False)
    assert again.resume and again.top is None and again.seeds is None
    # a plain run: one replicate, evaluate's `<name>-eval`, no --population
    plain = load_config(None, ["name=solo", "heldout={top: 1}"])
    [(pop, own)] = heldout.stages(plain)
    assert pop is None and heldout.eval_name(plain, pop) == "solo-eval"
    assert heldout.evaluate_args(plain, pop, own, resume=False, local=False).population is None


def test_resume_may_change_the_heldout_faults_and_nothing_else_of_it():
    old = load_config(None, ["heldout={top: 2, faults: [{hold_until: /x}]}"]).model_dump(
        mode="json"
    )
    assert config_changes(old, load_config(None, ["heldout={top: 2}"])) == []
    assert config_changes(old, load_config(None, ["heldout={top: 3}"])) == ["heldout.top"]
    assert config_changes(old, load_config(None)) != []
