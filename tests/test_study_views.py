"""Studies, read side: per-population queries, the across-populations summary, the report and
the dashboard, on synthetic stores written through the real writer (tests/_results_data.py)."""

from __future__ import annotations

import io
import json
import math
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from scipy import stats

from amr_ray.analysis.stats import t_mean_ci
from amr_ray.results.aggregate import study_summary
from amr_ray.results.query import Results
from amr_ray.views.report import run_report
from tests._results_data import STUDY_POPULATIONS, episode_return, write_run, write_study

G, P, B, E = 3, 4, 2, 5
NAMES = [p[0] for p in STUDY_POPULATIONS]
SHIFT = {p[0]: p[3] for p in STUDY_POPULATIONS}


@pytest.fixture(scope="module")
def study(tmp_path_factory) -> str:
    """4 populations: three Reacher replicates (one behind: 2 of 3 generations), a Pendulum one."""
    storage = tmp_path_factory.mktemp("study")
    return write_study(str(storage), written_generations={"reacher-s3": 2}).results


def amr_gen_mean(pop: str, g: int) -> float:
    """The AMR mean fitness of generation g of a population, by hand."""
    return float(
        np.mean(
            [sum(episode_return(g, "amr", j, e) + SHIFT[pop] for e in range(E)) for j in range(P)]
        )
    )


def baseline_pooled(pop: str, generations: int) -> float:
    vals = [
        sum(episode_return(g, "baseline", j, e) + SHIFT[pop] for e in range(E))
        for g in range(generations)
        for j in range(B)
    ]
    return float(np.mean(vals))


def test_store_layout_of_a_study(study: str) -> None:
    root = Path(study)
    names = sorted(p.name for p in (root / "trials" / "generation=0").glob("*.parquet"))
    assert names[0] == "pend-s1.g000-amr-00.parquet" and len(names) == len(NAMES) * (P + B)
    # generation markers per population; none for the run as a whole
    assert not list((root / "generations").glob("generation=*.json"))
    for pop in NAMES:
        n = 2 if pop == "reacher-s3" else G
        got = sorted(p.name for p in (root / "generations" / f"population={pop}").iterdir())
        assert got == [f"generation={g}.json" for g in range(n)]
        marker = json.loads(
            (root / "generations" / f"population={pop}" / "generation=0.json").read_text()
        )
        assert marker["population"] == pop and marker["trials"] == P + B
    status = json.loads((root / "status.json").read_text())
    assert status["total"] == len(NAMES) * G * (P + B)
    assert status["written"] == (len(NAMES) * G - 1) * (P + B)
    s3 = status["populations"]["reacher-s3"]
    assert (s3["generations_complete"], s3["written"], s3["total"], s3["finished"]) == (
        2, 2 * (P + B), G * (P + B), False,
    )  # fmt: skip
    assert status["populations"]["reacher-s1"]["finished"] and status["state"] == "stopped"
    # every row names its population
    t = pq.read_table(root / "trials" / "generation=1" / "reacher-s2.g001-amr-03.parquet")
    assert t.column("population").to_pylist() == ["reacher-s2"]
    assert t.column("parent_ids").to_pylist()[0][0].startswith("reacher-s2.g000-amr-")


def test_per_population_views(study: str) -> None:
    res = Results.open(study)
    try:
        assert res.is_study and res.population_names() == NAMES
        assert res.info.label == "study-test (study of 4 populations)"
        assert res.for_population("pend-s1").info.label == "study-test (Pendulum-v1)"
        assert len(res.trials()) == (len(NAMES) * G - 1) * (P + B)
        for pop in NAMES:
            v = res.for_population(pop)
            try:
                n_gen = 2 if pop == "reacher-s3" else G
                t = v.trials()
                assert len(t) == n_gen * (P + B) and set(t.population) == {pop}
                assert set(v.episodes().trial_id) == set(t.trial_id)
                assert v.info.env_id == ("Pendulum-v1" if pop.startswith("pend") else "Reacher-v5")
                assert v.info.population_name == pop and v.info.trials_per_generation == P + B
                s = v.generation_summary()
                assert list(s.complete) == [True] * n_gen
                for g in range(n_gen):
                    got = float(s.loc[s.generation == g, "amr_mean"].iloc[0])
                    assert got == pytest.approx(amr_gen_mean(pop, g))
                mean, _, n = v.baseline_pooled()
                assert n == n_gen * B and mean == pytest.approx(baseline_pooled(pop, n_gen))
                lin = v.lineage()
                assert set(lin.trial_id.str.split(".").str[0]) == {pop}  # never crosses
                prog = v.progress()
                assert (prog["written"], prog["total"]) == (n_gen * (P + B), G * (P + B))
                assert prog["generations_complete"] == n_gen
            finally:
                v.close()
    finally:
        res.close()


def test_across_populations_mean_and_ci_over_seeds(study: str) -> None:
    res = Results.open(study)
    try:
        s = study_summary(res)
    finally:
        res.close()
    pops = s["populations"].set_index("population")
    assert list(pops.index) == NAMES
    reacher = [n for n in NAMES if n.startswith("reacher")]
    # the common generation: the last one every Reacher replicate has complete (s3 is behind)
    assert set(pops.loc[reacher, "generation"]) == {1} and pops.loc["pend-s1", "generation"] == 2
    vals = [amr_gen_mean(p, 1) for p in reacher]
    for p, v in zip(reacher, vals, strict=True):
        assert pops.loc[p, "amr_mean"] == pytest.approx(v)
        assert pops.loc[p, "seed"] == dict((x[0], x[2]) for x in STUDY_POPULATIONS)[p]
    across = s["across"].set_index("env_id")
    r = across.loc["Reacher-v5"]
    assert r.replicates == 3 and r.generation == 1
    half = stats.t.ppf(0.975, 2) * np.std(vals, ddof=1) / math.sqrt(3)
    assert r.amr_mean == pytest.approx(np.mean(vals))
    assert (r.amr_mean_ci_low, r.amr_mean_ci_high) == pytest.approx(
        (np.mean(vals) - half, np.mean(vals) + half)
    )
    pct = [(v - baseline_pooled(p, 2 if p == "reacher-s3" else G)) / abs(
        baseline_pooled(p, 2 if p == "reacher-s3" else G)) * 100 for p, v in zip(reacher, vals,
        strict=True)]  # fmt: skip
    assert r.pct_vs_pooled == pytest.approx(np.mean(pct))
    # a single replicate: a mean, no interval
    pe = across.loc["Pendulum-v1"]
    assert pe.replicates == 1 and pe.amr_mean == pytest.approx(amr_gen_mean("pend-s1", 2))
    assert pe.amr_mean_ci_low is None or np.isnan(pe.amr_mean_ci_low)
    # curves: per generation, over the replicates that have it
    c = s["curves"].set_index(["env_id", "generation"])
    assert c.loc[("Reacher-v5", 2), "amr_mean_n"] == 2
    assert c.loc[("Reacher-v5", 0), "amr_mean"] == pytest.approx(
        np.mean([amr_gen_mean(p, 0) for p in reacher])
    )


def test_t_mean_ci() -> None:
    assert t_mean_ci([]) == (None, None, None, 0)
    assert t_mean_ci([2.0, float("nan"), None]) == (2.0, None, None, 1)  # type: ignore[list-item]
    m, lo, hi, n = t_mean_ci([1.0, 2.0, 3.0, 4.0])
    assert m - lo == pytest.approx(hi - m)
    assert n == 4 and m == 2.5
    assert hi - m == pytest.approx(stats.t.ppf(0.975, 3) * np.std([1, 2, 3, 4], ddof=1) / 2)


def test_single_population_run_is_unchanged(tmp_path: Path) -> None:
    run = write_run(str(tmp_path), name="solo")
    res = Results.open(run.results)
    try:
        assert not res.is_study and res.population_names() == ["solo"]
        assert set(res.trials().population) == {"solo"}
        v = res.for_population("solo")
        assert len(v.trials()) == len(res.trials())
        assert v.generation_summary().complete.all()
        v.close()
    finally:
        res.close()
    # a store written before the population column: the run's name (or the key's prefix)
    f = next((tmp_path / "solo" / "results" / "trials" / "generation=0").glob("*.parquet"))
    t = pq.read_table(f)
    pq.write_table(t.drop_columns(["population"]), f)
    extra = f.with_name("other.g000-amr-09.parquet")
    t2 = t.drop_columns(["population"]).set_column(
        t.column_names.index("trial_id") - 0, "trial_id", pa.array(["other.g000-amr-09"])
    )
    pq.write_table(t2, extra)
    res = Results.open(run.results)
    try:
        rows = res.trials()
        got = dict(zip(rows.trial_id, rows.population, strict=True))
        assert got[f.stem] == "solo" and got["other.g000-amr-09"] == "other"
        # the copy ties with its original on (generation, arm, member): population and trial
        # id order them, so every call lists the rows alike
        cols = ["generation", "arm", "member", "population", "trial_id"]
        keys = list(rows[cols].itertuples(index=False, name=None))
        assert keys == sorted(keys)
    finally:
        res.close()


def test_report_per_population_and_across(study: str, tmp_path: Path) -> None:
    out = io.StringIO()
    assert run_report(study, str(tmp_path / "fig"), stdout=out, n_boot=200) == 0
    text = out.getvalue()
    for pop in NAMES:
        assert f"population {pop} of study study-test" in text
    assert "== study study-test: across populations (mean and 95% CI over GA seeds) ==" in text
    assert "Reacher-v5: 3 GA replicate(s), at generation 1" in text
    reacher = [amr_gen_mean(p, 1) for p in NAMES if p.startswith("reacher")]
    assert f"AMR mean fitness: {np.mean(reacher):+.2f} [95% CI" in text
    figs = tmp_path / "fig" / "study-test"
    assert (figs / "study_fitness.png").stat().st_size > 0
    assert (figs / "reacher-s3" / "fitness.png").exists()
    out = io.StringIO()
    run_report(study, None, "json", stdout=out, n_boot=200)
    doc = json.loads(out.getvalue())
    assert [r["population"] for r in doc["runs"]] == NAMES
    assert doc["studies"][0]["across"][0]["replicates"] in (1, 3)
    md = io.StringIO()
    run_report(study, None, "markdown", stdout=md, n_boot=200)
    assert "## Study `study-test`: across populations" in md.getvalue()


def test_dashboard_study_summary_and_population(study: str) -> None:
    from streamlit.testing.v1 import AppTest

    app = Path(__file__).resolve().parents[1] / "amr_ray" / "views" / "dashboard_app.py"
    at = AppTest.from_file(str(app), default_timeout=60)
    at.session_state  # noqa: B018
    import sys

    argv = sys.argv
    sys.argv = [str(app), study]
    try:
        at.run()
        assert not at.exception, at.exception
        text = " ".join(m.value for m in at.markdown) + " ".join(h.value for h in at.subheader)
        assert "Study study-test: 4 populations" in text
        assert "Across populations" in text
        pick = at.sidebar.selectbox[1]
        assert pick.options[1:] == NAMES
        pick.set_value("reacher-s2").run()
        assert not at.exception, at.exception
        heads = " ".join(h.value for h in at.subheader)
        assert "Generation 3 of 3" in heads
    finally:
        sys.argv = argv


def _evaluate_args(*argv: str):
    import argparse

    from amr_ray.service.evaluate import add_arguments

    p = argparse.ArgumentParser()
    add_arguments(p)
    return p.parse_args(list(argv))


def test_evaluate_plans_one_population_of_a_study(study: str, tmp_path: Path) -> None:
    from amr_ray.config import ConfigError
    from amr_ray.service.evaluate import plan_new

    ev = plan_new(_evaluate_args(study, "--population", "pend-s1", "--storage", str(tmp_path),
                                 "--top", "2", "--seeds", "3"))  # fmt: skip
    assert ev.cfg.env == "Pendulum-v1" and not ev.cfg.is_study
    assert ev.cfg.seed == 1 + 1 and ev.cfg.name == "study-test-pend-s1-eval"
    assert ev.source["population"] == "pend-s1"
    assert {g.trial_id.split(".")[0] for g in ev.spec.genomes} == {"pend-s1"}
    assert ev.spec.generation == 2  # pend-s1's last complete generation
    behind = plan_new(_evaluate_args(study, "--population", "reacher-s3", "--storage",
                                     str(tmp_path), "--top", "1", "--seeds", "3"))  # fmt: skip
    assert behind.spec.generation == 1 and behind.cfg.seed == 3 + 1
    for argv, msg in (
        ((), "--population: "),
        (("--population", "nope"), "no population 'nope' in the study"),
    ):
        with pytest.raises(ConfigError) as e:
            plan_new(_evaluate_args(study, "--storage", str(tmp_path), *argv))
        assert msg in str(e.value) and "\n" not in str(e.value)
