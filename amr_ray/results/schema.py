"""The Parquet layout of a results store (SPEC §4, docs/contracts.md): the one place that knows it.

```
<storage>/<name>/results/
  run.json                                  manifest (written once)
  trials/generation=N/<key>.parquet         one row per trial (written once)
  episodes/generation=N/<key>.parquet       one row per episode (written once)
  generations/generation=N.json             marker: generation N complete
  status.json                               live progress (overwritten)
```
Paths here are relative to the results root and use "/" on every filesystem.
"""

from __future__ import annotations

import re
import uuid
from typing import Final

import pyarrow as pa

SCHEMA_VERSION: Final = 1

TRIALS: Final = "trials"
EPISODES: Final = "episodes"
GENERATIONS: Final = "generations"
RUN_MANIFEST: Final = "run.json"
STATUS: Final = "status.json"

ARMS: Final = ("amr", "baseline")
STATUSES: Final = ("ok", "error", "nan")
GENOME_LENGTH: Final = 25

TRIALS_SCHEMA: Final = pa.schema(
    [
        ("run_id", pa.string()),
        ("trial_id", pa.string()),  # the member key, e.g. g003-amr-07
        ("generation", pa.int64()),
        ("member", pa.int64()),
        ("arm", pa.string()),
        ("env_id", pa.string()),
        ("seed", pa.int64()),
        ("genome", pa.list_(pa.float64())),  # null for baseline
        ("parent_ids", pa.list_(pa.string())),
        ("mutated_genes", pa.int64()),
        ("fitness", pa.float64()),  # sum of raw returns; null unless finite
        ("augmented_fitness", pa.float64()),
        ("episodes", pa.int64()),
        ("env_steps", pa.int64()),
        ("status", pa.string()),  # ok | error | nan
        ("error", pa.string()),
        ("wall_s", pa.float64()),
        ("node_id", pa.string()),
        ("learner_s", pa.float64()),
        ("peak_rss_mb", pa.float64()),  # of the trial's worker process, at its last report
        ("started_at", pa.float64()),  # unix time the trial's last attempt started
        ("ended_at", pa.float64()),  # unix time of its last report
        ("num_failures", pa.int64()),  # Tune retries before the final attempt
        # timestamps for the efficiency accounting (benchmarks/efficiency.py), unix seconds
        ("learn_started_at", pa.float64()),  # env, agent and checkpoint ready; learning starts
        ("received_at", pa.float64()),  # the driver got the trial's last report
        ("worker_pid", pa.int64()),  # the trial's worker process (one per CPU slot)
        ("resumed_from_episode", pa.int64()),  # episodes restored from its checkpoint
        ("tune_trial_id", pa.string()),
        ("schema_version", pa.int64()),
    ]
)

EPISODES_SCHEMA: Final = pa.schema(
    [
        ("run_id", pa.string()),
        ("trial_id", pa.string()),
        ("generation", pa.int64()),
        ("member", pa.int64()),
        ("arm", pa.string()),
        ("episode", pa.int64()),
        ("return", pa.float64()),
        ("augmented_return", pa.float64()),
        ("steps", pa.int64()),
        ("noise_sigma", pa.float64()),
        ("mean_abs_aug", pa.float64()),
        ("critic_loss", pa.float64()),  # null before learning starts
        ("actor_loss", pa.float64()),
        ("wall_s", pa.float64()),
        ("tune_trial_id", pa.string()),
        ("schema_version", pa.int64()),
    ]
)

SCHEMAS: Final = {TRIALS: TRIALS_SCHEMA, EPISODES: EPISODES_SCHEMA}
TRIAL_COLUMNS: Final = tuple(TRIALS_SCHEMA.names)
EPISODE_COLUMNS: Final = tuple(EPISODES_SCHEMA.names)
# The per-episode fields of a trial's `history` records (episodes/ minus the ids).
EPISODE_RECORD_FIELDS: Final = (
    "episode",
    "return",
    "augmented_return",
    "steps",
    "noise_sigma",
    "mean_abs_aug",
    "critic_loss",
    "actor_loss",
    "wall_s",
)

_KEY_RE: Final = re.compile(r"^g(\d{3,})-(amr|baseline)-(\d{2,})$")
_GEN_RE: Final = re.compile(r"(?:^|/)generation=(\d+)(?:/|\.json$|$)")


def parse_member_key(key: str) -> tuple[int, str, int]:
    m = _KEY_RE.match(key)
    if m is None:
        raise ValueError(f"not a member key: {key!r}")
    return int(m.group(1)), m.group(2), int(m.group(3))


def gene_names() -> list[str]:
    """Names of the 25 genes in genome order: W1 (4x4, row = hidden unit), b1, W2, b2."""
    names = [f"W1[{i},{j}]" for i in range(4) for j in range(4)]
    names += [f"b1[{i}]" for i in range(4)]
    names += [f"W2[{i}]" for i in range(4)]
    return [*names, "b2"]


def results_uri(storage: str, name: str) -> str:
    """`<storage>/<name>/results`, keeping a URI's query string (e.g. `?endpoint_override=`)."""
    base, sep, query = storage.partition("?")
    return f"{base.rstrip('/')}/{name}/results{sep}{query}"


def table_dir(table: str) -> str:
    if table not in SCHEMAS:
        raise ValueError(f"unknown table {table!r}")
    return table


def partition_dir(table: str, generation: int) -> str:
    return f"{table_dir(table)}/generation={int(generation)}"


def trial_file(generation: int, key: str) -> str:
    return f"{partition_dir(TRIALS, generation)}/{key}.parquet"


def episodes_file(generation: int, key: str) -> str:
    return f"{partition_dir(EPISODES, generation)}/{key}.parquet"


def generation_marker(generation: int) -> str:
    return f"{GENERATIONS}/generation={int(generation)}.json"


def temp_name(final: str) -> str:
    """The hidden temp name beside `final`: `.<name>.tmp-<uuid>` (never matches *.parquet)."""
    head, sep, name = final.rpartition("/")
    return f"{head}{sep}.{name}.tmp-{uuid.uuid4().hex}"


def is_hidden(path: str) -> bool:
    """Temp files and other hidden names that readers must ignore."""
    return any(part.startswith((".", "_")) for part in path.split("/") if part)


def generation_of(path: str) -> int | None:
    """The N of a `generation=N` path segment (or marker file), if any."""
    m = _GEN_RE.search(path)
    return int(m.group(1)) if m else None
