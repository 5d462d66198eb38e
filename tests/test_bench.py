"""`amr-ray bench --profile`: where a step's time goes (amr_ray/step_profile.py).

No assertion on speed: only that every part is timed, once per call the loop makes, that
the parts and `other` make up the total without counting anything twice, and that timing
a run changes nothing it learns.
"""

from __future__ import annotations

import json
import math
import subprocess
import sys

import numpy as np
import pytest

from amr_ray.bench import bench
from amr_ray.config import load_config
from amr_ray.learner.ddpg import AgentRun
from amr_ray.step_profile import PARTS, StepProfile

ENV = "Reacher-v5"  # 50-step episodes: learning (after 1000 steps) leaves 6 steady episodes
STEPS = 1300


@pytest.fixture(scope="module")
def profiled() -> dict:
    return bench(ENV, STEPS, eval_every=0, profile=True)


def test_every_part_is_timed_once_per_call(profiled: dict) -> None:
    prof = profiled["profile"]
    assert set(prof["us_per_step"]) == {*PARTS, "other"}
    steady = prof["steps"]
    assert 0 < steady < profiled["steps"]  # the episodes before learning are left out
    # one simulator step, action, AMR feature and replay row per env step, and (once
    # learning runs) one update per env step
    assert prof["calls"] == dict.fromkeys(PARTS, steady)
    assert all(prof["us_per_step"][p] > 0 for p in PARTS)


def test_parts_and_other_make_up_the_total(profiled: dict) -> None:
    prof = profiled["profile"]
    us = prof["us_per_step"]
    # other is the episodes' wall time (run_episode's own clock) minus the timed parts, which
    # count nothing twice only if no timed call runs inside another
    assert prof["nested_calls"] == 0
    assert us["other"] >= 0
    assert math.isclose(sum(us.values()), prof["total_us_per_step"], rel_tol=1e-9)
    assert math.isclose(sum(prof["share"].values()), 1.0, rel_tol=1e-9)
    # the same steady state as steps_per_s
    assert math.isclose(1e6 / prof["total_us_per_step"], profiled["steps_per_s"], rel_tol=1e-9)


def test_no_profile_without_the_flag_and_none_without_learning() -> None:
    assert "profile" not in bench("Pendulum-v1", 200, eval_every=0)
    assert bench("Pendulum-v1", 200, eval_every=0, profile=True)["profile"] is None


def test_a_profiled_run_learns_exactly_what_an_unprofiled_one_does() -> None:
    cfg = load_config(
        None, ["agent.episodes=3", "agent.max_episode_steps=40", "agent.learning_starts=32"]
    )
    genome = [((7 * i) % 11 - 5) / 5.0 for i in range(25)]
    runs = [AgentRun(ENV, cfg.agent, cfg.amr, genome, seed=5) for _ in range(2)]
    timer = StepProfile(runs[1])
    for run in runs:
        for _ in run:
            pass
    assert timer.calls["update"] == runs[1].agent.updates > 0
    plain, timed = (r.result() for r in runs)
    assert [h.ret for h in plain.history] == [h.ret for h in timed.history]
    assert plain.augmented_fitness == timed.augmented_fitness
    np.testing.assert_array_equal(runs[0].agent.critic, runs[1].agent.critic)
    np.testing.assert_array_equal(runs[0].agent.actor, runs[1].agent.actor)


def test_cli_json_and_text() -> None:
    args = [sys.executable, "-m", "amr_ray", "bench", "--env", ENV, "--steps", str(STEPS),
            "--eval-every", "0", "--profile"]  # fmt: skip
    p = subprocess.run([*args, "--json"], capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stderr
    out = json.loads(p.stdout, parse_constant=lambda c: pytest.fail(f"not JSON: {c}"))
    assert set(out["profile"]["us_per_step"]) == {*PARTS, "other"}
    p = subprocess.run(args, capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stderr
    labels = [line.split(":")[0].strip() for line in p.stdout.splitlines()]
    assert labels[-len(PARTS) - 3 :] == ["profile", *PARTS, "other", "total"]


def test_set_takes_agent_settings_as_run_does() -> None:
    from amr_ray.bench import bench

    out = bench("Pendulum-v1", 400, agent={"algorithm": "td3", "learning_starts": 100})
    assert out["algorithm"] == "td3" and out["updates"] == 400 - 100 + 1
    args = [sys.executable, "-m", "amr_ray", "bench", "--env", "Pendulum-v1", "--steps", "10"]
    for bad, says in (
        ("ga.population=3", "bench takes agent.* settings only"),
        ("agent.algorithm=sac", "agent.algorithm"),
    ):
        p = subprocess.run([*args, "--set", bad], capture_output=True, text=True, timeout=300)
        assert p.returncode == 2 and says in p.stderr and len(p.stderr.splitlines()) == 1
