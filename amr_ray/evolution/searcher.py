"""Ray Tune `Searcher` adapter over `genetics.Evolution` (SPEC §3, docs/contracts.md).

`suggest()` hands out the current generation's members one by one (AMR members, then the
baselines) as the trial config of docs/contracts.md, returns None while the generation
still runs (the barrier), and `Searcher.FINISHED` after the last generation. The last
completion of a generation breeds the next one. The state is JSON (`save`/`restore`).

Run it with `num_samples=-1` (Tune stops creating trials once `num_samples` trials exist,
and re-issued members count) and attach `searcher.observer()` to `RunConfig(callbacks=...)`.

What Ray Tune 2.61 does on a driver restart (read from tune_controller.py, search_generator.py,
tuner_internal.py) and why the design below follows from it:

* The experiment state (trial list) and this searcher's state are written by the same
  `TuneController.save_to_dir` call, a few lines apart, then synced to storage. Normally
  they agree; a kill between the two writes or during the sync leaves one older than the
  other.
* On resume, Tune restores the trial list and calls `restore()` here before the first step.
  Unfinished trials (PENDING/RUNNING/PAUSED) come back as PENDING with the SAME trial id
  (`ResumeConfig.unfinished=RESUME`, the default), or with a NEW id and the same config
  (RESTART); finished and errored ones are skipped by default (SKIP) and never report again.
  Tune never tells a searcher which trials it restored.
* `on_trial_complete` is called before a trial's status turns TERMINATED/ERROR, with
  `result = flatten_dict(trial.last_result)`, or with `result=None, error=True` once the
  retries (`max_failures`) are used up.

So a member that was in flight at save time may come back with its old trial id, come back
under a new id, or never come back. The searcher handles all three without hanging and
without recording a key twice:

1. A key's fitness is recorded ONCE: the first completion with status "ok" wins, whatever
   trial it came from (also a trial id we do not know, if its result names the key: Tune
   puts the member key into every report). Later reports for the key are ignored.
2. After `restore()` every in-flight key is "unconfirmed". `observer()` is a Tune
   Callback whose `on_step_begin(trials=...)` gives us Tune's trial list; it runs at the
   start of every step, after the restore and before Tune asks for new trials. At the next
   `suggest()` each unconfirmed key is resolved against it: held by a live (not finished)
   Tune trial -> adopt that trial id, do not re-issue; not held -> the trial was lost,
   hand the key out again. Live trials for keys we never issued (our state was the older
   one) are adopted too, so nothing runs twice. This runs once per restore, so a trial
   suggested in the current step (not yet in Tune's list) is never mistaken for lost.
3. Without the observer there is no way to know, so unconfirmed keys are re-issued as soon
   as nothing fresh is left to hand out (never hangs; a restored copy may then run twice,
   rule 1 keeps the count right).
4. A failed completion records -inf only if no other confirmed copy of the key is still
   running, so a stale copy failing cannot pre-empt the copy that was re-issued.

`set_max_concurrency` is implemented here (Tune's ConcurrencyLimiter would otherwise keep
lost trial ids as "live" forever after a restore and drop completions of unknown ids).
"""

from __future__ import annotations

import json
import logging
import math
from collections.abc import Iterable, Mapping
from typing import Any

from ray.tune import Callback
from ray.tune.search import Searcher

from amr_ray.config import ExperimentConfig, from_dict, to_dict
from amr_ray.evolution.genetics import Evolution, fitness_of

logger = logging.getLogger(__name__)

STATE_VERSION = 1
_LIVE = ("PENDING", "RUNNING", "PAUSED")  # Trial statuses that will still report


def _key_of(result: Mapping[str, Any] | None) -> str | None:
    """The member key a trial's (flattened) result names, if any."""
    if not result:
        return None
    key = result.get("key", result.get("config/member/key"))
    return key if isinstance(key, str) else None


def trial_fitness(result: Mapping[str, Any] | None, error: bool, measure: str = "score") -> float:
    """The GA fitness of a completed trial: -inf unless it finished cleanly.

    Clean: no error, a result with status "ok", not stopped early (trial_done not False),
    and a finite `fitness`.
    """
    if error or not result or result.get("status") != "ok":
        return -math.inf
    if result.get("trial_done", True) is False:
        return -math.inf
    return fitness_of(result, measure)  # ga.fitness: score, eval_final or eval_auc


class EvolutionSearcher(Searcher):
    """Hands out GA members as Tune trials, generation by generation."""

    def __init__(
        self,
        experiment: ExperimentConfig | Mapping[str, Any],
        run_id: str,
        metric: str = "fitness",
        mode: str = "max",
    ) -> None:
        super().__init__(metric=metric, mode=mode)
        cfg = (
            experiment if isinstance(experiment, ExperimentConfig) else from_dict(dict(experiment))
        )
        self._experiment: dict[str, Any] = to_dict(cfg)
        self._run_id = run_id
        self._evolution = Evolution(cfg.ga, cfg.seed)
        self._trial_keys: dict[str, str] = {}  # trial id -> key, current generation
        self._running: dict[str, set[str]] = {}  # key -> confirmed in-flight trial ids
        self._unconfirmed: dict[str, set[str]] = {}  # key -> trial ids in flight at save
        self._tune_trials: list[tuple[str, str | None, bool]] | None = None  # id, key, live
        self._max_concurrent: int | None = None
        self._warned_blind = False

    # --- Tune hooks -------------------------------------------------------------------

    def suggest(self, trial_id: str) -> dict[str, Any] | str | None:
        evo = self._evolution
        if evo.finished:
            return Searcher.FINISHED
        if self._unconfirmed and self._tune_trials is not None:
            self._reconcile(self._tune_trials)
        if self._max_concurrent is not None and len(self._running) >= self._max_concurrent:
            return None
        key = self._next_key()
        if key is None:
            return None  # barrier: the generation is still running
        self._unconfirmed.pop(key, None)  # old copies stay in _trial_keys: first ok wins
        self._trial_keys[trial_id] = key
        self._running.setdefault(key, set()).add(trial_id)
        member = evo.member(key)
        assert member is not None
        return {"experiment": self._experiment, "run_id": self._run_id, "member": member.to_dict()}

    def on_trial_complete(
        self, trial_id: str, result: dict[str, Any] | None = None, error: bool = False
    ) -> None:
        evo = self._evolution
        key = self._trial_keys.get(trial_id) or _key_of(result)
        if key is None or evo.member(key) is None or key in evo.fitness:
            logger.debug("ignoring completion of trial %s (key %s)", trial_id, key)
            return
        for ids in (self._running, self._unconfirmed):
            if key in ids:
                ids[key].discard(trial_id)
                if not ids[key]:
                    del ids[key]
        fitness = trial_fitness(result, error, self._experiment["ga"].get("fitness", "score"))
        if not math.isfinite(fitness) and key in self._running:
            return  # another confirmed copy of this member is still running
        self._running.pop(key, None)
        self._unconfirmed.pop(key, None)
        evo.record(key, fitness)
        if evo.generation_complete:
            evo.advance()
            self._trial_keys.clear()
            self._running.clear()
            self._unconfirmed.clear()

    def set_max_concurrency(self, max_concurrent: int) -> bool:
        self._max_concurrent = max_concurrent
        return True

    # --- Tune's view of the trials -----------------------------------------------------

    def observe_trials(self, trials: Iterable[Any]) -> None:
        """Take note of Tune's trial list (objects with trial_id, config, status).

        Only needed after a restore, while in-flight keys are unconfirmed.
        """
        if not self._unconfirmed:
            return
        view = []
        for t in trials:
            member = (getattr(t, "config", None) or {}).get("member") or {}
            key = member.get("key") if isinstance(member, dict) else None
            view.append((str(t.trial_id), key, getattr(t, "status", None) in _LIVE))
        self._tune_trials = view

    def observer(self) -> SearcherObserver:
        """The Tune Callback to pass in RunConfig(callbacks=[...]) alongside this searcher."""
        return SearcherObserver(self)

    def _reconcile(self, view: list[tuple[str, str | None, bool]]) -> None:
        evo = self._evolution
        for trial_id, key, live in view:
            if live and key is not None and evo.member(key) is not None and key not in evo.fitness:
                self._trial_keys[trial_id] = key
                self._running.setdefault(key, set()).add(trial_id)
        lost = [k for k in self._unconfirmed if k not in self._running]
        if lost:
            logger.warning("re-issuing %d member(s) lost in the restart: %s", len(lost), lost)
        self._unconfirmed.clear()  # adopted keys are running, lost ones are unissued again

    def _next_key(self) -> str | None:
        evo = self._evolution
        busy = evo.fitness.keys() | self._running.keys() | self._unconfirmed.keys()
        fresh = next((m.key for m in evo.members if m.key not in busy), None)
        if fresh is not None or not self._unconfirmed:
            return fresh
        # No view of Tune's trials after a restore: re-issue rather than wait forever.
        if not self._warned_blind:
            logger.warning(
                "no trial list from Tune (attach EvolutionSearcher.observer()): "
                "re-issuing members that were in flight at the restart"
            )
            self._warned_blind = True
        return next(iter(self._unconfirmed))

    # --- state ------------------------------------------------------------------------

    def get_state(self) -> dict[str, Any]:
        in_flight: dict[str, set[str]] = {}
        for ids in (self._running, self._unconfirmed):
            for key, tids in ids.items():
                in_flight.setdefault(key, set()).update(tids)
        return {
            "version": STATE_VERSION,
            "run_id": self._run_id,
            "experiment": self._experiment,
            "evolution": self._evolution.to_state(),
            "trial_keys": dict(self._trial_keys),
            "in_flight": {k: sorted(v) for k, v in sorted(in_flight.items())},
        }

    def set_state(self, state: Mapping[str, Any]) -> None:
        if state.get("version") != STATE_VERSION:
            raise ValueError(f"searcher state version {state.get('version')!r} not supported")
        self._run_id = str(state["run_id"])
        self._experiment = dict(state["experiment"])
        self._evolution = Evolution.from_state(state["evolution"])
        self._trial_keys = dict(state["trial_keys"])
        self._running = {}
        self._unconfirmed = {k: set(v) for k, v in state["in_flight"].items()}
        self._tune_trials = None  # only a trial list seen after this restore counts
        self._warned_blind = False

    def save(self, checkpoint_path: str) -> None:
        with open(checkpoint_path, "w") as f:
            json.dump(self.get_state(), f, allow_nan=False)

    def restore(self, checkpoint_path: str) -> None:
        with open(checkpoint_path) as f:
            self.set_state(json.load(f))

    # --- progress ---------------------------------------------------------------------

    @property
    def evolution(self) -> Evolution:
        return self._evolution

    @property
    def run_id(self) -> str:
        return self._run_id

    def state_summary(self) -> dict[str, Any]:
        evo = self._evolution
        recorded = evo.fitness.values()
        return {
            "generation": evo.generation,
            "generations": evo.ga.generations,
            "finished": evo.finished,
            "members": len(evo.members),
            "issued": len(evo.fitness.keys() | self._running.keys() | self._unconfirmed.keys()),
            "running": len(self._running) + len(self._unconfirmed),
            "completed": len(evo.fitness),
            "failed": sum(1 for v in recorded if not math.isfinite(v)),
            "generations_done": evo.summaries,
        }


class SearcherObserver(Callback):
    """Feeds Tune's trial list to an EvolutionSearcher at the start of every step."""

    def __init__(self, searcher: EvolutionSearcher) -> None:
        self._searcher = searcher

    def on_step_begin(self, iteration: int, trials: list[Any], **info: Any) -> None:
        self._searcher.observe_trials(trials)
