"""`amr.kind: affine` (issue 16's compute-matched search baseline): the same GA evolves (c, k)
of r' = (1 + k) r + c instead of the 25 AMR weights. It changes what it names and nothing
else: at its default (`network`) the GA's members, the learner and an evaluate plan are what
they were before the field existed (digests computed by commit 4c76c58, before it)."""

from __future__ import annotations

import hashlib
import json

import pytest

from amr_ray.analysis import evaluation as ev
from amr_ray.config import AgentConfig, AMRConfig, ConfigError, from_dict
from amr_ray.evolution.genetics import GENOME_SIZE, GENOME_SIZES, Evolution
from amr_ray.evolution.searcher import EvolutionSearcher
from amr_ray.evolution.study import Study
from amr_ray.learner.ddpg import AgentRun
from amr_ray.service.trial import _new_run
from tests.test_evaluation_plan import source_trials

GA = {"generations": 3, "population": 6, "parents": 3, "baseline_per_generation": 2}
# sha256 of the members of 3 generations (fitness below) and of an evaluate plan's members,
# as commit 4c76c58 (before amr.kind) computed them
BEFORE_GA = "bba0c0f66b31ddbe62ba6a6be76b7ec0637303279581caa9aa934320b4d5f5dc"
BEFORE_EVAL = "dffaf8df38c1d52d366884f5201ba1b049c988d9a02d1114dd6c1a896f22ebc2"


def _fitness(i: int) -> float:
    return float((i * 7919) % 13) - 6.0


def _generations(plan) -> list[list[dict]]:
    out = []
    for _ in range(GA["generations"]):
        ms = plan.members
        out.append([m.to_dict() for m in ms])
        for i, m in enumerate(ms):
            plan.record(m.key, _fitness(i))
        plan.advance()
    return out


def _digest(obj) -> str:
    return hashlib.sha256(json.dumps(obj, sort_keys=True).encode()).hexdigest()


@pytest.mark.parametrize("amr", [{}, {"kind": "network"}])
def test_default_ga_is_what_it_was_before_the_field(amr):
    cfg = from_dict({"seed": 5, "ga": GA, "amr": amr})
    gens = _generations(EvolutionSearcher(cfg, "r", recorded={}).plan)
    assert _digest([m for g in gens for m in g]) == BEFORE_GA


def test_default_evaluate_plan_is_what_it_was_before_the_field():
    spec = ev.plan_spec(source_trials(), top=2, seeds=3, seed=7, shifts=[-1.0, 1.0],
                        selection_seeds=2)  # fmt: skip
    assert spec.genome_size == GENOME_SIZE
    assert _digest([m.to_dict() for m in ev.EvaluationPlan(spec).members]) == BEFORE_EVAL
    # a record from before the field reads as the network's
    old = {k: v for k, v in spec.to_dict().items() if k != "genome_size"}
    assert ev.EvaluationSpec.from_dict(old) == spec


def test_affine_kind_evolves_two_genes_with_the_same_seeds_and_selection():
    net = from_dict({"seed": 5, "ga": GA})
    aff = from_dict({"seed": 5, "ga": GA, "amr": {"kind": "affine"}})
    a = _generations(EvolutionSearcher(aff, "r", recorded={}).plan)
    n = _generations(EvolutionSearcher(net, "r", recorded={}).plan)
    assert GENOME_SIZES["affine"] == 2
    for ga, gn in zip(a, n, strict=True):
        # the same members, trial seeds and arms: only the genomes differ, in length
        assert [(m["key"], m["seed"], m["arm"]) for m in ga] == [
            (m["key"], m["seed"], m["arm"]) for m in gn
        ]
        assert {len(m["genome"]) for m in ga if m["arm"] == "amr"} == {2}
        init = a[0]
        assert all(-1.0 <= x <= 1.0 for m in init if m["genome"] for x in m["genome"])

    # the same fitness chooses the same K parents (selection reads only the fitness), and
    # the first child the same two of them; later draws differ (a crossover mask per gene)
    def parents(gen):
        return {p for m in gen for p in m["parent_ids"]}

    top = {m["key"] for m in a[0] if m["arm"] == "amr"}
    top = sorted(top, key=lambda key: -_fitness(int(key[-2:])))[: GA["parents"]]
    assert parents(a[1]) <= set(top) and parents(n[1]) <= set(top)
    assert a[1][0]["parent_ids"] == n[1][0]["parent_ids"]
    # a study of one affine population is that population; its state keeps the size
    study = Study.from_config(aff)
    assert len(study.members[0].genome) == 2
    again = Evolution.from_state(Evolution(aff.ga, 5, 2).to_state())
    assert again.genome_size == 2


def test_affine_genome_is_plain_ddpg_on_the_affine_reward():
    """The trial runs an affine genome (c, k) as r' = (1 + k) r + c: no network, no beta."""
    agent = AgentConfig(episodes=2, learning_starts=100, eval_every=0)
    exp = from_dict({"env": "Pendulum-v1", "agent": agent.model_dump(),
                     "amr": {"kind": "affine", "beta": 3.0}})  # fmt: skip
    c, k = -0.5, 0.25
    member = {"key": "g000-amr-00", "genome": [c, k], "seed": 3}
    run = _new_run(exp, member)
    try:
        assert run.agent.genome is None and run.agent.reward_shift == c
        assert run.agent.control.gain == k
        recs = list(run)
    finally:
        run.close()
    for r in recs:
        assert r.augmented_return == pytest.approx((1 + k) * r.ret + c * r.steps, rel=1e-9)
    # the same agent as the affine control's plain DDPG with that shift and gain
    from amr_ray.learner.controls import RewardControl

    ref = AgentRun("Pendulum-v1", agent, AMRConfig(), None, 3, eval_seed=exp.seed,
                   reward_shift=c, control=RewardControl(gain=k))  # fmt: skip
    try:
        assert [(r.ret, r.augmented_return) for r in ref] == [
            (r.ret, r.augmented_return) for r in recs
        ]
    finally:
        ref.close()
    # a network genome under the default kind is untouched by any of this
    net = _new_run(from_dict({"env": "Pendulum-v1"}), {**member, "genome": [0.1] * 25})
    try:
        assert net.agent.genome is not None and net.agent.control is None
    finally:
        net.close()


def test_evaluate_plans_affine_genomes():
    t = source_trials()
    t["genome"] = [None if g is None else list(g[:2]) for g in t.genome]
    with pytest.raises(ev.PlanError, match="has a genome of 2"):
        ev.plan_spec(t, top=2, seeds=3, seed=7)
    spec = ev.plan_spec(t, top=2, seeds=3, seed=7, genome_size=2)
    members = ev.EvaluationPlan(ev.EvaluationSpec.from_dict(spec.to_dict())).members
    amr = [m for m in members if m.arm == "amr"]
    assert {m.genome for m in amr} == {g.genome for g in spec.genomes}
    assert {len(m.genome) for m in members if m.arm == "random"} == {2}


def test_affine_kind_has_no_inputs_to_freeze():
    with pytest.raises(ConfigError, match=r"^config error: amr.freeze: kind 'affine' has no"):
        from_dict({"amr": {"kind": "affine", "freeze": ["r"]}})
    with pytest.raises(ConfigError, match=r"^config error: controls.freeze: amr.kind 'affine'"):
        from_dict({"amr": {"kind": "affine"}, "controls": {"freeze": ["r"]}})
    with pytest.raises(ConfigError, match=r"^config error: amr.kind: Input should be"):
        from_dict({"amr": {"kind": "linear"}})
