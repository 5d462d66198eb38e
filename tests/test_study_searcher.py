"""The Tune Searcher driving a Study (several populations), through its hooks directly."""

from __future__ import annotations

import itertools
import json
from typing import Any

import numpy as np
from ray.tune.search import Searcher

from amr_ray.config import from_dict
from amr_ray.evolution.genetics import Evolution
from amr_ray.evolution.searcher import EvolutionSearcher
from amr_ray.service.trial import _population_experiment

_ids = itertools.count()


def experiment() -> dict[str, Any]:
    return {
        "name": "st",
        "env": "Reacher-v5",
        "seed": 3,
        "ga": {"generations": 3, "population": 4, "parents": 2, "baseline_per_generation": 1},
        "agent": {"episodes": 7},
        "populations": [
            {"name": "r1", "seed": 1},
            {
                "name": "p2",
                "env": "Pendulum-v1",
                "seed": 2,
                "agent": {"episodes": 5},
                "ga": {"population": 3, "generations": 2},
            },
        ],
    }


def ok(cfg: dict[str, Any]) -> dict[str, Any]:
    m = cfg["member"]
    g = np.array(m["genome"]) if m["genome"] else np.zeros(1)
    return {"key": m["key"], "fitness": -float(np.sum((g - 0.3) ** 2)), "status": "ok",
            "trial_done": True}  # fmt: skip


def suggest(s: EvolutionSearcher) -> tuple[str, Any]:
    tid = f"t{next(_ids):05d}"
    return tid, s.suggest(tid)


def test_each_trial_gets_its_population_experiment_and_barriers_are_per_population() -> None:
    s = EvolutionSearcher(experiment(), run_id="run-s")
    s.set_max_concurrency(100)
    batch = []
    while True:
        tid, cfg = suggest(s)
        if cfg is None:
            break
        batch.append((tid, cfg))
    # both populations' generation 0 at once, then their next baselines (ahead of the barrier)
    keys = [cfg["member"]["key"] for _, cfg in batch]
    assert len(keys) == (4 + 1) + (3 + 1) + (1 + 1)
    assert keys[-2:] == ["r1.g001-baseline-00", "p2.g001-baseline-00"]
    batch = batch[:-2]
    for _, cfg in batch:
        # what the trainable runs: the member's population's experiment (service/trial.py)
        m = cfg["member"]
        exp = _population_experiment(from_dict(experiment()), m)
        assert m["key"].startswith(f"{m['population']}.") and not exp.populations
        if m["population"] == "p2":
            assert (exp.env, exp.seed, exp.agent.episodes, exp.ga.population) == (
                "Pendulum-v1", 2, 5, 3,
            )  # fmt: skip
        else:
            assert (exp.env, exp.seed, exp.agent.episodes) == ("Reacher-v5", 1, 7)
    # p2 completes its generation while r1 still runs: p2's next generation is handed out
    for tid, cfg in batch:
        if cfg["member"]["population"] == "p2":
            s.on_trial_complete(tid, ok(cfg))
    tid, cfg = suggest(s)
    assert cfg["member"]["key"] == "p2.g001-amr-00"
    assert cfg["member"]["parent_ids"][0].startswith("p2.g000-amr-")
    # r1's trials still count as running: completing them is recorded
    for t, c in batch:
        if c["member"]["population"] == "r1":
            s.on_trial_complete(t, ok(c))
    assert s.evolution.evolutions["r1"].generation == 1
    # a single-population run: the trial's experiment is the run's
    solo = from_dict({"name": "solo", "env": "Pendulum-v1"})
    assert _population_experiment(solo, {"key": "g000-amr-00", "population": None}) is solo


def test_study_searcher_runs_each_population_like_alone_also_across_save_restore(tmp_path) -> None:
    s = EvolutionSearcher(experiment(), run_id="run-s")
    issued: dict[str, list[dict[str, Any]]] = {}
    for step in range(200):
        tid, cfg = suggest(s)
        if cfg == Searcher.FINISHED:
            break
        assert cfg is not None  # no barrier without anything in flight
        issued.setdefault(cfg["member"]["population"], []).append(cfg["member"])
        s.on_trial_complete(tid, ok(cfg))
        if step % 3 == 0:  # Tune saves and a new driver restores
            s.save(str(tmp_path / "s.json"))
            json.loads((tmp_path / "s.json").read_text())
            s = EvolutionSearcher(experiment(), run_id="other")
            s.restore(str(tmp_path / "s.json"))
    assert s.run_id == "run-s"
    exp = from_dict(experiment())
    for name, pc in exp.population_configs().items():
        evo = Evolution(pc.ga, pc.seed)
        alone = []
        while not evo.finished:
            for m in evo.members:
                alone.append(m.to_dict())
                evo.record(m.key, ok({"member": m.to_dict()})["fitness"])
            evo.advance()
        got = [
            {**m, "key": m["key"].split(".", 1)[1],
             "parent_ids": [p.split(".", 1)[1] for p in m["parent_ids"]], "population": None}
            for m in issued[name]
        ]  # fmt: skip
        assert sorted(got, key=lambda m: m["key"]) == sorted(alone, key=lambda m: m["key"])


def test_results_callback_writes_each_row_with_its_population_env(tmp_path) -> None:
    from amr_ray.service.results_callback import ResultsCallback

    exp = from_dict({**experiment(), "storage": str(tmp_path)})
    cb = ResultsCallback(
        str(tmp_path / "r"), run_id="run-s", experiment=exp.model_dump(mode="json")
    )
    s = EvolutionSearcher(exp, run_id="run-s")
    seen = {}
    for _ in range(9):
        _, cfg = suggest(s)
        m = cfg["member"]
        seen[m["population"]] = cb._config(m)["experiment"]["env"]
    assert seen == {"r1": "Reacher-v5", "p2": "Pendulum-v1"}
