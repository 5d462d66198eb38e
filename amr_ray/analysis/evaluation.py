"""The plan of a held-out re-run (`amr-ray evaluate`): pure, no Ray, no I/O.

From a finished run's trials (a DataFrame as `Results.trials()` returns) it picks the top-K
genomes of one generation by one measure, draws N fresh trial seeds that the source run never
used, and lays out one generation of members, all on those N seeds:

- 'amr':      each genome k on each seed s (member k*N + s), r' = r + beta*A as in the source;
- 'baseline': plain DDPG on each seed s (member s): the pair of every other arm on seed s;
- 'random':   a fresh random genome per seed s (member s), drawn like generation 0
              (uniform in [-init_range, init_range]): is the evolved genome better than a draw?
- 'shift':    plain DDPG with a constant reward shift, per genome and seed (member k*N + s):
              r' = r + c_k, c_k = the mean beta*A per step genome k produced in its source
              trial, (augmented_fitness - fitness) / env_steps. DDPG is sensitive to reward
              shift and scale; this control separates shaping from shifting.

Every row records where its genome came from (`source_run_id`, `source_trial_id`). Seeds and
random genomes come from generators seeded by the evaluate seed only, so the same source and
options give the same plan. `EvaluationPlan` is a fixed one-generation plan with the plan
protocol of the searcher (members, record, advance, finished, to_state/from_state).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
import pandas as pd

from amr_ray.evolution.genetics import (
    FITNESS_FIELDS,
    GENOME_SIZE,
    SEED_BOUND,
    Member,
    MemberPlan,
    as_fitness,
    member_key,
    random_genome,
)

MEASURES = FITNESS_FIELDS  # ga.fitness name -> trials/ column
EVAL_ARMS = ("amr", "baseline", "random", "shift")
STATE_VERSION = 1


class PlanError(ValueError):
    """The source run cannot give what was asked (one line, names the option)."""


@dataclass(frozen=True)
class SourceGenome:
    """One genome picked from the source run."""

    rank: int  # 0 = best by the measure
    trial_id: str
    member: int
    value: float  # the measure's value in the source trial
    genome: tuple[float, ...]
    reward_shift: float  # mean beta*A per env step in the source trial

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["genome"] = list(self.genome)
        return d

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> SourceGenome:
        return cls(
            rank=int(d["rank"]),
            trial_id=str(d["trial_id"]),
            member=int(d["member"]),
            value=float(d["value"]),
            genome=tuple(float(g) for g in d["genome"]),
            reward_shift=float(d["reward_shift"]),
        )


@dataclass(frozen=True)
class EvaluationSpec:
    """What an evaluate run runs: enough to rebuild its members exactly."""

    source_run_id: str | None
    generation: int  # of the source run
    measure: str
    top: int
    seed: int  # the evaluate seed
    init_range: float
    genomes: tuple[SourceGenome, ...]
    seeds: tuple[int, ...]  # the N fresh trial seeds
    population: str | None = None

    def to_dict(self) -> dict[str, Any]:
        return {
            "source_run_id": self.source_run_id,
            "generation": self.generation,
            "measure": self.measure,
            "top": self.top,
            "seed": self.seed,
            "init_range": self.init_range,
            "genomes": [g.to_dict() for g in self.genomes],
            "seeds": list(self.seeds),
            "population": self.population,
        }

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> EvaluationSpec:
        return cls(
            source_run_id=None if d.get("source_run_id") is None else str(d["source_run_id"]),
            generation=int(d["generation"]),
            measure=str(d["measure"]),
            top=int(d["top"]),
            seed=int(d["seed"]),
            init_range=float(d["init_range"]),
            genomes=tuple(SourceGenome.from_dict(g) for g in d["genomes"]),
            seeds=tuple(int(s) for s in d["seeds"]),
            population=None if d.get("population") is None else str(d["population"]),
        )

    @property
    def trials(self) -> int:
        """Trials of the plan: K*N amr + N baseline + N random + K*N shift."""
        k, n = len(self.genomes), len(self.seeds)
        return 2 * k * n + 2 * n


# -- choosing ----------------------------------------------------------------------------
def _rng(seed: int, stream: int) -> np.random.Generator:
    return np.random.default_rng(np.random.SeedSequence([seed, stream]))


_SEED_STREAM, _RANDOM_GENOME_STREAM = 1, 2


def fresh_seeds(n: int, used: Sequence[int], seed: int) -> list[int]:
    """n distinct trial seeds in [0, 2**31), none of them in `used`, from the evaluate seed."""
    if n < 1:
        raise PlanError(f"--seeds: must be >= 1, got {n}")
    taken = {int(s) for s in used}
    rng = _rng(seed, _SEED_STREAM)
    out: list[int] = []
    while len(out) < n:
        s = int(rng.integers(0, SEED_BOUND))
        if s not in taken:
            taken.add(s)
            out.append(s)
    return out


def default_generation(trials: pd.DataFrame, complete: Sequence[int] | None = None) -> int:
    """The last complete generation (`complete`, e.g. from the markers), else the last one
    with an ok AMR trial."""
    if complete:
        return int(max(complete))
    ok = trials[(trials.arm == "amr") & (trials.status == "ok")]
    if ok.empty:
        raise PlanError("RESULTS: the source run has no successful AMR trial")
    return int(ok.generation.max())


def reward_shift_of(row: Mapping[str, Any], reward_scale: float = 1.0) -> float:
    """Mean beta*A per env step of a trial: (augmented_fitness - reward_scale * fitness) /
    env_steps (the stored reward is reward_scale * r + beta*A, the fitness sums raw r)."""
    fit, aug, steps = row.get("fitness"), row.get("augmented_fitness"), row.get("env_steps")
    if fit is None or aug is None or not steps or pd.isna(fit) or pd.isna(aug) or pd.isna(steps):
        raise PlanError(f"RESULTS: trial {row.get('trial_id')} has no augmented fitness")
    return (float(aug) - reward_scale * float(fit)) / float(steps)


def pick_genomes(
    trials: pd.DataFrame,
    generation: int,
    top: int,
    measure: str,
    reward_scale: float = 1.0,
    *,
    up_to: bool = False,
) -> list[SourceGenome]:
    """The top-K ok AMR trials of `generation` by `measure` (ties: lower trial id first).

    Fewer than K distinct genomes there: a PlanError, or (`up_to`, for a default K rather
    than one asked for) as many as there are."""
    if measure not in MEASURES:
        raise PlanError(f"--measure: must be one of {', '.join(MEASURES)}, got {measure!r}")
    if top < 1:
        raise PlanError(f"--top: must be >= 1, got {top}")
    column = MEASURES[measure]
    gen = trials[(trials.generation == generation) & (trials.arm == "amr")]
    if gen.empty:
        raise PlanError(f"--generation: the source run has no AMR trial in generation {generation}")
    if column not in gen.columns:
        raise PlanError(f"--measure: the source run has no {column!r} column (no evaluations?)")
    ok = gen[(gen.status == "ok") & gen.genome.notna()].copy()
    ok["_value"] = [as_fitness(v) for v in ok[column]]
    ok = ok[np.isfinite(ok["_value"].to_numpy(dtype=float))]
    if ok.empty:
        raise PlanError(
            f"--measure: no {measure} value in generation {generation}"
            + (" (was the run made with agent.eval_every > 0?)" if measure != "score" else "")
        )
    ok = ok.sort_values(["_value", "trial_id"], ascending=[False, True], kind="stable")
    out: list[SourceGenome] = []
    seen: set[tuple[float, ...]] = set()
    for row in ok.to_dict("records"):
        genome = tuple(float(g) for g in row["genome"])
        if len(genome) != GENOME_SIZE:
            raise PlanError(f"RESULTS: trial {row['trial_id']} has a genome of {len(genome)}")
        if genome in seen:  # the same genome twice (elites): it is one genome
            continue
        seen.add(genome)
        out.append(
            SourceGenome(
                rank=len(out),
                trial_id=str(row["trial_id"]),
                member=int(row["member"]),
                value=float(row["_value"]),
                genome=genome,
                reward_shift=reward_shift_of(row, reward_scale),
            )
        )
        if len(out) == top:
            break
    if len(out) < top and not up_to:
        raise PlanError(
            f"--top: {top} genomes asked for, but generation {generation} has {len(out)}"
            f" (distinct genomes of ok AMR trials with a {measure} value)"
        )
    return out


def plan_spec(
    trials: pd.DataFrame,
    *,
    generation: int | None = None,
    complete: Sequence[int] | None = None,
    top: int = 3,
    seeds: int = 20,
    measure: str = "score",
    seed: int = 1,
    init_range: float = 1.0,
    reward_scale: float = 1.0,
    source_run_id: str | None = None,
    population: str | None = None,
    top_up_to: bool = False,
) -> EvaluationSpec:
    """The spec of a held-out re-run of `trials` (one run's trials/ rows). `top_up_to`: `top`
    is a default, not asked for: fewer genomes are fine (see `pick_genomes`)."""
    if trials.empty:
        raise PlanError("RESULTS: the source run has no trials")
    g = default_generation(trials, complete) if generation is None else int(generation)
    genomes = pick_genomes(trials, g, top, measure, reward_scale, up_to=top_up_to)
    if source_run_id is None and "run_id" in trials.columns:
        ids = trials.run_id.dropna().unique()
        source_run_id = str(ids[0]) if len(ids) else None
    used = [int(s) for s in trials.seed.dropna()]
    return EvaluationSpec(
        source_run_id=source_run_id,
        generation=g,
        measure=measure,
        top=top,
        seed=int(seed),
        init_range=float(init_range),
        genomes=tuple(genomes),
        seeds=tuple(fresh_seeds(seeds, used, seed)),
        population=population,
    )


def build_members(spec: EvaluationSpec) -> list[Member]:
    """The members of the plan: amr (k, s), baseline (s), random (s), shift (k, s)."""
    n = len(spec.seeds)
    common = {
        "generation": 0,
        "parent_ids": (),
        "mutated_genes": 0,
        "population": spec.population,
        "source_run_id": spec.source_run_id,
    }
    out: list[Member] = []
    for g in spec.genomes:
        for s, trial_seed in enumerate(spec.seeds):
            j = g.rank * n + s
            out.append(
                Member(
                    key=member_key(0, "amr", j),
                    member=j,
                    arm="amr",
                    genome=g.genome,
                    seed=trial_seed,
                    source_trial_id=g.trial_id,
                    **common,
                )
            )
    for s, trial_seed in enumerate(spec.seeds):
        out.append(
            Member(
                key=member_key(0, "baseline", s),
                member=s,
                arm="baseline",
                genome=None,
                seed=trial_seed,
                **common,
            )
        )
    rng = _rng(spec.seed, _RANDOM_GENOME_STREAM)
    for s, trial_seed in enumerate(spec.seeds):
        genome = tuple(float(x) for x in random_genome(spec.init_range, rng))
        out.append(
            Member(
                key=member_key(0, "random", s),
                member=s,
                arm="random",
                genome=genome,
                seed=trial_seed,
                **common,
            )
        )
    for g in spec.genomes:
        for s, trial_seed in enumerate(spec.seeds):
            j = g.rank * n + s
            out.append(
                Member(
                    key=member_key(0, "shift", j),
                    member=j,
                    arm="shift",
                    genome=None,
                    seed=trial_seed,
                    source_trial_id=g.trial_id,
                    reward_shift=g.reward_shift,
                    **common,
                )
            )
    return out


# -- the plan ----------------------------------------------------------------------------
class EvaluationPlan(MemberPlan):
    """A fixed one-generation plan (the searcher's plan protocol).

    `generation` is 0 while it runs and 1 once `advance()` closed it (`finished`). The state
    is plain JSON; failed fitness (-inf) is stored as null. Rebuilding from the store:
    `EvaluationPlan(spec).replay(recorded)` with the recorded fitness of the finished trials.
    """

    generations = 1

    def __init__(self, spec: EvaluationSpec) -> None:
        self.spec = spec
        self.generation = 0
        self.members: list[Member] = build_members(spec)
        self.fitness: dict[str, float] = {}
        self.summaries: list[dict[str, Any]] = []

    @property
    def finished(self) -> bool:
        return self.generation >= 1

    def _not_a_member(self, key: str) -> str:
        return f"{key} is not a member of this evaluation"

    def advance(self) -> None:
        if not self.generation_complete:
            raise RuntimeError("the evaluation is not complete")
        summary: dict[str, Any] = {"generation": 0}
        for arm in EVAL_ARMS:
            values = [self.fitness[m.key] for m in self.members if m.arm == arm]
            ok = [v for v in values if math.isfinite(v)]
            summary[arm] = {
                "n": len(values),
                "failed": len(values) - len(ok),
                "best": max(ok) if ok else None,
                "mean": sum(ok) / len(ok) if ok else None,
            }
        self.summaries.append(summary)
        self.generation = 1
        self.fitness = {}
        self.members = []

    def replay(self, recorded: Mapping[str, Any]) -> EvaluationPlan:
        """Record the fitness of every finished trial (keys of other plans are ignored) and
        advance when complete. Returns self."""
        for key in sorted(recorded):
            if not self.finished and self.member(key) is not None:
                self.record(key, recorded[key])
        if self.generation_complete:
            self.advance()
        return self

    def to_state(self) -> dict[str, Any]:
        return {
            "kind": "evaluation",
            "version": STATE_VERSION,
            "spec": self.spec.to_dict(),
            "generation": self.generation,
            "fitness": {k: (v if math.isfinite(v) else None) for k, v in self.fitness.items()},
            "summaries": self.summaries,
        }

    @classmethod
    def from_state(cls, state: Mapping[str, Any]) -> EvaluationPlan:
        if state.get("kind") != "evaluation" or state.get("version") != STATE_VERSION:
            raise ValueError("not an evaluation plan state (kind/version)")
        plan = cls(EvaluationSpec.from_dict(state["spec"]))
        plan.generation = int(state["generation"])
        if plan.finished:
            plan.members = []
        plan.fitness = {k: as_fitness(v) for k, v in state["fitness"].items()}
        plan.summaries = list(state["summaries"])
        return plan
