"""`amr-ray report` numbers against a hand computation, on results written by the real writer."""

from __future__ import annotations

import argparse
import io
import json
import math
import statistics
import struct
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).parent))

from _results_data import episode_return, write_run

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

    # paired: AMR member j vs baseline member j (same generation, same seed), ok on both sides
    diffs = np.array(
        [fitness(g, "amr", j) - fitness(g, "baseline", j) for g in range(GENS) for j in range(BASE)]
    )
    rng = np.random.default_rng(0)
    boot = diffs[rng.integers(0, diffs.size, size=(10_000, diffs.size))].mean(axis=1)
    lo, hi = np.quantile(boot, [0.025, 0.975])
    p = r["paired"]["all"]
    assert p["n"] == diffs.size and p["mean_diff"] == pytest.approx(diffs.mean())
    assert (p["ci_low"], p["ci_high"]) == pytest.approx((lo, hi))
    assert p["wins"] == int((diffs > 0).sum()) and p["seed"] == 0
    assert r["paired"]["last"]["n"] == BASE
    assert r["paper"] == {"env": "Reacher", "improvement_pct": 35.4, "generation": 75}

    ant = runs["ant-test"]
    assert ant["generations"] == {"complete": 1, "with_data": 2, "planned": 4}
    assert [row["complete"] for row in ant["per_generation"]] == [True, False]
    assert ant["paper"]["improvement_pct"] == 18.9 and ant["state"] == "running"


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
