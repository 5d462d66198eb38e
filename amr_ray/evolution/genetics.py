"""The genetic algorithm of SPEC §3 as pure code.

numpy and the standard library only: no Ray, no I/O, no global random state. Every random
draw comes from an explicit `np.random.Generator`, and each generation's generator is
derived from nothing but (experiment seed, generation) -- see `generation_rng`. So the same
GA config and seed give the same generation-0 genomes, the same trial seeds in every
generation and, given the same fitness values, the same selection, lineage and genomes,
however often the run was saved and restored in between.

Draw order inside a generation (part of the determinism contract): first the P trial seeds,
then, member by member, the genome (generation 0: uniform init; later: two parents, the
crossover mask, the mutation mask, the mutation noise).

Degenerate generations never crash nor hang: if fewer than K AMR members of the previous
generation have a finite fitness, only those are parents. With 2 or more of them the
usual crossover + mutation applies; with exactly 1, every child is a mutated copy of it;
with none, the generation is drawn afresh like generation 0 (parent_ids empty). Elites are
capped at the number of valid parents.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np
import numpy.typing as npt

from amr_ray.config import GAConfig
from amr_ray.results.member_id import MemberId

GENOME_SIZE = 25  # W1 (4x4, row = hidden unit), b1 (4), W2 (4), b2 (1)
# genes per amr.kind: the network's weights, or (c, k) of r' = (1 + k) r + c
GENOME_SIZES = {"network": GENOME_SIZE, "affine": 2}
EPS = 1e-8  # the eps of the crossover weights w_i = f_i - min_j f_j + eps
SEED_BOUND = 2**31  # trial seeds are ints in [0, 2**31)

# 'random' (a random genome drawn like generation 0), 'shift' (plain DDPG with a constant
# reward shift), 'sweep' and 'bestshift' (a sweep of shifts and its chosen value), 'affine'
# (r' = (1 + k) r + c), 'realised' (a genome's per-episode offset replayed) and
# 'freeze_<feature>' (a genome with that input at its running mean, learner/features.py) are
# the controls of an `amr-ray evaluate` run (analysis/evaluation.py).
Arm = Literal[
    "amr", "baseline", "random", "shift", "sweep", "bestshift", "affine", "realised",
    "freeze_delta", "freeze_r", "freeze_hs", "freeze_hs2",
]  # fmt: skip
FloatArray = npt.NDArray[np.float64]


def member_key(generation: int, arm: str, member: int) -> str:
    """A member's key within its population, `g003-amr-07` (results/member_id.py's form)."""
    return MemberId(None, generation, arm, member).key


def study_key(population: str, key: str) -> str:
    """A member key in a study: prefixed by its population, `reacher-s1.g003-amr-07`."""
    return MemberId.parse(key).in_population(population).key


@dataclass(frozen=True)
class Member:
    """One agent of a generation: what a trial needs to run it, plus its lineage."""

    key: str
    generation: int
    member: int
    arm: Arm
    genome: tuple[float, ...] | None  # None for the baseline arm
    seed: int
    parent_ids: tuple[str, ...]
    mutated_genes: int
    population: str | None = None  # None: the run's only population (the experiment name)
    source_run_id: str | None = None  # evaluate runs: the run and trial the genome came from
    source_trial_id: str | None = None
    reward_shift: float = 0.0  # 'shift', 'sweep', 'bestshift', 'affine': r' = r + reward_shift
    reward_gain: float = 0.0  # 'affine': r' = (1 + reward_gain) r + reward_shift
    episode_shifts: tuple[float, ...] = ()  # 'realised': r' = r + episode_shifts[episode]
    freeze: tuple[int, ...] = ()  # 'freeze_*': the AMR's inputs at their running mean

    def to_dict(self) -> dict[str, Any]:
        return {
            "key": self.key,
            "generation": self.generation,
            "member": self.member,
            "arm": self.arm,
            "genome": None if self.genome is None else list(self.genome),
            "seed": self.seed,
            "parent_ids": list(self.parent_ids),
            "mutated_genes": self.mutated_genes,
            "population": self.population,
            "source_run_id": self.source_run_id,
            "source_trial_id": self.source_trial_id,
            "reward_shift": self.reward_shift,
            "reward_gain": self.reward_gain,
            "episode_shifts": list(self.episode_shifts),
            "freeze": list(self.freeze),
        }

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> Member:
        genome = d["genome"]
        return cls(
            key=str(d["key"]),
            generation=int(d["generation"]),
            member=int(d["member"]),
            arm=d["arm"],
            genome=None if genome is None else tuple(float(g) for g in genome),
            seed=int(d["seed"]),
            parent_ids=tuple(str(p) for p in d["parent_ids"]),
            mutated_genes=int(d["mutated_genes"]),
            population=None if d.get("population") is None else str(d["population"]),
            source_run_id=None if d.get("source_run_id") is None else str(d["source_run_id"]),
            source_trial_id=(
                None if d.get("source_trial_id") is None else str(d["source_trial_id"])
            ),
            reward_shift=float(d.get("reward_shift") or 0.0),
            reward_gain=float(d.get("reward_gain") or 0.0),
            episode_shifts=tuple(float(v) for v in d.get("episode_shifts") or ()),
            freeze=tuple(int(i) for i in d.get("freeze") or ()),
        )


def as_fitness(value: Any) -> float:
    """A reported fitness for selection: anything non-finite or unusable is -inf."""
    try:
        f = float(value)
    except (TypeError, ValueError):
        return -math.inf
    return f if math.isfinite(f) else -math.inf


# ga.fitness -> the field of a trial's result (last report or trials/ row) it selects on
FITNESS_FIELDS: dict[str, str] = {
    "score": "fitness",  # the paper's: sum of raw returns over the learning episodes
    "eval_final": "eval_final",  # mean return of the last noise-free evaluation
    "eval_auc": "eval_auc",  # mean over the evaluation points of their mean return
    # sum of the stored rewards r' (r*reward_scale + beta*A): Algorithm 1's in-place r <- r + A
    "augmented": "augmented_fitness",
}


def fitness_of(result: Mapping[str, Any] | None, measure: str) -> float:
    """The GA fitness of a trial's result under the measure `ga.fitness`; -inf if unusable."""
    if measure not in FITNESS_FIELDS:
        raise ValueError(f"unknown fitness measure {measure!r}: one of {list(FITNESS_FIELDS)}")
    return as_fitness((result or {}).get(FITNESS_FIELDS[measure]))


# --- pure operators ----------------------------------------------------------------------


def generation_rng(seed: int, generation: int) -> np.random.Generator:
    """The one generator of a generation, derived only from (experiment seed, generation)."""
    return np.random.default_rng(np.random.SeedSequence([seed, generation]))


def select_parents(fitness: npt.ArrayLike, k: int) -> npt.NDArray[np.intp]:
    """Indices of the (up to) k fittest entries, best first.

    Non-finite fitness (-inf for failed agents, NaN, +inf) is never selected, so fewer than
    k indices come back when fewer than k entries are finite. Ties go to the lower index.
    """
    f = np.asarray(fitness, dtype=np.float64)
    order = np.argsort(-f, kind="stable")  # stable: equal fitness keeps index order
    return order[np.isfinite(f[order])][:k]


def crossover_weights(
    fitness: npt.ArrayLike, eps: float = EPS, floor: float | None = None
) -> FloatArray:
    """w_i = f_i - min_j f_j + eps: positive for negative fitness, uniform when all equal.

    `floor` is the min_j f_j: by SPEC §3 the min over ALL valid AMR agents of the generation
    (so the weakest parent still has a real chance); default the min of `fitness` itself.
    """
    f = np.asarray(fitness, dtype=np.float64)
    if f.size == 0 or not np.all(np.isfinite(f)):
        raise ValueError("crossover_weights: needs finite fitness values")
    if eps <= 0:
        raise ValueError("crossover_weights: eps must be > 0")
    low = f.min() if floor is None else float(floor)
    if not (math.isfinite(low) and low <= f.min()):
        raise ValueError("crossover_weights: floor must be finite and <= every fitness")
    return f - low + eps


def draw_two_parents(weights: FloatArray, rng: np.random.Generator) -> tuple[int, int]:
    """Two distinct indices, each drawn with probability proportional to its weight.

    A is drawn from all weights, B from the remaining ones (renormalised).
    """
    if weights.size < 2:
        raise ValueError("draw_two_parents: needs at least 2 parents")
    a = int(rng.choice(weights.size, p=weights / weights.sum()))
    rest = weights.copy()
    rest[a] = 0.0
    b = int(rng.choice(weights.size, p=rest / rest.sum()))
    return a, b


def crossover(
    parent_a: Sequence[float],
    parent_b: Sequence[float],
    w_a: float,
    w_b: float,
    rng: np.random.Generator,
) -> FloatArray:
    """Gene-wise: each gene from A with probability w_a / (w_a + w_b), else from B."""
    a = np.asarray(parent_a, dtype=np.float64)
    b = np.asarray(parent_b, dtype=np.float64)
    if a.shape != b.shape:
        raise ValueError("crossover: parents differ in length")
    from_a = rng.random(a.shape) < w_a / (w_a + w_b)
    return np.where(from_a, a, b)


def mutate(
    genome: Sequence[float], rate: float, scale: float, rng: np.random.Generator
) -> tuple[FloatArray, int]:
    """Each gene, with probability `rate`, gets + U(-scale, scale). Returns (genome, count)."""
    g = np.asarray(genome, dtype=np.float64)
    hit = rng.random(g.shape) < rate
    noise = rng.uniform(-scale, scale, g.shape)  # drawn for every gene: fixed draw count
    return np.where(hit, g + noise, g), int(hit.sum())


def random_genome(
    init_range: float, rng: np.random.Generator, size: int = GENOME_SIZE
) -> FloatArray:
    return rng.uniform(-init_range, init_range, size)


def trial_seeds(n: int, rng: np.random.Generator) -> list[int]:
    return [int(s) for s in rng.integers(0, SEED_BOUND, size=n)]


def seed_count(ga: GAConfig) -> int:
    """Trial seeds a generation draws: one per AMR member (baseline j takes member j's);
    a baseline-only population (population 0, a grid cell) draws one per baseline."""
    return ga.population if ga.population else ga.baseline_per_generation


# --- generations -------------------------------------------------------------------------

# (genome, parent_ids, mutated_genes) of one AMR member
_Child = tuple[FloatArray, tuple[str, ...], int]


def _members(ga: GAConfig, generation: int, seeds: list[int], amr: list[_Child]) -> list[Member]:
    out = [
        Member(
            key=member_key(generation, "amr", j),
            generation=generation,
            member=j,
            arm="amr",
            genome=tuple(float(x) for x in genome),
            seed=seeds[j],
            parent_ids=parents,
            mutated_genes=mutated,
        )
        for j, (genome, parents, mutated) in enumerate(amr)
    ]
    out += [
        Member(
            key=member_key(generation, "baseline", j),
            generation=generation,
            member=j,
            arm="baseline",
            genome=None,
            seed=seeds[j],  # paired control: the seed of AMR member j
            parent_ids=(),
            mutated_genes=0,
        )
        for j in range(ga.baseline_per_generation)
    ]
    return out


def baseline_members(ga: GAConfig, seed: int, generation: int) -> list[Member]:
    """The baselines of a generation, which depend on no fitness: only on the generation's
    trial seeds, the first draws of its generator. Equal to those `next_generation` makes."""
    seeds = trial_seeds(seed_count(ga), generation_rng(seed, generation))
    return [m for m in _members(ga, generation, seeds, []) if m.arm == "baseline"]


def initial_generation(ga: GAConfig, seed: int, genome_size: int = GENOME_SIZE) -> list[Member]:
    """Generation 0: P genomes uniform in [-init_range, init_range], then B baselines."""
    rng = generation_rng(seed, 0)
    seeds = trial_seeds(seed_count(ga), rng)
    amr = [(random_genome(ga.init_range, rng, genome_size), (), 0) for _ in range(ga.population)]
    return _members(ga, 0, seeds, amr)


def next_generation(
    ga: GAConfig,
    seed: int,
    generation: int,
    previous: Sequence[Member],
    fitness: Mapping[str, float],
    genome_size: int = GENOME_SIZE,
) -> list[Member]:
    """Breed `generation` from the AMR members of the previous one and their fitness.
    (`genome_size` matters only where a generation is drawn afresh: children have their
    parents' length.)

    A key missing from `fitness`, or with a non-finite value, counts as failed (-inf).
    Members 0..elites-1 are the elites (best first), the rest are children.
    """
    if generation < 1 or any(m.generation != generation - 1 for m in previous):
        raise ValueError(f"next_generation: previous must be generation {generation - 1}")
    rng = generation_rng(seed, generation)
    seeds = trial_seeds(seed_count(ga), rng)
    if ga.population == 0:  # baseline only: nothing to breed
        return _members(ga, generation, seeds, [])

    amr = [m for m in previous if m.arm == "amr" and m.genome is not None]
    f = np.array([as_fitness(fitness.get(m.key)) for m in amr], dtype=np.float64)
    chosen = select_parents(f, ga.parents)
    parents = [amr[i] for i in chosen]
    genomes = [np.asarray(p.genome, dtype=np.float64) for p in parents]

    n_elites = min(ga.elites, len(parents))
    children: list[_Child] = [(genomes[i], (parents[i].key,), 0) for i in range(n_elites)]
    # SPEC §3 (changed 2026-12-14): the min is over all valid AMR agents, not the K parents
    floor = float(f[np.isfinite(f)].min()) if len(parents) >= 2 else None
    weights = crossover_weights(f[chosen], floor=floor) if len(parents) >= 2 else None
    for _ in range(ga.population - n_elites):
        if weights is not None:
            a, b = draw_two_parents(weights, rng)
            genome = crossover(genomes[a], genomes[b], weights[a], weights[b], rng)
            lineage: tuple[str, ...] = (parents[a].key, parents[b].key)
        elif parents:  # a single valid parent: mutated copies of it
            genome, lineage = genomes[0], (parents[0].key,)
        else:  # no valid parent at all: start afresh
            children.append((random_genome(ga.init_range, rng, genome_size), (), 0))
            continue
        genome, mutated = mutate(genome, ga.mutation_rate, ga.mutation_scale, rng)
        children.append((genome, lineage, mutated))
    return _members(ga, generation, seeds, children)


# --- the state machine -------------------------------------------------------------------


def _summary(generation: int, members: Sequence[Member], fitness: Mapping[str, float]) -> dict:
    out: dict[str, Any] = {"generation": generation}
    for arm in ("amr", "baseline"):
        values = [fitness[m.key] for m in members if m.arm == arm]
        ok = [v for v in values if math.isfinite(v)]
        out[arm] = {
            "n": len(values),
            "failed": len(values) - len(ok),
            "best": max(ok) if ok else None,
            "mean": sum(ok) / len(ok) if ok else None,
        }
    return out


class MemberPlan:
    """What a plan of trials does with results, whatever breeds its members (`Evolution`,
    `analysis.evaluation.EvaluationPlan`): each member of the open generation gets its
    fitness recorded once, and the generation is complete when all have one."""

    generation: int
    members: list[Member]
    fitness: dict[str, float]  # -inf = failed

    @property
    def finished(self) -> bool:
        raise NotImplementedError

    @property
    def generation_complete(self) -> bool:
        return not self.finished and all(m.key in self.fitness for m in self.members)

    def member(self, key: str) -> Member | None:
        return next((m for m in self.members if m.key == key), None)

    def _not_a_member(self, key: str) -> str:
        return f"{key} is not a member of generation {self.generation}"

    def record(self, key: str, fitness: Any) -> bool:
        """Record a member's fitness once; a second report is ignored (returns False)."""
        if self.member(key) is None:
            raise KeyError(self._not_a_member(key))
        if key in self.fitness:
            return False
        self.fitness[key] = as_fitness(fitness)
        return True


class Evolution(MemberPlan):
    """Generation after generation: record each member's fitness, then breed the next.

    The state (`to_state`) is plain JSON: failed fitness (-inf) is stored as null.
    """

    def __init__(self, ga: GAConfig, seed: int, genome_size: int = GENOME_SIZE) -> None:
        self.ga = ga
        self.seed = seed
        self.genome_size = genome_size  # GENOME_SIZES[amr.kind]
        self.generation = 0
        self.members: list[Member] = initial_generation(ga, seed, genome_size)
        self.fitness: dict[str, float] = {}  # of the current generation, -inf = failed
        self.summaries: list[dict[str, Any]] = []  # one per completed generation

    @property
    def finished(self) -> bool:
        return self.generation >= self.ga.generations

    def ahead(self) -> list[Member]:
        """Members of the next generation that can run now: its baselines, which depend on no
        fitness. Their fitness may be recorded before this generation completes (it is kept
        in `fitness` until the generation they belong to)."""
        nxt = self.generation + 1
        if self.finished or nxt >= self.ga.generations:
            return []
        cached = self.__dict__.get("_ahead")
        if cached is None or cached[0] != nxt:
            cached = (nxt, baseline_members(self.ga, self.seed, nxt))
            self.__dict__["_ahead"] = cached
        return list(cached[1])

    def member(self, key: str) -> Member | None:
        """The member with this key of the current generation or of `ahead()`, or None."""
        return super().member(key) or next((m for m in self.ahead() if m.key == key), None)

    def _not_a_member(self, key: str) -> str:
        return f"{key} is not a member of generation {self.generation} (or ahead)"

    def advance(self) -> None:
        """Close the complete generation and breed the next (none after the last)."""
        if not self.generation_complete:
            raise RuntimeError(f"generation {self.generation} is not complete")
        current = {m.key for m in self.members}
        fitness = {k: v for k, v in self.fitness.items() if k in current}
        carried = {k: v for k, v in self.fitness.items() if k not in current}  # ahead
        self.summaries.append(_summary(self.generation, self.members, fitness))
        previous = self.members
        self.generation += 1
        self.fitness = carried
        self.members = (
            []
            if self.finished
            else next_generation(
                self.ga, self.seed, self.generation, previous, fitness, self.genome_size
            )
        )

    def to_state(self) -> dict[str, Any]:
        return {
            "ga": self.ga.model_dump(mode="json"),
            "seed": self.seed,
            "genome_size": self.genome_size,
            "generation": self.generation,
            "members": [m.to_dict() for m in self.members],
            "fitness": {k: (v if math.isfinite(v) else None) for k, v in self.fitness.items()},
            "summaries": self.summaries,
        }

    @classmethod
    def from_state(cls, state: Mapping[str, Any]) -> Evolution:
        evo = cls.__new__(cls)
        evo.ga = GAConfig.model_validate(state["ga"])
        evo.seed = int(state["seed"])
        evo.genome_size = int(state.get("genome_size", GENOME_SIZE))  # states before amr.kind
        evo.generation = int(state["generation"])
        evo.members = [Member.from_dict(m) for m in state["members"]]
        evo.fitness = {k: as_fitness(v) for k, v in state["fitness"].items()}
        evo.summaries = list(state["summaries"])
        return evo
