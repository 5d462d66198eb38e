"""The pure GA (amr_ray/evolution/genetics.py): operators, generations, Evolution."""

from __future__ import annotations

import json
import math
from dataclasses import replace

import numpy as np
import pytest

from amr_ray.config import GAConfig
from amr_ray.evolution.genetics import (
    GENOME_SIZE,
    Evolution,
    Member,
    crossover,
    crossover_weights,
    draw_two_parents,
    fitness_of,
    initial_generation,
    mutate,
    next_generation,
    select_parents,
)


def ga_config(**kw: object) -> GAConfig:
    base: dict[str, object] = {
        "generations": 3,
        "population": 10,
        "parents": 5,
        "baseline_per_generation": 2,
    }
    return GAConfig.model_validate({**base, **kw})


def amr(members: list[Member]) -> list[Member]:
    return [m for m in members if m.arm == "amr"]


def binomial_ok(count: int, n: int, p: float, sigmas: float = 5.0) -> bool:
    return abs(count - n * p) <= sigmas * math.sqrt(n * p * (1 - p))


# --- operators ---------------------------------------------------------------------------


def test_select_parents_is_exactly_the_top_k_best_first() -> None:
    rng = np.random.default_rng(1)
    f = rng.normal(size=20)
    got = select_parents(f, 5)
    assert list(got) == list(np.argsort(f)[::-1][:5])


def test_select_parents_never_picks_non_finite_and_breaks_ties_by_index() -> None:
    f = [3.0, -math.inf, math.nan, 3.0, 1.0, math.inf, 3.0]
    assert list(select_parents(f, 3)) == [0, 3, 6]
    assert list(select_parents(f, 5)) == [0, 3, 6, 4]  # only 4 finite entries
    assert list(select_parents([-math.inf, math.nan], 2)) == []


def test_crossover_weights_negative_and_equal_fitness() -> None:
    w = crossover_weights([-10.0, -5.0, -20.0], eps=1e-3)
    np.testing.assert_allclose(w, [10.001, 15.001, 0.001])
    w = crossover_weights([-7.0, -7.0, -7.0])
    assert np.all(w > 0) and np.all(w == w[0])
    with pytest.raises(ValueError):
        crossover_weights([1.0, -math.inf])


def test_draw_two_parents_distinct_and_proportional() -> None:
    rng = np.random.default_rng(2)
    w = np.array([1.0, 1.0, 2.0])
    n = 4000
    firsts = np.zeros(3, dtype=int)
    for _ in range(n):
        a, b = draw_two_parents(w, rng)
        assert a != b
        firsts[a] += 1
    assert binomial_ok(int(firsts[2]), n, 0.5)
    assert binomial_ok(int(firsts[0]), n, 0.25)
    # A parent with (almost) zero weight is still drawn as B when it is the only one left.
    a, b = draw_two_parents(np.array([1.0, 1e-12]), rng)
    assert (a, b) == (0, 1)


def test_crossover_takes_genes_from_a_with_weighted_probability() -> None:
    rng = np.random.default_rng(3)
    a, b = np.zeros(10_000), np.ones(10_000)
    child = crossover(a, b, 3.0, 1.0, rng)
    assert set(np.unique(child)) <= {0.0, 1.0}
    assert binomial_ok(int((child == 0.0).sum()), child.size, 0.75)


def test_mutate_rate_and_scale() -> None:
    rng = np.random.default_rng(4)
    g = np.linspace(-1, 1, 20_000)
    out, n = mutate(g, 0.25, 0.1, rng)
    changed = out != g
    assert n == int(changed.sum())
    assert binomial_ok(n, g.size, 0.25)
    assert np.max(np.abs(out - g)) <= 0.1
    assert np.max(np.abs(out - g)) > 0.09  # really uses the whole range
    same, zero = mutate(g, 0.0, 0.1, rng)
    assert zero == 0 and np.array_equal(same, g)


# --- generations -------------------------------------------------------------------------


def test_initial_generation_shape_keys_range_and_paired_baselines() -> None:
    ga = ga_config()
    members = initial_generation(ga, seed=7)
    assert [m.key for m in members] == [f"g000-amr-{j:02d}" for j in range(10)] + [
        "g000-baseline-00",
        "g000-baseline-01",
    ]
    for m in amr(members):
        assert m.genome is not None and len(m.genome) == GENOME_SIZE
        assert all(-1.0 <= x <= 1.0 for x in m.genome)
        assert m.parent_ids == () and m.mutated_genes == 0
        assert 0 <= m.seed < 2**31
    base = [m for m in members if m.arm == "baseline"]
    for j, m in enumerate(base):
        assert m.genome is None and m.parent_ids == () and m.member == j
        assert m.seed == members[j].seed  # paired with AMR member j
    assert len({m.seed for m in amr(members)}) == 10
    spread = np.array([m.genome for m in amr(members)])
    assert spread.min() < -0.9 and spread.max() > 0.9  # uniform over [-1, 1]


def test_member_dict_roundtrip_is_json() -> None:
    m = initial_generation(ga_config(), seed=1)[0]
    d = json.loads(json.dumps(m.to_dict()))
    assert d["genome"] == list(m.genome or ())
    assert Member.from_dict(d) == m


def _children_of(
    ga: GAConfig, fitness_values: list[float], seed: int = 5
) -> tuple[list[Member], list[Member]]:
    """Generation 0 and the generation 1 bred from it with these AMR fitness values."""
    gen0 = initial_generation(ga, seed)
    fitness = {m.key: v for m, v in zip(amr(gen0), fitness_values, strict=True)}
    return gen0, next_generation(ga, seed, 1, gen0, fitness)


def test_children_come_from_the_top_k_and_genes_from_their_parents() -> None:
    ga = ga_config(population=40)
    values = list(np.random.default_rng(0).normal(size=40) * 100)
    gen0, gen1 = _children_of(ga, values)
    by_key = {m.key: m for m in gen0}
    top = {gen0[i].key for i in np.argsort(values)[::-1][:5]}
    for child in amr(gen1):
        assert len(child.parent_ids) == 2 and child.parent_ids[0] != child.parent_ids[1]
        assert set(child.parent_ids) <= top
        pa = np.array(by_key[child.parent_ids[0]].genome)
        pb = np.array(by_key[child.parent_ids[1]].genome)
        g = np.array(child.genome)
        near = (np.abs(g - pa) <= ga.mutation_scale) | (np.abs(g - pb) <= ga.mutation_scale)
        assert near.all()
        exact = (g == pa) | (g == pb)
        assert int((~exact).sum()) == child.mutated_genes  # gen-0 genes are all distinct


def test_mutated_fraction_matches_rate() -> None:
    ga = ga_config(population=400, mutation_rate=0.3, baseline_per_generation=0)
    _, gen1 = _children_of(ga, list(range(400)))
    mutated = sum(m.mutated_genes for m in gen1)
    assert binomial_ok(mutated, 400 * GENOME_SIZE, 0.3)


def test_crossover_weights_decide_the_genes() -> None:
    ga = ga_config(population=400, parents=2, baseline_per_generation=0)
    # min over all valid agents is 0: weights best 100 + eps, second eps -> gene-wise almost
    # always from the best
    values = [0.0] * 400
    values[0] = 100.0
    gen0, gen1 = _children_of(ga, values)
    best = np.array(gen0[0].genome)
    for child in gen1:
        assert set(child.parent_ids) == {gen0[0].key, gen0[1].key}
        g = np.array(child.genome)
        assert (np.abs(g - best) <= ga.mutation_scale).all()


@pytest.mark.parametrize("values", [[-500.0 - i for i in range(10)], [-3.0] * 10])
def test_negative_and_equal_fitness_breed(values: list[float]) -> None:
    ga = ga_config()
    gen0, gen1 = _children_of(ga, values)
    parents = {k for m in amr(gen1) for k in m.parent_ids}
    assert parents <= {m.key for m in gen0[:5]}  # ties and negatives: top 5 by index
    assert len(parents) >= 3


def test_failed_members_are_never_parents() -> None:
    ga = ga_config(population=10, parents=5)
    values = [math.nan, -math.inf, 1.0, math.nan, 2.0, -math.inf, 0.5, -math.inf, 3.0, math.nan]
    gen0, gen1 = _children_of(ga, values)
    ok = {gen0[i].key for i in (2, 4, 6, 8)}
    for child in amr(gen1):
        assert set(child.parent_ids) <= ok


def test_one_valid_parent_gives_mutated_copies() -> None:
    ga = ga_config()
    values = [-math.inf] * 10
    values[3] = -12.0
    gen0, gen1 = _children_of(ga, values)
    parent = np.array(gen0[3].genome)
    for child in amr(gen1):
        assert child.parent_ids == (gen0[3].key,)
        g = np.array(child.genome)
        assert (np.abs(g - parent) <= ga.mutation_scale).all()
        assert int((g != parent).sum()) == child.mutated_genes
    assert sum(m.mutated_genes for m in gen1) > 0


def test_no_valid_parent_gives_fresh_genomes() -> None:
    ga = ga_config()
    gen0 = initial_generation(ga, 5)
    gen1 = next_generation(ga, 5, 1, gen0, {})  # nobody reported: all -inf
    assert len(gen1) == 12
    for child in amr(gen1):
        assert child.parent_ids == () and child.mutated_genes == 0
        assert all(-1.0 <= x <= 1.0 for x in child.genome or ())
    assert {c.genome for c in amr(gen1)}.isdisjoint({m.genome for m in gen0})


def test_elites_are_copied_unchanged() -> None:
    ga = ga_config(elites=2, baseline_per_generation=0)
    values = [float(v) for v in [5, 1, 9, 3, 7, 0, 2, 8, 4, 6]]
    gen0, gen1 = _children_of(ga, values)
    assert gen1[0].genome == gen0[2].genome and gen1[0].parent_ids == (gen0[2].key,)
    assert gen1[1].genome == gen0[7].genome and gen1[1].parent_ids == (gen0[7].key,)
    assert gen1[0].mutated_genes == gen1[1].mutated_genes == 0
    assert all(len(c.parent_ids) == 2 for c in amr(gen1)[2:])


def test_elites_capped_by_valid_parents() -> None:
    ga = ga_config(elites=3, baseline_per_generation=0)
    values = [-math.inf] * 10
    values[4] = 1.0
    gen0, gen1 = _children_of(ga, values)
    assert gen1[0].genome == gen0[4].genome and gen1[0].mutated_genes == 0
    assert all(c.parent_ids == (gen0[4].key,) for c in amr(gen1))
    assert len(amr(gen1)) == 10


def test_next_generation_rejects_wrong_previous_generation() -> None:
    ga = ga_config()
    with pytest.raises(ValueError):
        next_generation(ga, 0, 2, initial_generation(ga, 0), {})


# --- determinism and the state machine ---------------------------------------------------


def score(m: Member) -> float:
    return -float(np.sum((np.array(m.genome) - 0.3) ** 2)) if m.genome else -1.0


def run(ga: GAConfig, seed: int) -> list[list[Member]]:
    evo = Evolution(ga, seed)
    out = []
    while not evo.finished:
        out.append(list(evo.members))
        for m in evo.members:
            evo.record(m.key, score(m))
        evo.advance()
    return out


def test_same_seed_same_everything_different_seed_different() -> None:
    ga = ga_config(generations=4)
    a, b, c = run(ga, 11), run(ga, 11), run(ga, 12)
    assert a == b  # genomes, seeds, lineage, mutated counts
    assert len(a) == 4
    for ga_gen, gc_gen in zip(a, c, strict=True):
        assert [m.seed for m in ga_gen] != [m.seed for m in gc_gen]
        assert [m.genome for m in amr(ga_gen)] != [m.genome for m in amr(gc_gen)]


def test_generation_depends_only_on_seed_generation_and_inputs() -> None:
    ga = ga_config()
    gen0 = initial_generation(ga, 3)
    fit = {m.key: score(m) for m in gen0}
    np.random.seed(123)  # the global RNG must not matter
    one = next_generation(ga, 3, 1, gen0, fit)
    np.random.seed(456)
    assert next_generation(ga, 3, 1, gen0, fit) == one
    # the same inputs one generation later draw from another stream
    as_gen1 = [replace(m, generation=1) for m in gen0]
    two = next_generation(ga, 3, 2, as_gen1, fit)
    assert [m.seed for m in two] != [m.seed for m in one]


def test_evolution_record_advance_finish_and_state() -> None:
    ga = ga_config(generations=2, population=4, parents=2, baseline_per_generation=1)
    evo = Evolution(ga, 0)
    keys = [m.key for m in evo.members]
    assert len(keys) == 5 and not evo.generation_complete
    assert evo.record(keys[0], 1.0) is True
    assert evo.record(keys[0], 99.0) is False and evo.fitness[keys[0]] == 1.0
    assert evo.record(keys[1], math.nan) is True and evo.fitness[keys[1]] == -math.inf
    with pytest.raises(KeyError):
        evo.record("g005-amr-00", 1.0)
    with pytest.raises(RuntimeError):
        evo.advance()
    for k in keys[2:]:
        evo.record(k, 2.0)

    # state mid-way is strict JSON and restores to an identical machine
    text = json.dumps(evo.to_state(), allow_nan=False)
    clone = Evolution.from_state(json.loads(text))
    assert clone.fitness == evo.fitness and clone.members == evo.members

    evo.advance()
    clone.advance()
    assert evo.members == clone.members and evo.generation == 1
    assert evo.summaries[0]["amr"] == {"n": 4, "failed": 1, "best": 2.0, "mean": 5.0 / 3}
    assert evo.summaries[0]["baseline"]["mean"] == 2.0
    assert keys[1] not in {p for m in evo.members for p in m.parent_ids}
    for m in evo.members:
        evo.record(m.key, 0.0)
    evo.advance()
    assert evo.finished and evo.members == [] and not evo.generation_complete
    assert len(evo.summaries) == 2


# --- SPEC §3 (changed 2026-12-14): the crossover floor is the min over all valid agents ----


def test_crossover_weights_with_a_floor() -> None:
    np.testing.assert_allclose(
        crossover_weights([-10.0, -5.0], eps=1e-3, floor=-20.0), [10.001, 15.001]
    )
    with pytest.raises(ValueError):
        crossover_weights([-10.0, -5.0], floor=-7.0)  # above a parent's fitness
    with pytest.raises(ValueError):
        crossover_weights([-10.0, -5.0], floor=-math.inf)


def test_the_kth_parent_has_a_real_chance() -> None:
    ga = ga_config(population=400, parents=5, baseline_per_generation=0)
    values = [float(v) for v in np.linspace(0.0, 50.0, 400)]  # the rest: 0 .. 50
    top = [100.0, 90.0, 80.0, 70.0, 60.0]
    for i, v in zip((10, 20, 30, 40, 50), top, strict=True):
        values[i] = v
    values[5] = -math.inf  # failed agents are not part of the min
    values[6] = math.nan
    gen0, gen1 = _children_of(ga, values)
    kth = gen0[50].key  # the 5th parent, fitness 60: weight 60 - 0 + eps (was eps)
    w = np.array(top)  # min over all valid AMR agents = 0.0
    total = w.sum()
    p_kth = w[4] / total + sum(w[i] / total * w[4] / (total - w[i]) for i in range(4))
    drawn = sum(kth in c.parent_ids for c in amr(gen1))
    assert p_kth > 0.3 and binomial_ok(drawn, 400, p_kth)
    assert {k for c in amr(gen1) for k in c.parent_ids} == {
        gen0[i].key for i in (10, 20, 30, 40, 50)
    }


def test_with_only_the_parents_valid_the_kth_keeps_eps() -> None:
    ga = ga_config(population=10, parents=5, baseline_per_generation=0)
    values = [-math.inf] * 10
    values[:5] = [10.0, 9.0, 8.0, 7.0, 6.0]  # the min over valid agents is the K-th parent's
    gen0, gen1 = _children_of(ga, values)
    assert all(gen0[4].key not in c.parent_ids for c in amr(gen1))


def test_fitness_of_maps_the_measure_to_its_field() -> None:
    result = {"fitness": -100.0, "eval_final": -7.5, "eval_auc": -9.0}
    assert fitness_of(result, "score") == -100.0
    assert fitness_of(result, "eval_final") == -7.5
    assert fitness_of(result, "eval_auc") == -9.0
    assert fitness_of({"fitness": -1.0}, "eval_final") == -math.inf  # no evaluations
    assert fitness_of({"eval_auc": math.nan}, "eval_auc") == -math.inf
    assert fitness_of({"eval_auc": None}, "eval_auc") == -math.inf
    assert fitness_of(None, "score") == -math.inf
    with pytest.raises(ValueError, match="unknown fitness measure"):
        fitness_of(result, "return")


def test_ahead_baselines_equal_the_bred_ones_and_carry_their_fitness() -> None:
    from amr_ray.config import GAConfig
    from amr_ray.evolution.genetics import Evolution

    ga = GAConfig(generations=3, population=4, parents=2, baseline_per_generation=2)
    evo = Evolution(ga, seed=5)
    ahead = evo.ahead()
    assert [m.key for m in ahead] == ["g001-baseline-00", "g001-baseline-01"]
    assert evo.record("g001-baseline-01", -3.0)  # before generation 0 is complete
    assert not evo.generation_complete
    for i, m in enumerate(evo.members):
        evo.record(m.key, float(i))
    evo.advance()
    assert evo.generation == 1 and evo.fitness == {"g001-baseline-01": -3.0}
    assert [m for m in evo.members if m.arm == "baseline"] == ahead
    assert evo.summaries[0]["baseline"]["n"] == 2  # generation 0's own baselines only
    evo2 = Evolution.from_state(evo.to_state())
    assert evo2.fitness == evo.fitness and evo2.ahead() == evo.ahead()
    for m in evo.members:
        evo.record(m.key, 1.0)
    evo.advance()
    assert evo.ahead() == []  # the last generation has nothing ahead
