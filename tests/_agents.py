"""A briefly trained real learner and its agent record (the `agents/` row), for the export
and render tests; and that record written into a results store as `agents/` would hold it."""

from __future__ import annotations

import functools
from typing import Any

import pyarrow as pa
import pyarrow.parquet as pq

from amr_ray.config import load_config
from amr_ray.export.agent import agent_from_learner
from amr_ray.learner.ddpg import AgentRun

GENOME = [((7 * i) % 11 - 5) / 5.0 for i in range(25)]  # a fixed, non-trivial AMR genome


@functools.cache
def trained_run(env_id: str = "Reacher-v5", genome: tuple[float, ...] | None = tuple(GENOME)):
    """A real AgentRun after 3 short episodes with learning on (cached per process)."""
    cfg = load_config(
        None,
        [
            f"env={env_id}",
            "agent.episodes=3",
            "agent.max_episode_steps=40",
            "agent.learning_starts=32",
        ],
    )
    run = AgentRun(env_id, cfg.agent, cfg.amr, None if genome is None else list(genome), seed=3)
    for _ in run:
        pass
    assert run.status == "ok" and run.agent.updates > 0
    return run


def agent_record(run: AgentRun, **ids: Any) -> dict[str, Any]:
    return agent_from_learner(run, **ids)


def write_agent(results: str, rec: dict[str, Any], generation: int, key: str) -> None:
    """`agents/generation=N/<key>.parquet` with the columns of the contract (docs/contracts.md)."""
    from pathlib import Path

    row = {
        "run_id": rec.get("run_id"),
        "trial_id": key,
        "generation": generation,
        "member": rec.get("member"),
        "arm": rec.get("arm"),
        "env_id": rec["env_id"],
        "obs_dim": rec["obs_dim"],
        "act_dim": rec["act_dim"],
        "actor_hidden": rec["actor_hidden"],
        "action_low": list(rec["action_low"]),
        "action_high": list(rec["action_high"]),
        "actor": list(rec["actor"]),
        "genome": None if rec.get("genome") is None else list(rec["genome"]),
        "beta": rec.get("beta"),
        "reward_shift": None,
        "schema_version": 1,
    }
    path = Path(results) / "agents" / f"generation={generation}" / f"{key}.parquet"
    path.parent.mkdir(parents=True, exist_ok=True)
    pq.write_table(pa.Table.from_pylist([row]), path)
