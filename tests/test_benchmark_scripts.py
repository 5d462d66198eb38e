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


def _run_json(script: str, *args: str) -> dict:
    """benchmarks/<script> run with `args` (--json among them): the JSON object it prints."""
    cmd = [sys.executable, str(ROOT / "benchmarks" / script), *args]
    p = subprocess.run(cmd, capture_output=True, text=True, timeout=300, cwd=ROOT)
    assert p.returncode == 0, p.stderr[-4000:]
    return json.loads(p.stdout)


def test_results_store_benchmark_measures_every_step_locally_and_on_s3() -> None:
    pytest.importorskip("moto.server")
    report = _run_json("results_store.py", "--populations", "1", "--generations", "1",
                       "--episodes", "3", "--where", "local,s3", "--json")  # fmt: skip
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


@pytest.mark.parametrize("extra", [[], ["--unfused"]], ids=["fused", "four-calls"])
def test_learner_only_benchmark_times_the_learner_without_the_simulator(extra) -> None:
    out = _run_json("learner_only.py", "--env", "Pendulum-v1", "--episodes", "2",
                    "--steps-per-episode", "20", "--json", *extra)  # fmt: skip
    assert out["fused"] is (not extra)
    assert 0 < out["min_us_per_step"] <= out["median_us_per_step"]


def test_learner_only_benchmark_without_updates_times_the_step_but_its_update() -> None:
    outs = [
        _run_json("learner_only.py", "--env", "Pendulum-v1", "--episodes", "2",
                  "--steps-per-episode", "20", "--json", *extra)
        for extra in ([], ["--no-updates"])
    ]  # fmt: skip
    # learning_starts 20: of the 4 episodes x 20 steps (2 warm-up, 2 timed), steps 20-80 update
    assert outs[0]["updates"] == 61 and outs[1]["updates"] == 0


def test_roofline_counts_an_update_and_its_floor_on_this_core() -> None:
    out = _run_json("roofline.py", "--envs", "Pendulum-v1", "--updates", "200", "--blocks", "2",
                    "--json")  # fmt: skip
    # Pendulum: 3 observations, 1 action, hidden 30 / 50, batch 32, per minibatch row:
    # actor forward 3*30 + 30*1 (twice), critic forward 4*50 + 50 (three times), critic
    # backward 50 + 50 + 4*50, actor backward 1*50 + 2*30*1 + 3*30
    assert out["mul_adds"] == 32 * (2 * 120 + 3 * 250 + 300 + 200)
    # no update beats the rate of independent multiply-adds in L1
    assert 0 < out["at_peak_us"] < out["update_min_us"] <= out["update_median_us"]
    assert 0 < out["share_of_attainable"] < 1


def test_in_loop_benchmark_splits_a_learning_step_into_the_simulator_and_the_rest() -> None:
    out = _run_json("in_loop.py", "--env", "Pendulum-v1", "--steps", "300", "--rounds", "2",
                    "--json")  # fmt: skip
    assert out["fused"] is True and len(out["per_round"]) == 2
    for r in out["per_round"]:
        assert 0 < r["sim_us"] < r["step_us"] and 0 < r["raw_sim_us"] <= r["raw_us"]
        assert r["rest_us"] == pytest.approx(r["step_us"] - r["sim_us"])
        assert r["share"] == pytest.approx(r["raw_us"] / r["step_us"])


def test_learner_digest_is_the_same_for_the_same_run_and_differs_for_another() -> None:
    """The digest two commits are compared by: deterministic for a case, and it sees a
    change (another reward shift is another digest)."""
    import importlib.util

    spec = importlib.util.spec_from_file_location(
        "learner_digest", ROOT / "benchmarks" / "learner_digest.py"
    )
    assert spec and spec.loader
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    case = ("Reacher-v5", "float32", mod.GENOME, [], 0.0)
    first = mod.digest(*case)
    assert len(first) == 16 and first == mod.digest(*case)
    assert mod.digest(*case[:4], 1.5) != first


@pytest.mark.parametrize("edit", [None, ("ADAM_EPS = 1e-8", "ADAM_EPS = 1e-7")],
                         ids=["same-arithmetic", "other-arithmetic"])  # fmt: skip
def test_update_ab_times_two_kernel_files_and_sees_whether_they_compute_the_same(
    edit, tmp_path
) -> None:
    """Side B is a copy of kernels.py: as it is (the same losses, bit for bit) or with
    another Adam epsilon (other losses): update_ab.py's check of a speed-only change."""
    kernels = ROOT / "amr_ray" / "learner" / "kernels.py"
    source = kernels.read_text()
    if edit is not None:
        assert source.count(edit[0]) == 1
        source = source.replace(*edit)
    other = tmp_path / "kernels_b.py"
    other.write_text(source)
    out = _run_json("update_ab.py", str(kernels), str(other), "--envs", "Reacher-v5",
                    "--updates", "20", "--blocks", "2", "--warmup", "50", "--json")  # fmt: skip
    assert out["env"] == "Reacher-v5" and out["precision"] == "float32"
    assert out["same_losses"] is (edit is None)
    assert 0 < out["a_min_us"] <= out["a_median_us"] and 0 < out["b_min_us"] <= out["b_median_us"]
    assert out["a_over_b"] > 0
