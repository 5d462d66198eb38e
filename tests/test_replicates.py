"""The across-replicate summary of issue 16 against a hand-worked case."""

from __future__ import annotations

import numpy as np
import pytest

from amr_ray.analysis.replicates import ReplicateHeldout, across_replicates


def _four() -> list[ReplicateHeldout]:
    return [
        # seed means of the 2 genomes [2, 4] minus control [0, 2]: d = [2, 2], g = 2
        ReplicateHeldout("r0", amr=[[1, 3], [3, 5]], control=[0, 2]),
        ReplicateHeldout("r1", amr=[[5, 5]], control=[1, 1]),  # g = 4
        ReplicateHeldout("r2", amr=[[0, 0]], control=[1, 1]),  # g = -1
        ReplicateHeldout("r3", amr=[[10, 10]], control=[0, 0]),  # g = 10, control mean 0
    ]


def test_hand_worked_case():
    s = across_replicates(_four(), np.random.default_rng(0), n_resamples=500)
    assert s.gains == {"r0": 2.0, "r1": 4.0, "r2": -1.0, "r3": 10.0}
    assert s.iqm == 3.0  # sorted -1, 2, 4, 10: the middle two
    # every replicate's seeds have one difference each: resampling within a replicate (the
    # strata) cannot move its gain, so the interval is the point. A bootstrap that pooled
    # the seeds across replicates would not be degenerate.
    assert (s.ci_low, s.ci_high) == (3.0, 3.0)
    assert s.p_gain_positive == 1.0 and s.positive == 3 and s.n_replicates == 4
    assert s.gains_pct == {"r0": 200.0, "r1": 400.0, "r2": -100.0, "r3": None}


def test_interval_covers_the_point_and_reflects_seed_noise():
    rng = np.random.default_rng(1)
    reps = [
        ReplicateHeldout(f"r{i}", amr=[rng.normal(1.0, 2.0, 20)], control=np.zeros(20))
        for i in range(4)
    ]
    s = across_replicates(reps, np.random.default_rng(2))
    assert s.ci_low < s.iqm < s.ci_high
    assert 0.0 < s.p_gain_positive <= 1.0
    again = across_replicates(reps, np.random.default_rng(2))
    assert again == s  # the generator is the only source of randomness


def test_shapes_are_checked():
    with pytest.raises(ValueError, match="r0"):
        across_replicates([ReplicateHeldout("r0", amr=[[1, 2]], control=[1])],
                          np.random.default_rng(0))  # fmt: skip


# -- from an evaluate run's trials/ rows (analysis/replicates.heldout_replicate) ------------
def _eval_trials(pop: str, amr: dict[str, list], baseline: list, bestshift: list | None = None,
                 shift: dict[str, list] | None = None):  # fmt: skip
    """trials/ rows of one evaluate run: AMR genome k (its source trial id) on seed s is
    member k*N + s, the controls member s; None = a failed trial."""
    import pandas as pd

    n = len(baseline)
    rows = []

    def add(arm, member, s, value, source=None):
        rows.append({
            "trial_id": f"{pop}:{arm}-{member}", "population": pop, "generation": 0,
            "arm": arm, "member": member, "seed": 100 + s, "episodes": 10,
            "status": "ok" if value is not None else "error", "fitness": value,
            "source_trial_id": source,
        })  # fmt: skip

    for k, (source, values) in enumerate(amr.items()):
        for s, v in enumerate(values):
            add("amr", k * n + s, s, v, source)
    for s, v in enumerate(baseline):
        add("baseline", s, s, v)
    for s, v in enumerate(bestshift or []):
        add("bestshift", s, s, v)
    for k, (source, values) in enumerate((shift or {}).items()):  # each genome's own shift
        for s, v in enumerate(values):
            add("shift", k * n + s, s, v, source)
    return pd.DataFrame(rows)


def test_replicate_from_trials_keeps_the_seeds_every_genome_has():
    from amr_ray.analysis.replicates import heldout_replicate

    t = _eval_trials("s1", {"g000-amr-01": [3, 5, 7], "g000-amr-04": [1, 3, None]},
                     baseline=[1, 2, 3], bestshift=[2, 2, 2])  # fmt: skip
    r = heldout_replicate("s1", t, "baseline")
    # seed 2 is dropped for both genomes (genome 2 failed there): d = [2 - 1, 4 - 2]
    assert r.amr == [[3.0, 5.0], [1.0, 3.0]] and r.control == [1.0, 2.0]
    assert r.seed_differences().tolist() == [1.0, 2.0]
    b = heldout_replicate("s1", t, "bestshift")
    assert b.seed_differences().tolist() == [0.0, 2.0]
    assert (
        heldout_replicate("s1", t.assign(arm=t.arm.replace("bestshift", "x")), "bestshift") is None
    )


def test_a_per_genome_control_pairs_each_genome_with_its_own():
    """Against each genome's own shift (its mean beta*A) the replicate's gain is the mean
    over seeds of the mean over genomes of (AMR_k - shift_k), not against genome 0's."""
    from amr_ray.analysis.replicates import heldout_replicate, replicate_summary

    t = _eval_trials("s1", {"a": [3, 5], "b": [1, 3]}, baseline=[0, 0],
                     shift={"a": [1, 1], "b": [4, 4]})  # fmt: skip
    r = heldout_replicate("s1", t, "shift")
    assert r.control == [[1.0, 1.0], [4.0, 4.0]]  # one row per genome
    # seed 0: ((3 - 1) + (1 - 4)) / 2 = -0.5; seed 1: ((5 - 1) + (3 - 4)) / 2 = 1.5
    assert r.seed_differences().tolist() == [-0.5, 1.5]
    s = replicate_summary({"s1": t}, against="shift", measure="score",
                          rng=np.random.default_rng(0), n_resamples=200)  # fmt: skip
    [row] = s["replicates"]
    assert (row["gain"], row["seeds"], row["genomes"]) == (0.5, 2, 2)
    assert [g["diff"] for g in row["per_genome"]] == [3.0, -2.0]  # a - 1, b - 4
    assert heldout_replicate("s1", t, "baseline").control == [0.0, 0.0]  # shared: one row


def test_replicate_summary_hand_worked():
    from amr_ray.analysis.replicates import replicate_summary

    by = {
        "s1": _eval_trials("s1", {"a": [3, 5, 7], "b": [1, 3, None]}, baseline=[1, 2, 3]),
        "s2": _eval_trials("s2", {"c": [0, 0]}, baseline=[1, 1]),  # g = -1
        "s3": _eval_trials("s3", {"d": [1, 1]}, baseline=[5, 5], bestshift=[0, 0]),
    }
    s = replicate_summary(by, against="baseline", measure="score",
                          rng=np.random.default_rng(0), n_resamples=200)  # fmt: skip
    got = {r["replicate"]: (r["gain"], r["seeds"], r["genomes"]) for r in s["replicates"]}
    assert got == {"s1": (1.5, 2, 2), "s2": (-1.0, 2, 1), "s3": (-4.0, 2, 1)}
    assert s["iqm"] == pytest.approx(np.mean([-4.0, -1.0, 1.5]))  # 3 values: none trimmed
    assert s["positive"] == 1 and s["n_replicates"] == 3 and s["without_pairs"] == []
    # only s3 has a best shift: the others are listed as without pairs, not averaged in
    b = replicate_summary(by, against="bestshift", measure="score",
                          rng=np.random.default_rng(0), n_resamples=200)  # fmt: skip
    assert [r["replicate"] for r in b["replicates"]] == ["s3"] and b["iqm"] == 1.0
    assert b["without_pairs"] == ["s1", "s2"]


def test_two_searches_against_each_other_hand_worked():
    from amr_ray.analysis.replicates import contrast_searches

    # one seed per replicate: resampling within a replicate cannot move its gain, so the
    # interval is the point; gains X [2, 4, -1, 10] (IQM 3), Y [1, 0] (IQM 0.5)
    y = [ReplicateHeldout("a0", amr=[[2]], control=[1]), ReplicateHeldout("a1", amr=[[0]],
                                                                           control=[0])]  # fmt: skip
    x = [ReplicateHeldout(r.name, amr=[[float(np.mean(r.seed_differences()))]], control=[0])
         for r in _four()]  # fmt: skip
    s = contrast_searches(x, y, np.random.default_rng(0), n_resamples=200)
    assert (s.iqm_x, s.iqm_y, s.diff) == (3.0, 0.5, 2.5)
    assert (s.ci_low, s.ci_high, s.p_diff_positive) == (2.5, 2.5, 1.0)
    # P(X > Y) over the 4 x 2 pairs of replicate gains: 2>1,2>0, 4>1,4>0, 10>1,10>0 = 6; -1: 0
    assert s.prob_x_beats_y == 6 / 8 and (s.n_x, s.n_y) == (4, 2)
    with pytest.raises(ValueError, match="each search"):
        contrast_searches(x, [], np.random.default_rng(0))
