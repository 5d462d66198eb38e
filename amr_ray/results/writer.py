"""Driver-side writer of the results store (SPEC §4, docs/contracts.md).

Two layers:
- plain functions (`trial_row`, `episode_rows`, `write_trial`, `write_manifest`,
  `write_generation_marker`, `write_status`) that turn a Tune trial's config and reports into
  Parquet files; tests feed them real trial records without Ray;
- `ResultsWriter`, the bookkeeping of one run (what is written, what runs, live status), and
  `ResultsCallback`, a thin `ray.tune.Callback` adapter over it.

Every trial is written exactly once: the episodes, evaluations and agents files first, then
the one-row trials file (the "commit"), all write-once, so crashes, retries and resumes never
duplicate a trial.
Non-finite floats (NaN losses before learning starts, a diverged return) are stored as null.
"""

from __future__ import annotations

import io
import json
import logging
import math
import os
import re
import time
from collections.abc import Callable, Mapping, Sequence
from datetime import UTC, datetime
from typing import Any

import pyarrow as pa
import pyarrow.parquet as pq
from ray.tune import Callback

from amr_ray.learner.measures import eval_auc, eval_final
from amr_ray.results.schema import (
    AGENTS_SCHEMA,
    EPISODE_RECORD_FIELDS,
    EPISODES_SCHEMA,
    EVALUATIONS_SCHEMA,
    RUN_MANIFEST,
    SCHEMA_VERSION,
    STATUS,
    TRIALS,
    TRIALS_SCHEMA,
    agents_file,
    episodes_file,
    evaluations_file,
    generation_marker,
    generation_of,
    partition_dir,
    trial_file,
)
from amr_ray.results.store import Store

log = logging.getLogger(__name__)

_ERROR_MAX_CHARS = 2000
_ANSI = re.compile(r"\x1b\[[0-9;]*[A-Za-z]")
_WRITE_ATTEMPTS = 3


# -- rows ------------------------------------------------------------------------------------
def _float(x: Any) -> float | None:
    try:
        v = float(x)
    except (TypeError, ValueError):
        return None
    return v if math.isfinite(v) else None


def _int(x: Any) -> int | None:
    try:
        return None if x is None else int(x)
    except (TypeError, ValueError):
        return None


def _str(x: Any) -> str | None:
    return None if x is None else str(x)


def episode_record(report: Mapping[str, Any]) -> dict[str, Any]:
    """The episode fields of one per-episode report (its `episode_wall_s` is `wall_s`)."""
    rec = {k: report.get(k) for k in EPISODE_RECORD_FIELDS}
    if rec["wall_s"] is None:
        rec["wall_s"] = report.get("episode_wall_s")
    return rec


def _member(config: Mapping[str, Any]) -> Mapping[str, Any]:
    member = config.get("member")
    if not isinstance(member, Mapping) or "key" not in member:
        raise ValueError("trial config has no 'member' with a 'key' (docs/contracts.md)")
    return member


def _ids(config: Mapping[str, Any], tune_trial_id: str | None) -> dict[str, Any]:
    m = _member(config)
    return {
        "run_id": _str(config.get("run_id")),
        "trial_id": str(m["key"]),
        "generation": int(m["generation"]),
        "member": int(m["member"]),
        "arm": str(m["arm"]),
        "tune_trial_id": tune_trial_id,
        "schema_version": SCHEMA_VERSION,
    }


def _sorted_episodes(episodes: Sequence[Mapping[str, Any]]) -> list[Mapping[str, Any]]:
    by_index = {int(e["episode"]): e for e in episodes if e.get("episode") is not None}
    return [by_index[i] for i in sorted(by_index)]


def episode_rows(
    config: Mapping[str, Any],
    episodes: Sequence[Mapping[str, Any]],
    *,
    tune_trial_id: str | None = None,
) -> list[dict[str, Any]]:
    """episodes/ rows for one trial: the ids plus each history record, by episode index."""
    ids = _ids(config, tune_trial_id)
    rows = []
    for e in _sorted_episodes(episodes):
        rows.append(
            {
                **ids,
                "episode": int(e["episode"]),
                "return": _float(e.get("return")),
                "augmented_return": _float(e.get("augmented_return")),
                "steps": _int(e.get("steps")),
                "noise_sigma": _float(e.get("noise_sigma")),
                "mean_abs_aug": _float(e.get("mean_abs_aug")),
                "critic_loss": _float(e.get("critic_loss")),
                "actor_loss": _float(e.get("actor_loss")),
                "wall_s": _float(e.get("wall_s", e.get("episode_wall_s"))),
            }
        )
    return rows


def _sorted_evaluations(evaluations: Sequence[Mapping[str, Any]]) -> list[Mapping[str, Any]]:
    by_index = {
        (int(e["eval_index"]), int(e["eval_episode"])): e
        for e in evaluations
        if e.get("eval_index") is not None and e.get("eval_episode") is not None
    }
    return [by_index[i] for i in sorted(by_index)]


def evaluation_rows(
    config: Mapping[str, Any], evaluations: Sequence[Mapping[str, Any]]
) -> list[dict[str, Any]]:
    """evaluations/ rows for one trial: the ids plus each evaluation record, in order."""
    ids = {k: v for k, v in _ids(config, None).items() if k != "tune_trial_id"}
    return [
        {
            **ids,
            "eval_index": int(e["eval_index"]),
            "after_episode": _int(e.get("after_episode")),
            "eval_episode": int(e["eval_episode"]),
            "env_seed": _int(e.get("env_seed")),
            "return": _float(e.get("return")),
            "steps": _int(e.get("steps")),
        }
        for e in _sorted_evaluations(evaluations)
    ]


def _floats(x: Any) -> list[float] | None:
    return None if x is None else [float(v) for v in x]


def _reward_shift(member: Mapping[str, Any]) -> float | None:
    return _float(member.get("reward_shift")) if member.get("arm") == "shift" else None


def agent_row(config: Mapping[str, Any], actor: Mapping[str, Any] | None) -> dict[str, Any]:
    """The agents/ row of one trial: its final actor (null fields when none was reported)."""
    ids = {k: v for k, v in _ids(config, None).items() if k != "tune_trial_id"}
    m = _member(config)
    experiment = config.get("experiment") or {}
    actor = actor or {}
    return {
        **ids,
        "env_id": _str(experiment.get("env")),
        "obs_dim": _int(actor.get("obs_dim")),
        "act_dim": _int(actor.get("act_dim")),
        "actor_hidden": _int(actor.get("actor_hidden")),
        "action_low": _floats(actor.get("action_low")),
        "action_high": _floats(actor.get("action_high")),
        "actor": _floats(actor.get("actor")),
        "genome": _floats(m.get("genome")),
        "beta": _float((experiment.get("amr") or {}).get("beta")),
        "reward_shift": _reward_shift(m),
    }


def trial_row(
    config: Mapping[str, Any],
    last: Mapping[str, Any] | None,
    episodes: Sequence[Mapping[str, Any]],
    *,
    status: str,
    error: str | None = None,
    tune_trial_id: str | None = None,
    num_failures: int = 0,
    evaluations: Sequence[Mapping[str, Any]] = (),
) -> dict[str, Any]:
    """The trials/ row of one trial.

    `fitness` is the sum of raw returns over `episodes` (contracts: over `history`), and
    `eval_final`/`eval_auc` come from `evaluations` (learner/measures.py, the same bits the
    trial reported); for an errored trial all three are null. `wall_s` is Tune's
    `time_total_s` when reported.
    """
    if status not in ("ok", "error", "nan"):
        raise ValueError(f"status must be ok, error or nan, got {status!r}")
    last = last or {}
    m = _member(config)
    eps = _sorted_episodes(episodes)
    experiment = config.get("experiment") or {}
    genome = m.get("genome")

    def total(field: str) -> float | None:
        if status == "error":
            return None
        if eps:
            return _float(math.fsum(float(e.get(field) or 0.0) for e in eps))
        return _float(last.get("fitness" if field == "return" else "augmented_fitness"))

    # Tune's time_total_s adds up across restores; the trial's own clocks are fallbacks
    wall = next(
        (
            w
            for k in ("time_total_s", "trial_wall_s", "learner_s")
            if (w := _float(last.get(k))) is not None
        ),
        None,
    )
    return {
        **_ids(config, tune_trial_id),
        "env_id": _str(experiment.get("env", last.get("env_id"))),
        "seed": _int(m.get("seed")),
        "genome": None if genome is None else [float(g) for g in genome],
        "parent_ids": [str(p) for p in (m.get("parent_ids") or [])],
        "mutated_genes": _int(m.get("mutated_genes")),
        "fitness": total("return"),
        "augmented_fitness": total("augmented_return"),
        "episodes": len(eps),
        "env_steps": _int(last.get("env_steps")),
        "status": status,
        "error": error,
        "wall_s": wall,
        "node_id": _str(last.get("node_id")),
        "learner_s": _float(last.get("learner_s")),
        "peak_rss_mb": _float(last.get("peak_rss_mb")),
        "started_at": _float(last.get("trial_started_at")),
        "ended_at": _float(last.get("reported_at")),
        "num_failures": int(num_failures),
        "eval_final": None if status == "error" else _float(eval_final(evaluations)),
        "eval_auc": None if status == "error" else _float(eval_auc(evaluations)),
        "population": str(m.get("population") or experiment.get("name") or ""),
        "source_run_id": _str(m.get("source_run_id")),
        "source_trial_id": _str(m.get("source_trial_id")),
        "reward_shift": _reward_shift(m),
    }


def _parquet_bytes(rows: list[dict[str, Any]], schema: pa.Schema) -> bytes:
    table = pa.Table.from_pylist(rows, schema=schema)
    buf = io.BytesIO()
    pq.write_table(table, buf, compression="zstd")
    return buf.getvalue()


def _retry(fn: Callable[[], Any]) -> Any:
    for attempt in range(_WRITE_ATTEMPTS):
        try:
            return fn()
        except OSError:
            if attempt == _WRITE_ATTEMPTS - 1:
                raise
            log.warning("results write failed, retrying", exc_info=True)
            time.sleep(0.5 * (attempt + 1))
    return None


def _as_store(results: Store | str) -> Store:
    return results if isinstance(results, Store) else Store.open(results)


# -- plain writers ---------------------------------------------------------------------------
def write_trial(
    results: Store | str,
    config: Mapping[str, Any],
    last: Mapping[str, Any] | None = None,
    *,
    episodes: Sequence[Mapping[str, Any]] | None = None,
    status: str | None = None,
    error: str | None = None,
    tune_trial_id: str | None = None,
    num_failures: int = 0,
    evaluations: Sequence[Mapping[str, Any]] | None = None,
    actor: Mapping[str, Any] | None = None,
) -> bool:
    """Write one trial (episodes, evaluations and agents files, then the trials row), each
    once. True if the row was new.

    `config` is the Tune trial's config (with `member`, `run_id`, `experiment`); `last` its
    last report. `episodes` defaults to `last["history"]`, `evaluations` to
    `last["evaluations"]`, `actor` to `last["actor"]`. `status` defaults to 'error' when
    `error` is given, else the report's status ('ok' | 'nan').
    """
    store = _as_store(results)
    member = _member(config)
    key, gen = str(member["key"]), int(member["generation"])
    if store.exists(trial_file(gen, key)):
        return False
    if episodes is None:
        episodes = list((last or {}).get("history") or [])
    final = (last or {}) if error is None else {}  # a failed trial has no final evaluations
    if evaluations is None:
        evaluations = list(final.get("evaluations") or [])
    if actor is None:
        actor = final.get("actor")
    if status is None:
        status = "error" if error is not None else str((last or {}).get("status") or "ok")
    ep_rows = episode_rows(config, episodes, tune_trial_id=tune_trial_id)
    row = trial_row(
        config,
        last,
        episodes,
        status=status,
        error=error,
        tune_trial_id=tune_trial_id,
        num_failures=num_failures,
        evaluations=evaluations,
    )
    ep_data = _parquet_bytes(ep_rows, EPISODES_SCHEMA)
    _retry(lambda: store.write_once(episodes_file(gen, key), ep_data))
    ev_data = _parquet_bytes(evaluation_rows(config, evaluations), EVALUATIONS_SCHEMA)
    _retry(lambda: store.write_once(evaluations_file(gen, key), ev_data))
    ag_data = _parquet_bytes([agent_row(config, actor)], AGENTS_SCHEMA)
    _retry(lambda: store.write_once(agents_file(gen, key), ag_data))
    row_data = _parquet_bytes([row], TRIALS_SCHEMA)
    return bool(_retry(lambda: store.write_once(trial_file(gen, key), row_data)))


def _now() -> tuple[str, float]:
    t = time.time()
    return datetime.fromtimestamp(t, UTC).isoformat(timespec="seconds"), t


def _json_bytes(obj: Mapping[str, Any]) -> bytes:
    return (json.dumps(obj, indent=2, sort_keys=True, allow_nan=False) + "\n").encode()


def write_manifest(results: Store | str, run_id: str, experiment: Mapping[str, Any]) -> bool:
    """run.json, written once (a resumed run keeps the first manifest)."""
    store = _as_store(results)
    ga = experiment.get("ga") or {}
    created, _ = _now()
    manifest = {
        "run_id": run_id,
        "name": experiment.get("name"),
        "env_id": experiment.get("env"),
        "generations": ga.get("generations"),
        "population": ga.get("population"),
        "baseline_per_generation": ga.get("baseline_per_generation"),
        "trials_per_generation": _trials_per_generation(experiment),
        "schema_version": SCHEMA_VERSION,
        "created_at": created,
        "config": dict(experiment),
    }
    return bool(_retry(lambda: store.write_once(RUN_MANIFEST, _json_bytes(manifest))))


def _trials_per_generation(experiment: Mapping[str, Any]) -> int:
    ga = experiment.get("ga") or {}
    return int(ga.get("population", 10)) + int(ga.get("baseline_per_generation", 2))


def read_trial_statuses(results: Store | str) -> dict[str, tuple[int, str]]:
    """{key: (generation, status)} of every trial row in the store."""
    store = _as_store(results)
    out: dict[str, tuple[int, str]] = {}
    for rel in store.list_files(TRIALS, ".parquet"):
        key = rel.rsplit("/", 1)[-1].removesuffix(".parquet")
        t = pq.read_table(store.path(rel), filesystem=store.fs, columns=["status"])
        status = t.column("status")[0].as_py() if t.num_rows else "error"
        out[key] = (generation_of(rel) or 0, str(status))
    return out


def write_generation_marker(
    results: Store | str, generation: int, trials_per_generation: int
) -> bool:
    """generations/generation=N.json once all P+B trials of N are written. True if new."""
    store = _as_store(results)
    if store.exists(generation_marker(generation)):
        return False
    files = store.list_files(partition_dir(TRIALS, generation), ".parquet")
    if len(files) < trials_per_generation:
        return False
    rows = []
    for rel in files:
        t = pq.read_table(
            store.path(rel), filesystem=store.fs, columns=["arm", "status", "fitness"]
        )
        rows.extend(t.to_pylist())
    ok = [r for r in rows if r["status"] == "ok" and r["fitness"] is not None]
    amr = [r["fitness"] for r in ok if r["arm"] == "amr"]
    base = [r["fitness"] for r in ok if r["arm"] == "baseline"]
    done_at, _ = _now()
    marker = {
        "generation": int(generation),
        "trials": len(rows),
        "ok": len(ok),
        "failed": len(rows) - len(ok),
        "amr_mean": math.fsum(amr) / len(amr) if amr else None,
        "amr_best": max(amr) if amr else None,
        "baseline_mean": math.fsum(base) / len(base) if base else None,
        "completed_at": done_at,
        "schema_version": SCHEMA_VERSION,
    }
    data = _json_bytes(marker)
    return bool(_retry(lambda: store.write_once(generation_marker(generation), data)))


def write_status(results: Store | str, status: Mapping[str, Any]) -> None:
    """status.json (overwritten; atomically replaced on local disk)."""
    store = _as_store(results)
    _retry(lambda: store.overwrite(STATUS, _json_bytes(status)))


# -- one run's bookkeeping -------------------------------------------------------------------
class ResultsWriter:
    """Writes one run's store: manifest, trials once each, markers, throttled status."""

    def __init__(
        self,
        results: Store | str,
        *,
        run_id: str,
        experiment: Mapping[str, Any],
        status_interval_s: float = 2.0,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.store = _as_store(results)
        self.run_id = run_id
        self.experiment = dict(experiment)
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

    def setup(self) -> None:
        """Manifest (kept on resume) and what an earlier driver already wrote."""
        write_manifest(self.store, self.run_id, self.experiment)
        self._written = read_trial_statuses(self.store)
        for gen in sorted({g for g, _ in self._written.values()}):
            self._maybe_complete(gen)
        self.update_status(force=True)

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
        if self._maybe_complete(gen):
            self.update_status(force=True)
        return wrote

    def _maybe_complete(self, gen: int) -> bool:
        if gen in self._complete:
            return False
        n = sum(1 for g, _ in self._written.values() if g == gen)
        if n < self.trials_per_generation:
            return False
        if write_generation_marker(self.store, gen, self.trials_per_generation) or (
            self.store.exists(generation_marker(gen))
        ):
            self._complete.add(gen)
            return True
        return False

    # status -------------------------------------------------------------------------------
    def set_running(self, running: Mapping[str, int]) -> None:
        """Which members run now ({key: generation}), as the driver sees them."""
        self._running = dict(running)

    def status(self) -> dict[str, Any]:
        statuses = [s for _, s in self._written.values()]
        gens = [g for g, _ in self._written.values()] + list(self._running.values())
        updated, unix = _now()
        finished = self.generations > 0 and len(self._complete) >= self.generations
        state = "finished" if finished else ("stopped" if self._ended else "running")
        return {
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
        self.update_status(force=True)


# -- Tune adapter ----------------------------------------------------------------------------
def _error_text(trial: Any) -> str:
    text: str | None = None
    path = getattr(trial, "error_file", None)
    if path and os.path.exists(path):
        with open(path, errors="replace") as f:
            text = f.read()
    if not text:
        try:
            got = trial.get_error()
            text = str(got) if got else None
        except Exception:
            text = None
    if not text:
        return f"trial failed after {getattr(trial, 'num_failures', 0)} failure(s)"
    last = _ANSI.sub("", text.rsplit("Failure # ", 1)[-1]).strip()
    return last[-_ERROR_MAX_CHARS:]


def _checkpoint_episode(trial: Any) -> int | None:
    result = getattr(trial, "latest_checkpoint_result", None)
    metrics = getattr(result, "metrics", None) or {}
    return _int(metrics.get("episode"))


def _has_member(trial: Any) -> bool:
    member = (getattr(trial, "config", None) or {}).get("member")
    return isinstance(member, Mapping) and "key" in member


class ResultsCallback(Callback):
    """`ray.tune.Callback` that writes the results store from the driver.

    `ResultsCallback(results_uri, run_id=..., experiment=amr_ray.config.to_dict(cfg))`;
    the store is opened in `setup`, so the callback pickles without a filesystem handle.
    """

    def __init__(
        self,
        results: str,
        *,
        run_id: str,
        experiment: Mapping[str, Any],
        status_interval_s: float = 2.0,
    ) -> None:
        self.results = results
        self.run_id = run_id
        self.experiment = dict(experiment)
        self.status_interval_s = status_interval_s
        self._writer: ResultsWriter | None = None

    def __getstate__(self) -> dict[str, Any]:
        state = dict(self.__dict__)
        state["_writer"] = None
        return state

    @property
    def writer(self) -> ResultsWriter:
        if self._writer is None:
            self._writer = ResultsWriter(
                self.results,
                run_id=self.run_id,
                experiment=self.experiment,
                status_interval_s=self.status_interval_s,
            )
            self._writer.setup()
        return self._writer

    def setup(
        self, stop: Any = None, num_samples: Any = None, total_num_samples: Any = None, **info: Any
    ) -> None:
        _ = self.writer

    def on_trial_result(
        self, iteration: int, trials: list, trial: Any, result: dict, **info: Any
    ) -> None:
        if _has_member(trial):
            self.writer.on_result(trial.config, result, trial.trial_id)

    def on_trial_complete(self, iteration: int, trials: list, trial: Any, **info: Any) -> None:
        if not _has_member(trial):
            return
        last = trial.last_result or {}
        # Interrupted trials (no last report, not diverged) are rerun on resume: not written.
        if last.get("trial_done") or last.get("status") == "nan":
            self.writer.finish_trial(
                trial.config, last, trial.trial_id, num_failures=trial.num_failures
            )

    def on_trial_recover(self, iteration: int, trials: list, trial: Any, **info: Any) -> None:
        if _has_member(trial):
            self.writer.on_recover(trial.config, _checkpoint_episode(trial))

    def on_trial_error(self, iteration: int, trials: list, trial: Any, **info: Any) -> None:
        if _has_member(trial):
            self.writer.finish_trial(
                trial.config,
                trial.last_result or {},
                trial.trial_id,
                error=_error_text(trial),
                num_failures=trial.num_failures,
            )

    def on_step_end(self, iteration: int, trials: list, **info: Any) -> None:
        running = {
            str(t.config["member"]["key"]): int(t.config["member"]["generation"])
            for t in trials
            if t.status == "RUNNING" and _has_member(t)
        }
        self.writer.set_running(running)
        self.writer.update_status()

    def on_experiment_end(self, trials: list, **info: Any) -> None:
        self.writer.finish()
