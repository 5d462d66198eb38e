"""The Tune Searcher adapter, driven through its hooks directly (no Ray cluster)."""

from __future__ import annotations

import itertools
import json
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from ray.tune.search import ConcurrencyLimiter, Searcher

from amr_ray.evolution.genetics import Evolution
from amr_ray.evolution.searcher import EvolutionSearcher, PlanSearcher, replay, trial_fitness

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
    amr = lambda g: [f"g{g:03d}-amr-{j:02d}" for j in range(P)]  # noqa: E731
    base = lambda g: [f"g{g:03d}-baseline-{j:02d}" for j in range(B)] if g < G else []  # noqa: E731
    ahead: list = []
    for gen in range(G):
        batch = drain(s)
        keys = [cfg["member"]["key"] for _, cfg in batch]
        # this generation (its baselines went out ahead, before the previous barrier), then
        # the next generation's baselines, which depend on no fitness
        assert keys == (amr(gen) + base(gen) if gen == 0 else amr(gen)) + base(gen + 1)
        cut = len(batch) - len(base(gen + 1))
        current, nxt = ahead + batch[:cut], batch[cut:]
        tid, cfg = batch[0]
        assert set(cfg) == {"run_id", "member"}  # the experiment travels with_parameters
        assert cfg["run_id"] == "run-1"
        assert set(cfg["member"]) == {
            "key", "generation", "member", "arm", "genome", "seed", "parent_ids",
            "mutated_genes", "population", "source_run_id", "source_trial_id", "reward_shift",
            "reward_gain", "episode_shifts", "freeze",
        }  # fmt: skip
        assert len(cfg["member"]["genome"]) == 25
        json.dumps(cfg, allow_nan=False)
        for tid, cfg in nxt[:1]:  # an ahead member may finish before the barrier
            s.on_trial_complete(tid, ok(cfg))
        # barrier: nothing more until every member of this generation completed
        for tid, cfg in current[:-1]:
            s.on_trial_complete(tid, ok(cfg))
            assert s.suggest(new_id()) is None
        assert s.state_summary()["generation"] == gen
        s.on_trial_complete(current[-1][0], result=ok(current[-1][1]))
        assert s.state_summary()["generation"] == gen + 1
        ahead = nxt[1:]
        assert s.state_summary()["completed"] == min(len(nxt), 1)
    assert s.suggest(new_id()) == Searcher.FINISHED
    assert s.state_summary()["finished"] and len(s.evolution.summaries) == G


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


def _fitness_of(member: dict[str, Any]) -> float:
    return ok({"member": member})["fitness"]


@pytest.mark.parametrize("stored", [0, 3, P + B, P + B + 1, 2 * (P + B) + 1, G * (P + B)])
def test_rebuilt_from_the_store_hands_out_exactly_the_rest(stored: int) -> None:
    """A fresh searcher seeded with the fitness of the trials already in the store (any
    prefix of a run, in completion order) hands out exactly the members not in it, and the
    run ends with the same members and fitness as an uninterrupted one."""
    reference = run_to_end(EvolutionSearcher(experiment(), run_id="r"))
    done = reference[:stored]  # completion order of run_to_end = issue order
    recorded = {m["key"]: _fitness_of(m) for m in done}
    s = EvolutionSearcher(experiment(), run_id="r", recorded=recorded)
    assert s.replayed == len(recorded)
    rest = run_to_end(s)
    assert not {m["key"] for m in rest} & recorded.keys()
    assert sorted(done + rest, key=lambda m: m["key"]) == sorted(reference, key=lambda m: m["key"])


def test_a_missing_trial_of_an_early_generation_is_run_again() -> None:
    reference = run_to_end(EvolutionSearcher(experiment(), run_id="r"))
    recorded = {m["key"]: _fitness_of(m) for m in reference}
    lost = "g000-amr-02"
    del recorded[lost]  # its file was deleted
    s = EvolutionSearcher(experiment(), run_id="r", recorded=recorded)
    again = drain(s)
    assert [c["member"]["key"] for _, c in again] == [lost]
    s.on_trial_complete(again[0][0], ok(again[0][1]))
    # everything after it is in the store: the plan replays to the end
    assert s.suggest(new_id()) == Searcher.FINISHED


def test_failed_trials_in_the_store_stay_failed() -> None:
    s0 = EvolutionSearcher(experiment(), run_id="r")
    batch = drain(s0)
    recorded = {c["member"]["key"]: _fitness_of(c["member"]) for _, c in batch}
    recorded["g000-amr-01"] = -math.inf
    s = EvolutionSearcher(experiment(), run_id="r", recorded=recorded)
    assert s.evolution.generation == 1
    assert s.evolution.summaries[0]["amr"]["failed"] == 1
    nxt = drain(s)
    assert not any("g000-amr-01" in c["member"]["parent_ids"] for _, c in nxt)


def test_more_generations_continue_the_evolution() -> None:
    short = run_to_end(EvolutionSearcher(experiment(generations=2), run_id="r"))
    recorded = {m["key"]: _fitness_of(m) for m in short}
    s = EvolutionSearcher(experiment(generations=3), run_id="r", recorded=recorded)
    rest = run_to_end(s)
    assert {m["generation"] for m in rest} == {2} and len(rest) == P + B
    full = run_to_end(EvolutionSearcher(experiment(generations=3), run_id="r"))
    assert sorted(short + rest, key=lambda m: m["key"]) == sorted(full, key=lambda m: m["key"])


def test_duplicate_copies_and_unknown_keys_are_ignored() -> None:
    s = EvolutionSearcher(experiment(), run_id="r")
    batch = drain(s)
    tid, cfg = batch[0]
    s.on_trial_complete("other-copy", ok(cfg, 7.0))  # not the copy we wait for
    assert s.evolution.fitness == {}
    s.on_trial_complete(tid, ok(cfg, 1.0))
    assert s.evolution.fitness == {cfg["member"]["key"]: 1.0}


def test_max_concurrency() -> None:
    s = EvolutionSearcher(experiment(), run_id="r")
    limited = ConcurrencyLimiter(s, max_concurrent=2)  # delegates the limit to us
    first = [(t, limited.suggest(t)) for t in (new_id(), new_id(), new_id())]
    assert first[2][1] is None and first[1][1] is not None
    limited.on_trial_complete(first[0][0], ok(first[0][1]))
    assert limited.suggest(new_id())["member"]["key"] == "g000-amr-02"


def test_state_is_versioned_json_and_round_trips(tmp_path: Path) -> None:
    s = EvolutionSearcher(experiment(), run_id="r")
    batch = drain(s)
    s.on_trial_complete(batch[0][0], ok(batch[0][1], 1.5))
    s.on_trial_complete(batch[1][0], None, error=True)
    s.save_to_dir(str(tmp_path), session_str="2026-01-01_00-00-00")
    (state_file,) = tmp_path.glob("searcher-state-*")
    state = json.loads(state_file.read_text())  # strict JSON (no NaN / Infinity)
    assert state["version"] == 2 and state["plan_type"] == "Evolution"
    r = EvolutionSearcher(experiment(), run_id="other")
    r.restore_from_dir(str(tmp_path))
    assert r.run_id == "r"
    assert r.evolution.fitness == {"g000-amr-00": 1.5, "g000-amr-01": -math.inf}
    with pytest.raises(ValueError, match="version"):
        r.set_state({**state, "version": 1})
    with pytest.raises(ValueError, match="plan"):
        r.set_state({**state, "plan_type": "Study"})


class FixedPlan:
    """A one-generation plan (like `amr-ray evaluate`'s): the adapter is generic."""

    def __init__(self, members: list) -> None:
        self.members, self.fitness, self.generation = list(members), {}, 0

    finished = property(lambda self: self.generation >= 1)
    generation_complete = property(
        lambda self: not self.finished and all(m.key in self.fitness for m in self.members)
    )

    def member(self, key: str):
        return next((m for m in self.members if m.key == key), None)

    def record(self, key: str, fitness: Any) -> bool:
        if key in self.fitness:
            return False
        self.fitness[key] = float(fitness)
        return True

    def advance(self) -> None:
        self.generation, self.members, self.fitness = 1, [], {}

    def to_state(self) -> dict[str, Any]:
        return {"generation": self.generation}


def test_the_adapter_drives_any_plan() -> None:
    members = Evolution(from_dict_ga(), 1).members[:3]
    plan = FixedPlan(members)
    s = PlanSearcher(plan, run_id="e", recorded={members[1].key: 2.0})
    batch = drain(s)
    assert [c["member"]["key"] for _, c in batch] == [members[0].key, members[2].key]
    for tid, cfg in batch:
        s.on_trial_complete(tid, ok(cfg, 1.0))
    assert s.suggest(new_id()) == Searcher.FINISHED
    assert replay(FixedPlan(members), {m.key: 0.0 for m in members}) == 3


def from_dict_ga():
    from amr_ray.config import GAConfig

    return GAConfig(generations=1, population=3, parents=2, baseline_per_generation=0)


def test_trial_fitness_follows_the_measure() -> None:
    result = {
        "fitness": -50.0,
        "eval_final": -3.0,
        "eval_auc": -4.0,
        "status": "ok",
        "trial_done": True,
    }
    assert trial_fitness(result, False, "score") == -50.0
    assert trial_fitness(result, False, "eval_final") == -3.0
    assert trial_fitness(result, False, "eval_auc") == -4.0
    assert trial_fitness({**result, "eval_auc": None}, False, "eval_auc") == -math.inf
