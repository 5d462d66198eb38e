"""What the GA selected on, per generation, for the report (SPEC §3b): under `ga.fitness:
augmented` the score the GA saw beside the raw scores (`analysis/selection.py`). Reads only."""

from __future__ import annotations

from typing import Any

from amr_ray.results.query import Results
from amr_ray.views.room import effective_config


def selected_on(res: Results) -> dict[str, Any] | None:
    """Under `ga.fitness: augmented`: the score the GA selected on, per generation, beside
    the raw scores (`analysis/selection.py`); None under any other fitness."""
    from amr_ray.analysis.selection import selected_score_curve

    exp = effective_config(res)
    plan = res.info.plan
    pop = plan.population(res.info.population_name) if plan is not None else None
    # the plan's measure: an evaluate run of an augmented GA chose on raw scores
    if exp is None or pop is None or pop.measure != "augmented":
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
