"""Loading a table of a store into Arrow, skipping what integrity.py finds damaged, foreign
or stray; `FileCache` keeps what it read (result files are write-once), so a long-lived
reader (the dashboard) reads only the files that appeared since its last look."""

from __future__ import annotations

import threading
from collections.abc import Sequence

import pyarrow as pa

from amr_ray.results import integrity
from amr_ray.results.integrity import _conform, read_checked
from amr_ray.results.store import Store


class FileCache:
    """Tables already read, by file: result files are immutable, so a long-lived reader
    (the dashboard) reads only the files that appeared since its last look. Damaged files
    are remembered too (and reported again, not re-read)."""

    _MAX_CHUNKS = 16

    def __init__(self) -> None:
        self._chunks: dict[tuple[str, str], list[tuple[frozenset[str], pa.Table]]] = {}
        self._bad: dict[tuple[str, str], dict[str, str]] = {}
        self._lock = threading.Lock()

    def load(
        self,
        store: Store,
        table: str,
        schema: pa.Schema,
        run_id: str | None = None,
        damaged: dict[str, str] | None = None,
        files: Sequence[str] | None = None,
    ) -> pa.Table:
        """The usable rows of `table`'s files (`files`: the caller's listing of them, else
        listed here)."""
        files = store.list_files(table) if files is None else list(files)
        key = (store.uri, table)
        with self._lock:
            bad = {f: why for f, why in self._bad.get(key, {}).items() if f in set(files)}
            files = [f for f in files if f not in bad]
            if not files:
                self._bad[key] = bad
                if damaged is not None:
                    damaged.update(bad)
                return schema.empty_table()
            chunks = self._chunks.get(key, [])
            have = frozenset().union(*(paths for paths, _ in chunks))
            if not have <= set(files):  # files vanished (store replaced): start over
                chunks, have = [], frozenset()
            new = [f for f in files if f not in have]
            if new:
                got, new_bad = read_checked(store, table, new, schema, run_id)
                bad.update(new_bad)
                new = [f for f in new if f not in new_bad]
                # one chunk, not one per file: every filter and query over a table of
                # 10,800 one-row chunks (a paper study's trials/) pays per chunk
                chunks = [*chunks, (frozenset(new), got.combine_chunks())]
            if len(chunks) > self._MAX_CHUNKS:
                chunks = [(have | frozenset(new), _concat([t for _, t in chunks], schema))]
            self._chunks[key] = chunks
            self._bad[key] = bad
            if damaged is not None:
                damaged.update(bad)
            return _concat([t for _, t in chunks], schema)

    def footer_problems(
        self, store: Store, table: str, files: Sequence[str], schema: pa.Schema
    ) -> dict[str, str]:
        """{file: why} of the files whose footer does not read (`integrity.check_footer`),
        each file checked once (files are write-once)."""
        key = (store.uri, f"{table}:footers")
        with self._lock:
            seen = self._bad.setdefault(key, {})
            for rel in files:
                if rel not in seen:
                    seen[rel] = integrity.check_footer(store, table, rel, schema) or ""
            return {rel: seen[rel] for rel in files if seen[rel]}


def _concat(tables: list[pa.Table], schema: pa.Schema) -> pa.Table:
    if len(tables) == 1:
        return tables[0]
    return _conform(pa.concat_tables(tables, promote_options="permissive"), schema)
