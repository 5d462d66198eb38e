"""A finished run whose store lost or damaged files of three trials (an episodes file
truncated, an agents file deleted, a trials row deleted): `report` names each, `--resume`
re-runs exactly those trials, and the store ends equal to an uninterrupted run's (issue 20)."""

from __future__ import annotations

import io

import numpy as np
import pytest

from amr_ray.results import integrity
from amr_ray.views import report
from tests._service import TINY, check_complete, ray_tmpdir, run_amr, smoke_run, table

pytestmark = [pytest.mark.e2e, pytest.mark.slow]


def test_resume_reruns_incomplete_trials_to_an_uninterrupted_store(tmp_path, tiny_clean):
    args = smoke_run(tmp_path, "holes", TINY)
    results = tmp_path / "holes" / "results"
    with ray_tmpdir() as tmp:
        p = run_amr(*args, tmp=tmp)
        assert p.returncode == 0, p.stdout + p.stderr
        episodes_before = table(results, "episodes").sort_values(["trial_id", "episode"])
        damaged_ep = results / "episodes/generation=0/g000-amr-02.parquet"
        damaged_ep.write_bytes(damaged_ep.read_bytes()[:80])
        (results / "agents/generation=1/g001-amr-00.parquet").unlink()
        (results / "trials/generation=1/g001-baseline-00.parquet").unlink()

        err = io.StringIO()
        assert report.run_report(str(results), None, "json", stdout=io.StringIO(), stderr=err) == 0
        named = sorted(
            line.split("skipped ", 1)[1].split(": ")[0] for line in err.getvalue().splitlines()
        )
        assert named == sorted(str(results / rel) for rel in (
            "episodes/generation=0/g000-amr-02.parquet",
            "trials/generation=0/g000-amr-02.parquet",
            "trials/generation=1/g001-amr-00.parquet",
            "trials/generation=1/g001-baseline-00.parquet",
        )), err.getvalue()  # fmt: skip

        again = run_amr(*args, "--resume", tmp=tmp)
    assert again.returncode == 0, again.stdout + again.stderr
    assert "5 already in the store" in again.stdout, again.stdout  # 8 - the 3 incomplete
    assert integrity.scan(str(results)) == []
    trials, _ = check_complete(results, 2, 3, 1)
    got = trials.set_index("trial_id")
    np.testing.assert_allclose(got.fitness[tiny_clean.index], tiny_clean.fitness, rtol=1e-12)
    assert sorted(table(results, "agents").trial_id) == sorted(trials.trial_id)
    # the re-run trials wrote their files afresh, equal to the first run's
    episodes_after = table(results, "episodes").sort_values(["trial_id", "episode"])
    np.testing.assert_allclose(
        episodes_after["return"].to_numpy(), episodes_before["return"].to_numpy(), rtol=1e-12
    )
    moved = {p.relative_to(results / "_damaged").as_posix()
             for p in (results / "_damaged").rglob("*.parquet")}  # fmt: skip
    assert "episodes/generation=0/g000-amr-02.parquet" in moved
    assert "trials/generation=1/g001-amr-00.parquet" in moved
