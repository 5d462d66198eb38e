"""The stronger controls of `amr-ray evaluate` (issue 16) in the comparisons and the report:
pure, over hand-made trials/ rows."""

from __future__ import annotations

import pandas as pd
import pytest

from amr_ray.analysis import compare
from amr_ray.views import report

SEEDS = (11, 22, 33, 44, 55)
SELECTION = (901, 902, 903)
GENOME = "g002-amr-03"


def _row(arm: str, member: int, seed: int, fitness: float | None, **kw) -> dict:
    return {
        "trial_id": f"g000-{arm}-{member:02d}",
        "generation": 0,
        "member": member,
        "arm": arm,
        "seed": seed,
        "status": "ok" if fitness is not None else "error",
        "fitness": fitness,
        "source_trial_id": kw.pop("source", None),
        "reward_shift": kw.pop("shift", None),
        **kw,
    }


def heldout_trials() -> pd.DataFrame:
    """amr = baseline + 10 + s, bestshift = baseline + 4 (on the evaluation seeds), and a
    sweep of -1 / +1 on the selection seeds, -1 better, one +1 trial failed."""
    rows = []
    for s, seed in enumerate(SEEDS):
        base = -100.0 + 3 * s
        rows += [
            _row("baseline", s, seed, base),
            _row("amr", s, seed, base + 10 + s, source=GENOME),
            _row("bestshift", s, seed, base + 4, shift=-1.0),
        ]
    for v, c in enumerate((-1.0, 1.0)):
        for s, seed in enumerate(SELECTION):
            value = None if (c == 1.0 and s == 2) else -90.0 - 5 * v + s
            rows.append(_row("sweep", v * 3 + s, seed, value, shift=c))
    return pd.DataFrame(rows)


def test_best_shift_contrasts_pair_on_the_evaluation_seeds_only() -> None:
    comps = compare.heldout_comparisons(heldout_trials(), n_resamples=99)
    by = {(c.labels["arm"], c.labels["against"]): c for c in comps}
    amr_best = by[("amr", "bestshift")]
    assert amr_best.labels["genome"] == GENOME and amr_best.labels["contrast"] == "AMR - best shift"
    assert amr_best.n == len(SEEDS)  # the selection seeds have no pair
    assert amr_best.mean_diff == pytest.approx(6 + 2)  # (10 + s) - 4, s = 0..4
    best_base = by[("bestshift", "baseline")]
    assert best_base.labels["genome"] is None and best_base.mean_diff == pytest.approx(4)
    assert not any("sweep" in (c.labels["arm"], c.labels["against"]) for c in comps)
    # a run without those controls gets none of their rows
    plain = heldout_trials()
    plain = plain[~plain.arm.isin(["bestshift", "sweep"])]
    assert {c.labels["against"] for c in compare.heldout_comparisons(plain, n_resamples=99)} == {
        "baseline"
    }


def test_sweep_summary_and_its_report_line() -> None:
    sw = compare.sweep_summary(heldout_trials())
    assert sw is not None and sw["chosen"] == -1.0 and sw["selection_seeds"] == 3
    assert sw["values"] == [
        {"shift": -1.0, "n": 3, "ok": 3, "mean": pytest.approx(-89.0)},
        {"shift": 1.0, "n": 3, "ok": 2, "mean": pytest.approx(-94.5)},
    ]
    assert compare.sweep_summary(heldout_trials().query("arm != 'sweep'")) is None
    (line,) = report._control_lines({"sweep": sw})
    assert "-1: -89.00" in line and "+1: -94.50 (2/3 ok)" in line and "best shift -1" in line
    assert "3 selection seeds" in line
