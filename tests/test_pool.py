"""`amr-ray pool`: several held-out evaluations of one source pooled, on synthetic evaluate
stores written through the real writer (tests/_results_data.py)."""

from __future__ import annotations

import io
import json
from pathlib import Path

import numpy as np
import pytest
from statsmodels.stats.multitest import multipletests

from amr_ray.analysis import stats
from amr_ray.cli import main as cli_main
from amr_ray.views import pool
from tests._results_data import (
    HELDOUT_FAILED,
    HELDOUT_GENOMES,
    HELDOUT_SEEDS,
    heldout_value,
    write_heldout_run,
    write_run,
)

MORE_SEEDS = (77, 88, 99, 111, 122)  # a second evaluation on fresh seeds


@pytest.fixture(scope="module")
def stores(tmp_path_factory) -> dict[str, str]:
    root = str(tmp_path_factory.mktemp("pool"))
    return {
        "a": write_heldout_run(root, name="src-eval"),
        # the second run's values differ by a constant, so a cross-run pair would show
        "b": write_heldout_run(root, name="src-eval2", seeds=MORE_SEEDS, failed=(), shift=-50.0),
        "overlap": write_heldout_run(root, name="src-eval3", seeds=(5, 33, 66), failed=()),
        "other": write_heldout_run(root, name="other-eval", source_run_id="run-other"),
        "ga": write_run(root, name="src").results,
    }


def _doc(*results: str) -> dict:
    out = io.StringIO()
    assert pool.run_pool(list(results), fmt="json", n_resamples=999, stdout=out) == 0
    return json.loads(out.getvalue())


def _hand(arm: str, against: str, rank: int) -> tuple[np.ndarray, np.ndarray]:
    """(x, y) of a genome over both runs' seeds, by seed, from the generating function."""
    xs, ys = [], []
    seeds = [(s, seed, True) for s, seed in enumerate(HELDOUT_SEEDS)]
    seeds += [(s, seed, False) for s, seed in enumerate(MORE_SEEDS)]
    for s, _, first in sorted(seeds, key=lambda t: t[1]):  # by seed
        n = len(HELDOUT_SEEDS) if first else len(MORE_SEEDS)
        keys = [f"g000-{a}-{(s if a == 'baseline' else rank * n + s):02d}" for a in (arm, against)]
        if first and any(k in HELDOUT_FAILED for k in keys):
            continue
        shift = 0.0 if first else -50.0
        r_x = rank if arm in ("amr", "shift") else None
        r_y = rank if against in ("amr", "shift") else None
        xs.append(heldout_value(arm, r_x, s, "fitness") + shift)
        ys.append(heldout_value(against, r_y, s, "fitness") + shift)
    return np.array(xs), np.array(ys)


def test_pooled_comparisons_by_hand(stores: dict[str, str]) -> None:
    doc = _doc(stores["a"], stores["b"])
    assert [r["seeds"] for r in doc["runs"]] == [len(HELDOUT_SEEDS), len(MORE_SEEDS)]
    assert doc["genomes"] == list(HELDOUT_GENOMES)
    prim = doc["primary"]["comparisons"]
    assert [(c["labels"]["genome_rank"], c["labels"]["contrast"]) for c in prim] == [
        (0, "AMR - baseline"),
        (1, "AMR - baseline"),
    ]
    p_t = []
    for c in prim:
        x, y = _hand("amr", "baseline", c["labels"]["genome_rank"])
        d = x - y
        assert c["n"] == len(HELDOUT_SEEDS) + len(MORE_SEEDS) == d.size
        assert c["mean_diff"] == pytest.approx(d.mean())
        assert c["per_episode_diff"] == pytest.approx(d.mean() / 5)  # 5 learning episodes
        assert c["d_z"] == pytest.approx(d.mean() / d.std(ddof=1))
        # the interval: stats.py's BCa on the pairs in seed order, seeded with --seed
        lo, hi = stats.bca_ci(d, np.random.default_rng(0), n_resamples=999)
        assert (c["ci_low"], c["ci_high"]) == pytest.approx((lo, hi))
        p_t.append(c["p_t"])
    # Holm over the genomes only (the primary family), not over the secondary rows
    _, expected, _, _ = multipletests(p_t, method="holm")
    assert [c["p_holm"] for c in prim] == pytest.approx(list(expected))
    sec = doc["secondary"]["comparisons"]
    assert [c["labels"]["contrast"] for c in sec] == ["AMR - shift", "shift - baseline"] * 2
    x, y = _hand("shift", "baseline", 1)  # genome 1's shift lost two seeds of run a
    assert sec[3]["n"] == len(x) == 9 and sec[3]["mean_diff"] == pytest.approx((x - y).mean())


def test_pool_text_markdown_and_cli(stores: dict[str, str], capsys) -> None:
    assert cli_main(["pool", stores["a"], stores["b"]]) == 0
    text = capsys.readouterr().out
    assert text.startswith("pooled held-out evaluation of source run run-test-0001")
    assert "held-out seeds checked disjoint" in text and "Holm over the genomes only" in text
    assert "#0 g002-amr-03" in text and "shift - baseline" in text
    out = io.StringIO()
    assert pool.run_pool([stores["a"], stores["b"]], fmt="markdown", stdout=out) == 0
    assert "| learning score | #0 g002-amr-03 | AMR - baseline | 11 |" in out.getvalue()


@pytest.mark.parametrize(
    ("which", "message"),
    [
        (("a", "overlap"), "held-out seeds overlap: "),
        (("a", "a"), "held-out seeds overlap: "),
        (("a", "other"), "the runs evaluate different source runs (run-other, run-test-0001)"),
        (("a", "ga"), "not an `amr-ray evaluate` run"),
        (("a",), "pooling needs at least two evaluate runs"),
    ],
)
def test_pool_refuses_in_one_line(stores: dict[str, str], which, message: str) -> None:
    out, err = io.StringIO(), io.StringIO()
    code = pool.run_pool([stores[w] for w in which], stdout=out, stderr=err)
    lines = err.getvalue().splitlines()
    assert code == 2 and out.getvalue() == "" and len(lines) == 1
    assert lines[0].startswith("amr-ray pool: ") and message in lines[0]


def test_overlap_names_the_runs_and_the_seeds(stores: dict[str, str]) -> None:
    err = io.StringIO()
    assert pool.run_pool([stores["a"], stores["b"], stores["overlap"]], stderr=err) == 2
    line = err.getvalue().strip()
    assert f"{stores['a']} and {stores['overlap']} share 2 seed(s) (33, 66)" in line


def test_missing_store_is_refused(tmp_path: Path) -> None:
    err = io.StringIO()
    assert pool.run_pool([str(tmp_path / "nope"), str(tmp_path)], stderr=err) == 2
    assert err.getvalue().strip() == f"amr-ray pool: no results at {tmp_path / 'nope'}"
