"""Pairing (issue 17): a study of two populations on different envs with the same GA seed has
the same trial seeds in both populations; every reader must still pair AMR j with baseline j
of its own population. Synthetic stores written through the real writer (_results_data.py)."""

from __future__ import annotations

import io
import json

import numpy as np
import pandas as pd
import pytest

from amr_ray.analysis import compare
from amr_ray.results.query import Results
from amr_ray.views.dashboard_agents import paired_trials
from amr_ray.views.dashboard_data import run_data
from amr_ray.views.report import run_report
from tests._results_data import (
    HELDOUT_GENOMES,
    HELDOUT_SEEDS,
    episode_return,
    heldout_value,
    write_heldout_run,
    write_study,
)

G, P, B, E = 3, 4, 2, 5
# same GA seed (1), so the same trial seeds; returns shifted apart so a wrong pair shows
POPS = (("reacher-s1", "Reacher-v5", 1, 0.0), ("pend-s1", "Pendulum-v1", 1, -100.0))
SHIFT = {p[0]: p[3] for p in POPS}


@pytest.fixture(scope="module")
def study(tmp_path_factory) -> str:
    storage = tmp_path_factory.mktemp("pairing")
    return write_study(str(storage), populations=POPS, generations=G, population=P,
                       baseline=B, episodes=E).results  # fmt: skip


def fitness(pop: str, g: int, arm: str, j: int) -> float:
    return sum(episode_return(g, arm, j, e) + SHIFT[pop] for e in range(E))


def hand_pairs() -> pd.DataFrame:
    """Every right pair, by hand: per population, generation and baseline member j."""
    rows = [
        {"population": pop, "generation": g, "member": j, "seed": 100_000 + 1000 * g + j,
         "amr": fitness(pop, g, "amr", j), "baseline": fitness(pop, g, "baseline", j)}
        for pop in SHIFT for g in range(G) for j in range(B)
    ]  # fmt: skip
    return pd.DataFrame(rows).sort_values(list(compare.IN_RUN_KEY)).reset_index(drop=True)


def _same(got: pd.DataFrame, want: pd.DataFrame) -> None:
    got = got.astype({"generation": int, "member": int, "seed": int})
    pd.testing.assert_frame_equal(got.reset_index(drop=True), want, check_dtype=False)


def test_seeds_collide_across_the_populations(study: str) -> None:
    # the premise: without the population in the key every seed would match 2 x 2 rows
    t = Results.open(study).trials()
    per_seed = t[t.arm == "baseline"].groupby(["generation", "member", "seed"]).size()
    assert len(per_seed) == G * B and set(per_seed) == {2}


def test_in_run_pairs_and_results_pairs_of_the_whole_study(study: str) -> None:
    res = Results.open(study)
    want = hand_pairs()
    assert len(want) == 2 * G * B
    _same(compare.in_run_pairs(res.trials(), "score")[want.columns], want)
    _same(res.pairs()[want.columns], want)
    last = res.pairs((G - 1, G - 1))
    assert len(last) == 2 * B and set(last.generation) == {G - 1}
    res.close()


def test_report_pairs_within_each_population(study: str) -> None:
    out = io.StringIO()
    assert run_report(study, None, "json", stdout=out, n_boot=200) == 0
    runs = {r["population"]: r for r in json.loads(out.getvalue())["runs"]}
    assert set(runs) == set(SHIFT)
    want = hand_pairs()
    for pop, r in runs.items():
        mine = want[want.population == pop]
        diff = float((mine.amr - mine.baseline).mean())
        (all_gens,) = [
            c for c in r["in_run"]["comparisons"]
            if c["measure"] == "score" and c["labels"]["scope"] == "all generations"
        ]  # fmt: skip
        assert all_gens["n"] == G * B and all_gens["mean_diff"] == pytest.approx(diff)
        assert all_gens["mean_baseline"] == pytest.approx(float(mine.baseline.mean()))


def test_dashboard_data_of_the_whole_study(study: str) -> None:
    # the sidebar loads the whole study (population None): its pairs stay in-population
    res = Results.open(study)
    data = run_data(res)
    res.close()
    want = hand_pairs()
    diffs = want.amr - want.baseline
    comps = data["comparisons"]
    row = comps[(comps.measure == "learning score") & (comps.genome == "all generations")]
    assert row.n.tolist() == [2 * G * B]
    assert row["mean diff"].iloc[0] == pytest.approx(float(diffs.mean()))
    assert data["paired"]["n"] == 2 * G * B
    assert data["paired"]["mean_diff"] == pytest.approx(float(diffs.mean()))
    pairs = paired_trials(data["trials"])
    assert len(pairs) == 2 * G * B
    pops = pairs.trial_id_amr.str.split(".").str[0]
    assert (pops == pairs.trial_id_base.str.split(".").str[0]).all()
    assert (pops == pairs.population).all()


@pytest.fixture(scope="module")
def two_heldout(tmp_path_factory) -> list[str]:
    """The held-out evaluations of both populations, on the same fresh seeds."""
    storage = str(tmp_path_factory.mktemp("pairing-heldout"))
    return [
        write_heldout_run(storage, name=f"{pop}-eval", env=env, source_name="study",
                          shift=shift, failed=())
        for pop, env, _, shift in POPS
    ]  # fmt: skip


def test_heldout_comparisons_pair_within_each_evaluate_run(two_heldout: list[str]) -> None:
    frames = []
    for uri in two_heldout:
        res = Results.open(uri)
        frames.append(res.trials())
        res.close()
    trials = pd.concat(frames, ignore_index=True)
    n = len(HELDOUT_SEEDS)
    p = compare.heldout_pairs(trials, "score", "amr", "baseline", HELDOUT_GENOMES[0])
    assert len(p) == 2 * n  # not (2 n)^2 / n
    # AMR - baseline is the same in both runs (the shift cancels within a run)
    want = [heldout_value("amr", 0, s, "fitness") - heldout_value("baseline", None, s, "fitness")
            for s in range(n)]  # fmt: skip
    assert sorted(p.x - p.y) == pytest.approx(sorted(want * 2))
    comps = compare.heldout_comparisons(trials, n_resamples=200)
    (c,) = compare.by_labels(comps, measure="score", arm="amr", against="baseline", genome_rank=0)
    assert c.n == 2 * n and c.mean_diff == pytest.approx(float(np.mean(want)))


@pytest.mark.parametrize(
    ("run", "affine"),
    [("halfcheetah-replicates-affine-affine-s1-eval", True),
     ("halfcheetah-replicates-amr-amr-s1-eval", False)],
)  # fmt: skip
def test_an_affine_genomes_affine_control_is_left_out(run: str, affine: bool) -> None:
    """An affine search's held-out genome is its own affine fit: the affine arm ran the same
    trials (identical scores), so AMR - affine (0 by construction) and affine - baseline
    (AMR - baseline again) are left out; an AMR genome's affine control stays."""
    from pathlib import Path

    store = Path(__file__).resolve().parents[1] / "docs" / "data" / run / "results"
    trials = Results.open(str(store)).trials()
    genomes = compare.genome_ids(trials)
    assert genomes and all(compare.is_affine_genome(trials, g) is affine for g in genomes)
    if affine:  # what makes the rows redundant: the same scores, seed by seed
        amr = trials[trials.arm == "amr"].set_index(["source_trial_id", "seed"]).fitness
        fit = trials[trials.arm == "affine"].set_index(["source_trial_id", "seed"]).fitness
        assert len(amr) and (amr.sort_index() == fit.sort_index()).all()
    for arm, against in (("amr", "affine"), ("affine", "baseline")):
        assert compare.heldout_pairs(trials, "score", arm, against, genomes[0]).empty is affine
    assert not compare.heldout_pairs(trials, "score", "amr", "baseline", genomes[0]).empty
    contrasts = {(c.labels["arm"], c.labels["against"]) for c in
                 compare.heldout_comparisons(trials, n_resamples=99)}  # fmt: skip
    assert (("amr", "affine") in contrasts) is not affine
    assert ("amr", "baseline") in contrasts
