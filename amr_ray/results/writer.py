"""Rows -> files of the results store (SPEC §4, docs/contracts.md).

Plain functions (`trial_row`, `episode_rows`, `write_trial`, `write_manifest`,
`write_generation_marker`, `write_status`) that turn a trial's config and reports into
Parquet files; tests feed them real trial records without Ray. The bookkeeping of one run is
`results/run_writer.py`; the Tune callback that feeds it is `service/results_callback.py`.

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
import time
from collections.abc import Callable, Mapping, Sequence
from datetime import UTC, datetime
from typing import TYPE_CHECKING, Any

import pyarrow as pa
import pyarrow.parquet as pq

from amr_ray.learner.measures import eval_auc, eval_final
from amr_ray.results.plan import RunPlan
from amr_ray.results.schema import (
    AGENTS_SCHEMA,
    EPISODE_RECORD_FIELDS,
    EPISODES_SCHEMA,
    EVALUATIONS_SCHEMA,
    SCHEMA_VERSION,
    SHIFT_ARMS,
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
from amr_ray.results.store import StorageFull, Store

if TYPE_CHECKING:  # the readers' scan; integrity.py (DuckDB) is not loaded by a trial
    from amr_ray.results.integrity import StoreScan

log = logging.getLogger(__name__)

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
            "q0": _float(e.get("q0")),
            "discounted_return": _float(e.get("discounted_return")),
            "saturation": _float(e.get("saturation")),
        }
        for e in _sorted_evaluations(evaluations)
    ]


def _floats(x: Any) -> list[float] | None:
    return None if x is None else [float(v) for v in x]


def _reward_shift(member: Mapping[str, Any]) -> float | None:
    if member.get("arm") == "realised":  # a shift per episode: their mean
        shifts = [float(v) for v in member.get("episode_shifts") or ()]
        return _float(math.fsum(shifts) / len(shifts)) if shifts else None
    return _float(member.get("reward_shift")) if member.get("arm") in SHIFT_ARMS else None


def _reward_gain(member: Mapping[str, Any]) -> float | None:
    return _float(member.get("reward_gain")) if member.get("arm") == "affine" else None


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
        "reward_gain": _reward_gain(m),
        # the learner as the trial reported it (a study population's own agent section),
        # else the run's agent section
        "algorithm": _str(
            last.get("algorithm") or (experiment.get("agent") or {}).get("algorithm") or "ddpg"
        ),
        "learn_started_at": _float(last.get("learn_started_at")),
        "received_at": _float(last.get("received_at")),
        "worker_pid": _int(last.get("worker_pid")),
        "resumed_from_episode": _int(last.get("resumed_from_episode")),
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
        except StorageFull:
            raise  # no space: a retry would fail the same; the driver stops the run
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
    """run.json, written once (a resumed run keeps the first manifest): the `RunPlan` of
    `experiment` (results/plan.py owns the manifest)."""
    created, _ = _now()
    return write_plan(results, RunPlan.new(run_id, experiment, created_at=created))


def write_plan(results: Store | str, plan: RunPlan) -> bool:
    """The run's plan as its run.json, written once (False: the store has one, kept)."""
    store = _as_store(results)
    return bool(_retry(lambda: plan.write(store)))


def study_populations(experiment: Mapping[str, Any]) -> dict[str, tuple[int, int]]:
    """A study's populations: name -> (generations, trials per generation); {} without."""
    if not experiment.get("populations"):
        return {}
    from amr_ray.config import from_dict, to_dict

    # validated (a bad override raises here, before any trial), then read as the plan does
    return plan_populations(RunPlan.new("", to_dict(from_dict(dict(experiment)))))


def plan_populations(plan: RunPlan) -> dict[str, tuple[int, int]]:
    """A study plan's populations: name -> (generations, trials per generation); {} for a
    plain run's."""
    return {
        p.name: (int(p.generations or 0), int(p.trials_per_generation or 0))
        for p in plan.study_populations
    }


def _trials_per_generation(experiment: Mapping[str, Any]) -> int:
    return int(RunPlan.new("", experiment).trials_per_generation or 0)


def read_trial_statuses(
    results: Store | str, scan: StoreScan | None = None
) -> dict[str, tuple[int, str]]:
    """{key: (generation, status)} of every trial row in the store. `scan`: the store's scan
    (`integrity.StoreScan`), whose rows are used instead of reading the files again."""
    store = _as_store(results)
    rows = scan.trial_rows() if scan is not None else {}
    files = scan.listed.get(TRIALS, []) if scan is not None else None
    out: dict[str, tuple[int, str]] = {}
    for rel in files if files is not None else store.list_files(TRIALS, ".parquet"):
        if not rel.endswith(".parquet"):
            continue
        key = rel.rsplit("/", 1)[-1].removesuffix(".parquet")
        if rel in rows:
            status = rows[rel]["status"]
        else:
            t = store.read_table(rel, columns=["status"])
            status = t.column("status")[0].as_py() if t.num_rows else "error"
        out[key] = (generation_of(rel) or 0, str(status))
    return out


class DamagedFile(ValueError):
    """A file of the store that cannot be read as what its name says (one-line message)."""


def read_trial_values(
    results: Store | str, field: str = "fitness", scan: StoreScan | None = None
) -> dict[str, dict[str, Any]]:
    """{key: {"generation", "status", "value"}} of every trial row in the store, `value`
    being the row's `field` (e.g. fitness). Raises DamagedFile naming an unreadable file.
    `scan`: as for `read_trial_statuses` (a file it found unusable is read here, as before)."""
    store = _as_store(results)
    rows = scan.trial_rows() if scan is not None else {}
    files = scan.listed.get(TRIALS, []) if scan is not None else None
    out: dict[str, dict[str, Any]] = {}
    for rel in files if files is not None else store.list_files(TRIALS, ".parquet"):
        if not rel.endswith(".parquet"):
            continue
        key = rel.rsplit("/", 1)[-1].removesuffix(".parquet")
        row = rows.get(rel)
        if row is None:
            try:
                t = store.read_table(rel)
            except (OSError, pa.ArrowException) as e:
                raise DamagedFile(f"{store.path(rel)}: unreadable ({e})".splitlines()[0]) from None
            row = t.to_pylist()[0] if t.num_rows else None
        if row is None or row.get("trial_id") != key or "status" not in row:
            raise DamagedFile(f"{store.path(rel)}: not a trial row for {key}")
        out[key] = {
            "generation": generation_of(rel) or 0,
            "status": str(row["status"]),
            "value": row.get(field),
        }
    return out


def write_generation_marker(
    results: Store | str, generation: int, trials_per_generation: int, population: str | None = None
) -> bool:
    """generations/generation=N.json once all P+B trials of N are written. True if new.

    In a study, `population`'s marker, once that population's P+B trials of N are written."""
    store = _as_store(results)
    if store.exists(generation_marker(generation, population)):
        return False
    files = store.list_files(partition_dir(TRIALS, generation), ".parquet")
    if population is not None:
        files = [f for f in files if f.rsplit("/", 1)[-1].startswith(f"{population}.")]
    if len(files) < trials_per_generation:
        return False
    rows = []
    for rel in files:
        t = store.read_table(rel, columns=["arm", "status", "fitness"])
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
    if population is not None:
        marker["population"] = population
    data = _json_bytes(marker)
    final = generation_marker(generation, population)
    return bool(_retry(lambda: store.write_once(final, data)))


def write_status(results: Store | str, status: Mapping[str, Any]) -> None:
    """status.json (overwritten; atomically replaced on local disk)."""
    store = _as_store(results)
    _retry(lambda: store.overwrite(STATUS, _json_bytes(status)))
