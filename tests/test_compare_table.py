"""benchmarks/compare.py's raw-simulator column and shares, with stand-in children that
print fixed figures (nothing is timed here), and raw_simulator.py's own report."""

from __future__ import annotations

import importlib.util
import json
import shlex
import subprocess
import sys
from pathlib import Path

import pytest

BENCH = Path(__file__).resolve().parents[1] / "benchmarks"
_spec = importlib.util.spec_from_file_location("compare", BENCH / "compare.py")
assert _spec and _spec.loader
compare = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(compare)


def child(steps_per_s: float) -> str:
    """A command prefix that ignores its arguments and reports `steps_per_s`."""
    report = json.dumps({"env": "E", "steps": 1, "steps_per_s": steps_per_s, "warmup_s": 1.0})
    return shlex.join([sys.executable, "-c", f"print({report!r})"])


def run(capsys: pytest.CaptureFixture[str], *extra: str) -> tuple[int, str]:
    code = compare.main(
        ["--envs", "Reacher-v5", "--skip-whole-run", "--cpu", "",
         "--raw-cmd", child(8000.0), "--ours-cmd", child(2000.0), "--plain-cmd", child(400.0),
         *extra]
    )  # fmt: skip
    return code, capsys.readouterr().out


def test_shares_of_the_raw_rate_are_in_the_json_and_the_table(capsys) -> None:
    code, out = run(capsys, "--json")
    assert code == 0
    row = json.loads(out)["rows"][0]
    assert row["raw"]["steps_per_s"] == 8000.0
    assert (row["ours_share_of_raw"], row["plain_share_of_raw"]) == (0.25, 0.05)
    assert row["steps_per_s_ratio"] == 5.0
    code, out = run(capsys)
    assert code == 0
    line = next(x for x in out.splitlines() if x.startswith("Reacher-v5"))
    assert line.split("|")[1].split() == ["8000.0", "2000.0", "400.0"]
    assert line.split("|")[2].split() == ["25%", "5%", "5.00x"]


def test_skip_raw_leaves_no_share(capsys) -> None:
    code, out = run(capsys, "--json", "--skip-raw")
    assert code == 0
    row = json.loads(out)["rows"][0]
    assert row["raw"]["skipped"] and row["ours_share_of_raw"] is None


def test_raw_simulator_reports_its_rate() -> None:
    p = subprocess.run(
        [sys.executable, str(BENCH / "raw_simulator.py"), "--env", "Reacher-v5", "--steps",
         "120", "--json"],
        capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert p.returncode == 0, p.stderr
    out = json.loads(p.stdout)
    # Reacher's episodes are 50 steps: 120 random steps end two of them
    assert (out["env"], out["steps"], out["episodes"]) == ("Reacher-v5", 120, 2)
    assert out["steps_per_s"] > 0 and out["warmup_s"] > 0


def drifting_child(log: Path, side: str, rates: list[float]) -> str:
    """A stand-in that appends `side` to `log` and reports rates[k] on its k-th run."""
    code = "\n".join([
        "import json, pathlib",
        f"p = pathlib.Path({str(log)!r})",
        "prev = p.read_text().split() if p.exists() else []",
        f"p.write_text(' '.join([*prev, {side!r}]))",
        f"rate = {rates!r}[prev.count({side!r})]",
        "print(json.dumps({'env': 'E', 'steps': 1, 'steps_per_s': rate, 'warmup_s': 1.0}))",
    ])  # fmt: skip
    return shlex.join([sys.executable, "-c", code])


def test_sides_run_round_robin_and_a_share_is_the_median_of_each_rounds(tmp_path, capsys):
    """A host whose pace drifts: raw runs at 100, 400, 100 steps/s in rounds 1-3 and ours at
    50, 200, 90. Each round's share is 0.5, 0.5, 0.9: median 0.5; the ratio of the two
    medians (90 / 100) would say 0.9."""
    log = tmp_path / "order"
    code = compare.main(
        ["--envs", "Reacher-v5", "--skip-whole-run", "--cpu", "", "--repeats", "3", "--json",
         "--raw-cmd", drifting_child(log, "raw", [100.0, 400.0, 100.0]),
         "--ours-cmd", drifting_child(log, "ours", [50.0, 200.0, 90.0]),
         "--plain-cmd", drifting_child(log, "plain", [10.0, 40.0, 10.0])]
    )  # fmt: skip
    assert code == 0
    assert log.read_text().split() == ["raw", "ours", "plain"] * 3
    row = json.loads(capsys.readouterr().out)["rows"][0]
    assert row["ours"]["steps_per_s"] == 90.0 and row["raw"]["steps_per_s"] == 100.0
    assert row["ours_share_of_raw"] == 0.5
    assert row["plain_share_of_raw"] == 0.1
    assert row["steps_per_s_ratio"] == 5.0  # 50/10, 200/40, 90/10: 5, 5, 9
