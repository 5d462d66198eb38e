"""`amr-ray report` numbers against a hand computation, on results written by the real writer."""

from __future__ import annotations

import argparse
import io
import json
import math
import re
import statistics
import struct
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).parent))

from _results_data import (
    HELDOUT_FAILED,
    HELDOUT_GENOMES,
    HELDOUT_SEEDS,
    RUN_ID,
    episode_return,
    heldout_value,
    write_heldout_run,
    write_run,
)
from scipy.stats import t as scipy_t
from statsmodels.stats.multitest import multipletests

from amr_ray.evolution.genetics import member_key
from amr_ray.views import report

GENS, POP, BASE, EPS = 3, 4, 2, 5
FAILED = "g001-amr-03"


def fitness(g: int, arm: str, j: int) -> float:
    return math.fsum(episode_return(g, arm, j, e) for e in range(EPS))


@pytest.fixture(scope="module")
def store(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("store")
    write_run(
        str(root), generations=GENS, population=POP, baseline=BASE, episodes=EPS, fail=(FAILED,)
    )
    # a second environment, in progress: generation 1 has 3 of its 6 trials
    write_run(
        str(root),
        name="ant-test",
        env="Ant-v5",
        generations=4,
        population=POP,
        baseline=BASE,
        episodes=EPS,
        written_generations=1,
        partial_last=3,
        finish=False,
    )
    return root


def _json_report(results: str, out: str | None = None) -> dict:
    buf = io.StringIO()
    assert report.run_report(results, out, "json", stdout=buf) == 0
    return json.loads(buf.getvalue())


def test_numbers_match_hand_computation(store: Path) -> None:
    runs = {r["name"]: r for r in _json_report(str(store))["runs"]}
    r = runs["reacher-test"]
    assert r["env_id"] == "Reacher-v5" and r["generations"]["complete"] == GENS
    assert r["trials"] == {"ok": GENS * (POP + BASE) - 1, "failed": 1, "total": GENS * 6}

    amr = {
        g: [fitness(g, "amr", j) for j in range(POP) if f"g{g:03d}-amr-{j:02d}" != FAILED]
        for g in range(GENS)
    }
    base = {g: [fitness(g, "baseline", j) for j in range(BASE)] for g in range(GENS)}
    pooled = statistics.mean(x for g in range(GENS) for x in base[g])
    for row in r["per_generation"]:
        g = row["generation"]
        assert row["amr_n"] == len(amr[g]) and row["baseline_n"] == BASE
        assert row["amr_mean"] == pytest.approx(statistics.mean(amr[g]))
        assert row["amr_std"] == pytest.approx(statistics.stdev(amr[g]))
        assert row["amr_best"] == pytest.approx(max(amr[g]))
        assert row["baseline_mean"] == pytest.approx(statistics.mean(base[g]))
        assert row["baseline_std"] == pytest.approx(statistics.stdev(base[g]))
        pct = (statistics.mean(amr[g]) - pooled) / abs(pooled) * 100
        assert row["pct_vs_pooled"] == pytest.approx(pct)
        assert row["failed"] == (1 if g == 1 else 0) and row["complete"]
    assert r["baseline_pooled"]["mean"] == pytest.approx(pooled)
    assert r["baseline_pooled"]["n"] == GENS * BASE

    last, best = r["improvement"]["last"], r["improvement"]["best"]
    means = {g: statistics.mean(amr[g]) for g in range(GENS)}
    best_g = max(means, key=means.get)
    assert last["generation"] == GENS - 1 and best["generation"] == best_g
    assert last["pct_vs_pooled"] == pytest.approx((means[GENS - 1] - pooled) / abs(pooled) * 100)
    b_last = statistics.mean(base[GENS - 1])
    assert last["pct_vs_generation"] == pytest.approx(
        (means[GENS - 1] - b_last) / abs(b_last) * 100
    )

    # paired: AMR member j vs baseline member j (same generation, same seed), ok on both sides;
    # the learning score's rows of the in-run table (analysis/stats.py), not a second engine
    diffs = np.array(
        [fitness(g, "amr", j) - fitness(g, "baseline", j) for g in range(GENS) for j in range(BASE)]
    )
    p = r["paired"]["all"]
    score = [c for c in r["in_run"]["comparisons"] if c["measure"] == "score"]
    assert p == score[0] and p["labels"]["scope"] == "all generations"
    assert p["n"] == diffs.size and p["mean_diff"] == pytest.approx(diffs.mean())
    assert p["ci_low"] <= p["mean_diff"] <= p["ci_high"] and p["wins"] == int((diffs > 0).sum())
    assert p["per_episode_diff"] == pytest.approx(diffs.mean() / EPS) and p["episodes"] == EPS
    assert p["d_z"] == pytest.approx(diffs.mean() / diffs.std(ddof=1))
    # two pairs in the last generation: a mean difference, no "95% CI" (stats.MIN_N)
    last = r["paired"]["last"]
    assert last["n"] == BASE and last["too_small"] and last["labels"]["scope"] == "generation 2"
    assert last["ci_low"] is None and last["ci_high"] is None
    assert last["per_episode_ci_low"] is None
    assert r["paper"] == {"env": "Reacher", "improvement_pct": 35.4, "generation": 75}

    ant = runs["ant-test"]
    assert ant["generations"] == {"complete": 1, "with_data": 2, "planned": 4}
    assert [row["complete"] for row in ant["per_generation"]] == [True, False]
    assert ant["paper"]["improvement_pct"] == 18.9
    # status.json says running, but no driver holds the run's lease (results/lease.py)
    assert ant["state"] == "stopped (driver lost)"


def _png_size(path: Path) -> tuple[int, int]:
    data = path.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    return struct.unpack(">II", data[16:24])


def test_text_report_and_figures(store: Path, tmp_path: Path) -> None:
    buf = io.StringIO()
    assert report.run_report(str(store), str(tmp_path / "figs"), "text", stdout=buf) == 0
    text = buf.getvalue()
    assert "== Reacher-v5 ==" in text and "== Ant-v5 ==" in text
    assert "generations: 3 of 3 complete" in text and "generations: 1 of 4 complete" in text
    assert "+35.4% on Reacher" in text and "+18.9% on Ant" in text
    assert "(* generation not complete yet)" in text and "95% CI" in text
    for run in ("reacher-test", "ant-test"):
        for name in ("fitness.png", "improvement.png", "learning_curves.png"):
            path = tmp_path / "figs" / run / name
            assert f"figure: {path}" in text
            w, h = _png_size(path)
            assert w >= 600 and h >= 300


def test_markdown_and_cli_args(store: Path, capsys: pytest.CaptureFixture[str]) -> None:
    parser = argparse.ArgumentParser()
    report.add_arguments(parser)
    args = parser.parse_args([str(store / "reacher-test" / "results"), "--format", "markdown"])
    assert args.out is None and report.run(args) == 0
    out = capsys.readouterr().out
    assert out.startswith("# AMR vs baseline") and "### Run `reacher-test`" in out
    assert "| 2 | yes | 4 |" in out and "ant-test" not in out


def test_empty_and_missing(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    (tmp_path / "empty").mkdir()
    assert report.main([str(tmp_path / "empty")]) == 0
    assert "No results yet" in capsys.readouterr().out
    assert _json_report(str(tmp_path / "empty"))["runs"] == []
    assert report.main([str(tmp_path / "missing")]) == 2
    assert "no results at" in capsys.readouterr().err


# -- held-out evaluation and per-measure statistics -------------------------------------------
@pytest.fixture(scope="module")
def heldout_store(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("heldout")
    write_run(str(root), generations=GENS, population=POP, baseline=BASE, episodes=EPS)
    write_heldout_run(str(root))
    return root


def _hand_pairs(arm: str, rank: int | None, against: str, column: str) -> tuple:
    """(x, y) over the seeds where both trials are ok, from the generating function."""
    n = len(HELDOUT_SEEDS)
    xs, ys = [], []
    for s in range(n):
        keys = [
            member_key(0, a, s if r is None else r * n + s)
            for a, r in ((arm, rank if arm in ("amr", "shift") else None),
                         (against, rank if against in ("amr", "shift") else None))
        ]  # fmt: skip
        if any(k in HELDOUT_FAILED for k in keys):
            continue
        xs.append(heldout_value(arm, rank if arm in ("amr", "shift") else None, s, column))
        ys.append(heldout_value(against, rank if against in ("amr", "shift") else None, s, column))
    return np.array(xs), np.array(ys)


def test_heldout_section_against_hand_computation(heldout_store: Path) -> None:
    runs = {r["name"]: r for r in _json_report(str(heldout_store))["runs"]}
    h = runs["reacher-eval"]["heldout"]
    assert runs["reacher-eval"]["in_run"] is None
    assert h["genomes"] == list(HELDOUT_GENOMES)
    assert h["source"]["run_id"] == RUN_ID and h["spec"]["generation"] == 2
    comps = h["comparisons"]
    # 2 genomes x 3 measures x 4 contrasts + 3 measures x random - baseline
    assert len(comps) == 2 * 3 * 4 + 3
    columns = {"score": "fitness", "eval_final": "eval_final", "eval_auc": "eval_auc"}
    p_t = []
    for c in comps:
        lab = c["labels"]
        x, y = _hand_pairs(lab["arm"], lab["genome_rank"], lab["against"], columns[c["measure"]])
        assert c["n"] == len(x)
        assert c["mean_diff"] == pytest.approx((x - y).mean())
        assert c["pct"] == pytest.approx((x - y).mean() / abs(y.mean()) * 100)
        wins = sum(a > b for a in x for b in y) + 0.5 * sum(a == b for a in x for b in y)
        assert c["prob_improvement"] == pytest.approx(wins / (len(x) * len(y)))
        d = x - y
        if np.ptp(d) > 1e-9 * max(1.0, np.abs(d).max()):
            t = d.mean() / (d.std(ddof=1) / math.sqrt(d.size))
            assert c["p_t"] == pytest.approx(2 * scipy_t.sf(abs(t), d.size - 1))
        else:
            assert c["p_t"] is None
        p_t.append(c["p_t"])
        if len(x) < 5:
            assert c["too_small"] and c["ci_low"] is None
        else:
            assert c["ci_low"] <= c["mean_diff"] <= c["ci_high"]
    # genome 1's shift lost two seeds: n = 4 < 5, "n too small"
    small = [c for c in comps if c["labels"]["arm"] == "shift" and c["labels"]["genome_rank"] == 1]
    assert small and all(c["n"] == 4 and c["too_small"] for c in small)
    # Holm over the whole table (the p that exist), checked against statsmodels
    have = [i for i, p in enumerate(p_t) if p is not None]
    _, expected, _, _ = multipletests([p_t[i] for i in have], method="holm")
    assert [comps[i]["p_holm"] for i in have] == pytest.approx(list(expected))

    # the source run gets the held-out AMR - baseline lines, before its in-run figures
    src = runs["reacher-test"]
    assert [e["name"] for e in src["heldout_runs"]] == ["reacher-eval"]
    linked = src["heldout_runs"][0]["comparisons"]
    assert len(linked) == 6 and all(c["labels"]["arm"] == "amr" for c in linked)
    assert src["in_run"]["note"].startswith("not selection-biased: each pair is an unselected")
    assert not any(c["labels"]["selection_biased"] for c in src["in_run"]["comparisons"])
    assert {c["labels"]["scope"] for c in src["in_run"]["comparisons"]} == {
        "all generations",
        f"generation {GENS - 1}",
    }
    last = [c for c in src["in_run"]["comparisons"] if c["labels"]["scope"] != "all generations"]
    assert last[0]["n"] == BASE and last[0]["too_small"]  # 2 pairs: no CI


def test_heldout_text_and_markdown(heldout_store: Path) -> None:
    buf = io.StringIO()
    assert report.run_report(str(heldout_store), None, "text", stdout=buf) == 0
    text = buf.getvalue()
    src_block = text[text.index("\nrun reacher-test (") :]
    first = src_block.index("held-out evaluation of this run: run reacher-eval")
    assert first < src_block.index("in-run figures (selection-biased)") < src_block.index(" gen ")
    assert "best generation 2 (selection-biased" in src_block
    assert "per measure, in-run (not selection-biased: each pair is an unselected" in src_block
    eval_block = text[text.index("run reacher-eval (") : text.index("\nrun reacher-test (")]
    assert "source run reacher-test (run_id run-test-0001), generation 2, top 2" in eval_block
    assert "genome #1 g002-amr-02" in eval_block and "[n too small]" in eval_block
    assert "random genome - baseline" in eval_block and " gen " not in eval_block
    assert "n too small for a CI" in src_block  # the old last-generation line, n = 2

    buf = io.StringIO()
    assert report.run_report(str(heldout_store), None, "markdown", stdout=buf) == 0
    md = buf.getvalue()
    assert "**Held-out evaluation** (fresh seeds, not selection-biased)" in md
    assert "**Held-out evaluation of this run**: run `reacher-eval`" in md
    assert "| learning score | #0 g002-amr-03 | AMR - baseline | 6 |" in md
    assert "| n too small |" in md


def _figures(line: str) -> list[str]:
    """The figures of a rendered row in order: what may differ between formats is layout."""
    return re.findall(r"<0\.001|n/a|[-+]?\d+(?:\.\d+)?", line)


def test_text_and_markdown_of_a_section_carry_the_same_figures(
    store: Path, heldout_store: Path
) -> None:
    """One renderer per section: its text and its markdown show the same numbers, in the
    same order, for every paired-comparison table, per-generation table and GA summary."""
    runs = _json_report(str(store))["runs"] + _json_report(str(heldout_store))["runs"]
    tables = [r[k]["comparisons"] for r in runs for k in ("in_run", "heldout") if r[k] is not None]
    tables += [e["comparisons"] for r in runs for e in r["heldout_runs"]]
    assert sum(map(len, tables)) > 10
    for comps in tables:
        text = report.comparison_table(comps, "text")[1:]  # under the header
        md = report.comparison_table(comps, "markdown")[2:]  # under the header and its rule
        assert [_figures(x) for x in text] == [_figures(x) for x in md]

    ga = [r for r in runs if r["heldout"] is None]
    assert ga
    for r in ga:
        # rows with both means: text shows mean +/- std as one cell, "n/a" for both
        rows = [
            i
            for i, row in enumerate(r["per_generation"])
            if row["amr_mean"] is not None and row["baseline_mean"] is not None
        ]
        assert rows
        text = report.generations_section(r, "text")[1:]
        md = report.generations_section(r, "markdown")[2:]
        assert [_figures(text[i]) for i in rows] == [_figures(md[i]) for i in rows]
        text = report.fitness_section(r, "text")
        assert report.fitness_section(r, "markdown") == [f"- {x}" for x in text]


def test_the_json_report_of_a_store_is_the_same_each_time() -> None:
    """The same store gives the same figures to the last digit: DuckDB's parallel
    aggregates added partial sums in no fixed order (a std's last digits changed from one
    read to the next of docs/data/accounting-reacher: 4 reads, 4 different reports)."""
    results = str(
        Path(__file__).resolve().parents[1] / "docs" / "data" / "accounting-reacher" / "results"
    )
    outs = set()
    for _ in range(3):
        buf = io.StringIO()
        assert report.run_report(results, None, "json", stdout=buf) == 0
        outs.add(buf.getvalue())
    assert len(outs) == 1
