"""The pure Study plan (amr_ray/evolution/study.py): several populations, one plan."""

from __future__ import annotations

import heapq
import json
import math
from dataclasses import replace

import numpy as np
import pytest

from amr_ray.config import GAConfig, load_config
from amr_ray.evolution.genetics import Evolution, Member
from amr_ray.evolution.study import Study, replay


def ga(**kw: object) -> GAConfig:
    base: dict[str, object] = {
        "generations": 4,
        "population": 5,
        "parents": 3,
        "baseline_per_generation": 2,
    }
    return GAConfig.model_validate({**base, **kw})


POPS = {
    "a-s1": (ga(), 1),
    "a-s2": (ga(), 2),
    "b": (ga(generations=3, population=3, parents=2, baseline_per_generation=1), 7),
}


def fitness_of(m: Member) -> float:
    """Deterministic, genome-dependent (so selection matters); some members fail."""
    if m.genome is None:
        return -10.0 - (m.seed % 7)
    if m.seed % 11 == 0:
        return -math.inf
    return -float(np.sum((np.asarray(m.genome) - 0.3) ** 2))


def own(m: Member) -> Member:
    """A study member as its population names it alone (key and parents unprefixed)."""
    strip = (lambda k: k.split(".", 1)[1]) if m.population and "." in m.key else (lambda k: k)
    return replace(
        m, key=strip(m.key), parent_ids=tuple(strip(p) for p in m.parent_ids), population=None
    )


def standalone(ga_cfg: GAConfig, seed: int) -> list[Member]:
    """Every member of a population run alone, generation by generation."""
    evo = Evolution(ga_cfg, seed)
    out: list[Member] = []
    while not evo.finished:
        for m in evo.members:
            out.append(m)
            evo.record(m.key, fitness_of(m))
        evo.advance()
    return out


def simulate(
    study: Study,
    cpus: int,
    *,
    seed: int = 0,
    restore_every: int | None = None,
    check_idle: bool = True,
) -> tuple[Study, dict[str, list[Member]], list[tuple[float, dict[str, int]]]]:
    """Run a study on `cpus` simulated CPUs with random trial durations, as a searcher would:
    fill free CPUs with `next_member`, complete the earliest trial, record, advance.

    Returns the (final) study, the members each population ran (in issue order) and, at each
    issue round, the time and how many trials of each population were in flight."""
    rng = np.random.default_rng(seed)
    clock = 0.0
    running: list[tuple[float, str]] = []  # (end time, key)
    issued: dict[str, list[Member]] = {}
    load: list[tuple[float, dict[str, int]]] = []
    steps = 0
    while not study.finished:
        while len(running) < cpus:
            m = study.next_member([k for _, k in running])
            if m is None:
                break
            issued.setdefault(m.population or "", []).append(m)
            # the barrier population of the test: one slow trial per generation
            slow = m.population == "a-s1" and m.member == 0 and m.arm == "amr"
            heapq.heappush(running, (clock + (20.0 if slow else rng.uniform(1, 3)), m.key))
        flying = {k: 0 for k in study.evolutions}
        for _, k in running:
            flying[study.population_of(k) or ""] += 1
        load.append((clock, flying))
        if check_idle and len(running) < cpus:
            # a free CPU: then no population has a member that is neither recorded nor running
            busy = {k for _, k in running} | set(study.fitness)
            assert all(m.key in busy for m in study.members), "a CPU idles while work waits"
        clock, key = heapq.heappop(running)
        m = study.member(key)
        assert m is not None
        assert study.record(key, fitness_of(m))
        assert not study.record(key, 0.0)  # recorded once
        while study.generation_complete:
            study.advance()
        steps += 1
        if restore_every and steps % restore_every == 0:
            state = json.loads(json.dumps(study.to_state(), allow_nan=False))
            study = Study.from_state(state)
    assert not running
    return study, issued, load


@pytest.mark.parametrize("cpus", [1, 2, 5, 64])
def test_each_population_equals_the_same_population_run_alone(cpus: int) -> None:
    study, issued, _ = simulate(Study(POPS), cpus, seed=cpus)
    assert set(issued) == set(POPS)
    for name, (ga_cfg, seed) in POPS.items():
        got = issued[name]
        assert all(m.population == name for m in got)
        assert all(m.key.startswith(f"{name}.") for m in got)
        assert all(p.startswith(f"{name}.") for m in got for p in m.parent_ids)
        alone = standalone(ga_cfg, seed)
        # same members (genome, seed, lineage, mutated genes), each exactly once
        key = lambda m: (m.generation, m.arm, m.member)  # noqa: E731
        assert sorted(map(own, got), key=key) == sorted(alone, key=key)
    assert (
        study.finished
        and study.members == []
        and study.generation == min(g.generations for g, _ in POPS.values())
    )


def test_the_replicates_differ_from_each_other() -> None:
    a1 = standalone(*POPS["a-s1"])
    a2 = standalone(*POPS["a-s2"])
    assert [m.genome for m in a1] != [m.genome for m in a2]
    assert [m.seed for m in a1] != [m.seed for m in a2]


def test_no_cpu_idles_while_any_population_has_work_and_barriers_are_shared() -> None:
    """`simulate` asserts at every round that a free CPU means no unissued member anywhere.
    Population a-s1 has one slow trial per generation: while it waits at its barrier, its
    CPUs run the other populations' trials."""
    _, _, load = simulate(Study(POPS), 4, seed=3)
    waiting = [f for _, f in load if f["a-s1"] == 1 and f["a-s2"] + f["b"] == 3]
    assert waiting, "a-s1 at its barrier never left its CPUs to the others"


def test_free_cpus_go_to_the_population_with_fewest_in_flight() -> None:
    study = Study(POPS)
    first = []
    for _ in range(6):
        m = study.next_member([x.key for x in first])
        assert m is not None
        first.append(m)
    assert [m.population for m in first] == ["a-s1", "a-s2", "b", "a-s1", "a-s2", "b"]
    # within a population, members in order: AMR members first, then baselines
    assert [m.key for m in first[:3]] == ["a-s1.g000-amr-00", "a-s2.g000-amr-00", "b.g000-amr-00"]
    # a population whose current members are all recorded or running gets nothing
    busy = [m.key for m in study.members if m.population != "b"]
    nxt = study.next_member(busy)
    assert nxt is not None and nxt.population == "b"
    # every current member running: work that may run ahead of its barrier (each
    # population's next baselines, genetics.Evolution.ahead), population by population
    busy = [m.key for m in study.members]
    nxt = study.next_member(busy)
    assert nxt is not None and nxt.key == "a-s1.g001-baseline-00"
    assert [m.key for m in study.ahead()] == [
        "a-s1.g001-baseline-00", "a-s1.g001-baseline-01", "a-s2.g001-baseline-00",
        "a-s2.g001-baseline-01", "b.g001-baseline-00",
    ]  # fmt: skip
    assert study.next_member(busy + [m.key for m in study.ahead()]) is None


def test_ahead_members_are_recorded_and_kept_for_their_generation() -> None:
    study = Study(POPS)
    early = study.member("b.g001-baseline-00")
    assert early is not None and early.population == "b" and early.generation == 1
    assert study.record(early.key, -3.0)
    assert study.fitness[early.key] == -3.0
    for m in study.members:
        if m.population == "b":
            study.record(m.key, fitness_of(m))
    assert study.advance() == ["b"]
    assert study.member(early.key) in study.members  # now a current member, already recorded
    assert study.fitness[early.key] == -3.0
    # the same seeds as the baseline the population's generation 1 would have had anyway
    evo = Evolution(*POPS["b"])
    for m in evo.members:
        evo.record(m.key, fitness_of(m))
    evo.advance()
    assert own(early) == evo.member("g001-baseline-00")


def test_barrier_is_per_population() -> None:
    study = Study(POPS)
    for m in study.members:
        if m.population == "b":
            study.record(m.key, fitness_of(m))
    assert study.generation_complete
    assert study.advance() == ["b"]
    gens = {n: e.generation for n, e in study.evolutions.items()}
    assert gens == {"a-s1": 0, "a-s2": 0, "b": 1}
    assert study.generation == 0
    assert {m.population for m in study.members if m.generation == 1} == {"b"}
    assert not study.generation_complete
    with pytest.raises(RuntimeError):
        study.advance()
    with pytest.raises(KeyError):
        study.record("b.g000-amr-00", 1.0)  # no longer a current member
    with pytest.raises(KeyError):
        study.record("nope.g000-amr-00", 1.0)


def test_state_round_trip_mid_run_changes_nothing() -> None:
    ref, ref_issued, _ = simulate(Study(POPS), 3, seed=5)
    got, got_issued, _ = simulate(Study(POPS), 3, seed=5, restore_every=1)
    assert got_issued == ref_issued
    assert got.to_state() == ref.to_state()
    json.dumps(got.to_state(), allow_nan=False)
    with pytest.raises(ValueError, match="not a study state"):
        Study.from_state(Evolution(ga(), 1).to_state())


def test_rebuilt_from_recorded_fitness_equals_the_live_plan() -> None:
    """Replaying the fitness of the finished trials (as the results store holds them, in any
    order) yields the same plan as the live one, mid-run and at the end."""
    study = Study(POPS)
    recorded: dict[str, float] = {}
    rng = np.random.default_rng(11)
    checks = 0
    while not study.finished:
        pending = [m for m in study.members if m.key not in study.fitness]
        m = pending[int(rng.integers(len(pending)))]
        recorded[m.key] = fitness_of(m)
        study.record(m.key, recorded[m.key])
        while study.generation_complete:
            study.advance()
        if rng.random() < 0.3:
            keys = list(recorded)
            rng.shuffle(keys)
            rebuilt = replay(Study(POPS), {k: recorded[k] for k in keys})
            assert rebuilt.to_state() == study.to_state()
            checks += 1
    assert checks > 5
    assert replay(Study(POPS), recorded).to_state() == study.to_state()
    # keys the plan never had are ignored
    assert replay(Study(POPS), {"zz.g000-amr-00": 1.0}).to_state() == Study(POPS).to_state()


def test_replay_works_for_a_bare_evolution_too() -> None:
    evo = Evolution(ga(), 4)
    recorded = {}
    while not evo.finished:
        for m in evo.members:
            recorded[m.key] = fitness_of(m)
            evo.record(m.key, recorded[m.key])
        evo.advance()
    assert replay(Evolution(ga(), 4), recorded).to_state() == evo.to_state()


def test_single_population_is_the_plain_evolution_with_unprefixed_keys() -> None:
    cfg = load_config(None, ["name=solo", "seed=5", "ga.generations=3", "ga.population=4",
                             "ga.parents=2"])  # fmt: skip
    study = Study.from_config(cfg)
    assert not study.prefix and list(study.evolutions) == ["solo"]
    _, issued, _ = simulate(study, 2)
    got = issued["solo"]
    assert all(m.population == "solo" and "." not in m.key for m in got)
    key = lambda m: (m.generation, m.arm, m.member)  # noqa: E731
    assert sorted(map(own, got), key=key) == sorted(standalone(cfg.ga, 5), key=key)
    with pytest.raises(ValueError):
        Study({"a": (ga(), 1), "b": (ga(), 2)}, prefix=False)


def test_from_config_uses_each_population_settings() -> None:
    cfg = load_config(
        None,
        [
            "ga.generations=2",
            "ga.population=4",
            "ga.parents=2",
            "populations=[{name: r1, seed: 1}, {name: p3, env: Pendulum-v1, seed: 3,"
            " ga: {population: 3, generations: 1}}]",
        ],
    )
    study = Study.from_config(cfg)
    assert study.prefix and list(study.evolutions) == ["r1", "p3"]
    assert study.evolutions["r1"].seed == 1 and study.evolutions["p3"].seed == 3
    sizes = {n: len(e.members) for n, e in study.evolutions.items()}
    assert sizes == {"r1": 4 + 2, "p3": 3 + 2}
    assert study.member("p3.g000-baseline-01") is not None
    assert study.population_of("r1.g000-amr-03") == "r1"
    _, issued, _ = simulate(study, 2)
    assert len(issued["r1"]) == 2 * 6 and len(issued["p3"]) == 1 * 5


def test_a_finished_study_replayed_with_more_generations_continues() -> None:
    """`--resume` with a larger ga.generations: the recorded study replays, then goes on."""
    study, issued, _ = simulate(Study(POPS), 3, seed=9)
    assert all(evo.finished for evo in study.evolutions.values())
    # the fitness every trial got, as the store holds it (by study key)
    recorded = {m.key: fitness_of(m) for ms in issued.values() for m in ms}
    more = {n: (g.model_copy(update={"generations": g.generations + 1}), s)
            for n, (g, s) in POPS.items()}  # fmt: skip
    grown = replay(Study(more), recorded)
    assert not grown.finished
    assert {m.generation for m in grown.members} == {4, 3}  # a-s*: 4 generations, b: 3
    assert all(m.key not in recorded for m in grown.members)
    for name, (ga_cfg, seed) in more.items():
        alone = [m for m in standalone(ga_cfg, seed) if m.generation == ga_cfg.generations - 1]
        mine = [own(m) for m in grown.members if m.population == name]
        key = lambda m: (m.arm, m.member)  # noqa: E731
        assert sorted(mine, key=key) == sorted(alone, key=key)
