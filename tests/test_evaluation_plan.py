"""The held-out re-run plan (amr_ray.analysis.evaluation): genomes, fresh seeds, pairing,
controls, determinism, the plan protocol and its rebuild from recorded fitness."""

from __future__ import annotations

import json
import math

import numpy as np
import pandas as pd
import pytest

from amr_ray.analysis import evaluation as ev
from amr_ray.evolution.genetics import Member

GENS, POP, BASE = 3, 5, 2


def source_trials(*, with_eval: bool = True) -> pd.DataFrame:
    """A GA run's trials/ rows: fitness grows with the member index; eval_final falls."""
    rng = np.random.default_rng(3)
    rows = []
    for g in range(GENS):
        for arm, n in (("amr", POP), ("baseline", BASE)):
            for j in range(n):
                fit = -100.0 + 3 * j + g if arm == "amr" else -110.0 + j
                steps = 1000
                shift = 0.01 * (j + 1) if arm == "amr" else 0.0
                rows.append(
                    {
                        "run_id": "src-run",
                        "trial_id": f"g{g:03d}-{arm}-{j:02d}",
                        "generation": g,
                        "member": j,
                        "arm": arm,
                        "seed": 1000 * g + j,
                        "genome": list(rng.uniform(-1, 1, 25)) if arm == "amr" else None,
                        "status": "ok",
                        "fitness": fit,
                        "augmented_fitness": fit + shift * steps,
                        "env_steps": steps,
                        "eval_final": (-10.0 - j) if with_eval else None,
                        "eval_auc": (-20.0 + 0.5 * j) if with_eval else None,
                    }
                )
    df = pd.DataFrame(rows)
    # member 4 of the last generation failed: never picked, whatever its numbers
    last4 = (df.generation == GENS - 1) & (df.arm == "amr") & (df.member == 4)
    df.loc[last4, "status"] = "error"
    df.loc[last4, "fitness"] = None
    return df


def test_top_k_by_measure_in_the_last_generation() -> None:
    t = source_trials()
    spec = ev.plan_spec(t, top=3, seeds=4, measure="score", seed=7)
    assert spec.generation == GENS - 1 and spec.source_run_id == "src-run"
    # fitness grows with j; member 4 failed: members 3, 2, 1 by score
    assert [g.trial_id for g in spec.genomes] == ["g002-amr-03", "g002-amr-02", "g002-amr-01"]
    assert [g.rank for g in spec.genomes] == [0, 1, 2]
    row = t[t.trial_id == "g002-amr-03"].iloc[0]
    assert spec.genomes[0].genome == tuple(row.genome)
    assert spec.genomes[0].value == row.fitness
    # reward shift: (augmented_fitness - fitness) / env_steps = mean beta*A per step
    assert spec.genomes[0].reward_shift == pytest.approx(0.04)
    by_eval = ev.plan_spec(t, top=2, seeds=2, measure="eval_final", generation=1)
    assert [g.trial_id for g in by_eval.genomes] == ["g001-amr-00", "g001-amr-01"]
    by_auc = ev.plan_spec(t, top=1, seeds=2, measure="eval_auc", complete=[0, 1])
    assert by_auc.generation == 1 and by_auc.genomes[0].trial_id == "g001-amr-04"


def test_fresh_seeds_are_disjoint_from_the_source_and_distinct() -> None:
    t = source_trials()
    spec = ev.plan_spec(t, top=2, seeds=50, seed=0)
    assert len(set(spec.seeds)) == 50
    assert not set(spec.seeds) & set(t.seed)
    assert all(0 <= s < 2**31 for s in spec.seeds)
    # a source that used the very seeds the generator draws first: they are skipped
    first = ev.fresh_seeds(3, [], 0)
    again = ev.fresh_seeds(3, first[:2], 0)
    assert not set(again) & set(first[:2]) and first[2] in again


def test_members_pairing_and_controls() -> None:
    spec = ev.plan_spec(source_trials(), top=3, seeds=4, seed=7)
    members = ev.build_members(spec)
    by_arm: dict[str, list[Member]] = {}
    for m in members:
        by_arm.setdefault(m.arm, []).append(m)
    assert {a: len(v) for a, v in by_arm.items()} == {
        "amr": 12,
        "baseline": 4,
        "random": 4,
        "shift": 12,
    }
    assert len(members) == spec.trials == 32
    assert len({m.key for m in members}) == 32
    assert all(m.generation == 0 and m.source_run_id == "src-run" for m in members)
    seeds = list(spec.seeds)
    for m in by_arm["baseline"] + by_arm["random"]:
        assert m.seed == seeds[m.member]
    for g in spec.genomes:
        amr = [m for m in by_arm["amr"] if m.source_trial_id == g.trial_id]
        shift = [m for m in by_arm["shift"] if m.source_trial_id == g.trial_id]
        # every genome on every seed, each paired with the baseline of that seed
        assert [m.seed for m in amr] == seeds == [m.seed for m in shift]
        assert all(m.genome == g.genome and m.reward_shift == 0.0 for m in amr)
        assert all(m.genome is None and m.reward_shift == g.reward_shift for m in shift)
    assert all(m.genome is None and m.source_trial_id is None for m in by_arm["baseline"])
    # random genomes: one per seed, all different, drawn like generation 0 (U(-1, 1))
    rand = [np.asarray(m.genome) for m in by_arm["random"]]
    assert len({tuple(r) for r in rand}) == 4
    assert all(r.shape == (25,) and np.all(np.abs(r) <= 1.0) for r in rand)
    assert all(m.source_trial_id is None for m in by_arm["random"])
    assert {m.key for m in by_arm["shift"]} == {f"g000-shift-{j:02d}" for j in range(12)}


def test_plan_is_deterministic_and_seed_dependent() -> None:
    t = source_trials()
    a = ev.build_members(ev.plan_spec(t, top=2, seeds=3, seed=5))
    b = ev.build_members(ev.plan_spec(t, top=2, seeds=3, seed=5))
    c = ev.build_members(ev.plan_spec(t, top=2, seeds=3, seed=6))
    assert a == b
    assert [m.seed for m in a] != [m.seed for m in c]
    assert [m.genome for m in a if m.arm == "random"] != [m.genome for m in c if m.arm == "random"]


def test_duplicate_genomes_count_once() -> None:
    t = source_trials()
    last = t[(t.generation == GENS - 1) & (t.arm == "amr")].index
    t.at[last[2], "genome"] = list(t.at[last[3], "genome"])  # members 2 and 3 identical
    spec = ev.plan_spec(t, top=3, seeds=2)
    assert [g.trial_id for g in spec.genomes] == ["g002-amr-03", "g002-amr-01", "g002-amr-00"]


def test_bad_requests_are_one_line_errors() -> None:
    t = source_trials()
    with pytest.raises(ev.PlanError, match="--measure"):
        ev.plan_spec(t, measure="best")
    with pytest.raises(ev.PlanError, match="eval_every"):
        ev.plan_spec(source_trials(with_eval=False), measure="eval_final")
    with pytest.raises(ev.PlanError, match="--generation"):
        ev.plan_spec(t, generation=9)
    with pytest.raises(ev.PlanError, match="--top"):
        ev.plan_spec(t, top=0)
    with pytest.raises(ev.PlanError, match="--seeds"):
        ev.plan_spec(t, seeds=0)
    with pytest.raises(ev.PlanError, match="no trials"):
        ev.plan_spec(t.iloc[0:0])


def test_plan_protocol_state_and_rebuild() -> None:
    spec = ev.plan_spec(source_trials(), top=2, seeds=3, seed=1)
    plan = ev.EvaluationPlan(spec)
    assert not plan.finished and plan.generation == 0 and len(plan.members) == spec.trials
    keys = [m.key for m in plan.members]
    assert plan.member(keys[0]) == plan.members[0] and plan.member("g009-amr-00") is None
    with pytest.raises(KeyError):
        plan.record("g009-amr-00", 1.0)
    recorded = {k: -50.0 - i for i, k in enumerate(keys)}
    recorded[keys[1]] = float("nan")  # a failed trial
    for k in keys[:-1]:
        assert plan.record(k, recorded[k])
    assert not plan.record(keys[0], 99.0)  # a second report is ignored
    assert plan.fitness[keys[1]] == -math.inf and not plan.generation_complete
    # mid-run state: JSON round trip
    state = json.loads(json.dumps(plan.to_state(), allow_nan=False))
    restored = ev.EvaluationPlan.from_state(state)
    assert restored.members == plan.members and restored.fitness == plan.fitness
    with pytest.raises(RuntimeError):
        plan.advance()
    plan.record(keys[-1], recorded[keys[-1]])
    assert plan.generation_complete
    plan.advance()
    assert plan.finished and plan.members == [] and plan.generation == 1
    assert plan.summaries[0]["amr"]["n"] == 6 and plan.summaries[0]["amr"]["failed"] == 1
    # rebuilt from the store's recorded fitness (keys of any order, plus a stranger)
    rebuilt = ev.EvaluationPlan(ev.EvaluationSpec.from_dict(spec.to_dict())).replay(
        {**dict(reversed(list(recorded.items()))), "g007-amr-00": 1.0}
    )
    assert rebuilt.finished and rebuilt.summaries == plan.summaries
    partial = ev.EvaluationPlan(spec).replay({k: recorded[k] for k in keys[:4]})
    assert not partial.finished and set(partial.fitness) == set(keys[:4])
    assert partial.members == ev.build_members(spec)
    done = ev.EvaluationPlan.from_state(json.loads(json.dumps(plan.to_state())))
    assert done.finished and done.members == []


def test_member_round_trips_new_fields() -> None:
    spec = ev.plan_spec(source_trials(), top=1, seeds=1, population="evalpop")
    for m in ev.build_members(spec):
        d = json.loads(json.dumps(m.to_dict()))
        assert Member.from_dict(d) == m and d["population"] == "evalpop"
    old = {k: v for k, v in m.to_dict().items() if k not in ("population", "reward_shift")}
    assert Member.from_dict(old).reward_shift == 0.0  # dicts from before the new fields


SHIFTS = (-1.0, 0.5, 2.0)


def _sweep_spec(**kw) -> ev.EvaluationSpec:
    return ev.plan_spec(
        source_trials(), top=2, seeds=3, seed=4, shifts=SHIFTS, selection_seeds=4, **kw
    )


def _sweep_fitness(spec: ev.EvaluationSpec, means: dict[float, float]) -> dict[str, float]:
    """Sweep trials' fitness: value c scores means[c] + s (s = selection seed index)."""
    return {
        m.key: means[m.reward_shift] + (m.member % len(spec.selection_seeds))
        for m in ev.sweep_members(spec)
    }


def test_sweep_seed_sets_are_disjoint_and_keep_the_evaluation_seeds() -> None:
    spec = _sweep_spec()
    src = set(source_trials().seed)
    sel, conf = set(spec.selection_seeds), set(spec.seeds)
    assert len(sel) == 4 and len(conf) == 3
    assert not sel & conf and not sel & src and not conf & src
    # adding a sweep changes none of the evaluation (confirmation) seeds
    plain = ev.plan_spec(source_trials(), top=2, seeds=3, seed=4)
    assert plain.seeds == spec.seeds and plain.selection_seeds == () and plain.shifts == ()
    by_arm: dict[str, list[Member]] = {}
    for m in ev.build_members(spec):
        by_arm.setdefault(m.arm, []).append(m)
    assert "bestshift" not in by_arm  # it waits for the sweep
    assert [(m.reward_shift, m.seed) for m in by_arm["sweep"]] == [
        (c, s) for c in SHIFTS for s in spec.selection_seeds
    ]
    assert all(m.genome is None and m.source_trial_id is None for m in by_arm["sweep"])
    assert spec.trials == 2 * 2 * 3 + 2 * 3 + 3 * 4 + 3
    assert ev.EvaluationSpec.from_dict(json.loads(json.dumps(spec.to_dict()))) == spec
    old = {k: v for k, v in spec.to_dict().items() if k not in ("shifts", "selection_seeds")}
    assert ev.EvaluationSpec.from_dict(old).shifts == ()  # a record from before the sweep


def test_best_shift_is_chosen_on_selection_seeds_only() -> None:
    spec = _sweep_spec()
    plan = ev.EvaluationPlan(spec)
    sweep = _sweep_fitness(spec, {-1.0: -50.0, 0.5: -20.0, 2.0: -10.0})
    # 2.0 has the highest mean but one of its trials diverged: not the best value
    diverged = next(m.key for m in ev.sweep_members(spec) if m.reward_shift == 2.0)
    sweep[diverged] = float("nan")
    others = [m for m in plan.members if m.arm != "sweep"]
    for i, m in enumerate(others):  # the confirmation-seed arms finish first, wildly
        plan.record(m.key, 1e6 * (i + 1))
    last = list(sweep)[-1]
    for k in list(sweep)[:-1]:
        plan.record(k, sweep[k])
    assert plan.chosen_shift is None and ev.best_shift(spec, plan.fitness) is None
    assert not any(m.arm == "bestshift" for m in plan.members)
    assert not plan.generation_complete  # the sweep is not done
    plan.record(last, sweep[last])
    assert plan.chosen_shift == 0.5
    best = [m for m in plan.members if m.arm == "bestshift"]
    assert [m.seed for m in best] == list(spec.seeds)  # confirmed on the evaluation seeds
    assert all(m.reward_shift == 0.5 and m.genome is None for m in best)
    assert not plan.generation_complete  # ... and they must run
    # the choice is a function of the sweep's fitness alone: other arms do not move it
    only_sweep = {**sweep}
    assert ev.best_shift(spec, only_sweep) == 0.5
    assert ev.best_shift(spec, {**sweep, **{m.key: -1e9 for m in others}}) == 0.5
    flipped = _sweep_fitness(spec, {-1.0: 10.0, 0.5: -20.0, 2.0: -10.0})
    assert ev.best_shift(spec, flipped) == -1.0
    tied = _sweep_fitness(spec, {-1.0: 0.0, 0.5: 0.0, 2.0: 0.0})
    assert ev.best_shift(spec, tied) == -1.0  # a tie: the earlier value
    for m in best:
        plan.record(m.key, -30.0)
    assert plan.generation_complete
    plan.advance()
    assert plan.summaries[0]["best_shift"] == 0.5
    assert plan.summaries[0]["bestshift"]["n"] == 3 and plan.summaries[0]["sweep"]["n"] == 12


def test_sweep_plan_rebuilds_from_the_store_and_state() -> None:
    from amr_ray.evolution.searcher import replay

    spec = _sweep_spec()
    done = ev.EvaluationPlan(spec)
    recorded = _sweep_fitness(spec, {-1.0: -50.0, 0.5: -20.0, 2.0: -10.0})
    for m in done.members:
        recorded.setdefault(m.key, -40.0)
    recorded.update({m.key: -30.0 for m in ev.bestshift_members(spec, 2.0)})
    for k in sorted(recorded):  # 'bestshift' keys sort first: they are not members yet
        if done.member(k) is not None:
            done.record(k, recorded[k])
    assert done.chosen_shift == 2.0 and not done.generation_complete
    for m in ev.bestshift_members(spec, 2.0):
        done.record(m.key, recorded[m.key])
    done.advance()
    # both rebuilds record the best shift's trials though they sort before the sweep's
    rebuilt = ev.EvaluationPlan(spec).replay(recorded)
    assert rebuilt.finished and rebuilt.summaries == done.summaries
    searcher_plan = ev.EvaluationPlan(spec)
    assert replay(searcher_plan, recorded) == spec.trials and searcher_plan.finished
    # mid-run: the sweep done, the confirmation running
    mid = ev.EvaluationPlan(spec)
    for k in [m.key for m in ev.build_members(spec)]:
        mid.record(k, recorded[k])
    state = json.loads(json.dumps(mid.to_state(), allow_nan=False))
    restored = ev.EvaluationPlan.from_state(state)
    assert restored.members == mid.members and restored.chosen_shift == 2.0


def test_bad_sweeps_are_one_line_errors() -> None:
    t = source_trials()
    with pytest.raises(ev.PlanError, match="--shifts"):
        ev.plan_spec(t, shifts=(1.0, 1.0))
    with pytest.raises(ev.PlanError, match="--shifts"):
        ev.plan_spec(t, shifts=(math.inf,))
    with pytest.raises(ev.PlanError, match="--selection-seeds"):
        ev.plan_spec(t, shifts=(1.0,), selection_seeds=0)
