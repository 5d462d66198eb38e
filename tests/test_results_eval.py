"""evaluations/ and agents/ (issue 8): the writer and the query readers, round trip from a
real learner run, exactly once, failed trials, and the new trials/ columns."""

from __future__ import annotations

import math
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np
import pandas as pd
import pytest

sys.path.insert(0, str(Path(__file__).parent))

from _results_data import RUN_ID, experiment, reports, trial_config

from amr_ray.config import from_dict
from amr_ray.learner.ddpg import AgentRun
from amr_ray.learner.evaluate import run_policy
from amr_ray.results.query import Results
from amr_ray.results.run_writer import ResultsWriter
from amr_ray.results.schema import (
    AGENT_COLUMNS,
    EVALUATION_COLUMNS,
    agents_file,
    evaluations_file,
    results_uri,
    trial_file,
)
from amr_ray.results.writer import write_trial


def _exp(tmp_path: Path, **over: object) -> dict:
    exp = experiment("evals", "Pendulum-v1", generations=1, population=2, baseline=1, episodes=3)
    exp["storage"] = str(tmp_path)
    exp["agent"] = {
        **exp["agent"],
        "max_episode_steps": 20,
        "learning_starts": 30,
        "eval_every": 2,
        "eval_episodes": 3,
        **over,
    }
    return exp


def _last_report(config: dict, run: AgentRun) -> dict:
    """The trainable's last report (service/trial.py) for a finished AgentRun."""
    res = run.result()
    m = config["member"]
    return {
        "key": m["key"],
        "status": res.status,
        "trial_done": True,
        "fitness": res.fitness,
        "env_steps": res.env_steps,
        "history": [r.to_dict() for r in res.history],
        "evaluations": [r.to_dict() for r in res.evaluations],
        "eval_final": res.eval_final,
        "eval_auc": res.eval_auc,
        "actor": res.actor,
    }


def _learned(exp: dict, config: dict) -> AgentRun:
    cfg = from_dict(exp)
    m = config["member"]
    run = AgentRun(cfg.env, cfg.agent, cfg.amr, m["genome"], m["seed"], eval_seed=cfg.seed)
    list(run)
    run.close()
    return run


def test_round_trip_from_a_real_learner(tmp_path: Path) -> None:
    exp = _exp(tmp_path)
    uri = results_uri(str(tmp_path), "evals")
    genome = list(np.random.default_rng(0).uniform(-1, 1, 25))
    amr = trial_config(exp, 0, "amr", 0, genome=genome, parent_ids=[])
    base = trial_config(exp, 0, "baseline", 0, genome=None, parent_ids=[])
    runs = {}
    for cfg in (amr, base):
        runs[cfg["member"]["key"]] = run = _learned(exp, cfg)
        assert write_trial(uri, cfg, _last_report(cfg, run))
        assert not write_trial(uri, cfg, _last_report(cfg, run))  # once

    res = Results(uri)
    t = res.trials().set_index("trial_id")
    ev = res.evaluations()
    assert list(ev.columns[: len(EVALUATION_COLUMNS)]) == list(EVALUATION_COLUMNS)
    for key, run in runs.items():
        r = run.result()
        # exactly the learner's bits: the GA's value is the stored value
        assert t.loc[key, "eval_final"] == r.eval_final and t.loc[key, "eval_auc"] == r.eval_auc
        assert t.loc[key, "fitness"] == r.fitness
        assert t.loc[key, "population"] == "evals"  # a single population: the run's name
        assert pd.isna(t.loc[key, "source_run_id"]) and pd.isna(t.loc[key, "reward_shift"])
        mine = ev[ev.trial_id == key]
        # points after episodes 2 and 3 (the last), 3 episodes each
        assert mine.eval_index.tolist() == [0, 0, 0, 1, 1, 1]
        assert mine.after_episode.tolist() == [2, 2, 2, 3, 3, 3]
        assert mine.eval_episode.tolist() == [0, 1, 2] * 2
        assert mine["return"].tolist() == [e.ret for e in r.evaluations]
        assert mine.steps.tolist() == [20] * 6
        assert (mine.env_seed >= 2**31).all() and mine.schema_version.eq(1).all()
    a_seeds = ev[ev.trial_id == "g000-amr-00"].env_seed.tolist()
    assert a_seeds == ev[ev.trial_id == "g000-baseline-00"].env_seed.tolist()  # paired

    ag = res.agent("g000-amr-00")
    assert ag is not None and list(ag) == list(AGENT_COLUMNS)
    r = runs["g000-amr-00"].result()
    assert ag["actor"] == r.actor["actor"] and ag["genome"] == genome
    assert (ag["obs_dim"], ag["act_dim"], ag["actor_hidden"]) == (3, 1, 30)
    assert ag["env_id"] == "Pendulum-v1" and ag["beta"] == 1.0 and ag["reward_shift"] is None
    assert res.agent("g000-baseline-00")["genome"] is None
    assert res.agent("g999-amr-00") is None

    # the stored actor re-evaluated on the stored seeds gives the stored returns
    env = gym.make("Pendulum-v1", max_episode_steps=20)
    dtype = runs["g000-amr-00"].agent.dtype  # the run's agent.precision (run.json's)
    actor = np.array(ag["actor"], dtype=dtype)
    low, high = np.array(ag["action_low"], dtype), np.array(ag["action_high"], dtype)
    last = ev[(ev.trial_id == "g000-amr-00") & (ev.eval_index == 1)]
    for seed, ret in zip(last.env_seed, last["return"], strict=True):
        assert run_policy(env, actor, ag["actor_hidden"], low, high, int(seed))[0] == ret
    res.close()


def test_writer_commits_trials_last_and_handles_failures(tmp_path: Path) -> None:
    exp = _exp(tmp_path)
    uri = results_uri(str(tmp_path), "evals")
    w = ResultsWriter(uri, run_id=RUN_ID, experiment=exp, status_interval_s=0.0)
    w.setup()
    ok = trial_config(exp, 0, "amr", 1, genome=[0.1] * 25, parent_ids=[])
    run = _learned(exp, ok)
    for rep in reports(ok, 3):
        if rep["trial_done"]:
            rep = {**rep, **_last_report(ok, run)}
        w.on_result(ok, rep, "tune-1")
    failed = trial_config(exp, 0, "amr", 0, genome=[0.2] * 25, parent_ids=[])
    for rep in reports(failed, 3, upto=2):
        w.on_result(failed, rep, "tune-0")
    w.finish_trial(failed, rep, "tune-0", error="RuntimeError: boom", num_failures=2)

    root = Path(uri)
    for key in ("g000-amr-00", "g000-amr-01"):
        for rel in (trial_file(0, key), evaluations_file(0, key), agents_file(0, key)):
            assert (root / rel).is_file()
    res = Results(uri)
    t = res.trials().set_index("trial_id")
    assert t.loc["g000-amr-01", "eval_final"] == run.result().eval_final
    assert pd.isna(t.loc["g000-amr-00", "eval_final"]) and pd.isna(t.loc["g000-amr-00", "eval_auc"])
    assert res.evaluations(trial_ids=["g000-amr-00"]).empty
    assert len(res.evaluations(trial_ids=["g000-amr-01"])) == 6
    assert res.agent("g000-amr-00")["actor"] is None  # failed: no final actor
    assert res.agent("g000-amr-00")["genome"] == [0.2] * 25
    assert len(res.agent("g000-amr-01")["actor"]) == 3 * 30 + 30 + 30 + 1
    res.close()


def test_no_evaluations_gives_null_measures(tmp_path: Path) -> None:
    exp = _exp(tmp_path, eval_every=0)
    uri = results_uri(str(tmp_path), "evals")
    cfg = trial_config(exp, 0, "baseline", 0, genome=None, parent_ids=[])
    run = _learned(exp, cfg)
    assert math.isnan(run.result().eval_final)
    write_trial(uri, cfg, _last_report(cfg, run))
    res = Results(uri)
    row = res.trials().iloc[0]
    assert pd.isna(row.eval_final) and pd.isna(row.eval_auc) and row.fitness == run.result().fitness
    assert res.evaluations().empty and res.agent(cfg["member"]["key"])["actor"] is not None
    res.close()


def test_evaluate_run_columns_from_the_member(tmp_path: Path) -> None:
    """An `amr-ray evaluate` member names its source and (arm 'shift') its reward shift."""
    exp = _exp(tmp_path)
    uri = results_uri(str(tmp_path), "evals")
    rows = {}
    for arm, shift in (("shift", -2.5), ("amr", 0.0)):
        cfg = trial_config(exp, 0, "baseline", 0, genome=None, parent_ids=[])
        cfg["member"].update(
            key=f"g000-{arm}-00",
            arm=arm,
            reward_shift=shift,
            population="reacher-s1",
            source_run_id="src-run",
            source_trial_id="g074-amr-03",
        )
        rep = next(r for r in reports(cfg, 3) if r["trial_done"])
        write_trial(uri, cfg, rep)
        rows[arm] = cfg["member"]["key"]
    res = Results(uri)
    t = res.trials().set_index("trial_id")
    assert t.loc["g000-shift-00", "reward_shift"] == -2.5
    assert pd.isna(t.loc["g000-amr-00", "reward_shift"])  # null unless arm = shift
    assert (t.population == "reacher-s1").all() and (t.source_trial_id == "g074-amr-03").all()
    assert res.agent("g000-shift-00")["reward_shift"] == -2.5
    res.close()


@pytest.mark.parametrize("measure", ["eval_final", "eval_auc"])
def test_store_value_is_what_the_ga_selected_on(tmp_path: Path, measure: str) -> None:
    from amr_ray.evolution.genetics import fitness_of

    exp = _exp(tmp_path)
    uri = results_uri(str(tmp_path), "evals")
    cfg = trial_config(exp, 0, "amr", 0, genome=[0.3] * 25, parent_ids=[])
    last = _last_report(cfg, _learned(exp, cfg))
    write_trial(uri, cfg, last)
    res = Results(uri)
    row = res.trials().iloc[0].to_dict()
    assert fitness_of(row, measure) == fitness_of(last, measure)
    res.close()
