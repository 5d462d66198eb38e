"""A briefly trained real learner and its agent record (the `agents/` row), for the export
and render tests; and its final actor as a trial reports it (the writer stores it)."""

from __future__ import annotations

import functools
from collections.abc import Callable
from typing import Any

from amr_ray.config import load_config
from amr_ray.export.agent import agent_from_learner
from amr_ray.learner.ddpg import AgentRun

GENOME = [((7 * i) % 11 - 5) / 5.0 for i in range(25)]  # a fixed, non-trivial AMR genome


@functools.cache
def trained_run(
    env_id: str = "Reacher-v5",
    genome: tuple[float, ...] | None = tuple(GENOME),
    precision: str = "float64",
):
    """A real AgentRun after 3 short episodes with learning on (cached per process).

    float64 by default: the exported torch modules are float64, so they reproduce a float64
    learner to rounding (1e-9); a float32 one only to float32's (test_export checks both)."""
    cfg = load_config(
        None,
        [
            f"env={env_id}",
            "agent.episodes=3",
            "agent.max_episode_steps=40",
            "agent.learning_starts=32",
            f"agent.precision={precision}",
        ],
    )
    run = AgentRun(env_id, cfg.agent, cfg.amr, None if genome is None else list(genome), seed=3)
    for _ in run:
        pass
    assert run.status == "ok" and run.agent.updates > 0
    return run


def agent_record(run: AgentRun, **ids: Any) -> dict[str, Any]:
    return agent_from_learner(run, **ids)


def actor_report(run: AgentRun) -> dict[str, Any]:
    """The `actor` entry of a trial's last report (docs/contracts.md) for this learner."""
    rec = agent_from_learner(run)
    keys = ("obs_dim", "act_dim", "actor_hidden", "action_low", "action_high", "actor")
    return {k: rec[k] for k in keys}


def actor_of(run: AgentRun, without: tuple[str, ...] = ()) -> Callable[[dict], dict | None]:
    """For `_results_data.write_run(actor_of=...)`: every trial reports this learner's actor,
    except the keys in `without` (no actor stored)."""

    def get(cfg: dict) -> dict | None:
        return None if cfg["member"]["key"] in without else actor_report(run)

    return get
