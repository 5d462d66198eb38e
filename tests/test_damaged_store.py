"""A damaged, foreign or stray file in a results store (issue 10): `report`, the dashboard
and `--resume` name it in one line, leave it out of the numbers, and report the rest; no
traceback, no silently wrong numbers.

Choice (README, "Results store"): readers skip such a file with a one-line warning naming it
(one stray file does not block the report); `--resume` moves it to `_damaged/` so that its
trial is re-run and stored (write-once would otherwise keep the damaged file forever)."""

from __future__ import annotations

import io
import json
import shutil
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path

import pyarrow as pa
import pyarrow.parquet as pq
import pytest

sys.path.insert(0, str(Path(__file__).parent))

from _results_data import RUN_ID, write_run

from amr_ray.results import integrity
from amr_ray.results.query import FileCache, Results
from amr_ray.results.writer import read_trial_values
from amr_ray.views import report

GENS, POP, BASE, EPS = 3, 4, 2, 5
TRIAL = "trials/generation=1/g001-amr-02.parquet"


@pytest.fixture(scope="module")
def pristine(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("pristine")
    write_run(str(root), generations=GENS, population=POP, baseline=BASE, episodes=EPS)
    return root / "reacher-test" / "results"


@pytest.fixture
def results(pristine: Path, tmp_path: Path) -> Path:
    dst = tmp_path / "reacher-test" / "results"
    shutil.copytree(pristine, dst)
    return dst


def _report(path: Path) -> tuple[dict, list[str]]:
    out, err = io.StringIO(), io.StringIO()
    assert report.run_report(str(path), None, "json", stdout=out, stderr=err) == 0
    return json.loads(out.getvalue()), err.getvalue().strip().splitlines()


def _numbers(rep: dict) -> list:
    (run,) = rep["runs"]
    return [run["trials"], run["per_generation"], run["baseline_pooled"], run["paired"]]


def _same(a, b) -> bool:
    """Equal, floats to 1e-12 (DuckDB sums in whatever order its threads read the files)."""
    if isinstance(a, dict) and isinstance(b, dict):
        return a.keys() == b.keys() and all(_same(a[k], b[k]) for k in a)
    if isinstance(a, list) and isinstance(b, list):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b, strict=True))
    if isinstance(a, float) and isinstance(b, float):
        return a == pytest.approx(b, rel=1e-12, abs=1e-12)
    return a == b


# -- the damage -------------------------------------------------------------------------------
def truncate(r: Path) -> str:
    f = r / TRIAL
    f.write_bytes(f.read_bytes()[: f.stat().st_size // 2])
    return TRIAL


def zero_bytes(r: Path) -> str:
    (r / TRIAL).write_bytes(b"")
    return TRIAL


def not_parquet(r: Path) -> str:
    (r / TRIAL).write_text("this is not a parquet file\n")
    return TRIAL


def foreign_columns(r: Path) -> str:
    pq.write_table(pa.table({"x": [1, 2, 3], "y": ["a", "b", "c"]}), r / TRIAL)
    return TRIAL


def foreign_types(r: Path) -> str:
    t = pq.read_table(r / TRIAL).to_pylist()
    t[0]["fitness"] = "very good"
    pq.write_table(pa.Table.from_pylist(t), r / TRIAL)
    return TRIAL


def other_run(r: Path) -> str:
    t = pq.read_table(r / TRIAL)
    t = t.set_column(t.column_names.index("run_id"), "run_id", pa.array(["someone-else"]))
    pq.write_table(t, r / TRIAL)
    return TRIAL


def two_rows(r: Path) -> str:
    t = pq.read_table(r / TRIAL)
    pq.write_table(pa.concat_tables([t, t]), r / TRIAL)
    return TRIAL


DAMAGE: dict[str, tuple[Callable[[Path], str], str]] = {
    "truncated": (truncate, "not a readable Parquet file, truncated or damaged"),
    "empty file": (zero_bytes, "not a readable Parquet file, truncated or damaged"),
    "not parquet": (not_parquet, "not a readable Parquet file, truncated or damaged"),
    "foreign columns": (foreign_columns, "not a trials file of amr-ray (no column trial_id"),
    "foreign types": (foreign_types, "column fitness is string, expected double"),
    "another run": (other_run, "of another run (run_id 'someone-else', this run is"),
    "two rows": (two_rows, "2 rows, expected 1"),
}


@pytest.mark.parametrize("kind", list(DAMAGE))
def test_a_damaged_trial_file_is_named_and_left_out(results, tmp_path, kind):
    damage, reason = DAMAGE[kind]
    # the expected numbers: the same store without that trial
    ref = tmp_path / "ref" / "reacher-test" / "results"
    shutil.copytree(results, ref)
    for table in ("trials", "episodes", "evaluations", "agents"):  # the whole trial gone
        (ref / TRIAL.replace("trials/", f"{table}/", 1)).unlink()
    want, ref_err = _report(ref)
    assert ref_err == []

    rel = damage(results)
    got, err = _report(results)
    assert len(err) == 1, err
    assert err[0].startswith(f"amr-ray report: warning: skipped {results / rel}: {reason}")
    assert _same(_numbers(got), _numbers(want))
    assert got["runs"][0]["trials"]["ok"] == GENS * (POP + BASE) - 1
    assert got["runs"][0]["skipped_files"] == [
        err[0].removeprefix("amr-ray report: warning: skipped ")
    ]


def _stray_copy(r: Path) -> str:
    rel = "trials/generation=0/g000-amr-01 (copy).parquet"
    shutil.copy(r / "trials/generation=0/g000-amr-01.parquet", r / rel)
    return rel


def _misplaced(r: Path) -> str:
    rel = "trials/generation=2/g000-amr-01.parquet"
    shutil.copy(r / "trials/generation=0/g000-amr-01.parquet", r / rel)
    return rel


def _outside_partition(r: Path) -> str:
    rel = "trials/g000-amr-01.parquet"
    shutil.copy(r / "trials/generation=0/g000-amr-01.parquet", r / rel)
    return rel


def _text_file(r: Path) -> str:
    rel = "episodes/generation=1/notes.txt"
    (r / rel).write_text("my notes\n")
    return rel


STRAY: dict[str, tuple[Callable[[Path], str], str]] = {
    "copy under another name": (_stray_copy, "its rows are of another trial"),
    "copy in another generation": (_misplaced, "its trial belongs to another generation"),
    "outside the partitions": (_outside_partition, "not a trials/generation=N/<key>.parquet"),
    "a text file": (_text_file, "not a episodes/generation=N/<key>.parquet file (stray file?)"),
}


@pytest.mark.parametrize("kind", list(STRAY))
def test_a_stray_file_does_not_block_or_change_the_report(results, pristine, kind):
    want, _ = _report(pristine)
    add, reason = STRAY[kind]
    rel = add(results)
    got, err = _report(results)
    assert len(err) == 1, err
    assert err[0].startswith(f"amr-ray report: warning: skipped {results / rel}: {reason}")
    assert _same(_numbers(got), _numbers(want))


def test_damaged_episodes_file_and_manifest(results, pristine):
    ep = results / "episodes/generation=0/g000-baseline-01.parquet"
    ep.write_bytes(ep.read_bytes()[:100])
    got, err = _report(results)
    assert len(err) == 2 and f"skipped {ep}: not a readable Parquet file" in err[0]
    row = results / "trials/generation=0/g000-baseline-01.parquet"
    assert err[1] == (
        f"amr-ray report: warning: skipped {row}: trial g000-baseline-01 is incomplete"
        " (episodes file damaged); it is run again on --resume"
    )
    want, _ = _report(pristine)
    assert _same(got["runs"][0]["per_generation"], want["runs"][0]["per_generation"])

    (results / "run.json").write_text('{"run_id": "abc", trunc')
    _, err = _report(results)
    assert any(f"skipped {results / 'run.json'}: not valid JSON" in line for line in err), err


def test_report_cli_prints_no_traceback(results):
    truncate(results)
    p = subprocess.run(
        [sys.executable, "-m", "amr_ray", "report", str(results)],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert p.returncode == 0, p.stderr
    assert p.stderr.strip().splitlines() == [
        f"amr-ray report: warning: skipped {results / TRIAL}: not a readable Parquet file, "
        "truncated or damaged (Parquet magic bytes not found in footer. Either the file is "
        "corrupted or this is not a parquet file.)"
    ]
    assert "Traceback" not in p.stdout + p.stderr
    assert "trials ok 17, failed 0" in p.stdout


def test_the_dashboards_cache_reports_a_damaged_file_every_time(results):
    cache = FileCache()
    data = (results / TRIAL).read_bytes()
    for table in ("trials", "episodes", "evaluations", "agents"):  # not written yet
        (results / TRIAL.replace("trials/", f"{table}/", 1)).unlink()
    first = Results.open(str(results), cache)
    assert first.damaged == {} and len(first.trials()) == GENS * (POP + BASE) - 1
    first.close()
    # the trial's file appears, damaged, after the first look (files are write-once)
    (results / TRIAL).write_bytes(data[: len(data) // 2])
    for _ in range(2):  # and is reported on every later look, not only the first
        res = Results.open(str(results), cache)
        assert list(res.damaged) == [TRIAL]
        (line,) = res.damaged_lines()
        assert line.startswith(f"{results / TRIAL}: not a readable Parquet file")
        assert len(res.trials()) == GENS * (POP + BASE) - 1
        res.close()


def test_dashboard_app_shows_the_warning(results, monkeypatch):
    from streamlit.testing.v1 import AppTest

    from amr_ray.views import dashboard

    truncate(results)
    monkeypatch.setattr(sys, "argv", ["dashboard_app.py", str(results)])
    at = AppTest.from_file(str(dashboard.APP), default_timeout=120).run()
    assert not at.exception, at.exception
    warnings = [w.value for w in at.warning]
    assert any(str(results / TRIAL) in w and "Skipped" in w for w in warnings), warnings


# -- --resume ---------------------------------------------------------------------------------
def test_scan_and_quarantine_for_resume(results, capsys):
    truncate(results)
    _text_file(results)
    _stray_copy(results)
    found = {d.path: d.reason for d in integrity.scan(str(results))}
    assert set(found) == {
        TRIAL,
        "episodes/generation=1/notes.txt",
        "trials/generation=0/g000-amr-01 (copy).parquet",
    }
    integrity.resume_hook(str(results))
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 2 and all(
        "moved to _damaged/ with the trial's other files" in e for e in err
    )
    assert (results / "_damaged" / TRIAL).exists() and not (results / TRIAL).exists()
    # the text file is nobody's trial: left where it is (and still named by the readers)
    assert (results / "episodes/generation=1/notes.txt").exists()
    statuses = read_trial_values(str(results))
    assert "g001-amr-02" not in statuses and len(statuses) == GENS * (POP + BASE) - 1
    assert [d.path for d in integrity.scan(str(results))] == ["episodes/generation=1/notes.txt"]
    res = Results.open(str(results))
    assert "_damaged" not in " ".join(res.damaged) and res.info.run_id == RUN_ID
    res.close()


def test_a_damaged_agents_file_is_named_not_raised(results):
    from amr_ray.results.schema import agents_file

    rel = agents_file(1, "g001-amr-02")
    (results / rel).parent.mkdir(parents=True, exist_ok=True)
    (results / rel).write_bytes(b"PAR1 truncated")
    res = Results.open(str(results))
    try:
        assert res.agent("g001-amr-02") is None
        assert rel in res.damaged and "not a readable Parquet file" in res.damaged[rel]
    finally:
        res.close()


def test_report_of_a_file_or_an_unreachable_store_is_one_line(tmp_path):
    f = tmp_path / "afile"
    f.write_text("x")
    err = io.StringIO()
    assert report.run_report(str(f), None, "text", stdout=io.StringIO(), stderr=err) == 2
    assert err.getvalue().strip().splitlines() == [f"amr-ray report: not a directory: {f}"]

    import os
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    env = {k: v for k, v in os.environ.items() if k != "AWS_PROFILE"}
    env.update(
        AWS_ENDPOINT_URL=f"http://127.0.0.1:{port}",
        AWS_ACCESS_KEY_ID="testing",
        AWS_SECRET_ACCESS_KEY="testing",
        AWS_DEFAULT_REGION="us-east-1",
        AWS_EC2_METADATA_DISABLED="true",
    )
    p = subprocess.run(
        [sys.executable, "-m", "amr_ray", "report", "s3://nobucket/x/results"],
        env=env, capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert p.returncode == 2, p.stderr
    (line,) = p.stderr.strip().splitlines()
    assert line.startswith("amr-ray report: cannot read s3://nobucket/x/results: ")


# -- across tables: a trial is whole or it is named (issue 20) --------------------------------
def _files_of(r: Path, rel_trial: str) -> dict[str, Path]:
    return {t: r / rel_trial.replace("trials/", f"{t}/", 1)
            for t in ("trials", "episodes", "evaluations", "agents")}  # fmt: skip


@pytest.mark.parametrize("table", ["episodes", "evaluations", "agents"])
@pytest.mark.parametrize("how", ["missing", "damaged"])
def test_a_row_without_its_other_files_is_named_and_rerun_on_resume(results, capsys, table, how):
    files = _files_of(results, TRIAL)
    if how == "missing":
        files[table].unlink()
    else:
        files[table].write_bytes(files[table].read_bytes()[:60])
    _, err = _report(results)
    row_line = (
        f"amr-ray report: warning: skipped {results / TRIAL}: trial g001-amr-02 is incomplete"
        f" ({table} file {how}); it is run again on --resume"
    )
    assert err[-1] == row_line and len(err) == (1 if how == "missing" else 2), err
    integrity.resume_hook(str(results))
    lines = capsys.readouterr().err.strip().splitlines()
    assert any(line.startswith(f"amr-ray: warning: {results / TRIAL}: trial g001-amr-02 is "
                               "incomplete") for line in lines), lines  # fmt: skip
    # nothing of the trial half-remains: every file it had is in _damaged/, its row too, so
    # the searcher hands it out again and write-once stores the new files
    for t, f in files.items():
        assert not f.exists(), t
        assert (results / "_damaged" / f.relative_to(results)).exists() == (
            t != table or how == "damaged"
        ), t
    assert "g001-amr-02" not in read_trial_values(str(results))
    assert integrity.scan(str(results)) == []


def test_a_deleted_trials_file_is_reported_and_its_trial_rerun(results, capsys):
    (results / TRIAL).unlink()
    got, err = _report(results)
    assert err == [
        f"amr-ray report: warning: skipped {results / TRIAL}: missing: generation 1 is"
        " complete and trial g001-amr-02's other files are there (a deleted row?); it is run"
        " again on --resume"
    ]
    assert got["runs"][0]["trials"]["ok"] == GENS * (POP + BASE) - 1
    integrity.resume_hook(str(results))
    assert len(capsys.readouterr().err.strip().splitlines()) == 1
    assert not any(f.exists() for f in _files_of(results, TRIAL).values())
    assert integrity.scan(str(results)) == []


def test_a_trial_in_flight_is_not_named(results):
    """A running (or killed) generation: a trial's files before its row are the normal order
    of writing, not damage."""
    (results / "generations/generation=2.json").unlink()
    rel = "trials/generation=2/g002-amr-01.parquet"
    (results / rel).unlink()
    _, err = _report(results)
    assert err == []
    assert integrity.scan(str(results)) == []
