"""Reads from an S3 store cost one request a file (issue 17: "resume in one listing plus one
read per trial file"), counted at a moto server on loopback: pyarrow's streams HEAD an object
before they GET it, `Store.read_object` does not. Also what the client is made from."""

from __future__ import annotations

import contextlib
import logging
import os
import threading
from collections import Counter
from collections.abc import Callable, Iterator
from typing import Any

import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from amr_ray.results import integrity
from amr_ray.results.schema import TRIALS
from amr_ray.results.store import Store, s3_client_kwargs
from tests._s3 import server_env
from tests._service import free_port

BUCKET = "reads"


class _Counting:
    """WSGI middleware: the requests moto answers, by method (GET, HEAD, PUT, ...)."""

    def __init__(self, app: Callable) -> None:
        self.app = app
        self.counts: Counter[str] = Counter()
        self.lock = threading.Lock()

    def __call__(self, environ: dict[str, Any], start_response: Callable) -> Any:
        with self.lock:
            self.counts[environ["REQUEST_METHOD"]] += 1
        return self.app(environ, start_response)

    def take(self) -> dict[str, int]:
        with self.lock:
            out, self.counts = dict(self.counts), Counter()
        return out


@contextlib.contextmanager
def _env(values: dict[str, str]) -> Iterator[None]:
    saved = {k: os.environ.get(k) for k in values}
    os.environ.update(values)
    try:
        yield
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


@pytest.fixture(scope="module")
def s3() -> Iterator[tuple[str, _Counting]]:
    """(s3:// URI of an empty prefix, the server's request counter)."""
    pytest.importorskip("moto.server")
    import boto3
    from moto.moto_server.werkzeug_app import (
        DomainDispatcherApplication,
        MotoRequestHandler,
        create_backend_app,
    )
    from werkzeug.serving import make_server

    port = free_port()
    logging.getLogger("werkzeug").setLevel(logging.ERROR)
    counting = _Counting(DomainDispatcherApplication(create_backend_app))
    server = make_server("127.0.0.1", port, counting, True, request_handler=MotoRequestHandler)
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    env = server_env(port)
    try:
        with _env(env):
            boto3.client("s3").create_bucket(Bucket=BUCKET)
            yield f"s3://{BUCKET}/store", counting
    finally:
        server.shutdown()
        thread.join()


def _put(store: Store, rel: str, data: bytes) -> None:
    assert store.write_once(rel, data)


def _parquet(trial_id: str) -> bytes:
    sink = pa.BufferOutputStream()
    table = pa.table({"trial_id": [trial_id], "run_id": ["r1"], "status": ["ok"]})
    pq.write_table(table, sink)
    return sink.getvalue().to_pybytes()


def test_read_object_is_one_get(s3: tuple[str, _Counting]) -> None:
    uri, counting = s3
    store = Store.open(uri)
    _put(store, "a/one.bin", b"hello")
    counting.take()
    assert store.read_object("a/one.bin") == b"hello"
    assert counting.take() == {"GET": 1}
    assert store.read_bytes("a/one.bin") == b"hello"
    assert counting.take() == {"GET": 1}
    # pyarrow's own stream, for comparison: what read_object saves
    with store.fs.open_input_stream(store.path("a/one.bin")) as f:
        assert f.read() == b"hello"
    assert counting.take() == {"HEAD": 1, "GET": 1}


def test_missing_object(s3: tuple[str, _Counting]) -> None:
    store = Store.open(s3[0])
    with pytest.raises(FileNotFoundError):
        store.read_object("no/such.bin")
    assert store.read_bytes("no/such.bin") is None


def test_parquet_table_in_one_get(s3: tuple[str, _Counting]) -> None:
    uri, counting = s3
    store = Store.open(uri)
    rel = f"{TRIALS}/generation=0/t-1.parquet"
    _put(store, rel, _parquet("t-1"))
    counting.take()
    t = store.read_table(rel, columns=["status"])
    assert t.column_names == ["status"] and t.column("status").to_pylist() == ["ok"]
    assert counting.take() == {"GET": 1}


def test_scan_reads_each_file_once(s3: tuple[str, _Counting]) -> None:
    """The resume's scan of an S3 store: one listing, then one GET per file, no HEAD."""
    uri = f"{s3[0]}-scan"
    counting = s3[1]
    store = Store.open(uri)
    names = [f"{TRIALS}/generation=0/t-{i}.parquet" for i in range(5)]
    for i, rel in enumerate(names):
        _put(store, rel, _parquet(f"t-{i}"))
    counting.take()
    scan = integrity.StoreScan.read(uri)
    got = counting.take()
    assert got.get("HEAD", 0) == 0, got
    assert got.get("GET", 0) == 1 + len(names), got  # the listing is a GET too
    assert sorted(scan.listed[TRIALS]) == names


def test_client_options_follow_the_uri() -> None:
    kw = s3_client_kwargs(
        "s3://AK:S%2FK@bucket/p?endpoint_override=host:9000&scheme=http&region=eu"
    )
    assert kw == {
        "endpoint_url": "http://host:9000",
        "region_name": "eu",
        "aws_access_key_id": "AK",
        "aws_secret_access_key": "S/K",
    }
    assert s3_client_kwargs("s3://bucket/p") == {}
    assert s3_client_kwargs("s3://b/p?endpoint_override=https://h")["endpoint_url"] == "https://h"
