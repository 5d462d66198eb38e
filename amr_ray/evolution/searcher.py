"""Ray Tune `Searcher`: a thin adapter over a plan (docs/contracts.md, TEAM contract).

A plan says what to run, generation by generation: `genetics.Evolution` (the GA), a fixed
one-generation evaluate plan, or a study interleaving several populations. Any plan offers
`finished`, `generation`, `members`, `fitness`, `generation_complete`, `member(key)`,
`record(key, fitness) -> bool`, `advance()`, `to_state()` / `from_state()` (JSON), and
optionally `ahead()`: members of a later generation that depend on no fitness (the GA's next
baselines), which may run before the barrier.

`suggest()` hands out the current generation's members one by one (then `ahead()`'s) as the
trial config of docs/contracts.md, returns None while the generation still runs (the
barrier), and `Searcher.FINISHED` once the plan is finished. The completion that completes a
generation advances the plan.

The results store is the source of truth, not Tune's experiment state: every `amr-ray run`
(also `--resume`) builds a fresh Tuner with a fresh searcher, `recorded=` the fitness of every
trial already in the store (by member key). The searcher replays it into the plan
(`replay`): since the plan is deterministic given its config and the recorded fitness, this
rebuilds exactly the members of the interrupted run, and only the members not in the store
are handed out (a re-issued member continues from its own checkpoint file, see
service/checkpoints.py). So there is nothing to reconcile with a restored Tune trial list.

Run it with `num_samples=-1` (Tune stops creating trials once `num_samples` trials exist).
A key's fitness is recorded once: the first completion wins, later ones are ignored.
`set_max_concurrency` is implemented here (Tune's ConcurrencyLimiter is not needed).
"""

from __future__ import annotations

import json
import logging
import math
from collections.abc import Mapping
from typing import Any, Protocol

from ray.tune.search import Searcher

from amr_ray.evolution.genetics import (
    FITNESS_FIELDS,
    GENOME_SIZES,
    Evolution,
    Member,
    fitness_of,
)

logger = logging.getLogger(__name__)

STATE_VERSION = 2

# ga.fitness -> the field of a trial's result (and column of trials/) that holds it
MEASURE_FIELDS = FITNESS_FIELDS  # ga.fitness -> the result field it selects on


class Plan(Protocol):
    finished: bool
    generation: int
    members: list[Member]
    fitness: dict[str, float]
    generation_complete: bool

    def member(self, key: str) -> Member | None: ...
    def record(self, key: str, fitness: Any) -> bool: ...
    def advance(self) -> None: ...
    def to_state(self) -> dict[str, Any]: ...


def _key_of(result: Mapping[str, Any] | None) -> str | None:
    """The member key a trial's (flattened) result names, if any."""
    if not result:
        return None
    key = result.get("key", result.get("config/member/key"))
    return key if isinstance(key, str) else None


def trial_fitness(result: Mapping[str, Any] | None, error: bool, measure: str = "score") -> float:
    """The GA fitness of a completed trial: -inf unless it finished cleanly.

    Clean: no error, a result with status "ok", not stopped early (trial_done not False),
    and a finite value of the measure (`ga.fitness`: score -> `fitness`).
    """
    if error or not result or result.get("status") != "ok":
        return -math.inf
    if result.get("trial_done", True) is False:
        return -math.inf
    return fitness_of(result, measure)


def ahead_of(plan: Any) -> list[Member]:
    get = getattr(plan, "ahead", None)
    return list(get()) if callable(get) else []


def replay(plan: Any, recorded: Mapping[str, float]) -> int:
    """Record into `plan` every recorded fitness it can take, advancing through complete
    generations; stops at the first generation with a member not in `recorded`.
    Returns how many records were applied. A record may add members to the open generation
    (an evaluation's best-shift confirmation), so a generation is scanned until nothing new
    is recorded."""
    n = 0
    while not plan.finished:
        applied = 0
        for m in [*plan.members, *ahead_of(plan)]:
            if m.key in recorded and m.key not in plan.fitness:
                applied += bool(plan.record(m.key, recorded[m.key]))
        n += applied
        if plan.generation_complete:
            plan.advance()
        elif not applied:
            break
    return n


class PlanSearcher(Searcher):
    """Hands out a plan's members as Tune trials, generation by generation."""

    def __init__(
        self,
        plan: Any,
        run_id: str,
        *,
        recorded: Mapping[str, float] | None = None,
        measure: str = "score",
        metric: str = "fitness",
        mode: str = "max",
    ) -> None:
        super().__init__(metric=metric, mode=mode)
        self._plan = plan
        self._run_id = run_id
        self._measure = measure
        self._recorded = dict(recorded or {})  # fitness of trials in the store, by key
        self._trial_keys: dict[str, str] = {}  # trial id -> key
        self._running: dict[str, str] = {}  # key -> trial id, issued and not completed
        self._max_concurrent: int | None = None
        self.replayed = replay(self._plan, self._recorded)

    # --- Tune hooks -------------------------------------------------------------------

    def suggest(self, trial_id: str) -> dict[str, Any] | str | None:
        if self._plan.finished:
            return Searcher.FINISHED
        if self._max_concurrent is not None and len(self._running) >= self._max_concurrent:
            return None
        member = self._next_member()
        if member is None:
            return None  # barrier: the generation is still running
        self._trial_keys[trial_id] = member.key
        self._running[member.key] = trial_id
        return {"run_id": self._run_id, "member": member.to_dict()}

    def on_trial_complete(
        self, trial_id: str, result: dict[str, Any] | None = None, error: bool = False
    ) -> None:
        plan = self._plan
        key = self._trial_keys.pop(trial_id, None) or _key_of(result)
        if key is None or plan.finished or plan.member(key) is None or key in plan.fitness:
            logger.debug("ignoring completion of trial %s (key %s)", trial_id, key)
            return
        if self._running.get(key) not in (None, trial_id):
            return  # not the copy we are waiting for
        self._running.pop(key, None)
        plan.record(key, trial_fitness(result, error, self._measure))
        if plan.generation_complete:
            plan.advance()
            replay(plan, self._recorded)  # members of the new generation already stored

    def set_max_concurrency(self, max_concurrent: int) -> bool:
        self._max_concurrent = max_concurrent
        return True

    def _next_member(self) -> Member | None:
        plan = self._plan
        busy = plan.fitness.keys() | self._running.keys()
        pick = getattr(plan, "next_member", None)  # a study's fair order across populations
        if callable(pick):
            return pick(busy)
        return next(
            (m for m in [*plan.members, *ahead_of(plan)] if m.key not in busy),
            None,
        )

    # --- state ------------------------------------------------------------------------

    def get_state(self) -> dict[str, Any]:
        return {
            "version": STATE_VERSION,
            "plan_type": type(self._plan).__name__,
            "run_id": self._run_id,
            "measure": self._measure,
            "plan": self._plan.to_state(),
            "running": dict(sorted(self._running.items())),
        }

    def set_state(self, state: Mapping[str, Any]) -> None:
        """Restore a saved state (JSON). In-flight members are handed out again."""
        if state.get("version") != STATE_VERSION:
            raise ValueError(
                f"searcher state version {state.get('version')!r} not supported "
                f"(expected {STATE_VERSION})"
            )
        if state.get("plan_type") != type(self._plan).__name__:
            raise ValueError(
                f"searcher state is for a {state.get('plan_type')!r} plan, "
                f"not {type(self._plan).__name__!r}"
            )
        self._run_id = str(state["run_id"])
        self._measure = str(state["measure"])
        self._plan = type(self._plan).from_state(state["plan"])
        self._trial_keys = {}
        self._running = {}

    def save(self, checkpoint_path: str) -> None:
        with open(checkpoint_path, "w") as f:
            json.dump(self.get_state(), f, allow_nan=False)

    def restore(self, checkpoint_path: str) -> None:
        with open(checkpoint_path) as f:
            self.set_state(json.load(f))

    # --- progress ---------------------------------------------------------------------

    @property
    def plan(self) -> Any:
        return self._plan

    @property
    def run_id(self) -> str:
        return self._run_id

    def state_summary(self) -> dict[str, Any]:
        plan = self._plan
        recorded = plan.fitness.values()
        return {
            "generation": plan.generation,
            "finished": plan.finished,
            "members": len(plan.members),
            "issued": len(plan.fitness.keys() | self._running.keys()),
            "running": len(self._running),
            "completed": len(plan.fitness),
            "failed": sum(1 for v in recorded if not math.isfinite(v)),
        }


class EvolutionSearcher(PlanSearcher):
    """A PlanSearcher over `genetics.Evolution` built from an experiment config."""

    def __init__(
        self,
        experiment: Any,
        run_id: str,
        *,
        recorded: Mapping[str, float] | None = None,
        metric: str = "fitness",
        mode: str = "max",
    ) -> None:
        from amr_ray.config import ExperimentConfig, from_dict

        cfg = (
            experiment if isinstance(experiment, ExperimentConfig) else from_dict(dict(experiment))
        )
        measure = str(getattr(cfg.ga, "fitness", "score"))  # one per study (config.py)
        plan: Any = Evolution(cfg.ga, cfg.seed, GENOME_SIZES[cfg.amr.kind])
        if cfg.is_study:  # several populations, interleaved (evolution/study.py)
            from amr_ray.evolution.study import Study

            plan = Study.from_config(cfg)
        super().__init__(
            plan,
            run_id,
            recorded=recorded,
            measure=measure,
            metric=metric,
            mode=mode,
        )

    @property
    def evolution(self) -> Any:
        """The plan: an Evolution, or a Study for a config with `populations`."""
        return self._plan
