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
- 'sweep':    plain DDPG with each constant shift c_v of a sweep (`--shifts`) on M
              *selection* seeds (member v*M + s), drawn after and disjoint from the N seeds;
- 'bestshift': plain DDPG with the sweep's best value on the N seeds (member s). Best = the
              most trials ok, then the highest mean fitness (the evaluate run's ga.fitness)
              over the selection seeds, then the earlier value. Its members exist only once
              every sweep trial has a fitness, and the choice reads the sweep's trials and
              nothing else: the AMR - best shift comparison uses only the N (confirmation)
              seeds, none of which took part in choosing the value.
- 'affine':   plain DDPG with r' = (1 + k_k) r + c_k per genome and seed (member k*N + s),
              (k, c) fitted to genome k's logged trial (`fit_affine`);
- 'realised': plain DDPG with r' = r + o_k[e] per genome and seed (member k*N + s), o_k[e] =
              genome k's mean beta*A in episode e of its logged trial: its offset as it
              actually varied over learning, replayed.
- 'freeze_<f>': genome k with AMR input f (amr.freeze, learner/features.py) at its running
              mean within the trial, per genome and seed (member k*N + s): AMR - freeze_f is
              what input f's variation carries of genome k's effect.

The logged trial of a genome is its source trial: its episodes/ rows (return, augmented
return, steps) are what the GA run logged anyway, so these controls cost no extra run. The
price: they are per-episode sums, so the affine fit sees how the episode's mean beta*A
moved with its mean reward over learning, not the covariance of A with r within an episode
(that would need a logging pass keeping sum r^2 and sum r*A per episode). Both read r as the
agent saw it (reward_scale * r, the scale of the source run).

Every row records where its genome came from (`source_run_id`, `source_trial_id`). Seeds and
random genomes come from generators seeded by the evaluate seed only, so the same source and
options give the same plan. `EvaluationPlan` is a fixed one-generation plan with the plan
protocol of the searcher (members, record, advance, finished, to_state/from_state).
"""

from __future__ import annotations

import math
from collections.abc import Collection, Mapping, Sequence
from dataclasses import asdict, dataclass, replace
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
from amr_ray.learner.features import FEATURE_NAMES, feature_index

MEASURES = FITNESS_FIELDS  # ga.fitness name -> trials/ column
LOGGED_CONTROLS = ("affine", "realised")  # the controls fitted to a genome's logged trial
FREEZE_ARMS = tuple(f"freeze_{name}" for name in FEATURE_NAMES)
EVAL_ARMS = (
    "amr", "baseline", "random", "shift", "sweep", "bestshift", *LOGGED_CONTROLS, *FREEZE_ARMS,
)  # fmt: skip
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
    # fitted to the source trial (`with_logged_controls`); None / () when not asked for
    affine_gain: float | None = None  # k of r' = (1 + k) r + c
    affine_shift: float | None = None  # c
    offsets: tuple[float, ...] = ()  # mean beta*A of each episode (the realised offset)

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["genome"] = list(self.genome)
        d["offsets"] = list(self.offsets)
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
            affine_gain=None if d.get("affine_gain") is None else float(d["affine_gain"]),
            affine_shift=None if d.get("affine_shift") is None else float(d["affine_shift"]),
            offsets=tuple(float(v) for v in d.get("offsets") or ()),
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
    seeds: tuple[int, ...]  # the N fresh trial seeds (the confirmation seeds of the sweep)
    population: str | None = None
    shifts: tuple[float, ...] = ()  # the sweep's constant shifts (empty: no sweep)
    selection_seeds: tuple[int, ...] = ()  # the sweep's M seeds, disjoint from `seeds`
    controls: tuple[str, ...] = ()  # of LOGGED_CONTROLS, in that order
    freeze: tuple[int, ...] = ()  # AMR inputs with a freeze arm each (sorted indices)
    genome_size: int = GENOME_SIZE  # genetics.GENOME_SIZES[amr.kind] of the source run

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
            "shifts": list(self.shifts),
            "selection_seeds": list(self.selection_seeds),
            "controls": list(self.controls),
            "freeze": list(self.freeze),
            "genome_size": self.genome_size,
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
            shifts=tuple(float(c) for c in d.get("shifts") or ()),
            selection_seeds=tuple(int(s) for s in d.get("selection_seeds") or ()),
            controls=tuple(str(c) for c in d.get("controls") or ()),
            freeze=tuple(int(i) for i in d.get("freeze") or ()),
            genome_size=int(d.get("genome_size") or GENOME_SIZE),  # records before amr.kind
        )

    @property
    def trials(self) -> int:
        """Trials of the plan: K*N amr + N baseline + N random + K*N shift, and with a sweep
        V*M sweep + N bestshift, and K*N per logged control and per frozen input (the count
        the run's plan owns: `results.plan.evaluation_trials`)."""
        from amr_ray.results.plan import evaluation_trials

        return evaluation_trials(
            len(self.genomes), len(self.seeds), len(self.shifts), len(self.selection_seeds),
            len(self.controls), len(self.freeze),
        )  # fmt: skip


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
    genome_size: int = GENOME_SIZE,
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
        if len(genome) != genome_size:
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


def check_shifts(shifts: Sequence[float], selection_seeds: int) -> tuple[float, ...]:
    """The sweep's values, distinct and finite, and a usable selection seed count."""
    values = tuple(float(c) for c in shifts)
    if not all(math.isfinite(c) for c in values):
        raise PlanError(f"--shifts: must be finite numbers, got {list(values)}")
    if len(set(values)) != len(values):
        raise PlanError(f"--shifts: values must be distinct, got {list(values)}")
    if values and selection_seeds < 1:
        raise PlanError(f"--selection-seeds: must be >= 1 with --shifts, got {selection_seeds}")
    return values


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
    shifts: Sequence[float] = (),
    selection_seeds: int = 10,
    freeze: Sequence[int | str] = (),
    top_up_to: bool = False,
    exclude: Collection[str] = (),
    genome_size: int = GENOME_SIZE,
) -> EvaluationSpec:
    """The spec of a held-out re-run of `trials` (one run's trials/ rows). `top_up_to`: `top`
    is a default, not asked for: fewer genomes are fine (see `pick_genomes`). `exclude`:
    trial ids that are no candidates (damaged files); their seeds still count as used."""
    if trials.empty:
        raise PlanError("RESULTS: the source run has no trials")
    candidates = trials[~trials.trial_id.isin(list(exclude))] if exclude else trials
    values = check_shifts(shifts, selection_seeds)
    try:
        frozen = tuple(sorted({feature_index(f) for f in freeze}))
    except ValueError as e:
        raise PlanError(f"--freeze: {e}") from None
    m = selection_seeds if values else 0
    g = default_generation(candidates, complete) if generation is None else int(generation)
    genomes = pick_genomes(
        candidates, g, top, measure, reward_scale, up_to=top_up_to, genome_size=genome_size
    )
    if source_run_id is None and "run_id" in trials.columns:
        ids = trials.run_id.dropna().unique()
        source_run_id = str(ids[0]) if len(ids) else None
    used = [int(s) for s in trials.seed.dropna()]
    if seeds < 1:
        raise PlanError(f"--seeds: must be >= 1, got {seeds}")
    # one stream: its first N draws are the seeds a plan without a sweep gets, so adding a
    # sweep changes none of them; the next M (the selection seeds) differ from all of them
    drawn = fresh_seeds(seeds + m, used, seed)
    return EvaluationSpec(
        source_run_id=source_run_id,
        generation=g,
        measure=measure,
        top=top,
        seed=int(seed),
        init_range=float(init_range),
        genomes=tuple(genomes),
        seeds=tuple(drawn[:seeds]),
        population=population,
        shifts=values,
        selection_seeds=tuple(drawn[seeds:]),
        freeze=frozen,
        genome_size=genome_size,
    )


def _common(spec: EvaluationSpec) -> dict[str, Any]:
    return {
        "generation": 0,
        "parent_ids": (),
        "mutated_genes": 0,
        "population": spec.population,
        "source_run_id": spec.source_run_id,
    }


def sweep_members(spec: EvaluationSpec) -> list[Member]:
    """Each sweep value v on each selection seed s (member v*M + s): plain DDPG + c_v."""
    m = len(spec.selection_seeds)
    return [
        Member(
            key=member_key(0, "sweep", v * m + s),
            member=v * m + s,
            arm="sweep",
            genome=None,
            seed=trial_seed,
            reward_shift=c,
            **_common(spec),
        )
        for v, c in enumerate(spec.shifts)
        for s, trial_seed in enumerate(spec.selection_seeds)
    ]


def bestshift_members(spec: EvaluationSpec, shift: float) -> list[Member]:
    """The chosen shift on each confirmation seed s (member s, paired with the baseline)."""
    return [
        Member(
            key=member_key(0, "bestshift", s),
            member=s,
            arm="bestshift",
            genome=None,
            seed=trial_seed,
            reward_shift=shift,
            **_common(spec),
        )
        for s, trial_seed in enumerate(spec.seeds)
    ]


def best_shift(spec: EvaluationSpec, fitness: Mapping[str, float]) -> float | None:
    """The sweep value to confirm, from the sweep trials' fitness alone (None until every
    sweep trial has one): most trials ok, then the highest mean over the ok ones, then the
    earlier value. A value whose trials diverge is not the best value."""
    by_value: list[tuple[int, float, int]] = []
    m = len(spec.selection_seeds)
    for v in range(len(spec.shifts)):
        keys = [member_key(0, "sweep", v * m + s) for s in range(m)]
        if any(k not in fitness for k in keys):
            return None
        ok = [fitness[k] for k in keys if math.isfinite(fitness[k])]
        mean = math.fsum(ok) / len(ok) if ok else -math.inf
        by_value.append((len(ok), mean, -v))
    if not by_value:
        return None
    return spec.shifts[-max(by_value)[2]]


# -- controls fitted to a logged trial ----------------------------------------------------
def episode_means(
    episodes: pd.DataFrame, reward_scale: float = 1.0
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(n_e, rho_e, a_e) per episode of one logged trial, in episode order: its steps, its
    mean reward as the agent saw it (reward_scale * return / steps) and its mean beta*A
    ((augmented_return - reward_scale * return) / steps; a GA trial has no other shift)."""
    e = episodes.sort_values("episode")
    n = e.steps.to_numpy(float)
    r = reward_scale * e["return"].to_numpy(float)
    aug = e.augmented_return.to_numpy(float)
    return n, r / n, (aug - r) / n


def fit_affine(n: np.ndarray, rho: np.ndarray, a: np.ndarray) -> tuple[float, float]:
    """(k, c) of the least squares fit a_e ~ k * rho_e + c over episodes, each weighted by its
    steps n_e: the per-transition fit of beta*A on r when each transition's r and beta*A are
    replaced by their episode's means. With no spread in rho: k = 0, c = the weighted mean."""
    w = np.asarray(n, float) / float(np.sum(n))
    rho, a = np.asarray(rho, float), np.asarray(a, float)
    mr, ma = float(w @ rho), float(w @ a)
    var = float(w @ (rho - mr) ** 2)
    if not var > 1e-12 * max(1.0, mr * mr):
        return 0.0, ma
    k = float(w @ ((rho - mr) * (a - ma))) / var
    return k, ma - k * mr


def logged_controls(requested: Sequence[str], amr_kind: str) -> tuple[str, ...]:
    """The logged controls an evaluate plan runs of those `requested` (LOGGED_CONTROLS'
    order): all of them, but 'affine' for genomes of amr.kind 'affine'. Such a genome is an
    affine reward (c, k) already, so its affine fit is the genome again and the arm's trials
    would be the AMR arm's, score for score (the affine search's held-out stages ran it:
    60 of each stage's 350 trials, docs/results.md)."""
    skip = ("affine",) if amr_kind == "affine" else ()
    return tuple(c for c in LOGGED_CONTROLS if c in requested and c not in skip)


def with_logged_controls(
    spec: EvaluationSpec,
    episodes: pd.DataFrame,
    controls: Sequence[str],
    *,
    run_episodes: int,
    reward_scale: float = 1.0,
) -> EvaluationSpec:
    """`spec` with the controls fitted to each genome's source trial (its rows in `episodes`,
    the source run's episodes/ rows): the affine fit and the realised offsets of the first
    `run_episodes` episodes (the evaluate run's agent.episodes)."""
    unknown = [c for c in controls if c not in LOGGED_CONTROLS]
    if unknown:
        raise PlanError(f"controls: unknown {unknown}, expected some of {list(LOGGED_CONTROLS)}")
    wanted = tuple(c for c in LOGGED_CONTROLS if c in controls)
    if not wanted:
        return spec
    genomes = []
    for g in spec.genomes:
        rows = episodes[episodes.trial_id == g.trial_id]
        if rows.empty:
            raise PlanError(f"RESULTS: trial {g.trial_id} has no episodes/ rows to fit on")
        if sorted(rows.episode) != list(range(len(rows))):
            raise PlanError(f"RESULTS: trial {g.trial_id}: its episodes/ rows have gaps")
        n, rho, a = episode_means(rows, reward_scale)
        if not np.all(np.isfinite(rho)) or not np.all(np.isfinite(a)):
            raise PlanError(f"RESULTS: trial {g.trial_id}: non-finite episode returns")
        k, c = fit_affine(n, rho, a) if "affine" in wanted else (None, None)
        offsets: tuple[float, ...] = ()
        if "realised" in wanted:
            if len(a) < run_episodes:
                raise PlanError(
                    f"agent.episodes: {run_episodes}, but the realised offset of {g.trial_id}"
                    f" has {len(a)} episodes"
                )
            offsets = tuple(float(x) for x in a[:run_episodes])
        genomes.append(replace(g, affine_gain=k, affine_shift=c, offsets=offsets))
    return replace(spec, genomes=tuple(genomes), controls=wanted)


def build_members(spec: EvaluationSpec) -> list[Member]:
    """The members of the plan that depend on no fitness: sweep (v, s) first (the best
    shift waits for them), amr (k, s), baseline (s), random (s), shift (k, s), then each
    logged control (k, s), then each frozen input (k, s)."""
    n = len(spec.seeds)
    common = _common(spec)
    out: list[Member] = sweep_members(spec)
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
        genome = tuple(float(x) for x in random_genome(spec.init_range, rng, spec.genome_size))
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
    for control in spec.controls:
        for g in spec.genomes:
            for s, trial_seed in enumerate(spec.seeds):
                j = g.rank * n + s
                out.append(
                    Member(
                        key=member_key(0, control, j),
                        member=j,
                        arm=control,  # type: ignore[arg-type]  # one of LOGGED_CONTROLS
                        genome=None,
                        seed=trial_seed,
                        source_trial_id=g.trial_id,
                        reward_shift=(g.affine_shift or 0.0) if control == "affine" else 0.0,
                        reward_gain=(g.affine_gain or 0.0) if control == "affine" else 0.0,
                        episode_shifts=g.offsets if control == "realised" else (),
                        **common,
                    )
                )
    for i in spec.freeze:
        for g in spec.genomes:
            for s, trial_seed in enumerate(spec.seeds):
                j = g.rank * n + s
                out.append(
                    Member(
                        key=member_key(0, FREEZE_ARMS[i], j),
                        member=j,
                        arm=FREEZE_ARMS[i],  # type: ignore[arg-type]  # genetics.Arm has them
                        genome=g.genome,
                        seed=trial_seed,
                        source_trial_id=g.trial_id,
                        freeze=(i,),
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
    With a sweep, the 'bestshift' members join `members` when the last sweep trial is
    recorded (`record`), so the generation is complete only once they are done too; the
    choice is a function of the recorded sweep fitness, hence rebuilt identically.
    """

    generations = 1

    def __init__(self, spec: EvaluationSpec) -> None:
        self.spec = spec
        self.generation = 0
        self.members: list[Member] = build_members(spec)
        self.fitness: dict[str, float] = {}
        self.summaries: list[dict[str, Any]] = []
        self.chosen_shift: float | None = None

    @property
    def finished(self) -> bool:
        return self.generation >= 1

    def record(self, key: str, fitness: Any) -> bool:
        recorded = super().record(key, fitness)
        self._confirm()
        return recorded

    def _confirm(self) -> None:
        """Add the best shift's confirmation members once the sweep is complete."""
        if self.chosen_shift is not None or self.finished:
            return
        chosen = best_shift(self.spec, self.fitness)
        if chosen is not None:
            self.chosen_shift = chosen
            self.members = [*self.members, *bestshift_members(self.spec, chosen)]

    def _not_a_member(self, key: str) -> str:
        return f"{key} is not a member of this evaluation"

    def advance(self) -> None:
        if not self.generation_complete:
            raise RuntimeError("the evaluation is not complete")
        summary: dict[str, Any] = {"generation": 0}
        if self.chosen_shift is not None:
            summary["best_shift"] = self.chosen_shift
        for arm in EVAL_ARMS:
            values = [self.fitness[m.key] for m in self.members if m.arm == arm]
            if not values and arm not in EVAL_ARMS[:4]:
                continue  # an arm this plan has not (the first four: always listed)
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
        advance when complete. Returns self. Repeated until nothing new is recorded: members
        that join later (the best shift's) are recorded too."""
        while True:
            new = [
                k for k in sorted(recorded) if k not in self.fitness and self.member(k) is not None
            ]
            if self.finished or not new:
                break
            for key in new:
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
        plan._confirm()
        return plan
