"""The run lease: one driver at a time writes `<storage>/<name>`.

A driver takes the lease before it looks at the store (`acquire`), and keeps it until it
ends (`Lease.release`). The lease is the file `<storage>/<name>/lease.json`: the driver's
id, host, pid and a heartbeat (unix time) that a background thread renews every
`interval_s`. It is created atomically, so of two drivers started together exactly one gets
it; the other is refused (`LeaseHeld`, one line naming the holder).

A lease whose heartbeat is older than `stale_after_s` (STALE_INTERVALS intervals, recorded
in the lease so that every reader agrees) belongs to a dead driver (SIGKILL, a lost node, a
double Ctrl-C): the next driver takes it over and says so. So does one whose driver ran on
this machine (same host, boot and pid namespace) and whose pid is not running
(`gone_here`): that one is known dead at once. Readers (`driver_lost`) report a
run whose status.json says `running` but whose lease is gone or stale as `stopped (driver
lost)`. Heartbeats are wall-clock times: the hosts' clocks must agree to well within
`stale_after_s` (NTP does).

How "atomically" is done, per store:
- local and NFS-style paths: create = hard-link a fully written temp file to the final name
  (fails if the name exists, also on NFS); a takeover first creates a claim file named after
  the stale lease's content (only one driver can), checks the lease is still that one, then
  replaces it;
- s3://: PutObject with `If-None-Match: *` (create) and `If-Match: <etag>` (renew, take over,
  release): compare-and-swap, so a takeover needs no claim. Needs boto3;
- any other pyarrow filesystem (gs://, ...): check-then-write, which two drivers started in
  the same instant can both pass (stated, not hidden: the lease still catches every later
  driver).

AMR_RAY_LEASE_INTERVAL_S sets the heartbeat interval (tests make it small).
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import signal
import socket
import sys
import threading
import time
import uuid
from collections.abc import Callable
from dataclasses import asdict, dataclass
from typing import Any, Protocol

from amr_ray.results.store import is_full

LEASE = "lease.json"
INTERVAL_ENV = "AMR_RAY_LEASE_INTERVAL_S"
DEFAULT_INTERVAL_S = 10.0
# A heartbeat this many intervals old is a dead driver's: a live one renews every interval,
# so it would have to miss several in a row (a long GC or I/O stall is seconds, not 40 s).
STALE_INTERVALS = 4


def interval_s() -> float:
    raw = os.environ.get(INTERVAL_ENV)
    try:
        value = float(raw) if raw else DEFAULT_INTERVAL_S
    except ValueError:
        value = DEFAULT_INTERVAL_S
    return value if value > 0 else DEFAULT_INTERVAL_S


@dataclass(frozen=True)
class Holder:
    """What a lease file says: who holds it and how fresh it is."""

    driver_id: str
    host: str
    pid: int
    started_at: float
    heartbeat: float
    interval_s: float
    stale_after_s: float
    # Where the pid means something: the kernel's boot and the pid namespace (containers with
    # the host's hostname have their own). "" from a lease that does not say.
    boot_id: str = ""
    pid_ns: str = ""

    def age(self, now: float | None = None) -> float:
        return (time.time() if now is None else now) - self.heartbeat

    def stale(self, now: float | None = None) -> bool:
        return self.age(now) > self.stale_after_s

    def describe(self, now: float | None = None) -> str:
        return (
            f"driver {self.driver_id} (host {self.host}, pid {self.pid}, heartbeat"
            f" {max(self.age(now), 0.0):.0f} s ago)"
        )

    def to_bytes(self) -> bytes:
        return (json.dumps(asdict(self), sort_keys=True) + "\n").encode()

    @classmethod
    def from_bytes(cls, data: bytes) -> Holder | None:
        """None for anything that is not a lease (a torn or foreign file)."""
        try:
            d = json.loads(data)
            return cls(
                driver_id=str(d["driver_id"]),
                host=str(d["host"]),
                pid=int(d["pid"]),
                started_at=float(d["started_at"]),
                heartbeat=float(d["heartbeat"]),
                interval_s=float(d["interval_s"]),
                stale_after_s=float(d["stale_after_s"]),
                boot_id=str(d.get("boot_id", "")),
                pid_ns=str(d.get("pid_ns", "")),
            )
        except (ValueError, KeyError, TypeError):
            return None


def _boot_id() -> str:
    try:
        with open("/proc/sys/kernel/random/boot_id") as f:
            return f.read().strip()
    except OSError:
        return ""


def _pid_ns() -> str:
    try:
        return os.readlink("/proc/self/ns/pid")
    except OSError:
        return ""


def gone_here(holder: Holder) -> bool:
    """True if the holder ran in this process space (same host, boot and pid namespace) and
    its pid is not running: dead for sure, no need to wait for its heartbeat to go stale.
    A reused pid reads as alive: then the heartbeat decides, as on another host."""
    if not holder.boot_id or not holder.pid_ns:
        return False
    here = (socket.gethostname(), _boot_id(), _pid_ns())
    if (holder.host, holder.boot_id, holder.pid_ns) != here:
        return False
    try:
        os.kill(holder.pid, 0)
    except ProcessLookupError:
        return True
    except PermissionError:  # another user's live process
        return False
    return False


class LeaseError(Exception):
    """The lease cannot be taken (one line: print it, exit 2)."""


class LeaseHeld(LeaseError):
    """Another live driver holds the lease."""

    def __init__(self, where: str, holder: Holder) -> None:
        self.holder = holder
        super().__init__(
            f"config error: name: {where} is in use by {holder.describe()}: one driver per"
            f" experiment; if that driver is dead, its lease is taken over once its heartbeat"
            f" is {holder.stale_after_s:.0f} s old"
        )


# -- backends: atomic create, compare-and-swap where the store has it ---------------------------
class _Backend(Protocol):
    def read(self) -> tuple[bytes, str] | None:
        """(content, token) of the lease, None if there is none."""

    def create(self, data: bytes) -> str | None:
        """Create the lease if there is none: its token, or None if one exists."""

    def swap(self, data: bytes, token: str) -> str | None:
        """Replace the lease if it is still `token`'s: the new token, or None."""

    def delete(self, token: str) -> None:
        """Remove the lease if it is still `token`'s."""

    def cleanup(self) -> None:
        """Remove what a takeover left (claims) and directories this process created."""


def _token(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()[:32]


class _LocalBackend:
    """A local or NFS-style path: hard links for create, claim files for a takeover."""

    def __init__(self, directory: str, stale_after_s: float) -> None:
        self.dir = directory
        self.stale_after_s = stale_after_s
        self.path = os.path.join(directory, LEASE)
        self._made: list[str] = []
        self._claims: list[str] = []

    def read(self) -> tuple[bytes, str] | None:
        try:
            with open(self.path, "rb") as f:
                data = f.read()
        except FileNotFoundError:
            return None
        return data, _token(data)

    def _mkdirs(self) -> None:
        missing = []
        d = self.dir
        while not os.path.isdir(d):
            missing.append(d)
            parent = os.path.dirname(d)
            if parent == d:
                break
            d = parent
        for d in reversed(missing):
            with contextlib.suppress(FileExistsError):
                os.mkdir(d)
                self._made.append(d)

    def _link_new(self, final: str, data: bytes) -> bool:
        """Write `data` to a temp file, link it to `final` (fails if it exists)."""
        self._mkdirs()
        tmp = os.path.join(self.dir, f".{LEASE}.tmp-{uuid.uuid4().hex}")
        try:
            with open(tmp, "wb") as f:
                f.write(data)
                f.flush()
                os.fsync(f.fileno())
            try:
                os.link(tmp, final)
            except FileExistsError:
                return False
            return True
        finally:
            with contextlib.suppress(FileNotFoundError):
                os.unlink(tmp)

    def create(self, data: bytes) -> str | None:
        return _token(data) if self._link_new(self.path, data) else None

    def swap(self, data: bytes, token: str) -> str | None:
        current = self.read()
        if current is None or current[1] != token:
            return None
        tmp = os.path.join(self.dir, f".{LEASE}.tmp-{uuid.uuid4().hex}")
        try:
            with open(tmp, "wb") as f:
                f.write(data)
                f.flush()
                os.fsync(f.fileno())
            os.replace(tmp, self.path)
        except OSError:
            with contextlib.suppress(FileNotFoundError):  # no temp file left (a full disk)
                os.unlink(tmp)
            raise
        return _token(data)

    def take_over(self, data: bytes, stale_token: str) -> str | None:
        """Replace the stale lease `stale_token`: only the driver that creates its claim
        may, and only if the lease is still that one after the claim."""
        claim = os.path.join(self.dir, f".{LEASE}.takeover-{stale_token}")
        if not self._link_new(claim, data):
            # A claim whose driver died between claiming and replacing (a window of
            # microseconds) would block every takeover: one older than the lease's stale
            # interval is removed, and the caller looks again.
            # A claim of a driver of this machine that is gone (SIGKILLed while taking over)
            # is removed at once, as its lease would be taken over at once.
            with contextlib.suppress(FileNotFoundError):
                with open(claim, "rb") as f:
                    claimer = Holder.from_bytes(f.read())
                old = time.time() - os.stat(claim).st_mtime > self.stale_after_s
                if old or (claimer is not None and gone_here(claimer)):
                    os.unlink(claim)
            return None
        self._claims.append(claim)
        return self.swap(data, stale_token)

    def delete(self, token: str) -> None:
        current = self.read()
        if current is not None and current[1] == token:
            with contextlib.suppress(FileNotFoundError):
                os.unlink(self.path)

    def cleanup(self) -> None:
        for claim in self._claims:
            with contextlib.suppress(FileNotFoundError):
                os.unlink(claim)
        for d in reversed(self._made):  # deepest first; only if nothing else was written
            with contextlib.suppress(OSError):
                os.rmdir(d)


class _S3Backend:
    """s3:// through boto3: conditional PutObject and DeleteObject (If-None-Match, If-Match)."""

    def __init__(self, uri: str, root: str) -> None:
        from amr_ray.results.store import s3_client

        bucket, _, prefix = root.partition("/")
        self.bucket, self.key = bucket, f"{prefix}/{LEASE}" if prefix else LEASE
        self.s3 = s3_client(uri)  # the store's readers' client (store.py owns the options)

    def _precondition_failed(self, e: Exception) -> bool:
        code = getattr(e, "response", {}).get("Error", {}).get("Code", "")
        return code in ("PreconditionFailed", "ConditionalRequestConflict", "412", "409")

    def read(self) -> tuple[bytes, str] | None:
        try:
            r = self.s3.get_object(Bucket=self.bucket, Key=self.key)
        except self.s3.exceptions.NoSuchKey:
            return None
        return r["Body"].read(), str(r["ETag"])

    def _put(self, data: bytes, **cond: str) -> str | None:
        try:
            r = self.s3.put_object(Bucket=self.bucket, Key=self.key, Body=data, **cond)
        except Exception as e:
            if self._precondition_failed(e):
                return None
            raise
        return str(r["ETag"])

    def create(self, data: bytes) -> str | None:
        return self._put(data, IfNoneMatch="*")

    def swap(self, data: bytes, token: str) -> str | None:
        return self._put(data, IfMatch=token)

    def take_over(self, data: bytes, stale_token: str) -> str | None:
        return self.swap(data, stale_token)

    def delete(self, token: str) -> None:
        try:
            self.s3.delete_object(Bucket=self.bucket, Key=self.key, IfMatch=token)
        except Exception as e:
            if self._precondition_failed(e):
                return
            code = getattr(e, "response", {}).get("Error", {}).get("Code", "")
            if code not in ("NotImplemented", "InvalidArgument", "InvalidRequest"):
                raise
            # an S3 look-alike without conditional deletes: check, then delete
            current = self.read()
            if current is not None and current[1] == token:
                self.s3.delete_object(Bucket=self.bucket, Key=self.key)

    def cleanup(self) -> None:
        pass


class _FsBackend:
    """Any other pyarrow filesystem: check-then-write (see the module docstring)."""

    def __init__(self, uri: str) -> None:
        from amr_ray.results.store import Store

        self.store = Store.open(uri)

    def read(self) -> tuple[bytes, str] | None:
        data = self.store.read_bytes(LEASE)
        return None if data is None else (data, _token(data))

    def create(self, data: bytes) -> str | None:
        return _token(data) if self.store.write_once(LEASE, data) else None

    def swap(self, data: bytes, token: str) -> str | None:
        current = self.read()
        if current is None or current[1] != token:
            return None
        self.store.overwrite(LEASE, data)
        return _token(data)

    def take_over(self, data: bytes, stale_token: str) -> str | None:
        return self.swap(data, stale_token)

    def delete(self, token: str) -> None:
        current = self.read()
        if current is not None and current[1] == token:
            self.store.delete(LEASE)

    def cleanup(self) -> None:
        pass


def _backend(experiment_uri: str) -> Any:
    from amr_ray.results.store import Store

    store = Store.open(experiment_uri)
    if store.is_local:
        return _LocalBackend(store.root, STALE_INTERVALS * interval_s())
    if experiment_uri.startswith("s3://"):
        try:
            return _S3Backend(experiment_uri, store.root)
        except ImportError:
            raise LeaseError(
                "config error: storage: the run lease on s3:// needs boto3 (pip install boto3)"
            ) from None
    return _FsBackend(experiment_uri)


# -- the lease ---------------------------------------------------------------------------------
class Lease:
    """A held lease: renewed by a daemon thread until `release()`.

    If another driver takes it over (this one was silent for `stale_after_s`, e.g. a frozen
    VM), the thread says so and interrupts this driver (SIGINT: the run stops cleanly
    instead of two drivers writing one store)."""

    def __init__(self, backend: Any, holder: Holder, token: str, where: str) -> None:
        self._backend = backend
        self.holder = holder
        self._token = token
        self.where = where
        self._stop = threading.Event()
        self._lock = threading.Lock()
        self.lost = False
        self._thread = threading.Thread(target=self._beat, name="amr-ray-lease", daemon=True)
        self._thread.start()

    def renew(self) -> bool:
        """Write a new heartbeat. False if the lease is no longer this driver's."""
        with self._lock:
            if self.lost:
                return False
            beat = Holder(**{**asdict(self.holder), "heartbeat": time.time()})
            token = self._backend.swap(beat.to_bytes(), self._token)
            if token is None:
                self.lost = True
                return False
            self.holder, self._token = beat, token
            return True

    def _beat(self) -> None:
        while not self._stop.wait(self.holder.interval_s):
            try:
                ok = self.renew()
            except OSError as e:  # a storage hiccup: the next beat tries again
                if not is_full(e):  # a full disk: the driver stops the run, in one line
                    print(f"amr-ray: warning: lease heartbeat failed: {e}", file=sys.stderr)
                continue
            except Exception as e:  # e.g. an S3 client error: as a hiccup
                print(f"amr-ray: warning: lease heartbeat failed: {e}", file=sys.stderr)
                continue
            if not ok:
                current = read_holder(self.where)
                who = current.describe() if current else "another driver"
                print(
                    f"amr-ray: lost the run lease of {self.where} to {who}; stopping",
                    file=sys.stderr,
                    flush=True,
                )
                os.kill(os.getpid(), signal.SIGINT)
                return

    def release(self) -> None:
        """Stop renewing and remove the lease (if still this driver's)."""
        self._stop.set()
        if self._thread is not threading.current_thread():
            self._thread.join(timeout=30)
        with self._lock:
            if not self.lost:
                with contextlib.suppress(Exception):  # a failed delete goes stale anyway
                    self._backend.delete(self._token)
                self.lost = True
            self._backend.cleanup()

    def __enter__(self) -> Lease:
        return self

    def __exit__(self, *exc: object) -> None:
        self.release()


def _await_stale(backend: Any, where: str, holder: Holder, log: Callable[[str], None]) -> None:
    """Watch a fresh lease until it goes stale (returns) or its heartbeat moves (LeaseHeld:
    the holder is alive). At most `stale_after_s`: a dead driver's lease after a SIGKILL is
    fresh for that long, and a resume (a RayJob re-created at once) should not fail on it."""
    log(
        f"amr-ray: {where} is held by {holder.describe()}; waiting up to"
        f" {max(holder.stale_after_s - holder.age(), 0.0):.0f} s to see whether that driver"
        " is alive"
    )
    poll = min(holder.interval_s / 4, 1.0)
    while True:
        current = backend.read()
        now_holder = Holder.from_bytes(current[0]) if current else None
        if now_holder is None or now_holder.stale() or gone_here(now_holder):
            return  # gone or stale: the caller creates it or takes it over
        if now_holder != holder:  # renewed, or another driver's now: alive either way
            raise LeaseHeld(where, now_holder)
        time.sleep(poll)  # a poll of the lease's state, not a guess at a time


def acquire(
    experiment_uri: str, *, wait: bool = False, log: Callable[[str], None] | None = None
) -> Lease:
    """Take the lease of `<storage>/<name>` (`experiment_uri`) for this driver.

    Raises LeaseHeld (a live holder) or LeaseError (the store cannot hold a lease). A stale
    or unreadable lease is taken over; `log` gets the line that says so. `wait` (a resume):
    a fresh lease is watched until it goes stale or its heartbeat moves (`_await_stale`)."""
    log = log or (lambda line: print(line, flush=True))
    backend = _backend(experiment_uri)
    step = interval_s()
    now = time.time()
    me = Holder(
        driver_id=uuid.uuid4().hex[:12],
        host=socket.gethostname(),
        pid=os.getpid(),
        started_at=now,
        heartbeat=now,
        interval_s=step,
        stale_after_s=STALE_INTERVALS * step,
        boot_id=_boot_id(),
        pid_ns=_pid_ns(),
    )
    try:
        return _acquire(backend, me, experiment_uri, wait, log)
    except BaseException:
        backend.cleanup()  # a failed take (refused, a full disk) leaves no dir or claim
        raise


def _acquire(
    backend: Any, me: Holder, experiment_uri: str, wait: bool, log: Callable[[str], None]
) -> Lease:
    where = experiment_uri.partition("?")[0]
    data = me.to_bytes()
    for _ in range(5):  # the lease may vanish or change between our calls: look again
        token = backend.create(data)
        if token is not None:
            return Lease(backend, me, token, experiment_uri)
        current = backend.read()
        if current is None:
            continue  # released in between
        content, stale_token = current
        holder = Holder.from_bytes(content)
        if holder is not None and not holder.stale() and not gone_here(holder):
            if not wait:
                raise LeaseHeld(where, holder)
            _await_stale(backend, where, holder, log)
            wait = False  # once: a lease taken over meanwhile is a live driver's
            continue
        token = backend.take_over(data, stale_token)
        if token is None:
            continue  # another driver took it over first: look again (it is live now)
        was = holder.describe() if holder else "an unreadable lease"
        log(f"amr-ray: took over the run lease of {where} from {was}: that driver is gone")
        return Lease(backend, me, token, experiment_uri)
    current = backend.read()
    holder = Holder.from_bytes(current[0]) if current else None
    if holder is not None:
        raise LeaseHeld(where, holder)
    raise LeaseError(f"results error: {where}/{LEASE}: the lease keeps changing; try again")


def read_holder(experiment_uri: str) -> Holder | None:
    """The lease's holder, None if there is no (readable) lease."""
    from amr_ray.results.store import Store

    try:  # plain reads through pyarrow.fs on every store (no boto3 needed to read)
        data = Store.open(experiment_uri).read_bytes(LEASE)
    except Exception:  # a reader never fails over the lease: no lease is the answer
        return None
    return Holder.from_bytes(data) if data else None


def experiment_of(results_uri: str) -> str:
    """`<storage>/<name>` of `<storage>/<name>/results` (a URI's query string kept)."""
    base, sep, query = results_uri.partition("?")
    base = base.rstrip("/")
    parent = base[: -len("/results")] if base.endswith("/results") else base.rpartition("/")[0]
    return f"{parent}{sep}{query}"


def driver_lost(results_uri: str) -> bool:
    """True when no live driver holds the run of `results_uri`: its lease is gone (a copied
    store, a driver that never released it cleanly being the only other case) or stale."""
    holder = read_holder(experiment_of(results_uri))
    return holder is None or holder.stale() or gone_here(holder)
