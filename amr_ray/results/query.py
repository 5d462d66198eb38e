"""Read-only queries over a results store, shared by `amr-ray report` and the dashboard:
`Results`, one store (or one population of a study) as DuckDB views over Arrow tables.

Its parts, one job each: catalogue.py (which runs there are: `list_runs`, `RunInfo`,
`fingerprint`), loading.py (a table into Arrow: `FileCache`), integrity.py (what is damaged,
and `read_checked`, the rows of the usable files), aggregate.py (a study's figures across
populations: `study_summary`). The names readers use are importable from here as before.

Local stores are read with DuckDB's `read_parquet(..., hive_partitioning=true,
union_by_name=true)`; object stores (s3://, gs://) with pyarrow.fs (DuckDB's httpfs is not
available offline) and then queried by DuckDB over the Arrow tables. Either way every value
that comes from outside is a bound parameter, never SQL text. Reads work on a missing or empty
store, on a run in progress (partial generations) and on files with extra or missing columns
(conformed to the schema of `amr_ray.results.schema`).

Statistics (documented choices):
- AMR and baseline statistics use trials with status 'ok' only (failed trials are counted).
- std is the sample standard deviation (n-1); null for fewer than two trials.
- improvement % = (AMR mean - baseline) / |baseline| * 100, against the pooled baseline
  (every ok baseline trial of the run: the baseline does not evolve) and, alongside, against
  the same generation's baseline.
- pairs: AMR member j vs baseline member j of the same population, generation and seed
  (`analysis.compare.pair_trials`). Confidence intervals and p-values come from
  `amr_ray.analysis.stats` only (the paired ones through `analysis.compare`).
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from typing import Any

import duckdb
import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.compute as pc

from amr_ray.results import integrity, lease
from amr_ray.results.catalogue import (
    RunInfo,
    _population_info,
    _read_json,
    _run_info,
    fingerprint,
    list_runs,
    store_exists,
)
from amr_ray.results.integrity import read_checked
from amr_ray.results.loading import FileCache
from amr_ray.results.member_id import population_of
from amr_ray.results.schema import (
    AGENTS,
    AGENTS_SCHEMA,
    EPISODES,
    EPISODES_SCHEMA,
    EVALUATIONS,
    EVALUATIONS_SCHEMA,
    GENERATIONS,
    STATUS,
    TRIALS,
    TRIALS_SCHEMA,
    agents_file,
    gene_names,
    generation_of,
    population_of_marker,
)
from amr_ray.results.store import Store

__all__ = [
    "FileCache",
    "Improvement",
    "Results",
    "RunInfo",
    "fingerprint",
    "list_runs",
    "store_exists",
]


# -- runs ------------------------------------------------------------------------------------


def _integrity_run_id(store: Store) -> tuple[str | None, Any]:
    from amr_ray.results.integrity import run_id_of

    return run_id_of(store) if store.exists() else (None, None)


# -- loading ---------------------------------------------------------------------------------


# -- results ---------------------------------------------------------------------------------
@dataclass(frozen=True)
class Improvement:
    generation: int
    amr_mean: float
    baseline_mean: float | None  # same generation
    pct_vs_generation: float | None
    baseline_pooled: float | None
    pct_vs_pooled: float | None
    complete: bool

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


def _pct(value: float | None, ref: float | None) -> float | None:
    if value is None or ref is None or not math.isfinite(value) or ref == 0:
        return None
    return (value - ref) / abs(ref) * 100.0


def _none(x: Any) -> Any:
    """NaN/NA -> None for JSON-friendly scalars."""
    if x is None:
        return None
    try:
        if pd.isna(x):
            return None
    except (TypeError, ValueError):
        return x
    return x.item() if hasattr(x, "item") else x


_SUMMARY_SQL = """
SELECT generation,
  count(*) AS trials,
  count(*) FILTER (WHERE arm = 'amr' AND status = 'ok' AND fitness IS NOT NULL) AS amr_n,
  avg(fitness) FILTER (WHERE arm = 'amr' AND status = 'ok') AS amr_mean,
  stddev_samp(fitness) FILTER (WHERE arm = 'amr' AND status = 'ok') AS amr_std,
  max(fitness) FILTER (WHERE arm = 'amr' AND status = 'ok') AS amr_best,
  min(fitness) FILTER (WHERE arm = 'amr' AND status = 'ok') AS amr_worst,
  count(*) FILTER (WHERE arm = 'baseline' AND status = 'ok' AND fitness IS NOT NULL)
    AS baseline_n,
  avg(fitness) FILTER (WHERE arm = 'baseline' AND status = 'ok') AS baseline_mean,
  stddev_samp(fitness) FILTER (WHERE arm = 'baseline' AND status = 'ok') AS baseline_std,
  max(fitness) FILTER (WHERE arm = 'baseline' AND status = 'ok') AS baseline_best,
  count(*) FILTER (WHERE status <> 'ok' OR status IS NULL) AS failed
FROM trials
GROUP BY generation
ORDER BY generation
"""

DRIVER_LOST = "stopped (driver lost)"
# A running driver rewrites status.json every few seconds; silence this long means it is gone.
STALE_AFTER_S = 120.0


def _age(status: dict[str, Any]) -> float:
    t = status.get("updated_at_unix")
    return time.time() - float(t) if isinstance(t, int | float) else math.inf


# The tables `Results` reads on first use: schema, and the key a row appears once by.
_LAZY = {
    EPISODES: (EPISODES_SCHEMA, "PARTITION BY trial_id, episode"),
    EVALUATIONS: (EVALUATIONS_SCHEMA, "PARTITION BY trial_id, eval_index, eval_episode"),
}


@dataclass(frozen=True)
class _Snapshot:
    """What a `Results` reads of a store before its rows: the run (run.json, read once),
    status.json, and one listing per table. A study's population views share their
    parent's (`Results.for_population`), so a summary of 12 populations lists the store
    once, not 13 times, and sees one state of it."""

    info: RunInfo
    run_id: str | None
    damaged: dict[str, str]  # run.json's verdict, where it is damaged
    listed: dict[str, list[str]]
    status: dict[str, Any]
    marker_files: list[str]

    @classmethod
    def read(cls, store: Store, uri: str) -> _Snapshot:
        info = _run_info(store) if store.exists() else RunInfo(uri, uri)
        damaged: dict[str, str] = {}
        # run.json was read once, for the plan; only when it gave none (missing or damaged)
        # is it looked at again, for the integrity check's verdict
        if info.plan is not None:
            run_id, bad_manifest = info.plan.run_id, None
        else:
            run_id, bad_manifest = _integrity_run_id(store)
        if bad_manifest is not None:
            damaged[bad_manifest.path] = bad_manifest.reason
        return cls(
            info=info,
            run_id=run_id,
            damaged=damaged,
            listed={t: store.list_files(t) for t in (TRIALS, *integrity.COMPANIONS)},
            status=_read_json(store, STATUS) or {},
            marker_files=store.list_files(GENERATIONS, ".json"),
        )


class Results:
    """One results directory loaded into DuckDB (Arrow tables `trials`, `episodes` and
    `evaluations`; an `agents` row is read on demand, file by file)."""

    def __init__(
        self,
        uri: str,
        cache: FileCache | None = None,
        population: str | None = None,
        *,
        _snapshot: _Snapshot | None = None,
    ) -> None:
        """`population`: only that population of a study (see `for_population`).

        Only trials/ is read here. Episode and evaluation rows are read on the first query
        that needs them (`_q`), and every table's files are checked when `damaged` is first
        asked for: a study's summary and progress (the dashboard's first paint) need
        neither (issue 17). `_snapshot`: the store as another view of it read it
        (`for_population`), instead of reading run.json, status.json and the listings again."""
        self._cache = cache if cache is not None else FileCache()
        cache = self._cache
        self.store = Store.open(uri)
        snap = _snapshot if _snapshot is not None else _Snapshot.read(self.store, uri)
        self._snapshot = snap
        self.info = snap.info
        # files skipped as damaged, foreign or stray, with why (`damaged`, `damaged_lines()`)
        self._damaged: dict[str, str] = dict(snap.damaged)
        self._run_id = snap.run_id
        # one listing per table, shared by the loads and the completeness check
        self._listed = snap.listed
        trials = cache.load(
            self.store, TRIALS, TRIALS_SCHEMA, snap.run_id, self._damaged,
            files=self._listed[TRIALS],
        )  # fmt: skip
        self._trials = _with_population(trials, self.info.name)
        self._population = population
        self._loaded: set[str] = set()  # the lazy tables read so far
        self._checked = False  # every table's files checked (`damaged`)
        self._status = snap.status
        marker_files = snap.marker_files
        self._markers = sorted(
            g
            for g in (generation_of(p) for p in marker_files if population_of_marker(p) is None)
            if g is not None
        )
        if population is not None:
            self._restrict(population, marker_files)
        self._lock = threading.RLock()
        # one thread: DuckDB's parallel aggregates add partial sums in no fixed order, so a
        # mean or std could differ in its last digit between two reads of one store; the
        # report and the dashboard are to print the same figures for the same store
        self._con = duckdb.connect(config={"threads": 1})
        self._con.register("trials_raw", self._trials)
        # A trial appears once; should a key ever repeat, the first file read wins.
        self._con.execute(
            "CREATE VIEW trials AS SELECT * FROM trials_raw "
            "QUALIFY row_number() OVER (PARTITION BY trial_id) = 1"
        )

    def _ensure(self, table: str) -> None:
        """Read `table` (episodes or evaluations) into its view, once (under `_lock`)."""
        if table in self._loaded:
            return
        schema, key = _LAZY[table]
        got = self._cache.load(
            self.store, table, schema, self._run_id, self._damaged, files=self._listed[table]
        )
        if self._population is not None:  # this population's trials only
            got = got.filter(pc.is_in(got.column("trial_id"), self._trials.column("trial_id")))
        self._con.register(f"{table}_raw", got)
        # as for trials: a row appears once, the first file read wins
        self._con.execute(
            f"CREATE VIEW {table} AS SELECT * FROM {table}_raw "
            f"QUALIFY row_number() OVER ({key}) = 1"
        )
        self._loaded.add(table)

    @property
    def damaged(self) -> dict[str, str]:
        """{file: why} of every file skipped as damaged, foreign or stray, and of every trial
        that is not whole. Asking checks every table (reads the episode and evaluation rows
        if no query has yet)."""
        with self._lock:
            if not self._checked:
                for table in _LAZY:
                    self._ensure(table)
                # agents/ rows are read one at a time (`agent()`); their footers are checked
                self._damaged.update(
                    self._cache.footer_problems(
                        self.store, AGENTS, self._listed[AGENTS], AGENTS_SCHEMA
                    )
                )
                # trials that are not whole: a row without its episodes/evaluations/agents
                # file, a complete generation's row deleted (named like a damaged file)
                complete = integrity.complete_generations(self.store)
                for d in integrity.incomplete_trials(self._listed, self._damaged, complete):
                    self._damaged.setdefault(d.path, d.reason)
                self._checked = True
            return self._damaged

    @classmethod
    def open(
        cls, uri: str, cache: FileCache | None = None, population: str | None = None
    ) -> Results:
        return cls(uri, cache, population)

    def damaged_lines(self) -> list[str]:
        """One line per skipped file: its full path and why."""
        from amr_ray.results.integrity import Damaged

        return [Damaged(p, why).line(self.store.uri) for p, why in sorted(self.damaged.items())]

    def close(self) -> None:
        self._con.close()

    # populations (studies) ----------------------------------------------------------------
    @property
    def is_study(self) -> bool:
        """A study: the run's config lists `populations` (or its rows name several)."""
        return self.info.is_study or len(self.population_names()) > 1

    def population_names(self) -> list[str]:
        """The populations, in the config's order, then any others found in the rows."""
        if self.info.population_name is not None:
            return [self.info.population_name]
        plan = self.info.plan
        listed = [p.name for p in plan.study_populations] if plan is not None else []
        seen = self._trials.column("population").unique().to_pylist()
        return listed + sorted(str(p) for p in seen if p is not None and p not in listed)

    def population_status(self) -> dict[str, dict[str, Any]]:
        """status.json's live counts per population of a study (empty without)."""
        pops = self._status.get("populations")
        return (
            {str(k): v for k, v in pops.items() if isinstance(v, dict)}
            if isinstance(pops, dict)
            else {}
        )

    def for_population(self, name: str) -> Results:
        """This store seen as one population of a study (files already read are reused):
        every method then answers for that population alone."""
        return Results(self.store.uri, self._cache, population=name, _snapshot=self._snapshot)

    def _restrict(self, name: str, marker_files: Sequence[str]) -> None:

        self._trials = self._trials.filter(pc.equal(self._trials.column("population"), name))
        if self.info.is_study:
            self._markers = sorted(
                g
                for g in (generation_of(p) for p in marker_files if population_of_marker(p) == name)
                if g is not None
            )
        self.info = _population_info(self.info, name)
        status = (self._status.get("populations") or {}).get(name)
        if isinstance(status, dict):  # the run's state, the population's counts
            self._status = {**self._status, **status}

    def _q(self, sql: str, params: Sequence[Any] | None = None) -> pd.DataFrame:
        with self._lock:
            for table in _LAZY:  # read on the first query that names it
                if table in sql:
                    self._ensure(table)
            return self._con.execute(sql, list(params or [])).fetchdf()

    # tables -------------------------------------------------------------------------------
    @property
    def empty(self) -> bool:
        return self._trials.num_rows == 0

    def trials(
        self,
        *,
        arms: Sequence[str] | None = None,
        statuses: Sequence[str] | None = None,
        generations: tuple[int, int] | None = None,
    ) -> pd.DataFrame:
        """trials/ rows, optionally filtered, ordered by generation, arm, member, then
        population and trial id (a study's populations share the first three)."""
        lo, hi = generations or (-(2**62), 2**62)
        return self._q(
            "SELECT * FROM trials WHERE generation BETWEEN ? AND ?"
            " AND (? OR list_contains(?, arm)) AND (? OR list_contains(?, status))"
            " ORDER BY generation, arm, member, population, trial_id",
            [lo, hi, arms is None, list(arms or []), statuses is None, list(statuses or [])],
        )

    def episodes(
        self,
        *,
        arms: Sequence[str] | None = None,
        generations: tuple[int, int] | None = None,
        trial_ids: Sequence[str] | None = None,
    ) -> pd.DataFrame:
        lo, hi = generations or (-(2**62), 2**62)
        return self._q(
            "SELECT * FROM episodes WHERE generation BETWEEN ? AND ?"
            " AND (? OR list_contains(?, arm)) AND (? OR list_contains(?, trial_id))"
            " ORDER BY generation, arm, member, trial_id, episode",
            [lo, hi, arms is None, list(arms or []), trial_ids is None, list(trial_ids or [])],
        )

    def evaluations(
        self,
        *,
        arms: Sequence[str] | None = None,
        generations: tuple[int, int] | None = None,
        trial_ids: Sequence[str] | None = None,
    ) -> pd.DataFrame:
        """evaluations/ rows (one per noise-free evaluation episode), optionally filtered,
        ordered by generation, arm, member, eval_index, eval_episode."""
        lo, hi = generations or (-(2**62), 2**62)
        return self._q(
            "SELECT * FROM evaluations WHERE generation BETWEEN ? AND ?"
            " AND (? OR list_contains(?, arm)) AND (? OR list_contains(?, trial_id))"
            " ORDER BY generation, arm, member, trial_id, eval_index, eval_episode",
            [lo, hi, arms is None, list(arms or []), trial_ids is None, list(trial_ids or [])],
        )

    def agent(self, trial_id: str) -> dict[str, Any] | None:
        """The agents/ row of a trial as a dict (its final actor, genome, env, shapes), or
        None if the store has none. Reads that one file only."""
        gen = self._q("SELECT generation FROM trials WHERE trial_id = ? LIMIT 1", [trial_id])
        if not gen.empty:
            candidates = [agents_file(int(gen.generation[0]), trial_id)]
        else:  # not committed (yet): look for the file itself
            name = f"/{trial_id}.parquet"
            candidates = [f for f in self.store.list_files(AGENTS, ".parquet") if f.endswith(name)]
        for rel in candidates:
            if not self.store.exists(rel):
                continue
            # damaged or foreign: named in self.damaged, never raised
            table, bad = read_checked(self.store, AGENTS, [rel], AGENTS_SCHEMA, self._run_id)
            self._damaged.update(bad)  # (not `damaged`: that would check every table)
            rows = table.select(list(AGENTS_SCHEMA.names)).to_pylist()
            if rows:
                return rows[0]
        return None

    def generations(self) -> list[int]:
        return [
            int(g)
            for g in self._q("SELECT DISTINCT generation FROM trials ORDER BY 1")["generation"]
        ]

    # summaries ----------------------------------------------------------------------------
    def baseline_pooled(self) -> tuple[float | None, float | None, int]:
        """(mean, sample std, n) of every ok baseline trial of the run."""
        df = self._q(
            "SELECT avg(fitness) m, stddev_samp(fitness) s, count(fitness) n FROM trials"
            " WHERE arm = 'baseline' AND status = 'ok' AND fitness IS NOT NULL"
        )
        return _none(df.m[0]), _none(df.s[0]), int(df.n[0])

    def generation_summary(self) -> pd.DataFrame:
        """Per generation: AMR n/mean/std/best, baseline n/mean/std/best, failed, complete,
        improvement % (vs pooled and same-generation baseline), best so far."""
        df = self._q(_SUMMARY_SQL)
        tpg = self.info.trials_per_generation
        df["complete"] = [
            int(g) in self._markers or (tpg is not None and int(n) >= tpg)
            for g, n in zip(df.generation, df.trials, strict=True)
        ]
        pooled, _, _ = self.baseline_pooled()
        df["pct_vs_pooled"] = [_pct(_none(m), pooled) for m in df.amr_mean]
        df["pct_vs_generation"] = [
            _pct(_none(m), _none(b)) for m, b in zip(df.amr_mean, df.baseline_mean, strict=True)
        ]
        df["amr_best_so_far"] = df.amr_best.astype(float).cummax()
        df["baseline_best_so_far"] = df.baseline_best.astype(float).cummax()
        return df

    def improvement(self) -> dict[str, Improvement | None]:
        """Improvement % at the last generation with AMR results and at the best one."""
        s = self.generation_summary()
        s = s[s.amr_n > 0]
        if s.empty:
            return {"last": None, "best": None}
        pooled, _, _ = self.baseline_pooled()

        def at(row: pd.Series) -> Improvement:
            base = _none(row.baseline_mean)
            return Improvement(
                generation=int(row.generation),
                amr_mean=float(row.amr_mean),
                baseline_mean=base,
                pct_vs_generation=_pct(float(row.amr_mean), base),
                baseline_pooled=pooled,
                pct_vs_pooled=_pct(float(row.amr_mean), pooled),
                complete=bool(row.complete),
            )

        last = s.iloc[-1]
        best = s.loc[s.amr_mean.astype(float).idxmax()]
        return {"last": at(last), "best": at(best)}

    def pairs(self, generations: tuple[int, int] | None = None) -> pd.DataFrame:
        """AMR j vs baseline j on the learning score (`compare.in_run_pairs`, the one
        pairing: same population, generation, member and seed)."""
        from amr_ray.analysis.compare import in_run_pairs

        return in_run_pairs(self.trials(generations=generations), "score")

    # genomes ------------------------------------------------------------------------------
    def _amr_genomes(self) -> pd.DataFrame:
        return self._q(
            "SELECT trial_id, generation, member, fitness, status, genome, parent_ids"
            " FROM trials WHERE arm = 'amr' AND genome IS NOT NULL"
            " ORDER BY generation, member, population, trial_id"
        )

    def best_trial(self) -> pd.Series | None:
        df = self._q(
            "SELECT * FROM trials WHERE arm = 'amr' AND status = 'ok' AND fitness IS NOT NULL"
            " ORDER BY fitness DESC, generation, trial_id LIMIT 1"
        )
        return None if df.empty else df.iloc[0]

    def lineage(self, trial_id: str | None = None) -> pd.DataFrame:
        """Ancestors of a trial (default: the best AMR trial), breadth first, with `depth`
        (0 = the trial itself) and `child_ids` (which listed ones it is a parent of)."""
        if trial_id is None:
            best = self.best_trial()
            if best is None:
                return pd.DataFrame(
                    columns=[
                        "trial_id",
                        "generation",
                        "member",
                        "fitness",
                        "status",
                        "parent_ids",
                        "depth",
                        "child_ids",
                    ]
                )
            trial_id = str(best.trial_id)
        df = self._amr_genomes().set_index("trial_id", drop=False)
        rows: list[dict[str, Any]] = []
        children: dict[str, list[str]] = {}
        depth = {trial_id: 0}
        queue = [trial_id]
        while queue:
            tid = queue.pop(0)
            if tid not in df.index:
                continue
            r = df.loc[tid]
            parents = [str(p) for p in (r.parent_ids if r.parent_ids is not None else [])]
            rows.append(
                {
                    "trial_id": tid,
                    "generation": int(r.generation),
                    "member": int(r.member),
                    "fitness": _none(r.fitness),
                    "status": r.status,
                    "parent_ids": parents,
                    "depth": depth[tid],
                }
            )
            for p in parents:
                children.setdefault(p, []).append(tid)
                if p not in depth:
                    depth[p] = depth[tid] + 1
                    queue.append(p)
        out = pd.DataFrame(rows)
        out["child_ids"] = [children.get(t, []) for t in out.trial_id]
        return out.sort_values(["generation", "member"], ascending=[False, True]).reset_index(
            drop=True
        )

    def gene_diversity(self) -> pd.DataFrame:
        """Per generation over AMR genomes: mean across genes of the across-member std
        (`gene_std`) and the mean pairwise Euclidean distance (`mean_distance`)."""
        rows = []
        for gen, grp in self._amr_genomes().groupby("generation", sort=True):
            g = np.array([np.asarray(x, dtype=float) for x in grp.genome])
            n = len(g)
            dist = None
            if n >= 2:
                d = np.sqrt(((g[:, None, :] - g[None, :, :]) ** 2).sum(axis=-1))
                dist = float(d[np.triu_indices(n, k=1)].mean())
            rows.append(
                {
                    "generation": int(gen),
                    "n": n,
                    "gene_std": float(g.std(axis=0).mean()),
                    "mean_distance": dist,
                }
            )
        return pd.DataFrame(rows, columns=["generation", "n", "gene_std", "mean_distance"])

    def genome_matrix(self) -> pd.DataFrame:
        """Long form, one row per (generation, gene): mean and std across AMR members and
        the value in that generation's best ok member."""
        rows = []
        for gen, grp in self._amr_genomes().groupby("generation", sort=True):
            g = np.array([np.asarray(x, dtype=float) for x in grp.genome])
            names = gene_names(g.shape[1])  # amr.kind affine: 2 genes
            ok = grp[(grp.status == "ok") & grp.fitness.notna()]
            best = np.asarray(ok.loc[ok.fitness.idxmax()].genome, float) if len(ok) else None
            for j in range(g.shape[1]):
                rows.append(
                    {
                        "generation": int(gen),
                        "gene": j,
                        "gene_name": names[j] if j < len(names) else f"g{j}",
                        "mean": float(g[:, j].mean()),
                        "std": float(g[:, j].std()),
                        "best": None if best is None else float(best[j]),
                    }
                )
        return pd.DataFrame(
            rows, columns=["generation", "gene", "gene_name", "mean", "std", "best"]
        )

    # curves -------------------------------------------------------------------------------
    def mean_curves(self) -> pd.DataFrame:
        """Mean episode return per (generation, arm, episode) over ok trials."""
        return self._q(
            'SELECT e.generation, e.arm, e.episode, avg(e."return") AS mean_return,'
            " count(*) AS n FROM episodes e JOIN trials t USING (trial_id)"
            " WHERE t.status = 'ok' GROUP BY ALL ORDER BY e.generation, e.arm, e.episode"
        )

    # progress -----------------------------------------------------------------------------
    def _state(self, st: dict[str, Any]) -> str:
        """status.json's state, except that a `running` run whose driver holds no live
        lease (results/lease.py: SIGKILLed, lost, or a copied store) is `stopped (driver
        lost)`."""
        state = str(st.get("state", "unknown" if not st else "running"))
        if state == "running" and lease.driver_lost(self.store.uri):
            return DRIVER_LOST
        return state

    def progress(self) -> dict[str, Any]:
        """Generation k of G, ok/failed (from the rows), running (from status.json), state."""
        st = self._status
        state = self._state(st)
        df = self._q(
            "SELECT count(*) FILTER (WHERE status = 'ok') ok,"
            " count(*) FILTER (WHERE status <> 'ok' OR status IS NULL) failed,"
            " max(generation) g FROM trials"
        )
        known = [g for g in (_none(df.g[0]), st.get("generation")) if isinstance(g, int)]
        gen_now = max(known) if known else None
        s = self.generation_summary() if not self.empty else None
        complete = set(self._markers)
        if s is not None:
            complete |= {int(g) for g in s.generation[s.complete]}
        planned = self.info.generations or st.get("generations")
        tpg = self.info.trials_per_generation or st.get("trials_per_generation")
        return {
            "generation": gen_now,
            "generations": planned,
            "generations_with_data": 0 if s is None else len(s),
            "generations_complete": len(complete),
            "ok": int(df.ok[0]),
            "failed": int(df.failed[0]),
            "running": int(st.get("running", 0)) if state == "running" else 0,
            "written": int(df.ok[0]) + int(df.failed[0]),
            "total": planned * tpg if planned and tpg else None,
            "state": state,
            "updated_at": st.get("updated_at"),
            "updated_at_unix": st.get("updated_at_unix"),
            "stale": state == "running" and _age(st) > STALE_AFTER_S,
        }


# -- studies: several populations in one store -----------------------------------------------


def _with_population(table: pa.Table, default: str) -> pa.Table:
    """Every trial row names its population: the `population` column where written, else the
    key's prefix (`reacher-s1.g003-amr-07`), else the run's name (a single population)."""
    ids = table.column("trial_id").to_pylist()
    have = (
        table.column("population").to_pylist()
        if "population" in table.column_names
        else [None] * len(ids)
    )
    pops = pa.array(
        [
            p if p is not None else (population_of(k) or default)
            for p, k in zip(have, ids, strict=True)
        ],
        pa.string(),
    )
    if "population" in table.column_names:
        return table.set_column(table.column_names.index("population"), "population", pops)
    return table.append_column("population", pops)
