"""The room check of a stored run or population (SPEC §3b), for the report and dashboard.

Glue only: the run's effective config from its manifest, its baselines' rows from the store,
the reference policies' returns from the env (`learner/references.py`, noise-free episodes on
the run's evaluation seeds: milliseconds for Reacher, cached per process), and the check
itself from `analysis/room.py`. Reads; writes nothing.
"""

from __future__ import annotations

from typing import Any

from amr_ray.analysis.room import RoomCheck, room_check
from amr_ray.config import ExperimentConfig, from_dict
from amr_ray.results.query import Results


def effective_config(res: Results) -> ExperimentConfig | None:
    """The config the run's (or the population's) trials ran with, from run.json; None for a
    store without a readable one."""
    cfg = (res.info.manifest or {}).get("config")
    if not isinstance(cfg, dict):
        return None
    known = {k: v for k, v in cfg.items() if k in ExperimentConfig.model_fields}
    try:
        exp = from_dict(known)
    except ValueError:  # a manifest of an older schema, or an env not installed here
        return None
    pops = exp.population_configs()
    name = res.info.population_name or exp.name
    return pops.get(name) or (exp if not exp.is_study else None)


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


def selected_on(res: Results) -> dict[str, Any] | None:
    """Under `ga.fitness: augmented`: the score the GA selected on, per generation, beside
    the raw scores (`analysis/selection.py`); None under any other fitness."""
    from amr_ray.analysis.selection import selected_score_curve

    exp = effective_config(res)
    if exp is None or exp.ga.fitness != "augmented":
        return None
    curve = selected_score_curve(res.trials())
    return {"fitness": "augmented", "per_generation": curve.to_dict("records")}


def selected_lines(sel: dict[str, Any] | None) -> list[str]:
    if not sel:
        return []
    out = [
        "what the GA selected on (ga.fitness: augmented, the sum of r' = r + beta*A; every"
        " comparison above is on raw scores):",
        f"  {'gen':>4} {'AMR augmented':>14} {'AMR raw':>10} {'baseline raw':>13}"
        f" {'aug - base':>11}",
    ]
    for row in sel["per_generation"]:
        aug, raw, base = row["amr_augmented_mean"], row["amr_raw_mean"], row["baseline_raw_mean"]
        diff = aug - base if aug == aug and base == base else float("nan")
        out.append(
            f"  {row['generation']:>4} {aug:>14.1f} {raw:>10.1f} {base:>13.1f} {diff:>+11.1f}"
        )
    return out
