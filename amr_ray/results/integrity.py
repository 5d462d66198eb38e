"""Damaged, foreign and stray files in a results store: found, named, kept out of the numbers.

A file under `trials/`, `episodes/` (or any other table directory) is used only if:
- it sits at `<table>/generation=N/<key>.parquet`;
- its Parquet footer reads (a truncated or non-Parquet file fails here), it has the table's
  key columns, and every column it shares with the schema has a compatible type;
- its rows read, and they belong where the file is: `trial_id` is the file's key, the key's
  generation is the partition's, `run_id` is the run's (run.json) and a `trials/` file holds
  exactly one row.

Across tables (`incomplete_trials`): every trials/ row has its episodes, evaluations and
agents files, and every trial of a complete generation whose other files are there has its
row.

What fails is skipped with a one-line reason (`Damaged.line()`): `amr-ray report` prints it
as a warning and reports the rest, the dashboard shows it above the run, and `--resume`
moves it aside with `quarantine` (into `_damaged/`, which readers ignore), with the trial's
files in every other table, so that its trial is re-run whole. Nothing here raises on a bad
file.
"""

from __future__ import annotations

import contextlib
import re
import threading
import uuid
from collections.abc import Callable, Iterable, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import Any

import duckdb
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.fs as pafs
import pyarrow.parquet as pq

from amr_ray.results.member_id import GENERATION_SQL_RE, population_of
from amr_ray.results.plan import ManifestError, RunPlan, parse_manifest
from amr_ray.results.schema import (
    AGENTS,
    EPISODES,
    EVALUATIONS,
    GENERATIONS,
    RUN_MANIFEST,
    SCHEMAS,
    TRIALS,
    generation_of,
    is_hidden,
    population_of_marker,
    trial_file,
)
from amr_ray.results.store import Store

QUARANTINE = "_damaged"
# columns a file of a table must have for its rows to mean anything
KEY_COLUMNS = ("trial_id", "member", "arm", "status", "episode")
ROWS_PER_FILE = {TRIALS: 1, AGENTS: 1}
_PATH_RE = re.compile(r"^(?P<table>[^/]+)/generation=(?P<gen>\d+)/(?P<key>[^/]+)\.parquet$")


@dataclass(frozen=True)
class Damaged:
    path: str  # relative to the results root
    reason: str

    def line(self, root: str = "") -> str:
        where = f"{root.partition('?')[0].rstrip('/')}/{self.path}" if root else self.path
        return f"{where}: {self.reason}"


def _first_line(e: BaseException) -> str:
    text = (str(e).strip().splitlines() or [type(e).__name__])[0]
    return text[:200]


def _compatible(got: pa.DataType, want: pa.DataType) -> bool:
    if got == want or pa.types.is_null(got):
        return True
    num = (pa.types.is_integer, pa.types.is_floating)
    if pa.types.is_floating(want) and any(f(got) for f in num):
        return True
    if pa.types.is_integer(want) and pa.types.is_integer(got):
        return True
    if pa.types.is_string(want) or pa.types.is_large_string(want):
        return pa.types.is_string(got) or pa.types.is_large_string(got)
    if pa.types.is_list(want) or pa.types.is_large_list(want):
        return (pa.types.is_list(got) or pa.types.is_large_list(got)) and _compatible(
            got.value_type, want.value_type
        )
    if pa.types.is_boolean(want):
        return pa.types.is_boolean(got)
    return False


def check_footer(store: Store, table: str, rel: str, schema: pa.Schema) -> str | None:
    """Why `rel` cannot be used (path, footer, columns), or None. Reads the footer only."""
    m = _PATH_RE.match(rel)
    if m is None or m.group("table") != table:
        return f"not a {table}/generation=N/<key>.parquet file (stray file?)"
    try:
        with store.fs.open_input_file(store.path(rel)) as f:
            got = pq.read_metadata(f).schema.to_arrow_schema()
    except Exception as e:
        return f"not a readable Parquet file, truncated or damaged ({_first_line(e)})"
    return footer_reason(table, got, schema)


def footer_reason(table: str, got: pa.Schema, schema: pa.Schema) -> str | None:
    """Why a file of `table` whose footer says `got` cannot be used (columns), or None."""
    want = {f.name: f.type for f in schema}
    missing = [c for c in KEY_COLUMNS if c in want and c not in got.names]
    if missing:
        return f"not a {table} file of amr-ray (no column {', '.join(missing)})"
    for f in got:
        if f.name in want and not _compatible(f.type, want[f.name]):
            return f"column {f.name} is {f.type}, expected {want[f.name]} (a foreign file?)"
    return None


_ROWS_SQL = """
WITH f AS (
  SELECT filename, regexp_extract(filename, '([^/]+)\\.parquet$', 1) AS stem,
    CAST(regexp_extract(filename, 'generation=([0-9]+)/[^/]+$', 1) AS BIGINT) AS part_gen
  FROM (SELECT DISTINCT filename FROM rows_checked)
), k AS (
  SELECT *, CAST(nullif(regexp_extract(stem, $key_re, 1), '') AS BIGINT) AS key_gen FROM f
)
SELECT r.filename, count(*) AS n,
  bool_or(r.trial_id IS DISTINCT FROM k.stem) AS bad_id,
  bool_or(k.key_gen IS NOT NULL AND k.key_gen <> k.part_gen) AS bad_gen,
  bool_or($run_id IS NOT NULL AND r.run_id IS NOT NULL AND r.run_id <> $run_id) AS bad_run,
  min(r.run_id) FILTER (WHERE r.run_id <> $run_id) AS other_run
FROM rows_checked r JOIN k USING (filename) GROUP BY r.filename
"""


def check_rows(
    rows: pa.Table, table: str, run_id: str | None, files: dict[str, str]
) -> dict[str, str]:
    """{rel: reason} for the files whose rows do not belong where the file is. `rows` has a
    `filename` column (values are keys of `files`, which maps them to relative paths)."""
    con = duckdb.connect()
    try:
        con.register("rows_checked", rows.select(["filename", "trial_id", "run_id"]))
        got = con.execute(_ROWS_SQL, {"key_re": GENERATION_SQL_RE, "run_id": run_id}).fetchall()
    finally:
        con.close()
    want_rows = ROWS_PER_FILE.get(table)
    bad: dict[str, str] = {}
    for filename, n, bad_id, bad_gen, bad_run, other in got:
        rel = files.get(filename, filename)
        if bad_id:
            bad[rel] = "its rows are of another trial (trial_id is not the file's key)"
        elif bad_gen:
            bad[rel] = "its trial belongs to another generation partition"
        elif bad_run:
            bad[rel] = f"of another run (run_id {other!r}, this run is {run_id!r})"
        elif want_rows is not None and n != want_rows:
            bad[rel] = f"{n} rows, expected {want_rows}"
    return bad


def run_id_of(store: Store) -> tuple[str | None, Damaged | None]:
    """The run's id from run.json, and a Damaged entry if run.json is there but unreadable."""
    _, run_id, bad = _manifest(store, True)
    return run_id, bad


def table_files(store: Store, table: str) -> list[str]:
    """Every visible file under a table directory (not only *.parquet: strays too)."""
    return store.list_files(table)


# -- across tables: every trial row has its other files, every finished trial its row ---------
# A trial's files besides its trials/ row, written before it (the row is the commit).
COMPANIONS = (EPISODES, EVALUATIONS, AGENTS)


def file_key(rel: str) -> tuple[str, int, str] | None:
    """(table, generation, trial key) of `<table>/generation=N/<key>.parquet`, else None."""
    m = _PATH_RE.match(rel)
    return None if m is None else (m.group("table"), int(m.group("gen")), m.group("key"))


def complete_generations(store: Store) -> set[tuple[str | None, int]]:
    """(population, generation) of every generation marker (population None: a plain run)."""
    out = set()
    for p in store.list_files(GENERATIONS, ".json"):
        g = generation_of(p)
        if g is not None:
            out.add((population_of_marker(p), g))
    return out


def incomplete_trials(
    listed: dict[str, list[str]], damaged: dict[str, str], complete: set[tuple[str | None, int]]
) -> list[Damaged]:
    """Trials that are not whole, from the file listings of each table (`listed`), the files
    already found damaged, and the complete generations:
    - a trials/ row whose episodes, evaluations or agents file is missing or damaged (its
      numbers stand on nothing: `--resume` runs the trial again);
    - a trial of a complete generation whose trials/ row is missing while its other files
      are there (a deleted row: the statistics would silently be over fewer agents).

    A table the store has no file of at all is not asked for (a store written before it
    existed)."""
    usable: dict[str, dict[str, tuple[int, str]]] = {}
    broken: dict[str, set[str]] = {}
    for table in (TRIALS, *COMPANIONS):
        usable[table], broken[table] = {}, set()
        for rel in listed.get(table, []):
            parsed = file_key(rel)
            if parsed is None:
                continue
            _, gen, key = parsed
            if rel in damaged:
                broken[table].add(key)
            else:
                usable[table].setdefault(key, (gen, rel))
    required = [t for t in COMPANIONS if listed.get(t)]
    out = []
    for key, (_gen, rel) in sorted(usable[TRIALS].items()):
        gaps = [t for t in required if key not in usable[t]]
        if gaps:
            what = ", ".join(
                f"{t} file {'damaged' if key in broken[t] else 'missing'}" for t in gaps
            )
            out.append(Damaged(rel, f"trial {key} is incomplete ({what}); it is run again"
                                    " on --resume"))  # fmt: skip
    committed = set(usable[TRIALS]) | broken[TRIALS]
    orphans: dict[str, int] = {}
    for t in COMPANIONS:
        for key, (gen, _) in usable[t].items():
            orphans.setdefault(key, gen)
    for key, gen in sorted(orphans.items()):
        if key not in committed and (population_of(key), gen) in complete:
            out.append(
                Damaged(
                    trial_file(gen, key),
                    f"missing: generation {gen} is complete and trial {key}'s other files are"
                    " there (a deleted row?); it is run again on --resume",
                )
            )
    return out


def scan(uri: str) -> list[Damaged]:
    """Every damaged, foreign or stray file of the store at `uri` (reads everything), and
    every trial that is not whole (`incomplete_trials`)."""
    return StoreScan.read(uri).damaged


def quarantine(uri: str, scan: StoreScan | None = None) -> list[Damaged]:
    """Move every damaged file to `_damaged/<its path>` (hidden from readers, kept for the
    user); returns what was moved. For `--resume`: a moved trial file counts as missing and
    its trial is re-run, and write-once can then store the new result.

    `scan`: the store's scan (made here if None); it is told what moved, so that the
    resume's other readers see the store as it now is without reading it again."""
    scan = scan if scan is not None else StoreScan.read(uri)
    store = scan.store
    moved = []
    for d in list(scan.damaged):
        parsed = file_key(d.path)
        if d.path == RUN_MANIFEST or parsed is None:
            continue  # the run's identity, or a stray non-Parquet file: nothing reads it
        _, gen, key = parsed
        # the trial's files in every table go together, so that none half-remains and the
        # re-run writes each of them afresh (write-once would keep an old one)
        for table in (TRIALS, *COMPANIONS):
            rel = f"{table}/generation={gen}/{key}.parquet"
            if rel in scan.paths:
                scan.moved(rel, _move_aside(store, rel, scan.paths))
        moved.append(d)
    scan.damaged = [d for d in scan.damaged if d not in moved]
    return moved


def _move_aside(store: Store, rel: str, paths: set[str]) -> str:
    """Move `rel` under `_damaged/`; `paths` (the scan's listing) says what is there."""
    dest = f"{QUARANTINE}/{rel}"
    if dest in paths:  # moved aside before (an earlier resume): keep both
        dest = f"{dest}.{uuid.uuid4().hex[:8]}"
    store.fs.create_dir(store.path(dest).rpartition("/")[0], recursive=True)
    store.fs.move(store.path(rel), store.path(dest))
    return dest


def resume_hook(uri: str, scan: StoreScan | None = None) -> None:
    """The service's call on `--resume`, before it reads the store: one line per damaged file,
    each moved aside (its trial will be re-run). `scan`: as for `quarantine`."""
    import sys

    for d in quarantine(uri, scan):
        print(
            f"amr-ray: warning: {d.line(uri)}; moved to {QUARANTINE}/ with the trial's other"
            " files, its trial will be re-run",
            file=sys.stderr,
            flush=True,
        )


# -- checked reads: the usable files' rows -------------------------------------------------
# Here, beside the checks they apply, so that integrity.py imports no reader: loading.py and
# query.py import these (they were in query.py, which made an import circle with scan).
def _conform(table: pa.Table, schema: pa.Schema) -> pa.Table:
    """Add missing schema columns as nulls, cast known ones to their type, keep extra ones."""
    for f in schema:
        if f.name not in table.column_names:
            table = table.append_column(f.name, pa.nulls(table.num_rows, f.type))
            continue
        col = table.column(f.name)
        if col.type != f.type:
            with contextlib.suppress(pa.ArrowInvalid, pa.ArrowNotImplementedError):
                table = table.set_column(
                    table.column_names.index(f.name), f.name, col.cast(f.type, safe=False)
                )
    return table


def _read_files(
    store: Store, files: Sequence[str], schema: pa.Schema, *, filename: bool = False
) -> pa.Table:
    """The files' rows, conformed to `schema`; with `filename`, a `filename` column holding
    each row's file as given in `files`."""
    if store.is_local:
        con = duckdb.connect()
        try:
            got = con.sql(
                "SELECT * FROM read_parquet(?, hive_partitioning = true, union_by_name = true,"
                " filename = true)",
                params=[[store.path(f) for f in files]],
            ).to_arrow_table()
        finally:
            con.close()
        # back to paths relative to the root (store.path(f) is root + "/" + f)
        rels = pc.utf8_slice_codeunits(got.column("filename"), len(store.path("")) + 1)
        got = got.set_column(got.column_names.index("filename"), "filename", rels)
    else:
        parts = []
        for rel in files:
            t = store.read_table(rel)
            if "generation" not in t.column_names:
                gen = generation_of(rel)
                t = t.append_column("generation", pa.array([gen] * t.num_rows, pa.int64()))
            parts.append(t.append_column("filename", pa.array([rel] * t.num_rows, pa.string())))
        got = pa.concat_tables(parts, promote_options="permissive")
    got = _conform(got, schema)
    return got if filename else got.drop_columns(["filename"])


def read_checked(
    store: Store, table: str, files: Sequence[str], schema: pa.Schema, run_id: str | None
) -> tuple[pa.Table, dict[str, str]]:
    """The rows of the usable files among `files`, and {file: reason} for the others
    (damaged, foreign or stray: `amr_ray.results.integrity`). Never raises on a bad file."""
    if not store.is_local:
        return _read_once(store, table, files, schema, run_id)
    bad: dict[str, str] = {}
    good = []
    for rel in files:
        why = check_footer(store, table, rel, schema)
        if why:
            bad[rel] = why
        else:
            good.append(rel)
    if not good:
        return schema.empty_table(), bad
    try:
        got = _read_files(store, good, schema, filename=True)
    except Exception:  # a page damaged behind a good footer: find the file(s) one by one
        ok = []
        for rel in good:
            try:
                _read_files(store, [rel], schema)
                ok.append(rel)
            except Exception as e:
                bad[rel] = f"unreadable Parquet data ({_first_line(e)})"
        if not ok:
            return schema.empty_table(), bad
        got = _read_files(store, ok, schema, filename=True)
    rows_bad = check_rows(got, table, run_id, {f: f for f in good})
    if rows_bad:
        bad.update(rows_bad)
        drop = pa.array(sorted(rows_bad), pa.string())
        got = got.filter(pc.invert(pc.is_in(got.column("filename"), value_set=drop)))
    return got.drop_columns(["filename"]), bad


# -- one scan of the store: what a resume reads before its first trial ---------------------
# One scan of a results store, shared by everything a resume reads before its first trial.
#
# `--resume` needs four things from the store: what is damaged (integrity), the recorded
# fitness (the searcher), which trials are written (the writer) and the counts so far (the
# console). Each used to list the store and read every trial file on its own, one file at a
# time: on S3 about 61 sequential requests per trial. A `StoreScan` lists the store once
# (one recursive listing) and reads each file once, whole (one GET after pyarrow's HEAD),
# concurrently on object stores; every check of `integrity.py` then runs on the bytes in
# memory, so the verdicts are those of `integrity.read_checked` file for file.
#
# What it keeps is small: the usable trials/ rows (one per trial) and the listing. The other
# tables' files are read only to be checked; their rows are dropped once checked.
#
# The driver hands its scan to the Tune callbacks (`hand_over`, `take`): Tune builds, pickles
# and sets them up inside `Tuner.fit`, so the scan cannot travel as an argument without
# threading it through every launch path; each reader takes it once, right after the scan,
# before any trial of this driver has written.
# Requests in flight on an object store. Each is one small object; a few dozen hide the
# round trip without crowding a local S3 look-alike (moto answers from one process).
OBJECT_STORE_THREADS = 32


@dataclass
class _Read:
    """One file, read and checked: its rows (trials/ only: others are dropped once checked),
    the (filename, trial_id, run_id) columns for `check_rows`, or why it cannot be used."""

    rel: str
    rows: pa.Table | None = None
    ids: pa.Table | None = None
    reason: str | None = None


@dataclass
class StoreScan:
    """What one listing and one read per file say about a store (see the module doc)."""

    store: Store
    listed: dict[str, list[str]]  # table -> its visible files, sorted (strays too)
    markers: list[str]  # generations/*.json, visible
    paths: set[str]  # every file below the root, hidden ones too (`_damaged/` is checked)
    manifest: dict[str, Any]  # run.json ({} when missing or damaged)
    run_id: str | None
    damaged: list[Damaged]  # in `integrity.scan`'s order
    trials: pa.Table  # usable trials/ rows, conformed, with a `filename` column (relative)
    tables: tuple[str, ...] = field(default=tuple(sorted(SCHEMAS)))

    @property
    def plan(self) -> RunPlan | None:
        """The run's plan from the scan's run.json (None when missing or damaged)."""
        return RunPlan.from_manifest(self.manifest) if self.manifest else None

    @classmethod
    def read(cls, uri: str | Store, tables: Iterable[str] = tuple(SCHEMAS)) -> StoreScan:
        """Scan `tables` (default all; trials/ alone is what the counts need)."""
        store = uri if isinstance(uri, Store) else Store.open(uri)
        tables = tuple(sorted(t for t in set(tables) if t in SCHEMAS))
        infos = _list(store)
        paths = set(infos)
        visible = sorted(p for p in paths if not is_hidden(p))
        listed = {t: [p for p in visible if p.startswith(f"{t}/")] for t in tables}
        markers = [p for p in visible if p.startswith(f"{GENERATIONS}/") and p.endswith(".json")]
        manifest, run_id, bad_manifest = _manifest(store, RUN_MANIFEST in paths)
        jobs = [(t, rel) for t in tables for rel in listed[t]]
        reads = _map(store, lambda job: _read(store, *job, SCHEMAS[job[0]], job[0] == TRIALS), jobs)
        damaged = [bad_manifest] if bad_manifest else []
        trials = SCHEMAS[TRIALS].empty_table().append_column("filename", pa.array([], pa.string()))
        by_table: dict[str, list[_Read]] = {t: [] for t in tables}
        for (t, _), r in zip(jobs, reads, strict=True):
            by_table[t].append(r)
        for t in tables:
            bad = {r.rel: r.reason for r in by_table[t] if r.reason}
            good = [r for r in by_table[t] if not r.reason]
            if good:
                ids = pa.concat_tables([r.ids for r in good], promote_options="permissive")
                bad.update(check_rows(ids, t, run_id, {r.rel: r.rel for r in good}))
            damaged += [Damaged(rel, why) for rel, why in sorted(bad.items())]
            if t == TRIALS:
                usable = [r.rows for r in good if r.rel not in bad]
                if usable:  # as `read_checked` gives them (with the file's name kept)
                    trials = _conform(
                        pa.concat_tables(usable, promote_options="permissive"), SCHEMAS[TRIALS]
                    )
        complete = {
            (population_of_marker(p), g) for p in markers if (g := generation_of(p)) is not None
        }
        reasons = {d.path: d.reason for d in damaged}
        if len(tables) == len(SCHEMAS):  # across tables: only with every table read
            damaged += incomplete_trials(listed, reasons, complete)
        return cls(store, listed, markers, paths, manifest, run_id, damaged, trials, tables)

    # -- after `integrity.quarantine` moved files aside ---------------------------------------
    def moved(self, rel: str, dest: str) -> None:
        """`rel` is now at `dest`: out of the listing and, for a trials/ file, of the rows."""
        self.paths.discard(rel)
        self.paths.add(dest)
        table = rel.partition("/")[0]
        if rel in self.listed.get(table, ()):
            self.listed[table].remove(rel)
        if table == TRIALS:
            keep = pc.not_equal(self.trials.column("filename"), rel)
            self.trials = self.trials.filter(keep)

    # -- the readers' views -------------------------------------------------------------------
    def trial_rows(self) -> dict[str, dict[str, Any]]:
        """{relative path: row} of the usable trials/ files."""
        return {r["filename"]: r for r in self.trials.to_pylist()}

    def unusable_trial_files(self) -> list[str]:
        """trials/*.parquet files that are listed but give no usable row (a damaged file not
        moved aside, a stray): the writer's readers treat those one by one, as before."""
        usable = set(self.trials.column("filename").to_pylist())
        return [
            p for p in self.listed.get(TRIALS, []) if p.endswith(".parquet") and p not in usable
        ]

    def has_marker(self, rel: str) -> bool:
        return rel in self.paths


def _list(store: Store) -> dict[str, pafs.FileInfo]:
    """Every file below the root, by relative path: the one listing."""
    sel = pafs.FileSelector(store.root, recursive=True, allow_not_found=True)
    try:
        infos = store.fs.get_file_info(sel)
    except (FileNotFoundError, NotADirectoryError):
        return {}
    start = len(store.root) + 1
    return {i.path[start:]: i for i in infos if i.type == pafs.FileType.File}


def _manifest(store: Store, present: bool) -> tuple[dict[str, Any], str | None, Damaged | None]:
    """run.json (parsed by results/plan.py), its run id and a Damaged entry if it is there
    but unreadable (not read when the listing lacks it)."""
    data = store.read_bytes(RUN_MANIFEST) if present else None
    if data is None:
        return {}, None, None
    try:
        obj = parse_manifest(data)
    except ManifestError as e:
        return {}, None, Damaged(RUN_MANIFEST, e.reason)
    rid = obj.get("run_id")
    return obj, (str(rid) if rid is not None else None), None


def _map(store: Store, fn: Callable[[Any], Any], jobs: Sequence[Any]) -> list[Any]:
    """fn over jobs, in order; concurrently on an object store (each job waits on the
    network), one by one on local disk (two cores: threads would only contend)."""
    if store.is_local or len(jobs) < 2:
        return [fn(j) for j in jobs]
    with ThreadPoolExecutor(max_workers=min(OBJECT_STORE_THREADS, len(jobs))) as pool:
        return list(pool.map(fn, jobs))


def _read(store: Store, table: str, rel: str, schema: pa.Schema, keep: bool) -> _Read:
    """One file of `table`: its path checked, then read once, whole, and checked in memory
    as `check_footer` and `read_checked` check it. With `keep`, its rows as `_read_files`
    gives them before conforming (the partition's generation and a `filename` column)."""
    m = _PATH_RE.match(rel)
    if m is None or m.group("table") != table:
        return _Read(rel, reason=f"not a {table}/generation=N/<key>.parquet file (stray file?)")
    try:
        pf = pq.ParquetFile(pa.BufferReader(pa.py_buffer(store.read_object(rel))))
        got = pf.schema_arrow
    except Exception as e:
        return _Read(rel, reason=f"not a readable Parquet file, truncated or damaged "
                                 f"({_first_line(e)})")  # fmt: skip
    why = footer_reason(table, got, schema)
    if why:
        return _Read(rel, reason=why)
    try:
        # one small file: its own threads would only add overhead (files run in parallel)
        t = pf.read(use_threads=False)
    except Exception as e:  # a page damaged behind a good footer
        return _Read(rel, reason=f"unreadable Parquet data ({_first_line(e)})")
    name = pa.array([rel] * t.num_rows, pa.string())
    # only the columns `check_rows` looks at, conformed as a whole read conforms them
    ids_schema = pa.schema([schema.field("trial_id"), schema.field("run_id")])
    ids = _conform(t.select([c for c in ids_schema.names if c in t.column_names]), ids_schema)
    ids = ids.append_column("filename", name)
    if not keep:  # checked, not kept
        return _Read(rel, ids=ids)
    if "generation" not in t.column_names:  # the partition's, as a hive read gives it
        t = t.append_column("generation", pa.array([generation_of(rel)] * t.num_rows, pa.int64()))
    return _Read(rel, rows=t.append_column("filename", name), ids=ids)


def _read_once(
    store: Store, table: str, files: Sequence[str], schema: pa.Schema, run_id: str | None
) -> tuple[pa.Table, dict[str, str]]:
    """`read_checked` on an object store: each file read once, whole, concurrently, and
    checked in memory (the same verdicts; 1 request a file on S3 instead of about 7)."""
    reads = _map(store, lambda rel: _read(store, table, rel, schema, True), list(files))
    bad = {r.rel: r.reason for r in reads if r.reason}
    good = [r for r in reads if not r.reason]
    if not good:
        return schema.empty_table(), bad
    got = _conform(pa.concat_tables([r.rows for r in good], promote_options="permissive"), schema)
    rows_bad = check_rows(got, table, run_id, {r.rel: r.rel for r in good})
    if rows_bad:
        bad.update(rows_bad)
        drop = pa.array(sorted(rows_bad), pa.string())
        got = got.filter(pc.invert(pc.is_in(got.column("filename"), value_set=drop)))
    return got.drop_columns(["filename"]), bad


# -- the driver's scan, handed to the readers Tune sets up --------------------------------
_handed: dict[tuple[str, str], StoreScan] = {}
_handed_lock = threading.Lock()
READERS = ("writer", "progress")


def hand_over(scan: StoreScan, readers: Sequence[str] = READERS) -> None:
    """Leave `scan` for each of `readers` of its store (each takes it once)."""
    with _handed_lock:
        for r in readers:
            _handed[(scan.store.uri, r)] = scan


def withdraw(uri: str) -> None:
    """Forget any scan left for `uri` (a new run: nothing stored to take)."""
    with _handed_lock:
        for k in [k for k in _handed if k[0] == uri]:
            del _handed[k]


def take(uri: str, reader: str) -> StoreScan | None:
    """The scan left for `reader` of `uri`, once; None when there is none (read afresh)."""
    with _handed_lock:
        return _handed.pop((uri, reader), None)
