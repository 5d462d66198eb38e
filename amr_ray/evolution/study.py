"""A study: several independent GA populations evolved in one run, as one plan (pure).

Each population is a `genetics.Evolution` of its own (its own GA config and seed), so its
genomes, trial seeds and lineage are exactly those of the same population run alone: a
population's members depend on nothing but its own config, seed and the fitness of its own
members. The Study only renames (member keys `<population>.g003-amr-07`, parent ids alike,
`Member.population` set) and decides the order in which work is handed out.

The plan protocol (TEAM.md), from the searcher's side:
- `members`: every member that can run now, across the populations (each unfinished
  population's current generation); `member(key)`, `record(key, fitness)`;
- `generation_complete`: SOME population has a complete generation; `advance()` then breeds
  the next generation of every population whose generation is complete. The barrier is per
  population: a population waiting for its last trial does not hold the others back;
- `finished` once every population has run its generations; `generation` is the slowest
  unfinished population's (the number of generations every population has completed);
- `to_state()` / `from_state()`: plain JSON; `replay(plan, recorded)` rebuilds any plan from
  the recorded fitness of its finished trials.

Work order (`next_member`): a free CPU goes to the population with the fewest trials in
flight, ties to the one furthest behind (lowest generation), then to config order; within a
population, members in their order (AMR members, then baselines). Only when no current member
waits, members that may run ahead of their barrier (`ahead()`, where a population's plan
offers them: its next baselines). So no CPU idles while any population has an unissued
member, and a population at its barrier leaves its CPUs to the others.

A run without `populations` is a Study of one population named after the experiment, with
unprefixed keys (`g003-amr-07`): the same members as a bare `Evolution`.
"""

from __future__ import annotations

import math
from collections.abc import Collection, Mapping
from dataclasses import replace
from typing import Any, Protocol

from amr_ray.config import ExperimentConfig, GAConfig
from amr_ray.evolution.genetics import GENOME_SIZES, Evolution, Member, study_key

STATE_KIND = "study"
STATE_VERSION = 1


class Plan(Protocol):
    """What a searcher drives (TEAM.md's plan protocol)."""

    @property
    def finished(self) -> bool: ...
    @property
    def generation(self) -> int: ...
    @property
    def members(self) -> list[Member]: ...
    @property
    def fitness(self) -> dict[str, float]: ...
    @property
    def generation_complete(self) -> bool: ...
    def member(self, key: str) -> Member | None: ...
    def record(self, key: str, fitness: Any) -> bool: ...
    def advance(self) -> None: ...
    def to_state(self) -> dict[str, Any]: ...


def replay(plan: Plan, recorded: Mapping[str, Any]) -> Plan:
    """Record every member's fitness found in `recorded` (by member key), advancing through
    every generation it completes, until a member without a recorded fitness is reached.

    GA determinism: the result equals the plan that recorded the same fitness live, in any
    order. Keys of `recorded` that are not (yet) members are ignored.
    """
    while not plan.finished:
        for m in plan.members:
            if m.key in recorded and m.key not in plan.fitness:
                plan.record(m.key, recorded[m.key])
        if not plan.generation_complete:
            return plan
        plan.advance()
    return plan


class Study:
    """Several independent populations (name -> Evolution) handed out as one plan."""

    def __init__(
        self,
        populations: Mapping[str, tuple[GAConfig, int] | tuple[GAConfig, int, int]],
        *,
        prefix: bool = True,
    ) -> None:
        """`populations`: name -> (GA config, seed[, genome size]), in the order work is
        preferred; `prefix`: member keys carry the population name (always, in a study of
        several)."""
        if not populations:
            raise ValueError("a study needs at least one population")
        if not prefix and len(populations) > 1:
            raise ValueError("several populations need prefixed keys")
        self.prefix = prefix
        self.evolutions: dict[str, Evolution] = {
            name: Evolution(*spec) for name, spec in populations.items()
        }
        self._index: dict[str, tuple[str, Member]] | None = None
        self._ahead: dict[str, tuple[str, Member]] | None = None

    @classmethod
    def from_config(cls, cfg: ExperimentConfig) -> Study:
        """The study of a config: its `populations`, or one population named after it."""
        pops = cfg.population_configs()
        return cls(
            {n: (c.ga, c.seed, GENOME_SIZES[c.amr.kind]) for n, c in pops.items()},
            prefix=cfg.is_study,
        )

    # -- naming -------------------------------------------------------------------------
    def key(self, population: str, key: str) -> str:
        """A population's own member key (`g003-amr-07`) as this plan names it."""
        return study_key(population, key) if self.prefix else key

    def _wrap(self, population: str, m: Member) -> Member:
        return replace(
            m,
            key=self.key(population, m.key),
            parent_ids=tuple(self.key(population, p) for p in m.parent_ids),
            population=population,
        )

    def _members_index(self) -> dict[str, tuple[str, Member]]:
        """key -> (population, member) of every current member (rebuilt after advance)."""
        if self._index is None:
            self._index = {
                w.key: (name, w)
                for name, evo in self.evolutions.items()
                for w in (self._wrap(name, m) for m in evo.members)
            }
        return self._index

    def _ahead_index(self) -> dict[str, tuple[str, Member]]:
        """key -> (population, member) of the members that may run before their generation
        (`Evolution.ahead()`: the next generation's baselines), where the plan offers them."""
        if self._ahead is None:
            self._ahead = {}
            for name, evo in self.evolutions.items():
                get = getattr(evo, "ahead", None)
                for m in get() if callable(get) else []:
                    w = self._wrap(name, m)
                    self._ahead[w.key] = (name, w)
        return self._ahead

    def _find(self, key: str) -> tuple[str, Member] | None:
        return self._members_index().get(key) or self._ahead_index().get(key)

    def _locate(self, key: str) -> tuple[Evolution, str]:
        """The population's Evolution and its own key for one of our keys (KeyError if none)."""
        hit = self._find(key)
        if hit is None:
            raise KeyError(f"{key} is not a current member of any population")
        name, _ = hit
        evo = self.evolutions[name]
        own = key.removeprefix(f"{name}.") if self.prefix else key
        return evo, own

    def population_of(self, key: str) -> str | None:
        hit = self._find(key)
        return None if hit is None else hit[0]

    # -- the plan protocol ----------------------------------------------------------------
    @property
    def finished(self) -> bool:
        return all(evo.finished for evo in self.evolutions.values())

    @property
    def generation(self) -> int:
        """Generations every population has completed (the slowest one's current generation)."""
        return min(evo.generation for evo in self.evolutions.values())

    @property
    def members(self) -> list[Member]:
        """Every current member of every unfinished population, population by population."""
        return [m for _, m in self._members_index().values()]

    @property
    def fitness(self) -> dict[str, float]:
        """Recorded fitness of the current members (-inf = failed), keyed like `members`."""
        return {
            self.key(name, k): v
            for name, evo in self.evolutions.items()
            for k, v in evo.fitness.items()
        }

    @property
    def generation_complete(self) -> bool:
        """Some population's current generation is complete: `advance()` has work to do."""
        return any(evo.generation_complete for evo in self.evolutions.values())

    def member(self, key: str) -> Member | None:
        """A current member, or one of `ahead()`, with this key; None otherwise."""
        hit = self._find(key)
        return None if hit is None else hit[1]

    def record(self, key: str, fitness: Any) -> bool:
        """Record a current member's fitness once (False if already recorded)."""
        evo, own = self._locate(key)
        return evo.record(own, fitness)

    def advance(self) -> list[str]:
        """Breed the next generation of every population whose generation is complete;
        returns their names."""
        done = [name for name, evo in self.evolutions.items() if evo.generation_complete]
        if not done:
            raise RuntimeError("no population has a complete generation")
        for name in done:
            self.evolutions[name].advance()
        self._index = self._ahead = None
        return done

    def ahead(self) -> list[Member]:
        """Members of later generations that depend on no fitness (each population's next
        baselines, where its plan offers them): they may run before their barrier."""
        return [m for _, m in self._ahead_index().values()]

    @property
    def generations(self) -> int:
        """Generations planned (the longest population's)."""
        return max(evo.ga.generations for evo in self.evolutions.values())

    @property
    def summaries(self) -> list[dict[str, Any]]:
        """Completed generations' summaries, population by population (a study's carry the
        population's name)."""
        if not self.prefix:
            return [s for evo in self.evolutions.values() for s in evo.summaries]
        return [
            {**s, "population": name}
            for name, evo in self.evolutions.items()
            for s in evo.summaries
        ]

    # -- scheduling -----------------------------------------------------------------------
    def next_member(self, in_flight: Collection[str]) -> Member | None:
        """The member a free CPU should run next, or None if every current member is
        recorded or in `in_flight` (keys). Fair: the population with the fewest trials in
        flight first, then the one furthest behind, then config order."""
        busy = set(in_flight)
        recorded = self.fitness
        flying: dict[str, int] = dict.fromkeys(self.evolutions, 0)
        fresh: dict[str, Member] = {}  # population -> its first unissued member
        for key, (name, m) in self._members_index().items():
            if key in busy:
                flying[name] += 1
            elif key not in recorded and name not in fresh:
                fresh[name] = m
        for key, (name, _) in self._ahead_index().items():
            if key in busy:
                flying[name] += 1
        if not fresh:  # no current member waits: work that may run ahead of its barrier
            ahead = [m for k, (_, m) in self._ahead_index().items()
                     if k not in busy and k not in recorded]  # fmt: skip
            return ahead[0] if ahead else None
        order = list(self.evolutions)
        name = min(
            fresh,
            key=lambda n: (flying[n], self.evolutions[n].generation, order.index(n)),
        )
        return fresh[name]

    # -- progress -------------------------------------------------------------------------
    def progress(self) -> dict[str, dict[str, Any]]:
        """Per population: generation, generations planned, finished, members, recorded,
        failed (of the current generation), and the summaries of its completed generations."""
        out = {}
        for name, evo in self.evolutions.items():
            out[name] = {
                "generation": evo.generation,
                "generations": evo.ga.generations,
                "finished": evo.finished,
                "members": len(evo.members),
                "completed": len(evo.fitness),
                "failed": sum(1 for v in evo.fitness.values() if not math.isfinite(v)),
                "generations_done": evo.summaries,
            }
        return out

    # -- state ----------------------------------------------------------------------------
    def to_state(self) -> dict[str, Any]:
        return {
            "kind": STATE_KIND,
            "version": STATE_VERSION,
            "prefix": self.prefix,
            "populations": [
                {"name": name, "evolution": evo.to_state()} for name, evo in self.evolutions.items()
            ],
        }

    @classmethod
    def from_state(cls, state: Mapping[str, Any]) -> Study:
        if state.get("kind") != STATE_KIND or state.get("version") != STATE_VERSION:
            raise ValueError(
                f"not a study state (kind {state.get('kind')!r}, version {state.get('version')!r})"
            )
        study = cls.__new__(cls)
        study.prefix = bool(state["prefix"])
        study.evolutions = {
            str(p["name"]): Evolution.from_state(p["evolution"]) for p in state["populations"]
        }
        study._index = study._ahead = None
        return study


__all__ = ["Plan", "Study", "replay"]
