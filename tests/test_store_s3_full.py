"""A full object store stops a run as a full disk does: Store raises StorageFull (the driver's
one line and exit 74, service/experiment.py), with the errno of a full device or of a quota.

The server is a few lines of http.server answering as MinIO and Ceph RGW do when out of
space (moto has no such state): the S3 requests before the write succeed, and the PutObject
of the file fails with the given HTTP status and S3 error name. What pyarrow makes of that
reply is what Store sees in production, so the test goes through pyarrow's real S3 client."""

from __future__ import annotations

import errno
import http.server
import threading

import pytest

from amr_ray.results.store import StorageFull, Store, is_full

LISTING = (
    b'<?xml version="1.0" encoding="UTF-8"?><ListBucketResult '
    b'xmlns="http://s3.amazonaws.com/doc/2006-03-01/"><Name>b</Name><KeyCount>0</KeyCount>'
    b"<MaxKeys>1000</MaxKeys><IsTruncated>false</IsTruncated></ListBucketResult>"
)


class _OutOfSpace(http.server.BaseHTTPRequestHandler):
    """Every request succeeds but a PutObject of a file (a key with a dot in its last part),
    which fails with the server's `reply` = (HTTP status, S3 error name)."""

    reply: tuple[int, str] = (507, "XMinioStorageFull")

    def log_message(self, *args) -> None:
        pass

    def _send(self, status: int, body: bytes = b"") -> None:
        self.send_response(status)
        self.send_header("Content-Type", "application/xml")
        self.send_header("Content-Length", str(len(body)))
        self.end_headers()
        if self.command != "HEAD":
            self.wfile.write(body)

    def _is_file(self) -> bool:
        return "." in self.path.split("?")[0].rsplit("/", 1)[-1]

    def do_HEAD(self) -> None:
        self._send(404 if self._is_file() else 200)

    def do_GET(self) -> None:
        self._send(200, LISTING)

    def do_PUT(self) -> None:
        self.rfile.read(int(self.headers.get("Content-Length", 0)))
        if not self._is_file():
            return self._send(200)  # a directory marker
        status, code = self.server.reply  # type: ignore[attr-defined]
        key = self.path.split("?")[0]
        self._send(
            status,
            f"<?xml version='1.0' encoding='UTF-8'?><Error><Code>{code}</Code>"
            f"<Message>out of space</Message><Key>{key}</Key><RequestId>1</RequestId>"
            "</Error>".encode(),
        )


@pytest.fixture(scope="module")
def server():
    srv = http.server.ThreadingHTTPServer(("127.0.0.1", 0), _OutOfSpace)
    thread = threading.Thread(target=srv.serve_forever, daemon=True)
    thread.start()
    yield srv
    srv.shutdown()
    srv.server_close()


@pytest.fixture
def store(server, monkeypatch) -> Store:
    for k, v in {"AWS_ACCESS_KEY_ID": "x", "AWS_SECRET_ACCESS_KEY": "y",
                 "AWS_EC2_METADATA_DISABLED": "true"}.items():  # fmt: skip
        monkeypatch.setenv(k, v)
    port = server.server_address[1]
    return Store.open(f"s3://b/run?endpoint_override=127.0.0.1:{port}&scheme=http&region=us-east-1")


@pytest.mark.parametrize(
    ("status", "code", "want"),
    [(507, "XMinioStorageFull", errno.ENOSPC),  # MinIO below its free-drive threshold
     (403, "QuotaExceeded", errno.EDQUOT),  # Ceph RGW over a bucket or user quota
     (507, "InsufficientStorage", errno.ENOSPC)],  # any server's 507
)  # fmt: skip
@pytest.mark.parametrize("how", ["write_once", "overwrite"])
def test_a_full_object_store_raises_storage_full(server, store, status, code, want, how):
    server.reply = (status, code)
    with pytest.raises(StorageFull) as caught:
        getattr(store, how)("trials/generation=0/g000-amr-00.parquet", b"rows")
    e = caught.value
    assert e.errno == want and is_full(e)
    assert e.filename == store.path("trials/generation=0/g000-amr-00.parquet")


def test_another_object_store_error_stays_what_it_was(server, store):
    server.reply = (403, "AccessDenied")
    with pytest.raises(OSError) as caught:
        store.write_once("status.json", b"{}")
    assert not isinstance(caught.value, StorageFull) and not is_full(caught.value)
    assert "AccessDenied" in str(caught.value) or "ACCESS_DENIED" in str(caught.value)
