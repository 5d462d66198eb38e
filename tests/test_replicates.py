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
