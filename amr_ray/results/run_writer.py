"""The bookkeeping of one run's results store: the manifest, every trial written once, the
generation markers, the live status (status.json). No Ray: the Tune callback that feeds it
is `amr_ray/service/results_callback.py`; tests drive it with plain dicts."""

from __future__ import annotations

import math
import os
import time
from collections.abc import Callable, Mapping
from typing import TYPE_CHECKING, Any

from amr_ray.results.member_id import split_population
from amr_ray.results.schema import STATUS, generation_marker
from amr_ray.results.store import StorageFull, Store
from amr_ray.results.writer import (
    _as_store,
    _json_bytes,
    _member,
    _now,
    _trials_per_generation,
    episode_record,
    plan_populations,
    read_trial_statuses,
    study_populations,
    write_generation_marker,
    write_manifest,
    write_plan,
    write_status,
    write_trial,
)

if TYPE_CHECKING:
    from amr_ray.results.plan import RunPlan


class ResultsWriter:
    """Writes one run's store: manifest, trials once each, markers, throttled status.

    `plan`: the run's `RunPlan` as the driver built it at the start (written as run.json
    once; its sizes count the trials of a generation). Without one (tests with plain dicts)
    the plan is the one `experiment` makes."""

    def __init__(
        self,
        results: Store | str,
        *,
        run_id: str,
        experiment: Mapping[str, Any],
        status_interval_s: float = 2.0,
        clock: Callable[[], float] = time.monotonic,
        plan: RunPlan | None = None,
    ) -> None:
        self.store = _as_store(results)
        self.run_id = run_id
        self.experiment = dict(experiment)
        self.plan = plan
        if plan is not None:
            self.trials_per_generation = int(plan.trials_per_generation or 0)
            self.generations = int(plan.generations or 0)
        else:
            self.trials_per_generation = _trials_per_generation(experiment)
            self.generations = int((experiment.get("ga") or {}).get("generations", 0))
        self.status_interval_s = status_interval_s
        self._clock = clock
        self._last_status = -math.inf
        self._written: dict[str, tuple[int, str]] = {}
        self._complete: set[int] = set()
        self._episodes: dict[str, dict[int, dict[str, Any]]] = {}
        self._running: dict[str, int] = {}  # key -> generation
        self._ended = False  # the driver's experiment loop has ended (done or interrupted)
        # a study: population -> (generations, trials per generation); {} for a single one
        self.populations = (
            plan_populations(plan) if plan is not None else study_populations(experiment)
        )
        self._complete_pop: set[tuple[str, int]] = set()
        self._listed_markers: set[str] | None = None  # during setup: the scan's markers

    def setup(self) -> None:
        """Manifest (kept on resume) and what an earlier driver already wrote."""
        from amr_ray.results.integrity import take

        if self.plan is not None:
            write_plan(self.store, self.plan)
        else:
            write_manifest(self.store, self.run_id, self.experiment)
        # the driver's resume scan when it left one (the files are not read again), and the
        # generation markers it listed (not asked for one by one)
        scan = take(self.store.uri, "writer")
        self._written = read_trial_statuses(self.store, scan)
        self._listed_markers = set(scan.markers) if scan is not None else None
        try:
            for key, (gen, _) in sorted(self._written.items(), key=lambda kv: kv[1][0]):
                self._maybe_complete(gen, self._population(key))
        finally:
            self._listed_markers = None  # markers written from here on are not in it
        self.update_status(force=True)

    def _marker(self, rel: str, write: Callable[[], bool]) -> bool:
        """The marker `rel` is there: found in the setup's listing, or written now, or
        written by someone else meanwhile."""
        if self._listed_markers is not None and rel in self._listed_markers:
            return True
        return write() or self.store.exists(rel)

    def _population(self, key: str) -> str | None:
        """A study member's population (its key's prefix); None in a single-population run."""
        return split_population(key)[0] if self.populations else None

    # trial events -------------------------------------------------------------------------
    def is_written(self, key: str) -> bool:
        return key in self._written

    def on_result(
        self, config: Mapping[str, Any], result: Mapping[str, Any], tune_trial_id: str | None
    ) -> None:
        """A report: remember its episode; on the last report (`trial_done`) write the trial."""
        key = str(_member(config)["key"])
        self._running[key] = int(_member(config)["generation"])
        if result.get("episode") is not None:
            self._episodes.setdefault(key, {})[int(result["episode"])] = episode_record(result)
        if result.get("trial_done"):
            self.finish_trial(config, result, tune_trial_id)

    def on_recover(self, config: Mapping[str, Any], checkpoint_episode: int | None) -> None:
        """A retry resumes from a checkpoint: forget the episodes reported after it."""
        key = str(_member(config)["key"])
        known = self._episodes.get(key, {})
        self._episodes[key] = {
            i: e
            for i, e in known.items()
            if checkpoint_episode is not None and i <= checkpoint_episode
        }

    def finish_trial(
        self,
        config: Mapping[str, Any],
        last: Mapping[str, Any] | None,
        tune_trial_id: str | None,
        *,
        error: str | None = None,
        num_failures: int = 0,
    ) -> bool:
        """Write a finished (or, with `error`, failed) trial once. True if written now."""
        member = _member(config)
        key, gen = str(member["key"]), int(member["generation"])
        self._running.pop(key, None)
        if key in self._written:
            return False
        history = (last or {}).get("history")
        episodes = list(history) if history and error is None else None
        if episodes is None:
            episodes = list(self._episodes.get(key, {}).values())
        wrote = write_trial(
            self.store,
            config,
            last,
            episodes=episodes,
            error=error,
            tune_trial_id=tune_trial_id,
            num_failures=num_failures,
        )
        status = "error" if error is not None else str((last or {}).get("status") or "ok")
        self._written[key] = (gen, status)
        self._episodes.pop(key, None)
        if self._maybe_complete(gen, self._population(key)):
            self.update_status(force=True)
        return wrote

    def _maybe_complete(self, gen: int, population: str | None = None) -> bool:
        if population is not None:
            return self._maybe_complete_population(gen, population)
        if gen in self._complete:
            return False
        n = sum(1 for g, _ in self._written.values() if g == gen)
        if n < self.trials_per_generation:
            return False
        if self._marker(
            generation_marker(gen),
            lambda: write_generation_marker(self.store, gen, self.trials_per_generation),
        ):
            self._complete.add(gen)
            return True
        return False

    def _maybe_complete_population(self, gen: int, population: str) -> bool:
        if (population, gen) in self._complete_pop or population not in self.populations:
            return False
        tpg = self.populations[population][1]
        n = sum(
            1
            for k, (g, _) in self._written.items()
            if g == gen and self._population(k) == population
        )
        if n < tpg:
            return False
        if self._marker(
            generation_marker(gen, population),
            lambda: write_generation_marker(self.store, gen, tpg, population),
        ):
            self._complete_pop.add((population, gen))
            return True
        return False

    def _population_status(self) -> dict[str, dict[str, Any]]:
        """status.json's per-population counts in a study."""
        out: dict[str, dict[str, Any]] = {}
        for name, (generations, tpg) in self.populations.items():
            mine = [v for k, v in self._written.items() if self._population(k) == name]
            statuses = [s for _, s in mine]
            running = [g for k, g in self._running.items() if self._population(k) == name]
            complete = sum(1 for p, _ in self._complete_pop if p == name)
            out[name] = {
                "generations": generations,
                "trials_per_generation": tpg,
                "generation": max([g for g, _ in mine] + running, default=0),
                "generations_complete": complete,
                "done": statuses.count("ok"),
                "failed": len(statuses) - statuses.count("ok"),
                "running": len(running),
                "written": len(statuses),
                "total": generations * tpg,
                "finished": complete >= generations,
            }
        return out

    # status -------------------------------------------------------------------------------
    def set_running(self, running: Mapping[str, int]) -> None:
        """Which members run now ({key: generation}), as the driver sees them."""
        self._running = dict(running)

    def status(self) -> dict[str, Any]:
        statuses = [s for _, s in self._written.values()]
        gens = [g for g, _ in self._written.values()] + list(self._running.values())
        updated, unix = _now()
        finished = self.generations > 0 and len(self._complete) >= self.generations
        pops = self._population_status() if self.populations else None
        if pops is not None:
            finished = all(p["finished"] for p in pops.values())
        state = "finished" if finished else ("stopped" if self._ended else "running")
        status = {
            "run_id": self.run_id,
            "name": self.experiment.get("name"),
            "env_id": self.experiment.get("env"),
            "generations": self.generations,
            "trials_per_generation": self.trials_per_generation,
            "generation": max(gens) if gens else 0,
            "generations_complete": len(self._complete),
            "done": statuses.count("ok"),
            "failed": len(statuses) - statuses.count("ok"),
            "running": len(self._running),
            "written": len(statuses),
            "total": self.generations * self.trials_per_generation,
            "finished": finished,
            "state": state,
            "updated_at": updated,
            "updated_at_unix": unix,
            "pid": os.getpid(),
        }
        if pops is not None:  # a study: the totals over its populations, and each one's
            status["populations"] = pops
            status["total"] = sum(p["total"] for p in pops.values())
            status["generations_complete"] = min(p["generations_complete"] for p in pops.values())
        return status

    def update_status(self, *, force: bool = False) -> bool:
        """Write status.json if forced or `status_interval_s` has passed. True if written."""
        now = self._clock()
        if not force and now - self._last_status < self.status_interval_s:
            return False
        self._last_status = now
        write_status(self.store, self.status())
        return True

    def finish(self) -> None:
        """The experiment loop ended (all done, or interrupted: then `state` is 'stopped')."""
        self._running.clear()
        self._ended = True
        try:
            self.update_status(force=True)
        except StorageFull:
            # a full disk stopped the run: the atomic replace needs blocks the disk lacks,
            # but status.json must not go on saying `running`
            self.store.rewrite_in_place(STATUS, _json_bytes(self.status()))
