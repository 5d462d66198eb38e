"""`amr-ray evaluate` before Ray starts: the plan and config it resolves, what it refuses
(exit 2, one line naming the option, nothing written), and --resume from the manifest."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).parent))

from _results_data import write_heldout_run, write_run

from amr_ray.cli import build_parser
from amr_ray.config import ConfigError
from amr_ray.service import evaluate


def _args(*argv: str) -> argparse.Namespace:
    return build_parser("evaluate").parse_args(["evaluate", *argv])


@pytest.fixture()
def source(tmp_path: Path) -> Path:
    write_run(str(tmp_path), generations=3, population=4, baseline=2, episodes=5)
    return tmp_path / "reacher-test" / "results"


def test_new_evaluation_config_and_plan(source: Path, tmp_path: Path) -> None:
    ev = evaluate.resolve(_args(str(source), "--top", "2", "--seeds", "3"))
    cfg, spec = ev.cfg, ev.spec
    assert cfg.name == "reacher-test-eval" and cfg.storage == str(tmp_path)
    assert cfg.seed == 1 and cfg.env == "Reacher-v5"  # the source's seed + 1
    assert spec.generation == 2 and len(spec.genomes) == 2 and len(spec.seeds) == 3
    # the run's plan sized by the spec: 2*2*3 amr+shift and 3 random = 15, plus 3 baselines
    # (issue 17: from config.evaluate, not a GA section rewritten to count them)
    pop = ev.run_plan().populations[0]
    assert (pop.generations, pop.population, pop.baseline_per_generation) == (1, 15, 3)
    assert pop.trials_per_generation == spec.trials == 18
    assert cfg.ga.generations == 3 and cfg.ga.population == 4  # the source's GA section
    assert cfg.agent.episodes == 5  # the source's agent settings
    assert ev.source["name"] == "reacher-test" and ev.source["run_id"] == spec.source_run_id
    # the manifest's config carries the plan; the trials' experiment does not
    assert ev.manifest_config["evaluate"]["spec"] == spec.to_dict()
    assert "evaluate" not in ev.experiment
    other = evaluate.resolve(
        _args(str(source), "--seeds", "3", "--seed", "9", "--env", "Pendulum-v1",
              "--name", "transfer", "--set", "agent.episodes=4")
    )  # fmt: skip
    assert other.cfg.env == "Pendulum-v1" and other.cfg.seed == 9 and other.cfg.name == "transfer"
    assert other.cfg.agent.episodes == 4 and other.spec.seeds != spec.seeds


@pytest.mark.parametrize(
    ("argv", "needle"),
    [
        (["--top", "0"], "--top"),
        (["--seeds", "0"], "--seeds"),
        (["--generation", "7"], "--generation"),
        (["--measure", "eval_final"], "eval_every"),  # the source has no evaluations
        (["--env", "NoSuchEnv-v9"], "env"),
        (["--set", "agent.episodes=-1"], "agent.episodes"),
        (["--name", "n" * 101], "name: at most 100 characters"),
        (["--name", "a:b"], "name: "),
    ],
)
def test_bad_requests_exit_2_with_one_line(
    source: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str], argv: list[str], needle: str
) -> None:
    assert evaluate.run(_args(str(source), *argv)) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and needle in err and err.startswith("config error")
    assert not (tmp_path / "reacher-test-eval").exists()  # nothing written


def test_refuses_roots_evaluate_runs_and_overwrites(source: Path, tmp_path: Path) -> None:
    write_heldout_run(str(tmp_path))  # reacher-eval beside reacher-test
    with pytest.raises(ConfigError, match="holds 2 runs"):
        evaluate.resolve(_args(str(tmp_path)))
    with pytest.raises(ConfigError, match="itself an evaluate run"):
        evaluate.resolve(_args(str(tmp_path / "reacher-eval" / "results")))
    with pytest.raises(ConfigError, match="holds the results"):
        evaluate.resolve(_args(str(source), "--name", "reacher-eval"))
    with pytest.raises(ConfigError, match="no evaluate run"):
        evaluate.resolve(_args(str(source), "--resume"))


def test_resume_rebuilds_the_recorded_plan(source: Path, tmp_path: Path) -> None:
    ev = evaluate.resolve(_args(str(source), "--top", "2", "--seeds", "3"))
    run_id = evaluate._write_manifest(ev)
    manifest = json.loads((tmp_path / "reacher-test-eval" / "results" / "run.json").read_text())
    assert manifest["run_id"] == run_id and manifest["config"]["evaluate"]["spec"]["top"] == 2
    again = evaluate.resolve(_args(str(source), "--resume", "--set", "ray.max_failures=5"))
    assert again.manifest is not None and again.spec == ev.spec
    assert again.cfg.model_copy(update={"ray": ev.cfg.ray}) == ev.cfg
    assert again.cfg.ray.max_failures == 5
    assert evaluate._write_manifest(again) == run_id  # the recorded run id
    # the same options are fine, different ones are refused
    evaluate.resolve(_args(str(source), "--resume", "--top", "2", "--seeds", "3"))
    for argv, needle in (
        (["--top", "3"], "--top"),
        (["--seeds", "4"], "--seeds"),
        (["--measure", "eval_auc"], "--measure"),
        (["--env", "Pendulum-v1"], "--env"),
        (["--set", "agent.episodes=3"], "only ray"),
    ):
        with pytest.raises(ConfigError, match=needle):
            evaluate.resolve(_args(str(source), "--resume", *argv))


def test_shift_sweep_from_the_command_line_or_the_config(source: Path, tmp_path: Path) -> None:
    # "-3,-2,..." is a value, not an option
    ev = evaluate.resolve(
        _args(str(source), "--seeds", "3", "--shifts", "-3,-2,-0.5,0.5", "--selection-seeds", "2")
    )
    spec = ev.spec
    assert spec.shifts == (-3.0, -2.0, -0.5, 0.5) and len(spec.selection_seeds) == 2
    assert not set(spec.selection_seeds) & set(spec.seeds)
    assert ev.cfg.controls.shifts == [-3.0, -2.0, -0.5, 0.5]  # recorded in the run's config
    trials = ev.run_plan().trials_per_generation
    assert trials == spec.trials == 2 * 3 * 3 + 2 * 3 + 4 * 2 + 3
    listed = evaluate.resolve(
        _args(str(source), "--seeds", "3", "--set", "controls.shifts=[-1, 1]")
    )
    assert listed.spec.shifts == (-1.0, 1.0) and len(listed.spec.selection_seeds) == 10
    assert listed.spec.seeds == spec.seeds  # the sweep leaves the evaluation seeds alone
    evaluate._write_manifest(ev)
    again = evaluate.resolve(_args(str(source), "--resume", "--shifts=-3,-2,-0.5,0.5"))
    assert again.spec == spec
    for argv, needle in (
        (["--shifts", "-3,-2"], "--shifts"),
        (["--selection-seeds", "3"], "--selection-seeds"),
    ):
        with pytest.raises(ConfigError, match=needle):
            evaluate.resolve(_args(str(source), "--resume", *argv))


@pytest.mark.parametrize(
    ("argv", "needle"),
    [
        (["--shifts", "1,1"], "controls.shifts"),
        (["--shifts", "1", "--selection-seeds", "0"], "controls.selection_seeds"),
    ],
)
def test_bad_sweeps_exit_2_with_one_line(
    source: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str], argv: list[str], needle: str
) -> None:
    assert evaluate.run(_args(str(source), *argv)) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and needle in err and err.startswith("config error")
    assert not (tmp_path / "reacher-test-eval").exists()


def test_a_list_that_is_not_numbers_is_an_argparse_error() -> None:
    with pytest.raises(SystemExit):
        _args("x", "--shifts", "-1,a")


def test_logged_controls_are_fitted_to_the_source_trials(source: Path, tmp_path: Path) -> None:
    from amr_ray.analysis.evaluation import episode_means, fit_affine
    from amr_ray.results.query import Results

    ev = evaluate.resolve(
        _args(str(source), "--top", "2", "--seeds", "3", "--affine", "--realised")
    )
    spec = ev.spec
    assert spec.controls == ("affine", "realised") and spec.trials == 4 * 2 * 3 + 2 * 3
    assert ev.cfg.controls.affine and ev.cfg.controls.realised
    res = Results.open(str(source))
    try:
        for g in spec.genomes:
            rows = res.episodes(trial_ids=[g.trial_id])
            assert (g.affine_gain, g.affine_shift) == fit_affine(*episode_means(rows))
            assert len(g.offsets) == ev.cfg.agent.episodes == 5
    finally:
        res.close()
    listed = evaluate.resolve(_args(str(source), "--seeds", "3", "--set", "controls.realised=true"))
    assert listed.spec.controls == ("realised",)
    with pytest.raises(ConfigError, match=r"agent\.episodes"):  # the source trials have 5
        evaluate.resolve(_args(str(source), "--realised", "--set", "agent.episodes=6"))
    evaluate._write_manifest(ev)
    assert evaluate.resolve(_args(str(source), "--resume", "--affine")).spec == spec
    other = evaluate.resolve(_args(str(source), "--name", "plain", "--seeds", "3"))
    assert other.spec.controls == ()
    evaluate._write_manifest(other)
    with pytest.raises(ConfigError, match="--affine"):
        evaluate.resolve(_args(str(source), "--resume", "--name", "plain", "--storage",
                               str(tmp_path), "--affine"))  # fmt: skip


def test_an_affine_source_runs_no_affine_arm(tmp_path: Path) -> None:
    """An affine genome (amr.kind 'affine') is its own affine fit: the affine arm would repeat
    the AMR arm's trials, so the plan leaves it out, says so, and resumes with --affine."""
    from amr_ray.analysis.evaluation import EvaluationPlan, logged_controls

    assert logged_controls(["realised", "affine"], "network") == ("affine", "realised")
    assert logged_controls(["realised", "affine"], "affine") == ("realised",)
    write_run(str(tmp_path), generations=3, population=4, baseline=2, episodes=5,
              amr_kind="affine")  # fmt: skip
    source = tmp_path / "reacher-test" / "results"
    ev = evaluate.resolve(
        _args(str(source), "--top", "2", "--seeds", "3", "--affine", "--realised")
    )
    spec = ev.spec
    # amr, shift and realised per genome and seed, baseline and random per seed
    assert spec.controls == ("realised",) and spec.trials == 3 * 2 * 3 + 2 * 3
    assert all(len(g.genome) == 2 and g.affine_gain is None for g in spec.genomes)
    assert ev.cfg.controls.affine  # as asked: the config records it
    assert {m.arm for m in EvaluationPlan(spec).members} == {
        "amr", "shift", "realised", "baseline", "random"
    }  # fmt: skip
    (line,) = [x for x in evaluate.describe(ev) if "controls.affine" in x]
    assert "not run" in line
    evaluate._write_manifest(ev)
    assert evaluate.resolve(_args(str(source), "--resume", "--affine")).spec == spec
    assert evaluate.resolve(_args(str(source), "--resume")).spec == spec


def test_an_augmented_source_is_evaluated_on_raw_fitness(source: Path) -> None:
    ev = evaluate.resolve(_args(str(source), "--set", "ga.fitness=augmented", "--shifts", "1,2"))
    assert ev.measure == "score"  # the sweep must not choose on r' (it holds the shift)
    assert ev.cfg.ga.fitness == "augmented"  # the recorded GA section is the source's


def test_freeze_arms_from_the_command_line(source: Path, tmp_path: Path) -> None:
    ev = evaluate.resolve(_args(str(source), "--top", "1", "--seeds", "3", "--freeze", "hs2,0"))
    assert ev.spec.freeze == (0, 3) and ev.cfg.controls.freeze == [0, 3]
    assert ev.cfg.amr.freeze == []  # the AMR arm itself is the source's
    every = evaluate.resolve(_args(str(source), "--name", "all4", "--freeze", "all"))
    assert every.spec.freeze == (0, 1, 2, 3)
    with pytest.raises(SystemExit):
        _args(str(source), "--freeze", "entropy")
    evaluate._write_manifest(ev)
    assert evaluate.resolve(_args(str(source), "--resume", "--freeze", "delta,hs2")).spec == ev.spec
    with pytest.raises(ConfigError, match="--freeze"):
        evaluate.resolve(_args(str(source), "--resume", "--freeze", "r"))


# -- a damaged source (issue 20): refused naming the files, or --allow-damaged says what is out
TOP = "g002-amr-03"  # the best genome of the last generation (fitness grows with the member)


def _damage(results: Path, table: str, how: str, key: str = TOP) -> Path:
    f = results / table / f"generation={key[1:4].lstrip('0') or '0'}" / f"{key}.parquet"
    if how == "missing":
        f.unlink()
    else:
        f.write_bytes(f.read_bytes()[:60])  # truncated: the footer is gone
    return f


@pytest.mark.parametrize(
    ("table", "how"),
    [("trials", "damaged"), ("trials", "missing"), ("episodes", "missing"),
     ("episodes", "damaged"), ("evaluations", "missing"), ("evaluations", "damaged"),
     ("agents", "missing"), ("agents", "damaged")],
)  # fmt: skip
def test_a_damaged_source_is_refused_naming_the_file(
    source: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str], table: str, how: str
) -> None:
    before = evaluate.resolve(_args(str(source), "--top", "1", "--seeds", "2"))
    assert [g.trial_id for g in before.spec.genomes] == [TOP]
    _damage(source, table, how)
    assert evaluate.run(_args(str(source), "--top", "1", "--seeds", "2")) == 2
    err = capsys.readouterr().err.strip()
    (line,) = err.splitlines()
    assert line.startswith("config error: RESULTS: ") and "--allow-damaged" in line, line
    # the trials/ row is the file named: it is what resume re-runs (integrity.py)
    assert f"{source}/trials/generation=2/{TOP}.parquet: " in line, line
    if table != "trials":
        assert f"({table} file {how}); `amr-ray run --resume` of the source" in line, line
    assert not (tmp_path / "reacher-test-eval").exists()  # nothing written


def test_allow_damaged_leaves_the_trials_out_and_says_so(source: Path, tmp_path: Path) -> None:
    _damage(source, "trials", "damaged")  # the best genome's row is unreadable
    _damage(source, "episodes", "missing", "g002-amr-02")  # the second's row has no episodes
    ev = evaluate.resolve(_args(str(source), "--top", "2", "--seeds", "2", "--allow-damaged"))
    # the two best genomes are not candidates: the next two are the top 2
    assert [g.trial_id for g in ev.spec.genomes] == ["g002-amr-01", "g002-amr-00"]
    assert ev.source["skipped_trials"] == ["g002-amr-02", TOP]
    assert ev.source["damaged_files"] == 2
    (line,) = [x for x in evaluate.describe(ev) if "--allow-damaged" in x]
    assert line == (
        "amr-ray: --allow-damaged: 2 damaged or missing files in the source run; not"
        f" considered: trials g002-amr-02, {TOP} (their genomes)"
    )
    evaluate._write_manifest(ev)
    again = evaluate.resolve(_args(str(source), "--resume"))
    assert again.source["skipped_trials"] == ev.source["skipped_trials"]  # recorded
    assert any("--allow-damaged" in x for x in evaluate.describe(again))


def test_a_whole_source_says_nothing_of_damage(source: Path) -> None:
    ev = evaluate.resolve(_args(str(source), "--top", "1", "--seeds", "2", "--allow-damaged"))
    assert "skipped_trials" not in ev.source
    assert not any("--allow-damaged" in x for x in evaluate.describe(ev))


# -- derived outputs live beside their input (issue 20) --------------------------------------
def test_a_copied_store_is_evaluated_beside_the_copy(source: Path, tmp_path: Path) -> None:
    """run.json records the original storage (tmp_path); a copy elsewhere, even under
    another directory name, is evaluated beside the copy and the original is not touched."""
    import shutil

    recorded = json.loads((source / "run.json").read_text())["config"]["storage"]
    assert recorded == str(tmp_path)
    original = sorted(p.relative_to(tmp_path) for p in tmp_path.rglob("*"))
    elsewhere = tmp_path.parent / f"{tmp_path.name}-copy"
    copy = elsewhere / "renamed" / "results"
    shutil.copytree(source, copy)
    try:
        ev = evaluate.resolve(_args(str(copy), "--top", "1", "--seeds", "2"))
        assert ev.cfg.storage == str(elsewhere) and ev.cfg.name == "reacher-test-eval"
        assert ev.source["results"] == str(copy)
        evaluate._write_manifest(ev)
        assert (elsewhere / "reacher-test-eval" / "results" / "run.json").exists()
        # --resume finds it beside the copy, by the same default
        again = evaluate.resolve(_args(str(copy), "--resume"))
        assert again.manifest is not None and again.cfg.storage == str(elsewhere)
        # a results dir passed by its run dir, or not named results: its parent
        assert evaluate._storage_root(str(elsewhere / "renamed" / "results")) == str(elsewhere)
        assert evaluate._storage_root(str(elsewhere / "loose")) == str(elsewhere)
        assert evaluate._storage_root("s3://b/runs/x/results?endpoint_override=h") == (
            "s3://b/runs?endpoint_override=h"
        )
        assert evaluate._storage_root("s3://b/results") == "s3://b"
    finally:
        shutil.rmtree(elsewhere)
    assert sorted(p.relative_to(tmp_path) for p in tmp_path.rglob("*")) == original


def test_a_default_name_too_long_is_refused_naming_the_option(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    long = "r" * 98  # a valid run name; '-eval' makes it 103
    write_run(str(tmp_path), name=long, generations=1, population=2, baseline=1, episodes=3)
    source = tmp_path / long / "results"
    assert evaluate.run(_args(str(source), "--top", "1", "--seeds", "2")) == 2
    assert capsys.readouterr().err.strip() == (
        "config error: --name: the default name rrrrrrrrrrrrrrrrrrrr...-eval has 103"
        " characters, at most 100; pass a shorter --name"
    )
    assert sorted(p.name for p in tmp_path.iterdir()) == [long]  # nothing written
    ev = evaluate.resolve(_args(str(source), "--top", "1", "--seeds", "2", "--name", "short"))
    assert ev.cfg.name == "short"


DATA = Path(__file__).resolve().parents[1] / "docs" / "data"


@pytest.mark.parametrize(
    "name", ["accounting-reacher-eval", "halfcheetah-replicates-amr-amr-s1-eval"]
)
def test_an_evaluate_store_of_an_earlier_version_resumes_with_its_recorded_plan(
    tmp_path: Path, name: str
) -> None:
    """A store written when the ga section was rewritten to the plan's sizes (issue 17):
    --resume takes its recorded plan, whose counts are the spec's, and finds every trial."""
    import shutil

    from amr_ray.service import experiment as svc

    shutil.copytree(DATA / name, tmp_path / name)
    manifest = json.loads((tmp_path / name / "results" / "run.json").read_text())
    ev = evaluate.resolve(
        _args(str(tmp_path / name / "results"), "--resume", "--name", name,
              "--storage", str(tmp_path))
    )  # fmt: skip
    plan = ev.run_plan()
    assert plan is ev.plan and plan.manifest == manifest  # the recorded one, as it is
    assert ev.cfg.ga.generations == manifest["config"]["ga"]["generations"] == 1
    assert plan.trials_per_generation == ev.spec.trials == manifest["trials_per_generation"]
    assert evaluate._write_manifest(ev) == manifest["run_id"]
    recorded = svc.stored_state(ev.cfg, ev.plan)
    assert len(recorded) == ev.spec.trials  # every trial of the plan is in the store
    from amr_ray.analysis.evaluation import EvaluationPlan
    from amr_ray.evolution.searcher import PlanSearcher

    searcher = PlanSearcher(EvaluationPlan(ev.spec), "x", recorded=recorded, measure=ev.measure)
    assert searcher.plan.finished  # nothing left to run


def test_a_new_evaluate_store_records_the_source_ga_and_resumes_on_the_plans_measure(
    source: Path, tmp_path: Path
) -> None:
    ev = evaluate.resolve(_args(str(source), "--set", "ga.fitness=augmented", "--shifts", "1,2"))
    evaluate._write_manifest(ev)
    manifest = json.loads((tmp_path / "reacher-test-eval" / "results" / "run.json").read_text())
    src = json.loads((source / "run.json").read_text())["config"]["ga"]
    assert manifest["config"]["ga"] == {**src, "fitness": "augmented"}  # the source's, --set
    assert (manifest["generations"], manifest["trials_per_generation"]) == (1, ev.spec.trials)
    again = evaluate.resolve(_args(str(source), "--resume"))
    assert again.measure == "score" and again.run_plan().trials_per_generation == ev.spec.trials
