"""Where the learner's compiled kernels are cached, and the lock of a process compiling them.

Kept apart from jit.py so that the driver can look at the cache (`is_warm`) without
importing numba. The cache is a directory keyed by the *content* of the modules with
compiled code (`SOURCES`), not by their path as numba's own cache is (jit.py says why):
`$NUMBA_CACHE_DIR` if set, else `$XDG_CACHE_HOME/amr-ray/numba` (default
`~/.cache/amr-ray/numba`), in `learner-<digest>/`.
"""

from __future__ import annotations

import contextlib
import fcntl
import functools
import hashlib
import os
import time
from collections.abc import Iterator
from pathlib import Path

from amr_ray.config import PRECISIONS  # agent.precision's values: one set of signatures each

# every module of this package with compiled code
SOURCES = ("jit.py", "kernels.py", "amr.py", "draws.py", "step.py")
KERNELS = 6  # entry points a trial compiles (precompile.TRIAL_KERNELS): one index file each


@functools.cache
def source_digest() -> str:
    """sha256 over the names and bytes of `SOURCES`: the cache's key (with numba's own keys:
    numba version, signature, CPU)."""
    here = Path(__file__).resolve().parent
    h = hashlib.sha256()
    for name in SOURCES:
        h.update(name.encode() + b"\0" + (here / name).read_bytes() + b"\0")
    return h.hexdigest()[:24]


def cache_root() -> Path:
    if os.environ.get("NUMBA_CACHE_DIR"):  # numba's own setting, read as numba reads it
        return Path(os.environ["NUMBA_CACHE_DIR"])
    xdg = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(xdg) / "amr-ray" / "numba"


def cache_dir() -> Path:
    return cache_root() / f"learner-{source_digest()}"


def warm_marker(precision: str) -> Path:
    """Written by the precompiler once every kernel has its `precision` signatures in the
    cache: numba's index files alone do not say which precisions they hold."""
    return cache_dir() / f".warm-{precision}"


def is_warm(precisions: tuple[str, ...] = PRECISIONS) -> bool:
    """Whether the cache holds an index for each of a trial's kernels and the precompiler's
    mark for each of `precisions` (a cheap look: whether the signatures still match is
    numba's to check when it loads them)."""
    try:
        return len(list(cache_dir().glob("*.nbi"))) >= KERNELS and all(
            warm_marker(p).exists() for p in precisions
        )
    except OSError:
        return False


_held: list[bool] = []  # this process's compile_lock blocks: it never waits for itself


def holding_lock() -> bool:
    return bool(_held)


# A process compiling every kernel ahead of the trials (`precompile.start_ahead`, started by
# the driver while Ray starts) holds this lock, exclusive, while it compiles; a kernel about
# to compile in another process waits for it (shared), then finds its code in the cache.
LOCK_NAME = ".compiling.lock"
LOCK_WAIT_S = 120.0  # a stuck precompiler is not waited for longer: compile as usual


@contextlib.contextmanager
def compile_lock(exclusive: bool, wait_s: float = LOCK_WAIT_S) -> Iterator[bool]:
    """The cache dir's compile lock (flock; a dead holder releases it). Yields whether it
    was taken; not taken (no writable cache dir, no flock, or `wait_s` passed) is no error."""
    try:
        path = cache_dir()
        path.mkdir(parents=True, exist_ok=True)
        f = open(path / LOCK_NAME, "a+b")  # noqa: SIM115  # held until the block ends
    except OSError:
        yield False
        return
    with f:
        mode = fcntl.LOCK_EX if exclusive else fcntl.LOCK_SH
        deadline = time.monotonic() + wait_s
        while True:
            try:
                fcntl.flock(f, mode | fcntl.LOCK_NB)
                break
            except BlockingIOError:
                if time.monotonic() > deadline:
                    yield False
                    return
                time.sleep(0.05)
            except OSError:  # a filesystem without flock
                yield False
                return
        _held.append(exclusive)
        try:
            yield True
        finally:
            _held.pop()
            fcntl.flock(f, fcntl.LOCK_UN)
