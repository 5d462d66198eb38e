"""The Tune Searcher adapter, driven through its hooks directly (no Ray cluster)."""

from __future__ import annotations

import itertools
import json
import math
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import numpy as np
import pytest
from ray.tune.search import ConcurrencyLimiter, Searcher

from amr_ray.config import from_dict
from amr_ray.evolution.searcher import EvolutionSearcher, trial_fitness

P, B, G = 4, 2, 3


def experiment(**ga: Any) -> dict[str, Any]:
    base = {"generations": G, "population": P, "parents": 2, "baseline_per_generation": B}
    return {"name": "t", "env": "Pendulum-v1", "seed": 3, "ga": {**base, **ga}}


_ids = itertools.count()


def new_id() -> str:
    return f"t{next(_ids):05d}"


def ok(config: dict[str, Any], fitness: float | None = None) -> dict[str, Any]:
    """A last report like the trainable's (flattened by Tune)."""
    m = config["member"]
    if fitness is None:
        g = np.array(m["genome"]) if m["genome"] else np.zeros(1)
        fitness = -float(np.sum((g - 0.3) ** 2))
    return {"key": m["key"], "fitness": fitness, "status": "ok", "trial_done": True}


def drain(s: Searcher) -> list[tuple[str, dict[str, Any]]]:
    """Ask for trials until the searcher says None or FINISHED."""
    out = []
    while True:
        tid = new_id()
        cfg = s.suggest(tid)
        if cfg is None or cfg == Searcher.FINISHED:
            return out
        out.append((tid, cfg))


def take(s: Searcher, n: int) -> list[tuple[str, dict[str, Any]]]:
    """Ask for exactly n trials (Tune asks one at a time, as resources allow)."""
    out = [(tid, s.suggest(tid)) for tid in (new_id() for _ in range(n))]
    assert all(isinstance(cfg, dict) for _, cfg in out)
    return out


def run_to_end(s: EvolutionSearcher) -> list[dict[str, Any]]:
    """Complete every suggested trial with its deterministic fitness; return the members."""
    issued = []
    for _ in range(100):
        batch = drain(s)
        if not batch:
            break
        for tid, cfg in batch:
            issued.append(cfg["member"])
            s.on_trial_complete(tid, ok(cfg))
    assert s.suggest(new_id()) == Searcher.FINISHED
    return issued


def test_contract_config_barrier_and_finish() -> None:
    s = EvolutionSearcher(experiment(), run_id="run-1")
    assert (s.metric, s.mode) == ("fitness", "max")
    for gen in range(G):
        batch = drain(s)
        keys = [cfg["member"]["key"] for _, cfg in batch]
        assert keys == [f"g{gen:03d}-amr-{j:02d}" for j in range(P)] + [
            f"g{gen:03d}-baseline-{j:02d}" for j in range(B)
        ]
        tid, cfg = batch[0]
        assert set(cfg) == {"experiment", "run_id", "member"}
        assert cfg["run_id"] == "run-1"
        assert from_dict(cfg["experiment"]).ga.population == P
        assert set(cfg["member"]) == {
            "key", "generation", "member", "arm", "genome", "seed", "parent_ids",
            "mutated_genes",
        }  # fmt: skip
        assert len(cfg["member"]["genome"]) == 25
        json.dumps(cfg, allow_nan=False)
        # barrier: nothing more until every member of this generation completed
        for tid, cfg in batch[:-1]:
            s.on_trial_complete(tid, ok(cfg))
            assert s.suggest(new_id()) is None
        assert s.state_summary()["completed"] == P + B - 1
        s.on_trial_complete(*batch[-1][:1], result=ok(batch[-1][1]))
    assert s.suggest(new_id()) == Searcher.FINISHED
    summary = s.state_summary()
    assert summary["finished"] and len(summary["generations_done"]) == G


def test_lineage_refers_to_previous_generation_top_k() -> None:
    s = EvolutionSearcher(experiment(), run_id="r")
    batch = drain(s)
    fitness = {}
    for i, (tid, cfg) in enumerate(batch):
        fitness[cfg["member"]["key"]] = float(i)
        s.on_trial_complete(tid, ok(cfg, float(i)))
    top2 = {"g000-amr-03", "g000-amr-02"}  # AMR fitness 0..3; baselines never parents
    for _, cfg in drain(s):
        if cfg["member"]["arm"] == "amr":
            assert set(cfg["member"]["parent_ids"]) == top2


@pytest.mark.parametrize(
    ("result", "error"),
    [
        (None, True),
        (None, False),
        ({"fitness": 5.0, "status": "nan", "trial_done": True}, False),
        ({"fitness": math.nan, "status": "ok", "trial_done": True}, False),
        ({"fitness": 5.0, "status": "ok", "trial_done": False}, False),  # stopped early
        ({"fitness": 5.0, "status": "ok", "trial_done": True}, True),
        ({"status": "ok"}, False),
    ],
)
def test_failures_are_minus_inf(result: dict | None, error: bool) -> None:
    assert trial_fitness(result, error) == -math.inf


def test_errors_and_nan_recorded_and_ga_continues() -> None:
    s = EvolutionSearcher(experiment(), run_id="r")
    batch = drain(s)
    s.on_trial_complete(batch[0][0], None, error=True)
    s.on_trial_complete(batch[1][0], {"key": "g000-amr-01", "status": "nan", "fitness": 1e9})
    s.on_trial_complete(batch[2][0], ok(batch[2][1], -50.0))
    for tid, cfg in batch[3:]:
        s.on_trial_complete(tid, ok(cfg, -10.0))
    f = s.evolution.summaries[0]["amr"]
    assert f == {"n": 4, "failed": 2, "best": -10.0, "mean": -30.0}
    assert s.state_summary()["generation"] == 1
    nxt = drain(s)
    assert len(nxt) == P + B
    parents = {p for _, c in nxt for p in c["member"]["parent_ids"]}
    assert parents == {"g000-amr-02", "g000-amr-03"}


def test_all_failed_generation_still_continues() -> None:
    s = EvolutionSearcher(experiment(), run_id="r")
    for tid, _ in drain(s):
        s.on_trial_complete(tid, None, error=True)
    nxt = drain(s)
    assert len(nxt) == P + B and all(c["member"]["parent_ids"] == [] for _, c in nxt)


def test_duplicate_and_unknown_completions_are_ignored() -> None:
    s = EvolutionSearcher(experiment(), run_id="r")
    batch = drain(s)
    tid, cfg = batch[0]
    s.on_trial_complete(tid, ok(cfg, 1.0))
    s.on_trial_complete(tid, ok(cfg, 100.0))  # same trial twice
    s.on_trial_complete("someone-else", ok(cfg, 200.0))  # another trial, same key
    s.on_trial_complete("ghost", None, error=True)  # unknown, no key
    s.on_trial_complete("ghost2", {"key": "g009-amr-00", "status": "ok", "fitness": 1.0})
    assert s.evolution.fitness == {cfg["member"]["key"]: 1.0}
    assert s.suggest(new_id()) is None


def test_same_seed_same_run_different_seed_differs() -> None:
    a = run_to_end(EvolutionSearcher(experiment(), run_id="r"))
    b = run_to_end(EvolutionSearcher(experiment(), run_id="r"))
    c = run_to_end(EvolutionSearcher({**experiment(), "seed": 4}, run_id="r"))
    assert a == b and len(a) == G * (P + B)
    assert [m["seed"] for m in a] != [m["seed"] for m in c]


def test_baseline_seeds_are_paired() -> None:
    members = run_to_end(EvolutionSearcher(experiment(), run_id="r"))
    by_key = {m["key"]: m for m in members}
    for m in members:
        if m["arm"] == "baseline":
            twin = by_key[f"g{m['generation']:03d}-amr-{m['member']:02d}"]
            assert m["seed"] == twin["seed"] and m["genome"] is None


def _save_load(s: EvolutionSearcher, tmp_path: Path) -> EvolutionSearcher:
    path = tmp_path / "state.json"
    s.save(str(path))
    json.loads(path.read_text())  # strict JSON (no NaN / Infinity)
    fresh = EvolutionSearcher(experiment(), run_id="other")
    fresh.restore(str(path))
    return fresh


def tune_trial(tid: str, cfg: dict[str, Any], status: str = "PENDING") -> SimpleNamespace:
    return SimpleNamespace(trial_id=tid, config=cfg, status=status)


def test_restore_mid_generation_continues_identically(tmp_path: Path) -> None:
    reference = run_to_end(EvolutionSearcher(experiment(), run_id="r"))

    s = EvolutionSearcher(experiment(), run_id="r")
    issued = []
    for tid, cfg in drain(s):  # generation 0 done
        issued.append(cfg["member"])
        s.on_trial_complete(tid, ok(cfg))
    batch = take(s, 4)  # generation 1: 4 issued ...
    issued += [cfg["member"] for _, cfg in batch]
    for tid, cfg in batch[:2]:  # ... 2 of them completed, 2 in flight
        s.on_trial_complete(tid, ok(cfg))

    r = _save_load(s, tmp_path)
    assert r.run_id == "r"
    assert r.state_summary()["running"] == 2 and r.state_summary()["completed"] == 2
    # Tune resumed the unfinished trials under their old ids (default ResumeConfig)
    r.observe_trials(
        [tune_trial(t, c, "TERMINATED") for t, c in batch[:2]]
        + [tune_trial(t, c, "PENDING") for t, c in batch[2:]]
    )
    more = drain(r)  # the 2 never issued members, nothing re-issued
    assert [c["member"]["key"] for _, c in more] == ["g001-baseline-00", "g001-baseline-01"]
    issued += [c["member"] for _, c in more]
    for tid, cfg in batch[2:] + more:
        r.on_trial_complete(tid, ok(cfg))
    issued += run_to_end(r)
    assert issued == reference

    again = EvolutionSearcher(experiment(), run_id="r")
    run_to_end(again)
    reference_state = again.evolution.to_state()
    assert r.evolution.to_state() == reference_state


def test_failures_survive_restore(tmp_path: Path) -> None:
    s = EvolutionSearcher(experiment(), run_id="r")
    batch = drain(s)
    s.on_trial_complete(batch[0][0], None, error=True)
    r = _save_load(s, tmp_path)
    assert r.evolution.fitness == {"g000-amr-00": -math.inf}
    assert r.state_summary()["failed"] == 1


def _restored_with_in_flight(tmp_path: Path) -> tuple[EvolutionSearcher, list]:
    s = EvolutionSearcher(experiment(), run_id="r")
    batch = drain(s)
    for tid, cfg in batch[:4]:
        s.on_trial_complete(tid, ok(cfg))
    return _save_load(s, tmp_path), batch  # batch[4:] (the baselines) were in flight


def test_lost_in_flight_trial_is_reissued(tmp_path: Path) -> None:
    r, batch = _restored_with_in_flight(tmp_path)
    (t4, c4), (_, c5) = batch[4:]
    # Tune came back with only one of them (the other was never in its experiment state)
    r.observe_trials([tune_trial(t4, c4, "PENDING")])
    again = drain(r)
    assert [c["member"] for _, c in again] == [c5["member"]]
    assert drain(r) == []  # and only once
    r.on_trial_complete(t4, ok(c4, 1.0))
    r.on_trial_complete(again[0][0], ok(c5, 2.0))
    assert r.evolution.generation == 1  # no hang: the generation completed
    assert r.evolution.summaries[0]["baseline"]["mean"] == 1.5


def test_skipped_trials_count_as_lost(tmp_path: Path) -> None:
    r, batch = _restored_with_in_flight(tmp_path)
    # ResumeConfig(unfinished=SKIP): Tune keeps them but marks them TERMINATED
    r.observe_trials([tune_trial(t, c, "TERMINATED") for t, c in batch])
    again = drain(r)
    assert [c["member"]["key"] for _, c in again] == ["g000-baseline-00", "g000-baseline-01"]


def test_restarted_trial_with_new_id_is_adopted(tmp_path: Path) -> None:
    r, batch = _restored_with_in_flight(tmp_path)
    (_, c4), (t5, c5) = batch[4:]
    # ResumeConfig(unfinished=RESTART): same config, new trial ids
    r.observe_trials([tune_trial("new4", c4), tune_trial("new5", c5, "RUNNING")])
    assert r.suggest(new_id()) is None  # nothing to re-issue
    r.on_trial_complete("new4", None, error=True)
    r.on_trial_complete("new5", ok(c5, 3.0))
    r.on_trial_complete(t5, ok(c5, 99.0))  # a stale copy: ignored
    assert r.evolution.summaries[0]["baseline"] == {
        "n": 2, "failed": 1, "best": 3.0, "mean": 3.0
    }  # fmt: skip


def test_live_trial_our_state_never_issued_is_adopted(tmp_path: Path) -> None:
    s = EvolutionSearcher(experiment(), run_id="r")
    batch = take(s, 3)
    path = tmp_path / "s.json"
    s.save(str(path))
    # a torn checkpoint: our state was saved after 3 suggestions, Tune's trial list after 4
    batch += take(s, 1)
    r = EvolutionSearcher(experiment(), run_id="r")
    r.restore(str(path))
    r.observe_trials([tune_trial(t, c) for t, c in batch])
    keys = [c["member"]["key"] for _, c in drain(r)]
    assert keys == ["g000-baseline-00", "g000-baseline-01"]  # amr-03 is not run twice
    r.on_trial_complete(batch[3][0], ok(batch[3][1], 7.0))
    assert r.evolution.fitness == {"g000-amr-03": 7.0}


def test_without_observer_in_flight_are_reissued_last(tmp_path: Path) -> None:
    s = EvolutionSearcher(experiment(), run_id="r")
    take(s, 3)
    r = _save_load(s, tmp_path)  # 3 in flight, 3 never issued, no trial list from Tune
    keys = [c["member"]["key"] for _, c in drain(r)]
    assert keys == [
        "g000-amr-03", "g000-baseline-00", "g000-baseline-01",  # fresh ones first
        "g000-amr-00", "g000-amr-01", "g000-amr-02",  # then the unconfirmed, once
    ]  # fmt: skip
    assert drain(r) == []


def test_stale_copy_failing_does_not_preempt_the_reissued_one(tmp_path: Path) -> None:
    s = EvolutionSearcher(experiment(), run_id="r")
    batch = drain(s)
    old_tid, cfg = batch[0]
    for tid, c in batch[1:]:
        s.on_trial_complete(tid, ok(c))
    r = _save_load(s, tmp_path)
    (new_tid, new_cfg), = drain(r)  # fmt: skip
    assert new_cfg["member"] == cfg["member"]
    r.on_trial_complete(old_tid, None, error=True)  # the old copy turns up and fails
    assert r.evolution.generation == 0
    r.on_trial_complete(new_tid, ok(new_cfg, 4.0))
    assert r.evolution.generation == 1
    assert r.evolution.summaries[0]["amr"]["failed"] == 0


def test_first_ok_copy_wins_after_reissue(tmp_path: Path) -> None:
    s = EvolutionSearcher(experiment(), run_id="r")
    batch = drain(s)
    old_tid, cfg = batch[0]
    r = _save_load(s, tmp_path)
    r.observe_trials([])  # Tune lost everything
    again = {c["member"]["key"]: t for t, c in drain(r)}
    assert len(again) == P + B
    r.on_trial_complete(old_tid, ok(cfg, 5.0))  # yet the old one reports first
    r.on_trial_complete(again[cfg["member"]["key"]], ok(cfg, 6.0))
    assert r.evolution.fitness == {cfg["member"]["key"]: 5.0}


def test_max_concurrency(tmp_path: Path) -> None:
    s = EvolutionSearcher(experiment(), run_id="r")
    limited = ConcurrencyLimiter(s, max_concurrent=2)  # delegates the limit to us
    first = [(t, limited.suggest(t)) for t in (new_id(), new_id(), new_id())]
    assert first[2][1] is None and first[1][1] is not None
    limited.on_trial_complete(first[0][0], ok(first[0][1]))
    tid = new_id()
    assert limited.suggest(tid)["member"]["key"] == "g000-amr-02"
    # after a restore, lost trials do not hold a slot
    r = _save_load(s, tmp_path)
    r.set_max_concurrency(2)
    r.observe_trials([])
    assert len(drain(r)) == 2


def test_tune_save_to_dir_and_restore_from_dir(tmp_path: Path) -> None:
    s = EvolutionSearcher(experiment(), run_id="r")
    batch = drain(s)
    s.on_trial_complete(batch[0][0], ok(batch[0][1], 1.5))
    s.save_to_dir(str(tmp_path), session_str="2026-01-01_00-00-00")
    (state_file,) = tmp_path.glob("searcher-state-*")
    assert json.loads(state_file.read_text())["run_id"] == "r"
    r = EvolutionSearcher(experiment(), run_id="r")
    r.restore_from_dir(str(tmp_path))
    assert r.evolution.fitness == {"g000-amr-00": 1.5}
    assert r.state_summary()["running"] == P + B - 1


def test_observer_is_a_tune_callback() -> None:
    from ray.tune import Callback

    s = EvolutionSearcher(experiment(), run_id="r")
    obs = s.observer()
    assert isinstance(obs, Callback)
    obs.on_step_begin(iteration=0, trials=[])  # harmless without a restore


def test_bad_state_version_rejected() -> None:
    s = EvolutionSearcher(experiment(), run_id="r")
    with pytest.raises(ValueError):
        s.set_state({**s.get_state(), "version": 99})


def test_fitness_measure_follows_ga_fitness() -> None:
    result = {
        "fitness": -50.0,
        "eval_final": -3.0,
        "eval_auc": -4.0,
        "status": "ok",
        "trial_done": True,
    }
    assert trial_fitness(result, False) == -50.0
    assert trial_fitness(result, False, "eval_auc") == -4.0
    exp = {**experiment(fitness="eval_final"), "agent": {"eval_every": 2}}
    s = EvolutionSearcher(exp, run_id="r")
    tid, cfg = drain(s)[0]
    s.on_trial_complete(tid, {**result, "key": cfg["member"]["key"]})
    assert s._evolution.fitness[cfg["member"]["key"]] == -3.0
