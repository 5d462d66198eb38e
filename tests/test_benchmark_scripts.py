"""The benchmark scripts still run against today's APIs: they call internals (the resume's
steps, the writer, the console) that refactors move, and a benchmark that crashes is found
only when someone needs its figures. Each runs here at a tiny shape; what it prints is
checked for shape, never for speed (benchmarks/README.md has the figures)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def test_results_store_benchmark_measures_every_step_locally_and_on_s3() -> None:
    pytest.importorskip("moto.server")
    cmd = [sys.executable, str(ROOT / "benchmarks" / "results_store.py"), "--populations", "1",
           "--generations", "1", "--episodes", "3", "--where", "local,s3", "--json"]  # fmt: skip
    p = subprocess.run(cmd, capture_output=True, text=True, timeout=300, cwd=ROOT)
    assert p.returncode == 0, p.stderr[-4000:]
    report = json.loads(p.stdout)
    assert report["build"]["trials"] == 12  # 1 population x 1 generation x 12 trials
    local = [s["step"] for s in report["local"]]
    s3 = [s["step"] for s in report["s3"]]
    assert local == s3
    for step in ("resume: stored_state", "resume: StudyProgress.setup", "Results.open",
                 "dashboard sidebar", "tab Learning curves", "tab Agents"):  # fmt: skip
        assert any(s.startswith(step) for s in local), (step, local)
    assert all(s["seconds"] >= 0 for s in report["local"] + report["s3"])
    # the S3 side counts its requests at the server: the resume's scan is one listing and
    # one GET per file (tests/test_store_s3_reads.py checks the same on a small store)
    (scan,) = [s for s in report["s3"] if s["step"].startswith("resume: stored_state")]
    assert scan["by_kind"].get("LIST") == 1 and set(scan["by_kind"]) <= {"LIST", "GET"}
