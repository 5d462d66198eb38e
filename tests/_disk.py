"""A small tmpfs to fill (the disk-full tests): mounted for the test, filled on demand.

Mounting needs root (or CAP_SYS_ADMIN); where it is not permitted the test is skipped and
says why."""

from __future__ import annotations

import contextlib
import errno
import subprocess
import tempfile
from collections.abc import Iterator
from pathlib import Path

import pytest


@contextlib.contextmanager
def tmpfs(size: str) -> Iterator[Path]:
    """A fresh tmpfs of `size` (mount's size=, e.g. '64m'), unmounted afterwards."""
    where = Path(tempfile.mkdtemp(prefix="amr-tmpfs-", dir="/tmp"))
    p = subprocess.run(
        ["mount", "-t", "tmpfs", "-o", f"size={size},mode=0755", "tmpfs", str(where)],
        capture_output=True,
        text=True,
    )
    if p.returncode != 0:
        where.rmdir()
        why = (p.stderr.strip().splitlines() or [f"exit {p.returncode}"])[-1]
        pytest.skip(f"cannot mount a tmpfs here ({why}); a full disk needs one")
    try:
        yield where
    finally:
        subprocess.run(["umount", "-l", str(where)], check=False)
        with contextlib.suppress(OSError):
            where.rmdir()


def fill(disk: Path) -> Path:
    """Write a filler file until the filesystem of `disk` has no space left; its path (remove
    it to free the space). Unbuffered: the last partial write counts, the next one fails."""
    filler = disk / "filler"
    chunk = b"\0" * (1 << 16)
    with open(filler, "wb", buffering=0) as f:
        while True:
            try:
                f.write(chunk)
            except OSError as e:
                assert e.errno == errno.ENOSPC, e
                break
    return filler
