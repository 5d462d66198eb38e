"""The room check (issue 15, SPEC §3b): the noise ceiling against brute force, the learning
check's references, and the warnings."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

from amr_ray.analysis.room import (
    CANNOT_SHOW,
    RoomCheck,
    clipped_square_mean,
    noise_control_cost,
    room_check,
    step_sigmas,
)
from amr_ray.config import AgentConfig, AMRConfig
from amr_ray.learner.ddpg import AgentRun
from amr_ray.learner.references import control_cost, control_model, references


@pytest.mark.parametrize(("sigma", "low", "high"), [(0.3, -1, 1), (1.0, -1, 1), (3.0, -1, 1),
                                                    (2.0, -2.0, 0.5)])  # fmt: skip
def test_clipped_square_mean_matches_monte_carlo(sigma, low, high):
    x = np.random.default_rng(0).normal(0.0, sigma, 2_000_000)
    mc = np.mean(np.clip(x, low, high) ** 2)
    assert clipped_square_mean(sigma, low, high) == pytest.approx(mc, abs=3e-3)
    assert clipped_square_mean(0.0, low, high) == 0.0


def test_noise_ceiling_matches_a_brute_force_zero_mean_agent_in_reacher():
    """A zero-mean-action agent under the run's noise, stepped in Reacher-v5 itself: its
    summed control reward equals minus the computed noise cost (within Monte-Carlo error)."""
    cfg = AgentConfig(episodes=4, eval_every=0)  # sigma 3, 2, 1, 0 over 50-step episodes
    sigmas = step_sigmas(cfg, [50] * 4)
    assert list(sigmas[::50]) == [3.0, 2.0, 1.0, 0.0] and len(sigmas) == 200
    weight, low, high = control_model("Reacher-v5", cfg)
    assert weight == 1.0
    expected = -noise_control_cost(sigmas, low, high, weight)
    env = gym.make("Reacher-v5")
    rng = np.random.default_rng(1)
    totals = []
    for rep in range(40):
        total = 0.0
        for e in range(4):
            env.reset(seed=rep * 10 + e)
            for t in range(50):
                a = np.clip(rng.normal(0.0, sigmas[e * 50 + t], 2), low, high)
                _, _, _, _, info = env.step(a)
                total += float(info["reward_ctrl"])
        totals.append(total)
    se = np.std(totals, ddof=1) / np.sqrt(len(totals))
    assert abs(np.mean(totals) - expected) < 4 * se + 1e-6
    assert expected == pytest.approx(-(50 * 2) * sum(
        clipped_square_mean(s, -1, 1) for s in (3.0, 2.0, 1.0, 0.0)))  # fmt: skip


def test_step_sigmas_replay_the_learners_exponential_schedule():
    cfg = AgentConfig(
        episodes=3, max_episode_steps=100, learning_starts=120, eval_every=0,
        noise_schedule="exponential_update", noise_decay=0.97,
    )  # fmt: skip
    # the sigma of every step's action: DDPGAgent.sigma, asked once per step (at an
    # episode's start for its first action, then after each step for the next), whether the
    # step is one compiled call or the four
    for fused in (True, False):
        run = AgentRun("Pendulum-v1", cfg, AMRConfig(), None, seed=0)
        run.agent.fused = fused
        used: list[float] = []
        sigma = run.agent.sigma

        def spy(sigma=sigma, used=used) -> float:
            used.append(sigma())
            return used[-1]

        run.agent.sigma = spy
        list(run)
        assert np.array_equal(np.asarray(used), step_sigmas(cfg, [100, 100, 100])), fused


def test_room_check_warns_when_the_ceiling_is_below_the_papers_effect():
    cfg = AgentConfig(episodes=200)
    check = room_check(
        "Reacher-v5", cfg, episode_steps=50, baseline_scores=[-13_000.0, -13_200.0],
        baseline_finals=[-12.0, -13.0, -12.5], control=(1.0, [-1.0, -1.0], [1.0, 1.0]),
        zero_action=-11.8, random_policy=-43.0,
    )  # fmt: skip
    assert check.ceiling_score == pytest.approx(-noise_control_cost(
        step_sigmas(cfg, [50] * 200), [-1, -1], [1, 1], 1.0))  # fmt: skip
    assert check.ceiling_pct == pytest.approx(100 * (check.ceiling_score + 13_100.0) / 13_100.0)
    assert 0 < check.ceiling_pct < 35.4
    assert len(check.warnings) == 2 and all(CANNOT_SHOW in w for w in check.warnings)
    assert "+35.4%" in check.warnings[0] and "does not learn" in check.warnings[1]
    text = "\n".join(check.lines())
    assert "noise ceiling" in text and "learning check" in text and "WARNING" in text
    assert RoomCheck.from_dict(check.to_dict()) == check


def test_learning_check_fails_when_the_ci_reaches_the_zero_action_return():
    # The pass rule of docs/results.md §6.0: the CI's lower end, not the mean, must beat the
    # zero-action policy. Mean -560 beats -577, but two diverged agents put the CI below it.
    finals = [-390.0, -380.0, -400.0, -370.0, -1100.0, -720.0]
    check = room_check(
        "Reacher-v5", AgentConfig(episodes=50), episode_steps=2000,
        baseline_scores=[-38_000.0] * 6, baseline_finals=finals,
        control=(1.0, [-1.0, -1.0], [1.0, 1.0]), zero_action=-577.0, random_policy=-1700.0,
    )  # fmt: skip
    assert np.mean(finals) > -577.0 and check.baseline_final_ci[0] < -577.0
    learn = [w for w in check.warnings if "to learn" in w or "not learn" in w]
    assert len(learn) == 1 and "not shown to learn" in learn[0] and "4 of 6 beat it" in learn[0]
    assert check.baseline_beats_zero == 4
    assert "4 of 6 beat zero-action" in "\n".join(check.lines())
    # a tight CI above the reference passes
    ok = room_check(
        "Reacher-v5", AgentConfig(episodes=50), episode_steps=2000,
        baseline_scores=[-38_000.0] * 4, baseline_finals=[-390.0, -380.0, -400.0, -370.0],
        control=(1.0, [-1.0, -1.0], [1.0, 1.0]), zero_action=-577.0, random_policy=-1700.0,
    )  # fmt: skip
    assert ok.warnings == [] or all("learning score" in w for w in ok.warnings)
    assert RoomCheck.from_dict(check.to_dict()) == check


def test_room_check_has_no_ceiling_where_the_reward_is_unbounded():
    assert control_cost(gym.make("HalfCheetah-v5")) is None
    check = room_check(
        "HalfCheetah-v5", AgentConfig(), episode_steps=1000, baseline_scores=[100.0],
        baseline_finals=[50.0, 60.0, 55.0, 58.0], control=None, zero_action=-0.5,
        random_policy=-280.0,
    )  # fmt: skip
    assert check.ceiling_score is None and check.ceiling_pct is None
    # it learns (the CI of 4 finals lies above -0.5), and the paper gives no HalfCheetah figure
    assert check.warnings == []
    assert "none" in check.lines()[1]


def test_references_run_on_the_runs_evaluation_seeds_with_its_time_limit():
    from amr_ray.learner.evaluate import eval_seeds

    cfg = AgentConfig(eval_episodes=3, time_limit=200)
    refs = references("Reacher-v5", cfg, 5)
    assert refs.seeds == eval_seeds(5, 3) and refs.episode_steps == 200
    env = gym.make("Reacher-v5", max_episode_steps=200)
    env.reset(seed=refs.seeds[0])
    ret = sum(float(env.step(np.zeros(2))[1]) for _ in range(200))
    assert refs.zero_action[0] == pytest.approx(ret, rel=1e-12)
    assert refs.random_mean < refs.zero_mean  # random torques cost control reward


def test_report_prints_the_room_check_before_any_comparison(tmp_path):
    import io
    import json

    from _results_data import write_run

    from amr_ray.views import report

    write_run(str(tmp_path), generations=2, population=2, baseline=2, episodes=5)
    write_run(str(tmp_path), name="ant-test", env="Ant-v5", generations=1, population=2,
              baseline=1, episodes=5)  # fmt: skip
    buf = io.StringIO()
    assert report.run_report(str(tmp_path), None, "text", stdout=buf) == 0
    text = buf.getvalue()
    reacher = text[text.index("run reacher-test") :]
    assert reacher.index("room check (Reacher-v5, 5 x 50-step episodes):") < reacher.index(
        "paired (all generations"
    )
    cost = noise_control_cost(step_sigmas(AgentConfig(episodes=5), [50] * 5), [-1, -1], [1, 1], 1)
    assert f"the best learning score the noise allows is {-cost:.1f}" in reacher
    assert "noise ceiling: none (the reward has no known upper bound)" in text  # Ant
    buf = io.StringIO()
    assert report.run_report(str(tmp_path), None, "json", stdout=buf) == 0
    rooms = {r["name"]: r["room"] for r in json.loads(buf.getvalue())["runs"]}
    assert rooms["reacher-test"]["ceiling_score"] == pytest.approx(-cost)
    assert rooms["ant-test"]["ceiling_score"] is None


def test_the_selected_on_section_only_under_augmented_fitness(tmp_path):
    from _results_data import write_run

    from amr_ray.results.query import Results
    from amr_ray.views.selection import selected_lines, selected_on

    run = write_run(str(tmp_path), generations=2, population=2, baseline=1, episodes=3)
    res = Results.open(run.results)
    try:
        assert selected_on(res) is None  # ga.fitness: score
    finally:
        res.close()
    lines = selected_lines({"per_generation": [
        {"generation": 0, "amr_augmented_mean": -20.0, "amr_raw_mean": -11.0,
         "baseline_raw_mean": -12.0, "n_amr": 2}]})  # fmt: skip
    assert "ga.fitness: augmented" in lines[0]
    assert lines[-1].split() == ["0", "-20.0", "-11.0", "-12.0", "-8.0"]
