"""Atomic, write-once file I/O for a results store, over pyarrow.fs.

A store is opened from a local path or any URI `pyarrow.fs.FileSystem.from_uri` understands
(`s3://bucket/prefix`, `gs://...`, `file:///...`). For S3 the endpoint comes from the
environment (`AWS_ENDPOINT_URL`, honoured by Arrow) or the query string
(`s3://bucket/prefix?endpoint_override=http://host:9000`).

Visibility rules (SPEC §4):
- local disk: write a hidden temp name beside the final file, then link it to the final name
  (a rename that never replaces: the first writer wins), then drop the temp name;
- object stores: one `open_output_stream` to the final key; the object appears only when the
  upload completes.
Write-once means: when the final file exists, nothing is written.

Reads: `read_object` reads a whole file. On S3 that is one GetObject through boto3 (which
the run lease needs anyway), where pyarrow's streams first HEAD the object for its size:
the resume scan and `Results.open` read thousands of small files, so this halves their
requests (benchmarks/README.md, "results read once").
"""

from __future__ import annotations

import contextlib
import errno
import os
import threading
import time
from dataclasses import dataclass
from typing import Any
from urllib.parse import unquote, urlsplit

import pyarrow as pa
import pyarrow.fs as pafs
import pyarrow.parquet as pq

from amr_ray.results.schema import is_hidden, temp_name

# A full device or an exhausted quota: retrying does not help, the run must stop and say
# where space is needed (service/experiment.py prints the one line).
FULL_ERRNOS = frozenset({errno.ENOSPC, errno.EDQUOT})


class StorageFull(OSError):
    """A write failed for want of space; `filename` is the file that was being written (its
    final name, not the temp name). An OSError, so every `except OSError` still holds."""


def is_full(e: BaseException) -> bool:
    return isinstance(e, OSError) and e.errno in FULL_ERRNOS


def _full(e: OSError, final: str) -> StorageFull:
    return StorageFull(e.errno, e.strerror or os.strerror(e.errno or 0), final)


# An object store says the same with an error name and no errno, which pyarrow's OSError
# carries in its text ("... AWS Error UNKNOWN (HTTP status 507) during PutObject operation:
# Unable to parse ExceptionName: XMinioStorageFull Message: ..."): MinIO's storage full and
# any 507 Insufficient Storage are a full device, Ceph RGW's QuotaExceeded (403) a quota.
OBJECT_STORE_FULL = (
    ("XMinioStorageFull", errno.ENOSPC),
    ("HTTP status 507", errno.ENOSPC),
    ("QuotaExceeded", errno.EDQUOT),
)


def _object_store_full(e: OSError, final: str) -> StorageFull | None:
    text = str(e)
    for marker, code in OBJECT_STORE_FULL:
        if marker in text:
            return StorageFull(code, f"{os.strerror(code)} ({marker})", final)
    return None


def _object_write(fs: pafs.FileSystem, final: str, data: bytes) -> None:
    """Write `final` on an object store (one PutObject: the key appears only when whole),
    a full store or an exhausted quota raised as StorageFull, as a full local disk is."""
    try:
        fs.create_dir(final.rpartition("/")[0], recursive=True)
        with fs.open_output_stream(final) as out:
            out.write(data)
    except OSError as e:
        full = _object_store_full(e, final)
        if full is None:
            raise
        raise full from None


def _has_scheme(uri: str) -> bool:
    head, sep, _ = uri.partition("://")
    return bool(sep) and head.isalnum() and len(head) > 1


def open_filesystem(uri: str) -> tuple[pafs.FileSystem, str]:
    """(filesystem, base path) for a local path or a URI."""
    if not _has_scheme(uri):
        return pafs.LocalFileSystem(), os.path.abspath(os.path.expanduser(uri))
    if uri.startswith("s3://"):
        base, _, query = uri.partition("?")
        # Small objects as a single PutObject (the final key appears only when complete);
        # also avoids multipart quirks of S3 look-alikes.
        if "allow_delayed_open" not in query:
            query = f"{query}&allow_delayed_open=true" if query else "allow_delayed_open=true"
        uri = f"{base}?{query}"
    fs, path = pafs.FileSystem.from_uri(uri)
    return fs, path.rstrip("/")


def _s3_options(uri: str) -> dict[str, str]:
    """The query options of an s3:// URI (endpoint_override, scheme, region, ...)."""
    return dict(p.split("=", 1) for p in uri.partition("?")[2].split("&") if "=" in p)


def s3_client_kwargs(uri: str) -> dict[str, Any]:
    """boto3.client("s3", **kw) arguments for the store at an s3:// URI, read as pyarrow
    reads it: the endpoint from `endpoint_override` (with `scheme`, default https) or else
    the environment (AWS_ENDPOINT_URL, which boto3 honours too), the region from `region`,
    keys from the URI's user info (s3://KEY:SECRET@bucket/...), else boto3's own chain (the
    AWS_* variables, ~/.aws, instance metadata), which is pyarrow's chain as well."""
    query = _s3_options(uri)
    kw: dict[str, Any] = {}
    endpoint = query.get("endpoint_override")
    if endpoint:
        scheme = query.get("scheme", "https")
        kw["endpoint_url"] = endpoint if "://" in endpoint else f"{scheme}://{endpoint}"
    if query.get("region"):
        kw["region_name"] = query["region"]
    parts = urlsplit(uri.partition("?")[0])
    if parts.username:
        kw["aws_access_key_id"] = unquote(parts.username)
        kw["aws_secret_access_key"] = unquote(parts.password or "")
    return kw


_CLIENT_ENV = (
    "AWS_ACCESS_KEY_ID", "AWS_SECRET_ACCESS_KEY", "AWS_SESSION_TOKEN", "AWS_ENDPOINT_URL",
    "AWS_ENDPOINT_URL_S3", "AWS_REGION", "AWS_DEFAULT_REGION", "AWS_PROFILE",
)  # fmt: skip
_clients: dict[tuple[tuple[str, Any], ...], Any] = {}
_clients_lock = threading.Lock()


def s3_client(uri: str) -> Any:
    """One boto3 S3 client per set of connection options, shared by the threads that read a
    store (boto3's clients are thread-safe; creating one costs ~50 ms). ImportError without
    boto3."""
    import boto3

    # boto3 reads these when a client is made: a change (a test's moto server, rotated keys)
    # must make a new client, not reuse one made with the old values
    env = tuple((v, os.environ.get(v)) for v in _CLIENT_ENV)
    kw = s3_client_kwargs(uri)
    key = (*sorted(kw.items()), *env)
    with _clients_lock:
        client = _clients.get(key)
        if client is None:
            client = _clients[key] = boto3.client("s3", **kw)
        return client


def _get_object(uri: str, path: str) -> bytes:
    """The whole object at `path` ("bucket/key", as pyarrow names it) in one GetObject.
    FileNotFoundError when there is none, OSError for any other failure (as pyarrow)."""
    bucket, _, key = path.partition("/")
    client = s3_client(uri)
    try:
        return client.get_object(Bucket=bucket, Key=key)["Body"].read()
    except client.exceptions.NoSuchKey:
        raise FileNotFoundError(path) from None
    except Exception as e:  # botocore's errors are not OSErrors; callers expect one
        raise OSError(f"{path}: {e}") from e


@dataclass
class Store:
    """A results root on some filesystem; every path argument is relative to the root."""

    fs: pafs.FileSystem
    root: str
    uri: str

    @classmethod
    def open(cls, uri: str) -> Store:
        fs, root = open_filesystem(uri)
        return cls(fs=fs, root=root, uri=uri)

    @property
    def is_local(self) -> bool:
        return isinstance(self.fs, pafs.LocalFileSystem)

    def path(self, rel: str) -> str:
        return f"{self.root}/{rel}" if rel else self.root

    def child(self, rel: str) -> Store:
        """The store rooted at `rel` below this one."""
        base, sep, query = self.uri.partition("?")
        return Store(fs=self.fs, root=self.path(rel), uri=f"{base.rstrip('/')}/{rel}{sep}{query}")

    # -- reading -----------------------------------------------------------------------------
    def exists(self, rel: str = "") -> bool:
        return self.fs.get_file_info(self.path(rel)).type != pafs.FileType.NotFound

    def is_dir(self, rel: str = "") -> bool:
        return self.fs.get_file_info(self.path(rel)).type == pafs.FileType.Directory

    def read_object(self, rel: str) -> bytes:
        """The whole file `rel`: on S3 one request (a GetObject through boto3), elsewhere a
        pyarrow stream. FileNotFoundError when it is not there, OSError when it cannot be
        read."""
        if self.uri.startswith("s3://"):
            try:
                return _get_object(self.uri, self.path(rel))
            except ImportError:
                pass  # no boto3: pyarrow's stream (a HEAD, then the GET)
        with self.fs.open_input_stream(self.path(rel)) as f:
            return f.read()

    def read_table(self, rel: str, columns: list[str] | None = None) -> pa.Table:
        """The Parquet file `rel` as a table (its `columns`, or all): on S3 the whole file in
        one request (`read_object`), elsewhere read in place."""
        if not self.uri.startswith("s3://"):  # local, or a filesystem pyarrow reads in place
            return pq.read_table(self.path(rel), filesystem=self.fs, columns=columns)
        return pq.read_table(pa.BufferReader(self.read_object(rel)), columns=columns)

    def read_bytes(self, rel: str) -> bytes | None:
        """`read_object`, or None when the file is missing or unreadable."""
        try:
            return self.read_object(rel)
        except OSError:  # FileNotFoundError is one
            return None

    def list_files(self, rel: str = "", suffix: str = "") -> list[str]:
        """Relative paths of the visible files below `rel` (recursive), sorted."""
        sel = pafs.FileSelector(self.path(rel), recursive=True, allow_not_found=True)
        try:
            infos = self.fs.get_file_info(sel)
        except (FileNotFoundError, NotADirectoryError):
            return []
        start = len(self.root) + 1
        out = [
            i.path[start:]
            for i in infos
            if i.type == pafs.FileType.File and i.path.endswith(suffix)
        ]
        return sorted(p for p in out if not is_hidden(p))

    def list_dirs(self, rel: str = "") -> list[str]:
        """Names of the visible directories directly below `rel`."""
        sel = pafs.FileSelector(self.path(rel), recursive=False, allow_not_found=True)
        try:
            infos = self.fs.get_file_info(sel)
        except (FileNotFoundError, NotADirectoryError):
            return []
        names = [i.base_name for i in infos if i.type == pafs.FileType.Directory]
        return sorted(n for n in names if not n.startswith((".", "_")))

    # -- writing -----------------------------------------------------------------------------
    def write_once(self, rel: str, data: bytes) -> bool:
        """Write `rel` unless it exists. True if this call wrote it."""
        if self.exists(rel):
            return False
        final = self.path(rel)
        if self.is_local:
            return _local_write_once(final, data)
        _object_write(self.fs, final, data)
        return True

    def overwrite(self, rel: str, data: bytes) -> None:
        """Replace `rel` atomically (for live files such as status.json)."""
        final = self.path(rel)
        if self.is_local:
            tmp = temp_name(final)
            try:
                os.makedirs(os.path.dirname(final), exist_ok=True)
                _write_synced(tmp, data)
                _test_hold(final)
                os.replace(tmp, final)
            except OSError as e:
                # a failed write leaves no temp file behind (a full disk stays as full)
                with contextlib.suppress(FileNotFoundError):
                    os.unlink(tmp)
                raise _full(e, final) if is_full(e) else e from None
            return
        _object_write(self.fs, final, data)

    def rewrite_in_place(self, rel: str, data: bytes) -> bool:
        """Rewrite the existing local file `rel` over its own bytes (no temp file, so no new
        blocks while `data` fits what the file holds): the last status.json of a driver
        stopped by a full disk, which an atomic replace cannot write. Not atomic: a reader
        may see it torn for a moment (readers take an unreadable status.json as none).
        False where it cannot (an object store, no such file)."""
        if not self.is_local:
            return False
        try:
            with open(self.path(rel), "r+b") as f:
                f.write(data)
                f.truncate()
                f.flush()
                os.fsync(f.fileno())
        except OSError:
            return False
        return True

    def delete(self, rel: str) -> bool:
        """Remove the file `rel` if it is there. True if it was removed."""
        try:
            self.fs.delete_file(self.path(rel))
        except (FileNotFoundError, OSError):
            return False
        return True


# Tests only (the chaos test kills a process in the middle of a write): with
# AMR_RAY_HOLD_WRITE=<substring> and AMR_RAY_HOLD_WRITE_RELEASE=<path>, a local write whose
# final path contains <substring> stops after its temp file is written and before it becomes
# visible, creates "<path>.reached" (holding its pid) and waits until <path> exists.
HOLD_WRITE_ENV = "AMR_RAY_HOLD_WRITE"


def _test_hold(final: str) -> None:
    sub = os.environ.get(HOLD_WRITE_ENV)
    if not sub or sub not in final:
        return
    release = os.environ.get(f"{HOLD_WRITE_ENV}_RELEASE", "")
    if not release or os.path.exists(release):
        return
    with open(f"{release}.reached", "w") as f:
        f.write(str(os.getpid()))
    while not os.path.exists(release):
        time.sleep(0.05)


def _write_synced(path: str, data: bytes) -> None:
    with open(path, "wb") as f:
        f.write(data)
        f.flush()
        os.fsync(f.fileno())


def _local_write_once(final: str, data: bytes) -> bool:
    try:
        return _link_once(final, data)
    except StorageFull:
        raise
    except OSError as e:
        raise _full(e, final) if is_full(e) else e from None


def _link_once(final: str, data: bytes) -> bool:
    os.makedirs(os.path.dirname(final), exist_ok=True)
    tmp = temp_name(final)
    try:
        _write_synced(tmp, data)
        _test_hold(final)
        try:
            os.link(tmp, final)  # atomic, and fails instead of replacing
        except FileExistsError:
            return False
        except OSError:
            # Filesystems without hard links: a plain rename (the exists check above stands).
            if os.path.exists(final):
                return False
            os.rename(tmp, final)
        return True
    finally:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
