"""Compile the learner's kernels while Ray starts, so that the first trials load them.

A node with an empty compile cache (a fresh machine or container, new kernels) would have
each of its first trials compile the kernels for a few seconds, all at once. The driver
instead starts `python -m amr_ray.learner.precompile` in the background as it begins: Ray's
own start-up mostly waits on processes, so the compile overlaps it, and a trial that starts
before it is done waits for it on the cache's compile lock (learner/compile_cache.py), then
loads the result. With a warm cache this costs one directory listing. Trials on other nodes
of a cluster compile for themselves (or load what their node's image carries).
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import amr_ray
from amr_ray.learner import compile_cache


def start() -> subprocess.Popen[bytes] | None:
    """The background compile, or None when the cache already has the kernels."""
    if compile_cache.is_warm():
        return None
    root = str(Path(amr_ray.__file__).resolve().parents[1])  # this copy of the code
    path = os.environ.get("PYTHONPATH")
    env = {**os.environ, "PYTHONPATH": root + (os.pathsep + path if path else "")}
    try:
        return subprocess.Popen(
            [sys.executable, "-m", "amr_ray.learner.precompile"],
            stdin=subprocess.DEVNULL,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
            env=env,
        )
    except OSError:
        return None  # the trials compile for themselves
