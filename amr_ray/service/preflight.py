"""Checks that `amr-ray run` makes before it starts anything, so that a bad input costs one
line and exit 2 instead of a traceback after Ray has started (or a hung run).

- `check_storage(cfg)`, before Ray starts: the storage root must be a directory (or
  creatable below one) that this process can write to; an object store must answer within
  `STORAGE_TIMEOUT_S`. Nothing is left behind (a local probe file is removed at once).
- `check_cluster(cfg)`, right after connecting to Ray and before any trial: a trial's
  `ray.cpus_per_trial` must fit on one node, or Tune would wait for it forever.

Both raise `ConfigError` with one line naming the field and the path or number.
"""

from __future__ import annotations

import contextlib
import os
import sys
import tempfile
import threading
from typing import Any

from amr_ray.config import ConfigError, ExperimentConfig
from amr_ray.results.schema import results_uri

# An unreachable S3 endpoint fails after the SDK's retries (~6 s against a closed port);
# a black-holed one would hang: either way the check gives up after this.
STORAGE_TIMEOUT_S = 20.0


def _has_scheme(uri: str) -> bool:
    head, sep, _ = uri.partition("://")
    return bool(sep) and head.isalnum() and len(head) > 1


def check_storage(cfg: ExperimentConfig) -> None:
    """Refuse a storage root that cannot hold this experiment (before Ray starts)."""
    if _has_scheme(cfg.storage) and not cfg.storage.startswith("file://"):
        _check_remote(cfg)
    else:
        _check_local(cfg)


def _local_root(storage: str) -> str:
    path = storage.removeprefix("file://")
    return os.path.abspath(os.path.expanduser(path))


def _check_local(cfg: ExperimentConfig) -> None:
    root = _local_root(cfg.storage)
    experiment = os.path.join(root, cfg.name)
    chain = [root, experiment, os.path.join(experiment, "results")]
    # the nearest existing ancestor of the root must be a directory
    probe = root
    while not os.path.lexists(probe):
        parent = os.path.dirname(probe)
        if parent == probe:
            break
        probe = parent
    if probe != root:
        chain.insert(0, probe)
    deepest = None
    for path in chain:
        if not os.path.lexists(path):
            break
        if not os.path.isdir(path):
            raise ConfigError(f"config error: storage: {path} is a file, not a directory")
        deepest = path
    if deepest is None:  # nothing of it exists, not even '/': cannot happen on POSIX
        raise ConfigError(f"config error: storage: {root}: no such directory")
    _probe_write(deepest)
    # on --resume the experiment and results dirs exist: they are written too
    for path in chain[chain.index(deepest) + 1 :]:
        if os.path.isdir(path):
            _probe_write(path)


def _probe_write(directory: str) -> None:
    """Create, write a byte to and remove a hidden file in `directory` (root ignores
    permission bits, so os.access would lie; an immutable or read-only directory refuses the
    create; a full disk takes an empty file but not its byte). A full disk raises
    StorageFull (the driver's one line and exit code for it), anything else ConfigError."""
    from amr_ray.results.store import StorageFull, is_full

    name = None
    try:
        fd, name = tempfile.mkstemp(prefix=".amr-ray-probe-", dir=directory)
        try:
            os.write(fd, b"\0")
            os.fsync(fd)
        finally:
            os.close(fd)
    except OSError as e:
        why = e.strerror or type(e).__name__
        if is_full(e):
            raise StorageFull(e.errno, why, directory) from None
        raise ConfigError(f"config error: storage: cannot write to {directory} ({why})") from None
    finally:
        if name is not None:
            with contextlib.suppress(FileNotFoundError):
                os.unlink(name)


def _check_remote(cfg: ExperimentConfig) -> None:
    uri = results_uri(cfg.storage, cfg.name)
    shown = cfg.storage.partition("?")[0]
    outcome: dict[str, Any] = {}

    def probe() -> None:
        try:
            import pyarrow.fs as pafs

            from amr_ray.results.store import Store

            store = Store.open(uri)
            bucket = store.root.split("/", 1)[0]
            if store.fs.get_file_info(bucket).type == pafs.FileType.NotFound:
                outcome["error"] = f"bucket {bucket!r} does not exist"
                return
            info = store.fs.get_file_info(store.root)
            if info.type == pafs.FileType.File:
                outcome["error"] = f"{store.root} is a file, not a directory"
                return
            outcome["ok"] = True
        except Exception as e:
            first = (str(e).strip().splitlines() or [type(e).__name__])[0]
            outcome["error"] = first[:300]

    t = threading.Thread(target=probe, name="amr-ray-storage-probe", daemon=True)
    t.start()
    t.join(STORAGE_TIMEOUT_S)
    if t.is_alive():
        raise ConfigError(
            f"config error: storage: {shown}: no answer within {STORAGE_TIMEOUT_S:.0f} s "
            "(endpoint unreachable?)"
        )
    if "error" in outcome:
        raise ConfigError(f"config error: storage: {shown}: {outcome['error']}")


def node_cpus() -> list[float]:
    """CPUs of each alive node of the connected Ray cluster."""
    import ray

    return [
        float(n.get("Resources", {}).get("CPU", 0.0))
        for n in ray.nodes()
        if n.get("Alive", n.get("alive", False))
    ]


def check_cluster(cfg: ExperimentConfig, cpus: list[float] | None = None) -> None:
    """Refuse `ray.cpus_per_trial` above what one node offers (after Ray is connected,
    before any trial: Tune would otherwise wait for the resources forever)."""
    per_node = node_cpus() if cpus is None else cpus
    biggest = max(per_node, default=0.0)
    if cfg.ray.cpus_per_trial > biggest:
        raise ConfigError(
            f"config error: ray.cpus_per_trial: {cfg.ray.cpus_per_trial:g} CPUs per trial, "
            f"but the largest node has {biggest:g} (nodes: {len(per_node)})"
        )


def exit_if_cluster_refuses(cfg: ExperimentConfig) -> None:
    """The service's hook after `ray.init`: `check_cluster`, and on failure its one line on
    stderr and exit 2 (SystemExit, so the caller's `finally: ray.shutdown()` still runs)."""
    try:
        check_cluster(cfg)
    except ConfigError as e:
        print(e, file=sys.stderr, flush=True)
        raise SystemExit(2) from None
