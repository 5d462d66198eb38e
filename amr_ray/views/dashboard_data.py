"""What the dashboard shows of one run (or one population, or a whole study), as data.

No streamlit here: dashboard_app.py caches `run_data` per store fingerprint, and the tests
call it as the app does."""

from __future__ import annotations

from typing import Any

import pandas as pd

from amr_ray.results.query import Results
from amr_ray.views.room import room_dict


def run_data(res: Results) -> dict[str, Any]:
    """Everything the run views (and the sidebar) show of `res`."""
    imp = res.improvement()
    evaluation = evaluation_data(res)
    return {
        "damaged": res.damaged_lines(),
        "empty": res.empty,
        "summary": res.generation_summary(),
        "trials": res.trials(),
        "episodes": res.episodes(),
        "curves": res.mean_curves(),
        "diversity": res.gene_diversity(),
        "genomes": res.genome_matrix(),
        "lineage": res.lineage(),
        "progress": res.progress(),
        "pooled": res.baseline_pooled(),
        "improvement": {k: (v.to_dict() if v else None) for k, v in imp.items()},
        "room": room_dict(res),
        **evaluation,
    }


def evaluation_data(res: Results) -> dict[str, Any]:
    """What the Evaluation view shows: paired statistics per measure (held-out or in-run)
    and the evaluation curves."""
    from amr_ray.analysis import compare
    from amr_ray.results import heldout

    trials = res.trials()
    is_heldout = not trials.empty and compare.is_heldout(trials, res.info.manifest)
    if trials.empty:
        comps = []
    elif is_heldout:
        comps = compare.heldout_comparisons(trials, n_resamples=4_999)
    else:
        comps = compare.in_run_comparisons(trials, n_resamples=4_999)
    evaluate = res.info.evaluation or {}
    # the headline: the learning score over all generations, the in-run table's own row
    pooled = compare.by_labels(comps, measure="score", scope="all generations")
    return {
        "heldout": is_heldout,
        "evaluate": evaluate,
        "comparisons": comparison_frame([c.to_dict() for c in comps]),
        "paired": pooled[0].to_dict() if pooled else None,
        "eval_curves": heldout.evaluation_curves(res),
    }


def comparison_frame(comps: list[dict[str, Any]]) -> pd.DataFrame:
    """One row per paired comparison, flat (labels as columns)."""
    from amr_ray.analysis.compare import ARM_LABELS, MEASURE_LABELS

    rows = []
    for c in comps:
        lab = c["labels"]
        genome = lab.get("genome")
        rank = lab.get("genome_rank")
        rows.append(
            {
                "measure": MEASURE_LABELS.get(c["measure"], c["measure"]),
                "genome": lab.get("scope")
                or ("all seeds" if genome is None else f"#{rank} {genome}"),
                "contrast": lab.get("contrast")
                or f"{ARM_LABELS[lab['arm']]} - {ARM_LABELS[lab['against']]}",
                "n": c["n"],
                "mean diff": c["mean_diff"],
                "ci low": c["ci_low"],
                "ci high": c["ci_high"],
                "per episode": c["per_episode_diff"],
                "d_z": c["d_z"],
                "% vs |Y|": c["pct"],
                "p t-test": c["p_t"],
                "p t-test (Holm)": c["p_holm"],
                "p Wilcoxon (robustness)": c["p_wilcoxon"],
                "P(X>Y)": c["prob_improvement"],
                "IQM X": c["iqm_amr"],
                "IQM Y": c["iqm_baseline"],
                "note": c["note"] or "",
            }
        )
    cols = ["measure", "genome", "contrast", "n", "mean diff", "ci low", "ci high",
            "per episode", "d_z", "% vs |Y|", "p t-test", "p t-test (Holm)",
            "p Wilcoxon (robustness)", "P(X>Y)", "IQM X", "IQM Y", "note"]  # fmt: skip
    return pd.DataFrame(rows, columns=cols)


def paired_help(c: dict[str, Any]) -> str:
    """The headline comparison's details (a stats.PairedComparison dict) in one line."""

    def f(x: float | None, spec: str) -> str:
        return "n/a" if x is None else format(x, spec)

    ci = (
        "n too small for a CI"
        if c["too_small"]
        else f"95% CI [{c['ci_low']:+.2f}, {c['ci_high']:+.2f}]"
    )
    return (
        f"n={c['n']}, {ci}, {f(c['per_episode_diff'], '+.3f')} per episode, d_z"
        f" {f(c['d_z'], '+.2f')}, t-test p {f(c['p_t'], '.3g')}, AMR better in"
        f" {c['wins']}/{c['n']}"
    )
