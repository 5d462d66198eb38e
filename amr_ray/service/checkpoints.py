"""Trial checkpoints as our own files, keyed by member key (not Tune checkpoints).

`<storage>/<name>/checkpoints/<key>.ckpt`: one file per member in flight, replaced atomically
(local disk: temp file + rename; object stores: one upload of the final key) through the
results store's pyarrow.fs layer, so the same code works on s3:// and on an NFS path. A trial
writes it every `ray.checkpoint_s` seconds of work; a retried trial (Tune's FailureConfig
restarts the function), a trial re-issued after the driver was restarted, or one re-run after
its results went missing, loads it and continues where it stood. The driver deletes it once the
trial's results are in the store.

Because Tune never sees these checkpoints, it never syncs its experiment state for them.

A checkpoint file is `MAGIC + pickle({"version", "key", "member", "state"})`; it is used only
if the version, the key and the member (seed, genome) match, and the learner accepts the
state (env, seed and shapes are checked by `AgentRun.load_state_dict`); anything else is
reported and ignored, and the trial starts from scratch (same seeds: same result).
"""

from __future__ import annotations

import logging
import pickle
from collections.abc import Mapping
from typing import Any

from amr_ray.results.store import Store

log = logging.getLogger(__name__)

CHECKPOINT_VERSION = 1
MAGIC = b"AMRCKPT1\n"
SUFFIX = ".ckpt"
FAULTS_SUFFIX = ".faults"


def checkpoints_uri(storage: str, name: str) -> str:
    """`<storage>/<name>/checkpoints`, keeping a URI's query string."""
    base, sep, query = storage.partition("?")
    return f"{base.rstrip('/')}/{name}/checkpoints{sep}{query}"


def _same_member(a: Mapping[str, Any], b: Mapping[str, Any]) -> bool:
    return all(a.get(k) == b.get(k) for k in ("key", "seed", "genome", "arm"))


class Checkpoints:
    """The checkpoint files of one experiment."""

    def __init__(self, store: Store) -> None:
        self.store = store

    @classmethod
    def open(cls, uri: str) -> Checkpoints:
        return cls(Store.open(uri))

    @staticmethod
    def rel(key: str) -> str:
        return f"{key}{SUFFIX}"

    def save(self, member: Mapping[str, Any], state: Mapping[str, Any]) -> int:
        """Replace the member's checkpoint. Returns the bytes written."""
        payload = {
            "version": CHECKPOINT_VERSION,
            "key": member["key"],
            "member": dict(member),
            "state": dict(state),
        }
        data = MAGIC + pickle.dumps(payload, protocol=pickle.HIGHEST_PROTOCOL)
        self.store.overwrite(self.rel(str(member["key"])), data)
        return len(data)

    def load(self, member: Mapping[str, Any]) -> dict[str, Any] | None:
        """The saved learner state of this member, or None (none, damaged or foreign)."""
        key = str(member["key"])
        data = self.store.read_bytes(self.rel(key))
        if data is None:
            return None
        why = None
        payload: Any = None
        if not data.startswith(MAGIC):
            why = "not a checkpoint file"
        else:
            try:
                payload = pickle.loads(data[len(MAGIC) :])
            except Exception as e:  # truncated or corrupt
                why = f"unreadable ({type(e).__name__})"
        if why is None and not isinstance(payload, dict):
            why = "not a checkpoint file"
        elif why is None and payload.get("version") != CHECKPOINT_VERSION:
            why = f"version {payload.get('version')!r}, expected {CHECKPOINT_VERSION}"
        elif why is None and not _same_member(payload.get("member") or {}, member):
            why = "belongs to another member"
        if why is not None:
            log.warning("checkpoint %s ignored: %s; starting from scratch", self.rel(key), why)
            return None
        return dict(payload["state"])

    def delete(self, key: str) -> bool:
        self.store.delete(f"{key}{FAULTS_SUFFIX}")
        return self.store.delete(self.rel(key))

    def count_fault(self, key: str, limit: int) -> bool:
        """Fault injection (tests): count one more injected fault for `key` if fewer than
        `limit` were counted, across retries and drivers. True if counted (crash now)."""
        rel = f"{key}{FAULTS_SUFFIX}"
        done = int(self.store.read_bytes(rel) or b"0")
        if done >= limit:
            return False
        self.store.overwrite(rel, str(done + 1).encode())
        return True

    def stored_keys(self) -> list[str]:
        return [f.removesuffix(SUFFIX) for f in self.store.list_files("", SUFFIX) if "/" not in f]
