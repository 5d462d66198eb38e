"""The room check of a stored run or population (SPEC §3b), for the report and dashboard.

Glue only: the run's effective config from its manifest, its baselines' rows from the store,
the reference policies' returns from the env (`learner/references.py`, noise-free episodes on
the run's evaluation seeds: milliseconds for Reacher, cached per process), and the check
itself from `analysis/room.py`. Reads; writes nothing.
"""

from __future__ import annotations

from typing import Any

from amr_ray.analysis.room import RoomCheck, room_check
from amr_ray.config import ExperimentConfig
from amr_ray.results.query import Results


def effective_config(res: Results) -> ExperimentConfig | None:
    """The config the run's (or the population's) trials ran with, from its plan
    (`RunPlan.population_config`); None for a store without a readable one."""
    plan = res.info.plan
    if plan is None or not isinstance(plan.manifest.get("config"), dict):
        return None
    try:
        return plan.population_config(res.info.population_name)
    except ValueError:  # a manifest of an older schema, or an env not installed here
        return None
    except KeyError:  # a population the study does not list
        return None


def run_room_check(res: Results) -> RoomCheck | None:
    """The room check of `res` (None without a config or baseline rows to check)."""
    from amr_ray.learner.ddpg import episode_limit
    from amr_ray.learner.references import control_model, references

    exp = effective_config(res)
    if exp is None:
        return None
    trials = res.trials()
    base = trials[(trials.arm == "baseline") & (trials.status == "ok")]
    if base.empty:
        return None
    finals: list[float] = []
    if "eval_final" in base.columns:
        finals = [float(x) for x in base.eval_final.dropna()]
    refs = references(exp.env, exp.agent, exp.seed) if exp.agent.eval_every > 0 else None
    return room_check(
        exp.env,
        exp.agent,
        episode_steps=episode_limit(exp.env, exp.agent),
        baseline_scores=[float(x) for x in base.fitness.dropna()],
        baseline_finals=finals,
        control=control_model(exp.env, exp.agent),
        zero_action=None if refs is None else refs.zero_mean,
        random_policy=None if refs is None else refs.random_mean,
    )


def room_dict(res: Results) -> dict[str, Any] | None:
    check = run_room_check(res)
    return None if check is None else check.to_dict()


def room_lines(room: dict[str, Any] | None) -> list[str]:
    """The printed check of a report's `room` entry (none for a run without one)."""
    return [] if room is None else RoomCheck.from_dict(room).lines()
