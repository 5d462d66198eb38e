"""The Parquet layout of a results store (SPEC §4, docs/contracts.md): the one place that knows it.

```
<storage>/<name>/results/
  run.json                                  manifest (written once)
  trials/generation=N/<key>.parquet         one row per trial (written once)
  episodes/generation=N/<key>.parquet       one row per episode (written once)
  evaluations/generation=N/<key>.parquet    one row per noise-free evaluation episode (once)
  agents/generation=N/<key>.parquet         one row: the trial's final actor (written once)
  generations/generation=N.json             marker: generation N complete
  generations/population=P/generation=N.json  in a study: population P's generation N
  status.json                               live progress (overwritten)
```
Paths here are relative to the results root and use "/" on every filesystem.
"""

from __future__ import annotations

import re
import uuid
from typing import Final

import pyarrow as pa

from amr_ray.learner.features import FEATURE_NAMES

SCHEMA_VERSION: Final = 1

TRIALS: Final = "trials"
EPISODES: Final = "episodes"
EVALUATIONS: Final = "evaluations"
AGENTS: Final = "agents"
GENERATIONS: Final = "generations"
RUN_MANIFEST: Final = "run.json"
STATUS: Final = "status.json"

# all but the first two: the controls of `amr-ray evaluate` (analysis/evaluation.py)
FREEZE_ARMS: Final = tuple(f"freeze_{name}" for name in FEATURE_NAMES)  # one per AMR input
ARMS: Final = (
    "amr", "baseline", "random", "shift", "sweep", "bestshift", "affine", "realised",
    *FREEZE_ARMS,
)  # fmt: skip
# arms whose trials run plain DDPG with a constant reward shift (the reward_shift column;
# 'affine': its c, and reward_gain its k)
SHIFT_ARMS: Final = ("shift", "sweep", "bestshift", "affine")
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
        # noise-free evaluation (issue 8): null without evaluations (agent.eval_every = 0)
        ("eval_final", pa.float64()),  # mean return of the last evaluation point
        ("eval_auc", pa.float64()),  # mean over the evaluation points of their mean return
        ("population", pa.string()),  # never null; a single-population run: its name
        ("source_run_id", pa.string()),  # `amr-ray evaluate`: the run the genome came from
        ("source_trial_id", pa.string()),  # ... and its trial; null in a GA run
        # null unless arm in SHIFT_ARMS; 'realised': the mean of its per-episode shifts
        ("reward_shift", pa.float64()),
        ("reward_gain", pa.float64()),  # k of r' = (1 + k) r + c; null unless arm = 'affine'
        ("algorithm", pa.string()),  # agent.algorithm: ddpg | td3 (null in older stores)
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

EVALUATIONS_SCHEMA: Final = pa.schema(
    [
        ("run_id", pa.string()),
        ("trial_id", pa.string()),
        ("generation", pa.int64()),
        ("member", pa.int64()),
        ("arm", pa.string()),
        ("eval_index", pa.int64()),  # 0, 1, ...: the trial's evaluation points in order
        ("after_episode", pa.int64()),  # learning episodes done before it
        ("eval_episode", pa.int64()),  # 0 .. agent.eval_episodes-1 within the point
        ("env_seed", pa.int64()),  # >= 2**31, from the experiment seed only: pairs arms
        ("return", pa.float64()),  # raw return with sigma 0
        ("steps", pa.int64()),
        ("schema_version", pa.int64()),
        # learning diagnostics (learner/evaluate.py; null in stores from before them): the
        # critic's Q(s0, mu(s0)), sum_t gamma^t reward_scale r_t, the actor's saturation
        ("q0", pa.float64()),
        ("discounted_return", pa.float64()),
        ("saturation", pa.float64()),
    ]
)

AGENTS_SCHEMA: Final = pa.schema(
    [
        ("run_id", pa.string()),
        ("trial_id", pa.string()),
        ("generation", pa.int64()),
        ("member", pa.int64()),
        ("arm", pa.string()),
        ("env_id", pa.string()),
        ("obs_dim", pa.int64()),
        ("act_dim", pa.int64()),
        ("actor_hidden", pa.int64()),
        ("action_low", pa.list_(pa.float64())),
        ("action_high", pa.list_(pa.float64())),
        # the final actor's flat parameters in learner/kernels.py's layout:
        # W1 (obs, hidden) | b1 (hidden) | W2 (hidden, act) | b2 (act), a = low + (tanh + 1)
        # * (high - low) / 2; null for a trial that failed without a last report
        ("actor", pa.list_(pa.float64())),
        ("genome", pa.list_(pa.float64())),  # null for baseline
        ("beta", pa.float64()),
        ("reward_shift", pa.float64()),  # null unless arm in SHIFT_ARMS
        ("schema_version", pa.int64()),
    ]
)

SCHEMAS: Final = {
    TRIALS: TRIALS_SCHEMA,
    EPISODES: EPISODES_SCHEMA,
    EVALUATIONS: EVALUATIONS_SCHEMA,
    AGENTS: AGENTS_SCHEMA,
}
TRIAL_COLUMNS: Final = tuple(TRIALS_SCHEMA.names)
EPISODE_COLUMNS: Final = tuple(EPISODES_SCHEMA.names)
EVALUATION_COLUMNS: Final = tuple(EVALUATIONS_SCHEMA.names)
AGENT_COLUMNS: Final = tuple(AGENTS_SCHEMA.names)
# The fields of a trial's `evaluations` records (evaluations/ minus the ids).
EVALUATION_RECORD_FIELDS: Final = (
    "eval_index",
    "after_episode",
    "eval_episode",
    "env_seed",
    "return",
    "steps",
    "q0",
    "discounted_return",
    "saturation",
)
# The fields of a trial's `actor` (agents/ columns it fills).
ACTOR_FIELDS: Final = ("obs_dim", "act_dim", "actor_hidden", "action_low", "action_high", "actor")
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

_GEN_RE: Final = re.compile(r"(?:^|/)generation=(\d+)(?:/|\.json$|$)")
# A member's key (`g003-amr-07`, `reacher-s1.g003-amr-07`) is results/member_id.py's.


def gene_names(size: int = 25) -> list[str]:
    """Names of the genes in genome order: the 25 of the AMR network (amr.kind network): W1
    (4x4, row = hidden unit), b1, W2, b2; the 2 of amr.kind affine: c and k of
    r' = (1 + k) r + c."""
    if size == 2:
        return ["c (shift)", "k (scale)"]
    names = [f"W1[{i},{j}]" for i in range(4) for j in range(4)]
    names += [f"b1[{i}]" for i in range(4)]
    names += [f"W2[{i}]" for i in range(4)]
    return [*names, "b2"]


def results_uri(storage: str, name: str) -> str:
    """`<storage>/<name>/results`, keeping a URI's query string (e.g. `?endpoint_override=`)."""
    base, sep, query = storage.partition("?")
    return f"{base.rstrip('/')}/{name}/results{sep}{query}"


def eval_run_name(source: str, population: str | None) -> str:
    """The default name of an `amr-ray evaluate` run of run `source` (of one `population`
    of a study): `<source>-eval`, `<source>-<population>-eval`. Evaluate names its store so,
    a run's held-out stage finds it so, and the views prefer it among several."""
    return f"{source}-eval" if population is None else f"{source}-{population}-eval"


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


def evaluations_file(generation: int, key: str) -> str:
    return f"{partition_dir(EVALUATIONS, generation)}/{key}.parquet"


def agents_file(generation: int, key: str) -> str:
    return f"{partition_dir(AGENTS, generation)}/{key}.parquet"


def generation_marker(generation: int, population: str | None = None) -> str:
    """`generations/generation=N.json`; a study's population's:
    `generations/population=<name>/generation=N.json`."""
    if population is None:
        return f"{GENERATIONS}/generation={int(generation)}.json"
    return f"{population_marker_dir(population)}/generation={int(generation)}.json"


def population_marker_dir(population: str) -> str:
    return f"{GENERATIONS}/population={population}"


def population_of_marker(path: str) -> str | None:
    """The population of a study's generation marker path, None for a run's own."""
    m = re.search(r"(?:^|/)population=([^/]+)/", path)
    return m.group(1) if m else None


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
