"""Damaged, foreign and stray files in a results store: found, named, kept out of the numbers.

A file under `trials/`, `episodes/` (or any other table directory) is used only if:
- it sits at `<table>/generation=N/<key>.parquet`;
- its Parquet footer reads (a truncated or non-Parquet file fails here), it has the table's
  key columns, and every column it shares with the schema has a compatible type;
- its rows read, and they belong where the file is: `trial_id` is the file's key, the key's
  generation is the partition's, `run_id` is the run's (run.json) and a `trials/` file holds
  exactly one row.

What fails is skipped with a one-line reason (`Damaged.line()`): `amr-ray report` prints it
as a warning and reports the rest, the dashboard shows it above the run, and `--resume`
moves it aside with `quarantine` (into `_damaged/`, which readers ignore) so that its trial
is re-run. Nothing here raises on a bad file.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

import duckdb
import pyarrow as pa
import pyarrow.parquet as pq

from amr_ray.results.schema import AGENTS, RUN_MANIFEST, SCHEMAS, TRIALS
from amr_ray.results.store import Store

QUARANTINE = "_damaged"
# columns a file of a table must have for its rows to mean anything
KEY_COLUMNS = ("trial_id", "member", "arm", "status", "episode")
ROWS_PER_FILE = {TRIALS: 1, AGENTS: 1}
_PATH_RE = re.compile(r"^(?P<table>[^/]+)/generation=(?P<gen>\d+)/(?P<key>[^/]+)\.parquet$")
_KEY_GEN_RE = r"(?:^|\.)g(\d{3,})-[a-z]+-\d{2,}$"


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
        got = con.execute(_ROWS_SQL, {"key_re": _KEY_GEN_RE, "run_id": run_id}).fetchall()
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
    import json

    data = store.read_bytes(RUN_MANIFEST)
    if data is None:
        return None, None
    try:
        obj = json.loads(data)
    except ValueError as e:
        return None, Damaged(RUN_MANIFEST, f"not valid JSON ({_first_line(e)})")
    if not isinstance(obj, dict):
        return None, Damaged(RUN_MANIFEST, "not a JSON object")
    rid = obj.get("run_id")
    return (str(rid) if rid is not None else None), None


def table_files(store: Store, table: str) -> list[str]:
    """Every visible file under a table directory (not only *.parquet: strays too)."""
    return store.list_files(table)


def scan(uri: str) -> list[Damaged]:
    """Every damaged, foreign or stray file of the store at `uri` (reads everything)."""
    from amr_ray.results.query import read_checked

    store = Store.open(uri)
    run_id, manifest = run_id_of(store)
    out = [manifest] if manifest else []
    for table in sorted(set(SCHEMAS) | set(_extra_tables(store))):
        schema = SCHEMAS.get(table)
        if schema is None:
            continue
        _, bad = read_checked(store, table, table_files(store, table), schema, run_id)
        out += [Damaged(rel, why) for rel, why in sorted(bad.items())]
    return out


def _extra_tables(store: Store) -> list[str]:
    return [d for d in store.list_dirs() if d in SCHEMAS]


def quarantine(uri: str) -> list[Damaged]:
    """Move every damaged file to `_damaged/<its path>` (hidden from readers, kept for the
    user); returns what was moved. For `--resume`: a moved trial file counts as missing and
    its trial is re-run, and write-once can then store the new result."""
    store = Store.open(uri)
    moved = []
    for d in scan(uri):
        if d.path == RUN_MANIFEST or not d.path.endswith(".parquet"):
            continue  # the run's identity, or a stray non-Parquet file: nothing reads it
        dest = store.path(f"{QUARANTINE}/{d.path}")
        store.fs.create_dir(dest.rpartition("/")[0], recursive=True)
        store.fs.move(store.path(d.path), dest)
        moved.append(d)
    return moved


def resume_hook(uri: str) -> None:
    """The service's call on `--resume`, before it reads the store: one line per damaged file,
    each moved aside (its trial will be re-run)."""
    import sys

    for d in quarantine(uri):
        print(
            f"amr-ray: warning: {d.line(uri)}; moved to {QUARANTINE}/, its trial will be re-run",
            file=sys.stderr,
            flush=True,
        )
