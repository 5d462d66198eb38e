"""The held-out stage across GA replicates, read side (views/replicates.py): the report's
summary and forest plot and the dashboard's study view, on a synthetic study whose two
Reacher replicates have an evaluate run each (tests/_results_data.py), against the
synthetic values worked out by hand."""

from __future__ import annotations

import io
import json
import sys
from pathlib import Path

import numpy as np
import pytest

from amr_ray.views.report import run_report
from tests._results_data import (
    HELDOUT_GENOMES,
    HELDOUT_SEEDS,
    RUN_ID,
    heldout_value,
    write_heldout_run,
    write_study,
)

EVALUATED = {"reacher-s1": 0.0, "reacher-s2": 5.0}  # population -> shift of its held-out run


@pytest.fixture(scope="module")
def storage(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("replicates")
    write_study(str(root))
    for pop, shift in EVALUATED.items():
        write_heldout_run(str(root), name=f"study-test-{pop}-eval", source_name="study-test",
                          source_run_id=RUN_ID, source_population=pop, shift=shift)  # fmt: skip
    return root


def _gain(column: str = "fitness") -> float:
    """Mean over seeds of (mean over the genomes of AMR - baseline): a shift of the whole
    evaluate run cancels in every pair."""
    k = range(len(HELDOUT_GENOMES))
    return float(np.mean([
        np.mean([heldout_value("amr", r, s, column) for r in k])
        - heldout_value("baseline", None, s, column)
        for s in range(len(HELDOUT_SEEDS))
    ]))  # fmt: skip


def test_report_prints_each_replicate_and_the_iqm_over_them(storage, tmp_path):
    out = io.StringIO()
    assert run_report(str(storage), str(tmp_path), "json", stdout=out, n_boot=200) == 0
    [rep] = json.loads(out.getvalue())["replicates"]
    state = {r["population"]: r["state"] for r in rep["replicates"]}
    assert state == {"reacher-s1": "complete", "reacher-s2": "complete",
                     "reacher-s3": "not run", "pend-s1": "not run"}  # fmt: skip
    groups = {g["protocol"]: g["summaries"] for g in rep["groups"]}
    assert groups["Pendulum-v1"] == []  # no held-out run: nothing averaged in
    [score] = [s for s in groups["Reacher-v5"] if (s["measure"], s["against"]) ==
               ("score", "baseline")]  # fmt: skip
    gains = {r["replicate"]: r["gain"] for r in score["replicates"]}
    assert gains == pytest.approx({"reacher-s1": _gain(), "reacher-s2": _gain()})
    assert score["iqm"] == pytest.approx(_gain()) and score["positive"] == 2
    # per genome: AMR_k - baseline over the 6 seeds, with a BCa CI (6 >= 5 pairs)
    genome = score["replicates"][0]["per_genome"][0]
    assert genome["genome"] == HELDOUT_GENOMES[0] and genome["n"] == len(HELDOUT_SEEDS)
    assert genome["ci_low"] <= genome["diff"] <= genome["ci_high"]
    # no best-shift, realised or affine arm in these runs: no such summary, rather than an
    # empty one; each genome's own shift is there, each genome paired with its own
    assert {s["against"] for s in groups["Reacher-v5"]} == {"baseline", "shift"}
    [own] = [s for s in groups["Reacher-v5"] if (s["measure"], s["against"]) ==
             ("score", "shift")]  # fmt: skip
    own_gain = float(np.mean([
        np.mean([heldout_value("amr", r, s, "fitness") - heldout_value("shift", r, s, "fitness")
                 for r in range(len(HELDOUT_GENOMES))])
        for s in range(len(HELDOUT_SEEDS))
    ]))  # fmt: skip
    assert [r["gain"] for r in own["replicates"]] == pytest.approx([own_gain] * 2)
    [figure] = rep["figures"]
    assert Path(figure).name == "heldout_replicates.png" and Path(figure).stat().st_size > 0
    text = io.StringIO()
    run_report(str(storage), None, "text", stdout=text, n_boot=200)
    assert "== held out across GA replicates: run study-test" in text.getvalue()
    assert f"IQM over 2 {_gain():+.2f}" in text.getvalue()


def test_dashboard_shows_the_forest_of_the_replicates(storage):
    from streamlit.testing.v1 import AppTest

    app = Path(__file__).resolve().parents[1] / "amr_ray" / "views" / "dashboard_app.py"
    at = AppTest.from_file(str(app), default_timeout=120)
    argv = sys.argv
    sys.argv = [str(app), str(storage)]
    try:
        at.run()
        assert not at.exception, at.exception
        pick = at.sidebar.selectbox[0]
        study = next(i for i, o in enumerate(pick.options) if "study of 4" in str(o))
        pick.set_value(pick.options[study]).run()
        assert not at.exception, at.exception
        text = " ".join(m.value for m in at.markdown)
        assert "Held out across GA replicates" in text and "2 of 4 replicates" in text
        assert "**Reacher-v5**: AMR - control per genome" in text
        assert any(f"IQM over 2 {_gain():+.2f}" in c.value for c in at.code)
    finally:
        sys.argv = argv


def test_the_amr_search_against_the_affine_search_of_its_protocol():
    from amr_ray.views.replicates import _searches, _without_affine, replicate_lines
    from tests.test_replicates import _eval_trials

    assert _without_affine("HalfCheetah-v5 (amr.kind=affine)") == "HalfCheetah-v5"
    assert _without_affine("Ant-v5 (agent.episodes=40, amr.kind=affine)") == (
        "Ant-v5 (agent.episodes=40)"
    )
    assert _without_affine("Ant-v5 (agent.episodes=40)") is None
    protocols = {"a1": "E", "a2": "E", "f1": "E (amr.kind=affine)", "other": "E (x=1)"}
    trials = {
        "a1": _eval_trials("a1", {"g": [3, 5]}, baseline=[1, 1]),  # gain 3
        "a2": _eval_trials("a2", {"g": [2, 2]}, baseline=[1, 1]),  # gain 1
        "f1": _eval_trials("f1", {"g": [1, 1]}, baseline=[1, 1]),  # gain 0
        "other": _eval_trials("other", {"g": [9, 9]}, baseline=[0, 0]),  # not compared
    }
    out = _searches(protocols, trials, dict.fromkeys(protocols, "x"), seed=0, n_resamples=200)
    [c] = out  # one measure with values (score), one control (no best shift in these rows)
    assert (c["x"], c["y"], c["measure"], c["against"]) == ("E", "E (amr.kind=affine)",
                                                             "score", "baseline")  # fmt: skip
    assert (c["iqm_x"], c["iqm_y"], c["diff"]) == (2.0, 0.0, 2.0)
    assert c["prob_x_beats_y"] == 1.0 and (c["n_x"], c["n_y"]) == (2, 1)
    rep = {"name": "r", "run_id": "i", "replicates": [], "groups": [], "searches": out}
    assert any("AMR search (E, 2) vs affine search (E (amr.kind=affine), 1)" in x
               for x in replicate_lines(rep))  # fmt: skip


def test_the_affine_search_run_apart_is_contrasted_across_runs(tmp_path):
    """The two halves of a study run in sittings (tune_configs/replicates/): an AMR study and
    an affine study, each with its held-out runs, under one storage. Each run's own report
    has no AMR-vs-affine contrast (one search each); the report's across-runs section has it,
    once per measure and control, with every replicate of both searches."""
    from tests._results_data import write_study

    halves = {
        "half-amr": ("id-amr", ("amr-s1", "amr-s2"), {}),
        "half-affine": ("id-affine", ("affine-s1",), {"amr": {"kind": "affine"}}),
    }
    for name, (run_id, pops, settings) in halves.items():
        write_study(str(tmp_path), name=name, run_id=run_id,
                    populations=tuple((p, "Reacher-v5", i + 1, 0.0) for i, p in enumerate(pops)),
                    population_settings=dict.fromkeys(pops, settings))  # fmt: skip
        for pop in pops:
            write_heldout_run(str(tmp_path), name=f"{name}-{pop}-eval", source_name=name,
                              source_run_id=run_id, source_population=pop)  # fmt: skip
    out = io.StringIO()
    assert run_report(str(tmp_path), None, "json", stdout=out, n_boot=200) == 0
    doc = json.loads(out.getvalue())
    assert [r["searches"] for r in doc["replicates"]] == [[], []]
    across = doc["searches_across_runs"]  # against the baseline (no best-shift arm here)
    assert [(c["measure"], c["against"]) for c in across] == [
        ("score", "baseline"), ("eval_final", "baseline")]  # fmt: skip
    for c in across:
        assert (c["x"], c["y"]) == ("Reacher-v5", "Reacher-v5 (amr.kind=affine)")
        assert (c["n_x"], c["n_y"]) == (2, 1)
        assert c["diff"] == pytest.approx(0.0)  # the synthetic held-out rows are alike
    text = io.StringIO()
    run_report(str(tmp_path), None, "text", stdout=text, n_boot=200)
    assert "== AMR search vs affine search across runs ==" in text.getvalue()
    assert "AMR search (Reacher-v5, 2) vs affine search (Reacher-v5 (amr.kind=affine), 1)" in (
        text.getvalue()
    )


def test_replicates_of_one_protocol_in_two_runs_are_pooled(tmp_path):
    """A fourth GA seed run apart (tune_configs/replicates/halfcheetah_amr_s0.yaml): its
    replicate and the three of the first run are one protocol's replicates. The report pools
    them, keyed run/population, once; a protocol all in one run is not repeated there."""
    from tests._results_data import write_study

    runs = {
        "three": ("id-3", ("amr-s1", "amr-s2"), "Reacher-v5"),
        "fourth": ("id-4", ("amr-s0",), "Reacher-v5"),
        "other": ("id-o", ("pend-s1",), "Pendulum-v1"),
    }
    for name, (run_id, pops, env) in runs.items():
        write_study(str(tmp_path), name=name, run_id=run_id,
                    populations=tuple((p, env, i + 1, 0.0) for i, p in enumerate(pops)))  # fmt: skip
        for k, pop in enumerate(pops):
            write_heldout_run(str(tmp_path), name=f"{name}-{pop}-eval", source_name=name,
                              source_run_id=run_id, source_population=pop,
                              shift=3.0 * k)  # fmt: skip
    out = io.StringIO()
    assert run_report(str(tmp_path), None, "json", stdout=out, n_boot=200) == 0
    doc = json.loads(out.getvalue())
    [group] = doc["replicates_across_runs"]
    assert group["protocol"] == "Reacher-v5"
    [score] = [s for s in group["summaries"] if (s["measure"], s["against"]) ==
               ("score", "baseline")]  # fmt: skip
    assert sorted(r["replicate"] for r in score["replicates"]) == [
        "fourth/amr-s0", "three/amr-s1", "three/amr-s2"]  # fmt: skip
    gain = _gain()  # a shift of a whole evaluate run cancels in its pairs
    assert [r["gain"] for r in score["replicates"]] == pytest.approx([gain] * 3)
    assert score["iqm"] == pytest.approx(gain) and score["n_replicates"] == 3
    assert score["positive"] == (3 if gain > 0 else 0)
    text = io.StringIO()
    run_report(str(tmp_path), None, "text", stdout=text, n_boot=200)
    body = text.getvalue().split("== held out across GA replicates, pooled across runs")[1]
    assert "Reacher-v5, learning score, AMR - baseline: per replicate" in body
    assert "Pendulum-v1" not in body.split("==")[1]


def test_the_forest_plot_takes_any_number_of_controls(tmp_path, monkeypatch):
    """One colour per control, cycling: a fixed list of six colours raised a KeyError at a
    seventh control (noticed at stop 23)."""
    import amr_ray.views.replicates as views

    controls = [f"control-{i}" for i in range(12)]
    rows = [
        {"protocol": "Reacher-v5", "measure": "score", "against": c, "level": "across",
         "row": "IQM over 2", "diff": float(i), "ci_low": i - 1.0, "ci_high": i + 1.0}
        for i, c in enumerate(controls)
    ]  # fmt: skip
    monkeypatch.setattr(views, "forest_rows", lambda rep: rows)
    [figure] = views.write_forest({"name": "many-controls"}, str(tmp_path))
    assert Path(figure).stat().st_size > 0
