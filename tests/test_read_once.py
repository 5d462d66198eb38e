"""Issue 17, "results read once": a resume lists the store once and reads each file of it at
most once, and what it reads from that one scan is what the separate reads said.

Counted through a filesystem wrapper (every listing and every file opened), so the figures
are exact and independent of the machine; the time they save is the benchmark's business
(benchmarks/results_store.py). The wrapper is not a LocalFileSystem, so the scan takes its
object-store path (files read concurrently)."""

from __future__ import annotations

import shutil
import sys
import threading
from collections import Counter
from pathlib import Path
from typing import Any

import pyarrow.fs as pafs
import pytest

sys.path.insert(0, str(Path(__file__).parent))

from _results_data import RUN_ID, STUDY_POPULATIONS, write_study

from amr_ray.results import integrity
from amr_ray.results.query import Results
from amr_ray.results.run_writer import ResultsWriter
from amr_ray.results.schema import SCHEMAS, TRIALS
from amr_ray.results.store import Store
from amr_ray.results.writer import read_trial_statuses, read_trial_values
from amr_ray.service import progress

GENS, POP, BASE = 2, 3, 1
TRIALS_N = len(STUDY_POPULATIONS) * GENS * (POP + BASE)


class Counting(pafs.FileSystemHandler):
    """LocalFileSystem, with every listing (FileSelector) and every file opened for
    reading counted, by path."""

    def __init__(self) -> None:
        self.fs = pafs.LocalFileSystem()
        self.listings: list[str] = []
        self.opened: Counter[str] = Counter()
        self.infos: Counter[str] = Counter()  # get_file_info of single paths (HEAD-like)
        self._lock = threading.Lock()

    def reset(self) -> None:
        with self._lock:
            self.listings.clear()
            self.opened.clear()
            self.infos.clear()

    def get_type_name(self) -> str:
        return "counting"

    def normalize_path(self, path: str) -> str:
        return path

    def get_file_info(self, paths: list[str]) -> list[pafs.FileInfo]:
        with self._lock:
            self.infos.update(paths)
        return self.fs.get_file_info(paths)

    def get_file_info_selector(self, selector: pafs.FileSelector) -> list[pafs.FileInfo]:
        with self._lock:
            self.listings.append(selector.base_dir)
        return self.fs.get_file_info(selector)

    def _opened(self, path: str) -> None:
        with self._lock:
            self.opened[path] += 1

    def open_input_stream(self, path: str) -> Any:
        self._opened(path)
        return self.fs.open_input_stream(path)

    def open_input_file(self, path: str) -> Any:
        self._opened(path)
        return self.fs.open_input_file(path)

    # writing and moving: passed through (quarantine moves, the writer writes run.json)
    def create_dir(self, path: str, recursive: bool) -> None:
        self.fs.create_dir(path, recursive=recursive)

    def delete_dir(self, path: str) -> None:
        self.fs.delete_dir(path)

    def delete_dir_contents(self, path: str, missing_dir_ok: bool = False) -> None:
        self.fs.delete_dir_contents(path, missing_dir_ok=missing_dir_ok)

    def delete_root_dir_contents(self) -> None:
        raise NotImplementedError

    def delete_file(self, path: str) -> None:
        self.fs.delete_file(path)

    def move(self, src: str, dest: str) -> None:
        self.fs.move(src, dest)

    def copy_file(self, src: str, dest: str) -> None:
        self.fs.copy_file(src, dest)

    def open_output_stream(self, path: str, metadata: Any = None) -> Any:
        return self.fs.open_output_stream(path, metadata=metadata)

    def open_append_stream(self, path: str, metadata: Any = None) -> Any:
        return self.fs.open_append_stream(path, metadata=metadata)


@pytest.fixture(scope="module")
def pristine(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("study")
    run = write_study(str(root), generations=GENS, population=POP, baseline=BASE)
    return Path(run.results)


@pytest.fixture
def results(pristine: Path, tmp_path: Path) -> Path:
    dst = tmp_path / "study-test" / "results"
    shutil.copytree(pristine, dst)
    return dst


def _counting(path: Path) -> tuple[Store, Counting]:
    handler = Counting()
    return Store(fs=pafs.PyFileSystem(handler), root=str(path), uri=str(path)), handler


def _files(path: Path) -> list[str]:
    return sorted(str(p) for p in path.rglob("*") if p.is_file())


def _table_files(path: Path) -> list[str]:
    return [f for f in _files(path) if Path(f).relative_to(path).parts[0] in SCHEMAS]


def test_the_scan_lists_once_and_reads_each_file_once(results):
    store, fs = _counting(results)
    scan = integrity.StoreScan.read(store)
    assert fs.listings == [str(results)]
    want = {f: 1 for f in _table_files(results)}
    want[str(results / "run.json")] = 1
    assert dict(fs.opened) == want
    assert not fs.infos  # no file asked after one by one
    assert scan.damaged == [] and scan.run_id == RUN_ID
    assert scan.trials.num_rows == len(scan.listed[TRIALS]) == TRIALS_N


def test_a_resume_reads_nothing_after_its_scan(results):
    """Quarantine, recorded fitness, the writer's and the console's setup all from the one
    scan: nothing listed or read again (the writer only writes its status)."""
    trial = "trials/generation=1/pend-s1.g001-amr-02.parquet"
    episodes = "episodes/generation=0/reacher-s1.g000-amr-00.parquet"
    (results / trial).write_bytes((results / trial).read_bytes()[:40])  # truncated
    (results / episodes).write_bytes(b"not parquet")
    store, fs = _counting(results)
    scan = integrity.StoreScan.read(store)
    # the damaged episodes file makes its trial's row incomplete: named too
    its_row = "trials/generation=0/reacher-s1.g000-amr-00.parquet"
    assert {d.path for d in scan.damaged} == {trial, episodes, its_row}
    fs.reset()
    moved = integrity.quarantine(store.uri, scan)
    assert {d.path for d in moved} == {trial, episodes, its_row}
    assert (results / "_damaged" / trial).exists() and not (results / trial).exists()
    values = read_trial_values(store, "fitness", scan)
    statuses = read_trial_statuses(store, scan)
    assert len(values) == len(statuses) == TRIALS_N - 2  # the two moved trials
    integrity.hand_over(scan)
    manifest = integrity.run_id_of(Store.open(str(results)))
    assert manifest == (RUN_ID, None)
    writer = ResultsWriter(store, run_id=RUN_ID, experiment=_experiment(results))
    writer.setup()
    rows = progress.stored_trials(store.uri)
    assert len(rows) == TRIALS_N - 2
    assert fs.listings == [] and fs.opened == Counter(), (fs.listings, fs.opened)
    # and each was taken once: a second setup reads the store afresh
    assert integrity.take(store.uri, "writer") is None
    assert integrity.take(store.uri, "progress") is None


def _experiment(results: Path) -> dict[str, Any]:
    import json

    return json.loads((results / "run.json").read_text())["config"]


def test_what_the_scan_gives_is_what_the_separate_reads_gave(results):
    """The same verdicts, values, statuses and console rows as reading file by file, on a
    store with a damaged trial file left in place (the readers skip it)."""
    trial = "trials/generation=0/reacher-s1.g000-baseline-00.parquet"
    (results / trial).write_bytes(b"PAR1 damaged")
    old_damaged = _damaged_file_by_file(results)
    scan = integrity.StoreScan.read(str(results))
    assert [(d.path, d.reason) for d in scan.damaged] == old_damaged
    assert trial in {d.path for d in scan.damaged}
    integrity.quarantine(str(results), scan)
    assert read_trial_values(str(results), "fitness", scan) == read_trial_values(str(results))
    assert read_trial_statuses(str(results), scan) == read_trial_statuses(str(results))
    res = Results.open(str(results))
    try:
        cols = ["trial_id", "population", "generation", "arm", "member", "status", "fitness"]
        want = [tuple(r) for r in res.trials()[cols].itertuples(index=False)]
    finally:
        res.close()
    integrity.hand_over(scan, ["progress"])
    got = [tuple(getattr(t, c) for c in cols) for t in progress.stored_trials(str(results))]
    alone = [tuple(getattr(t, c) for c in cols) for t in progress.stored_trials(str(results))]
    assert got == want == alone and len(want) == TRIALS_N - 1


def _damaged_file_by_file(results: Path) -> list[tuple[str, str]]:
    """integrity.scan as it was before the one scan: per table, footers then rows."""
    store = Store.open(str(results))
    run_id, _ = integrity.run_id_of(store)
    out: list[integrity.Damaged] = []
    listed = {}
    for table in sorted(SCHEMAS):
        listed[table] = store.list_files(table)
        _, bad = integrity.read_checked(store, table, listed[table], SCHEMAS[table], run_id)
        out += [integrity.Damaged(rel, why) for rel, why in sorted(bad.items())]
    damaged = {d.path: d.reason for d in out}
    out += integrity.incomplete_trials(listed, damaged, integrity.complete_generations(store))
    return [(d.path, d.reason) for d in out]


def test_a_new_run_takes_no_scan_left_by_an_earlier_one(results):
    scan = integrity.StoreScan.read(str(results))
    integrity.hand_over(scan)
    integrity.withdraw(str(results))
    assert integrity.take(str(results), "writer") is None
    assert integrity.take(str(results), "progress") is None


def test_results_reads_episode_rows_only_where_a_query_needs_them(results, monkeypatch):
    """A study's summary and progress (the dashboard's first paint) read trials/ only; the
    first episodes query reads episodes/, and `damaged` checks every table."""
    from amr_ray.results import query
    from amr_ray.results.aggregate import study_summary

    store, fs = _counting(results)
    opened_any = Store.open.__func__

    def open_counted(cls: type, uri: str) -> Store:
        return store if uri == str(results) else opened_any(cls, uri)

    monkeypatch.setattr(query.Store, "open", classmethod(open_counted))

    def read(table: str) -> set[str]:
        return {p for p in fs.opened if Path(p).relative_to(results).parts[0] == table}

    res = Results.open(str(results))
    try:
        study_summary(res), res.progress(), res.trials(), res.generation_summary()
        assert read(TRIALS) and not read("episodes") | read("evaluations") | read("agents")
        episodes = res.episodes()
        assert len(episodes) and read("episodes") == {
            f for f in _table_files(results) if "/episodes/" in f
        }
        assert not read("evaluations")
        assert res.damaged == {}
        assert read("evaluations") and read("agents")
    finally:
        res.close()


def test_an_object_store_reads_each_file_once_with_the_same_rows_and_verdicts(results):
    """read_checked on an object store (one read a file, checked in memory) gives the rows
    and the verdicts that DuckDB's read of the same local files gives."""
    (results / "episodes/generation=1/pend-s1.g001-amr-01.parquet").write_bytes(b"PAR1 bad")
    stray = results / "evaluations/generation=0/notes.txt"
    stray.write_text("not a results file")
    local = Store.open(str(results))
    remote, fs = _counting(results)
    for table, schema in SCHEMAS.items():
        files = local.list_files(table)
        fs.reset()
        want, want_bad = integrity.read_checked(local, table, files, schema, RUN_ID)
        got, got_bad = integrity.read_checked(remote, table, files, schema, RUN_ID)
        assert got_bad == want_bad, table
        assert set(fs.opened) == {str(results / f) for f in files if f.endswith(".parquet")}
        assert set(fs.opened.values()) <= {1}, table
        assert got.column_names == want.column_names, table
        keys = [(c, "ascending") for c in ("trial_id", "episode") if c in schema.names]
        if table == "evaluations":
            keys += [("eval_index", "ascending"), ("eval_episode", "ascending")]
        assert got.sort_by(keys).equals(want.sort_by(keys)), table
        named = {"episodes": "pend-s1.g001-amr-01.parquet", "evaluations": "notes.txt"}
        if table in named:  # the damaged file and the stray: named, not read into rows
            assert [f for f in got_bad if f.endswith(named[table])], table
