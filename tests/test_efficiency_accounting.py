"""benchmarks/efficiency.py's accounting on made-up timestamps: every CPU-second of
wall x CPUs lands in exactly one category (no timing is measured here)."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import pytest

_path = Path(__file__).resolve().parents[1] / "benchmarks" / "efficiency.py"
_spec = importlib.util.spec_from_file_location("efficiency", _path)
assert _spec and _spec.loader
eff = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(eff)


def trial(g: int, arm: str, start: float, end: float, learn: float) -> dict:
    return {"generation": g, "arm": arm, "started_at": start, "ended_at": end,
            "received_at": end + 0.1, "learner_s": learn}  # fmt: skip


def test_categories_add_up_and_the_barrier_is_where_the_ga_waits() -> None:
    trials = [
        trial(0, "amr", 10.0, 20.0, 9.0),  # slot 1
        trial(0, "amr", 10.5, 15.0, 4.0),  # slot 2
        trial(1, "baseline", 15.5, 19.0, 3.0),  # slot 2: ahead of the barrier
        # generation 0's last result is in at 20.1; the next AMR trials start after it, on
        # the slot that was free first (slot 2, idle since 19.0), then on slot 1 (since 20.0)
        trial(1, "amr", 21.0, 30.0, 8.5),
        trial(1, "amr", 22.0, 29.0, 6.0),
    ]
    got = eff.breakdown(trials, t_start=0.0, t_end=32.0, cpus=2)
    assert sum(got.values()) == pytest.approx(32.0 * 2)
    assert got["learner"] == pytest.approx(9 + 4 + 3 + 8.5 + 6)
    assert got["in_trial"] == pytest.approx(1 + 0.5 + 0.5 + 0.5 + 1)
    assert got["startup"] == pytest.approx(10.0 + 10.5)
    assert got["barrier"] == pytest.approx((20.1 - 19.0) + (20.1 - 20.0))
    assert got["handover"] == pytest.approx((15.5 - 15) + (21 - 20.1) + (22 - 20.1))
    assert got["driver"] == pytest.approx((32 - 30) + (32 - 29))


def test_an_unused_cpu_is_start_up() -> None:
    got = eff.breakdown([trial(0, "amr", 1.0, 5.0, 3.0)], t_start=0.0, t_end=6.0, cpus=2)
    assert got["startup"] == pytest.approx(1.0 + 6.0)
    assert sum(got.values()) == pytest.approx(12.0)
