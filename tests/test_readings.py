"""The paper's readings as config (issue 15, SPEC §3b): each field changes what it names and
nothing else, and at its default a run is what it was before the field existed."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

from amr_ray.config import AgentConfig, AMRConfig, ConfigError, GAConfig, from_dict
from amr_ray.evolution import genetics
from amr_ray.learner import amr as amr_features
from amr_ray.learner.ddpg import AgentRun, DDPGAgent, episode_limit, noise_sigma

GENOME = np.random.default_rng(1).uniform(-1, 1, 25)

# Pendulum-v1, AgentConfig(episodes=3, learning_starts=100, eval_every=2, eval_episodes=2),
# GENOME above, seed 7: (raw return, augmented return) per episode and the evaluation returns,
# as commit e0d8242 (before the reading fields) computed them on this project's machine.
# rel 1e-9, not exact: a host with another libm may differ in the last bits.
BEFORE = {
    "amr": (
        [(-1015.4650088958072, -1086.3027377149679), (-1403.0942209360687, -1542.2895147775876),
         (-1639.094718989615, -1808.0826086959735)],
    ),
}  # fmt: skip


def _history(cfg: AgentConfig, genome=GENOME, env="Pendulum-v1", seed=7):
    run = AgentRun(env, cfg, AMRConfig(), genome, seed=seed)
    recs = list(run)
    return run, [(r.ret, r.augmented_return, r.critic_loss, r.actor_loss) for r in recs]


def test_defaults_match_the_run_before_the_fields_existed():
    # that run was float64, as every run before agent.precision (whose default is float32)
    cfg = AgentConfig(
        episodes=3, learning_starts=100, eval_every=2, eval_episodes=2, precision="float64"
    )
    _, hist = _history(cfg)
    got = [x for r, a, _, _ in hist for x in (r, a)]
    assert got == pytest.approx([x for pair in BEFORE["amr"][0] for x in pair], rel=1e-9)


def test_explicit_defaults_are_bit_identical_to_omitted_ones():
    base = dict(episodes=3, learning_starts=100, eval_every=2, eval_episodes=2)
    explicit = AgentConfig(
        **base, time_limit="env", noise_schedule="linear_episode", reward_scale=1.0
    )
    run_a, a = _history(AgentConfig(**base))
    run_b, b = _history(explicit)
    assert a == b
    assert np.array_equal(run_a.agent.actor, run_b.agent.actor)
    assert [e.ret for e in run_a.evaluations] == [e.ret for e in run_b.evaluations]


def test_time_limit_replaces_the_envs_limit_and_truncation_stays_non_terminal():
    assert gym.spec("Reacher-v5").max_episode_steps == 50
    cfg = AgentConfig(episodes=1, time_limit=2000, learning_starts=5000, eval_every=0)
    assert episode_limit("Reacher-v5", cfg) == 2000
    assert episode_limit("Reacher-v5", AgentConfig()) == 50  # the default: the env's own
    run = AgentRun("Reacher-v5", cfg, AMRConfig(), None, seed=0)
    (rec,) = list(run)
    assert rec.steps == 2000
    assert run.agent.replay.terminated[:2000].sum() == 0.0  # truncation is not terminal
    assert len(run.agent.replay) == 2000


def test_time_limit_above_the_cap_is_refused():
    with pytest.raises(ConfigError, match=r"agent\.time_limit: must be <= max_episode_steps"):
        from_dict({"agent": {"time_limit": 3000, "max_episode_steps": 2000}})
    with pytest.raises(ConfigError, match=r"agent\.time_limit"):
        from_dict({"agent": {"time_limit": 0}})
    with pytest.raises(ConfigError, match=r"agent\.learning_starts"):
        from_dict({"agent": {"learning_starts": "full"}})


def _sigmas_used(run: AgentRun) -> list[tuple[int, float]]:
    """Run to the end, recording (updates before the step, sigma) of every step's action:
    DDPGAgent.sigma is asked once per step (at an episode's start for its first action,
    then after each step for the next), in the fused step as in the four calls
    (tests/test_room.py runs both)."""
    agent = run.agent
    sigma = agent.sigma
    seen: list[tuple[int, float]] = []

    def spy() -> float:
        seen.append((agent.updates, sigma()))
        return seen[-1][1]

    agent.sigma = spy
    list(run)
    return seen


def test_exponential_schedule_matches_its_formula_step_by_step():
    cfg = AgentConfig(
        episodes=2, max_episode_steps=150, learning_starts=60, eval_every=0,
        noise_schedule="exponential_update", noise_decay=0.98, noise_end=0.05,
    )  # fmt: skip
    run = AgentRun("Pendulum-v1", cfg, AMRConfig(), None, seed=3)
    seen = _sigmas_used(run)
    assert len(seen) == 300
    for t, (updates, sigma) in enumerate(seen):
        assert updates == max(0, t - 60 + 1)  # one update per step from learning_starts on
        assert sigma == max(0.05, 3.0 * 0.98**updates)
    assert seen[59][1] == 3.0 and seen[-1][1] == 0.05  # flat until learning, floored at the end
    # the episode row records the sigma of its first step
    assert [r.noise_sigma for r in run.history] == [3.0, max(0.05, 3.0 * 0.98**91)]


def test_linear_schedule_is_unchanged():
    cfg = AgentConfig(episodes=5)
    assert [noise_sigma(cfg, e, 123) for e in range(5)] == [3.0, 2.25, 1.5, 0.75, 0.0]


def test_reward_scale_scales_what_the_agent_sees_and_nothing_else():
    # no update (learning_starts > steps): the networks are fixed, so A can be recomputed;
    # float64, so that replay holds r_s + A as computed (float32 would round it)
    cfg = AgentConfig(
        episodes=1, max_episode_steps=40, learning_starts=500, eval_every=0, precision="float64"
    )
    scaled = cfg.model_copy(update={"reward_scale": 0.1})
    _, plain = _history(cfg)
    run, hist = _history(scaled)
    assert hist[0][0] == plain[0][0]  # the score is the raw return, the same trajectory
    agent: DDPGAgent = run.agent
    env = gym.make("Pendulum-v1", max_episode_steps=40)
    raw = []
    env.reset(seed=int(_episode_seed(7)))
    for a in agent.replay.actions[:40]:
        raw.append(float(env.step(a)[1]))
    rb = agent.replay
    for i in range(40):
        r_s = 0.1 * raw[i]
        aug = amr_features.transition_augmentation(
            agent.genome, agent.actor_target, agent.critic, agent.critic_target,
            rb.obs[i], rb.actions[i], r_s, rb.next_obs[i], float(rb.terminated[i, 0]),
            cfg.actor_hidden, cfg.critic_hidden, agent.low, agent.high, cfg.gamma,
        )  # fmt: skip
        assert rb.rewards[i, 0] == pytest.approx(r_s + aug, abs=1e-9)  # A sees r_s, stores r_s + A
    assert sum(raw) == pytest.approx(hist[0][0], rel=1e-12)
    assert hist[0][1] == pytest.approx(float(rb.rewards[:40].sum()), rel=1e-9)


def _episode_seed(seed: int) -> int:
    from amr_ray.learner.ddpg import episode_seed

    return episode_seed(seed, 0)


def test_buffer_full_starts_learning_when_replay_is_full():
    cfg = AgentConfig(
        episodes=2, max_episode_steps=200, buffer_size=300, learning_starts="buffer_full",
        eval_every=0,
    )  # fmt: skip
    assert cfg.learning_starts_n == 300
    run = AgentRun("Pendulum-v1", cfg, AMRConfig(), None, seed=0)
    list(run)
    assert run.agent.updates == 400 - 300 + 1


def test_augmented_fitness_is_selected_on_and_needs_no_evaluation():
    cfg = from_dict({"ga": {"fitness": "augmented"}, "agent": {"eval_every": 0}})
    assert cfg.ga.fitness == "augmented"
    result = {"fitness": -10.0, "augmented_fitness": 5.0}
    assert genetics.fitness_of(result, "augmented") == 5.0
    assert genetics.fitness_of(result, "score") == -10.0


def test_reports_never_compare_the_augmented_score():
    from amr_ray.analysis.compare import MEASURE_COLUMNS

    assert "augmented" not in MEASURE_COLUMNS and "score" in MEASURE_COLUMNS


def test_baseline_only_population_draws_the_baselines_seeds_and_no_genome():
    ga = GAConfig(population=0, baseline_per_generation=4, generations=2)
    g0 = genetics.initial_generation(ga, seed=0)
    assert [m.arm for m in g0] == ["baseline"] * 4
    paired = GAConfig(population=4, parents=2, baseline_per_generation=4)
    # the same seeds as the baselines of a population of 4 AMR agents: the cells pair with it
    assert [m.seed for m in g0] == [
        m.seed for m in genetics.initial_generation(paired, 0) if m.arm == "baseline"
    ]
    g1 = genetics.next_generation(ga, 0, 1, g0, {m.key: -1.0 for m in g0})
    assert [m.arm for m in g1] == ["baseline"] * 4
    with pytest.raises(ConfigError, match=r"ga\.population"):
        from_dict({"ga": {"population": 0, "baseline_per_generation": 0}})


def test_every_readings_preset_loads_and_names_its_change():
    from pathlib import Path

    from amr_ray.config import load_config

    root = Path(__file__).resolve().parents[1] / "tune_configs" / "readings"
    text = load_config(root / "text.yaml")
    assert text.agent == AgentConfig() and text.ga == GAConfig()  # the default protocol
    tut = load_config(root / "tutorial.yaml")
    assert (tut.agent.time_limit, tut.agent.noise_schedule, tut.agent.learning_starts) == (
        2000, "exponential_update", "buffer_full",
    )  # fmt: skip
    assert tut.agent.reward_scale == 0.1
    singles = {
        "time_limit_2000.yaml": {"time_limit"},
        "noise_exponential.yaml": {"noise_schedule"},
        "reward_scale_0.1.yaml": {"reward_scale"},
        "learning_starts_full.yaml": {"learning_starts"},
    }
    for name, fields in singles.items():
        cfg = load_config(root / name)
        changed = {k for k, v in cfg.agent.model_dump().items() if v != getattr(text.agent, k)}
        assert changed == fields, name
    assert load_config(root / "fitness_augmented.yaml").ga.fitness == "augmented"
    grid = load_config(root / "grid_reacher.yaml")
    assert [p.name for p in grid.populations] == ["text", "t2000-linear", "tutorial", "tutorial-r1"]
    assert grid.ga.population == 0


def test_console_summary_of_a_baseline_only_generation_names_no_amr():
    from amr_ray.service.progress import summary_line

    assert summary_line("cell gen 1/1", [], [-10.0, -20.0], 0) == (
        "== cell gen 1/1: baseline mean -15.0 (n=2)"
    )
    assert "AMR best" in summary_line("g", [1.0], [2.0], 0)


def test_selected_score_curve_puts_the_augmented_amr_score_beside_the_raw_ones():
    import pandas as pd

    from amr_ray.analysis.selection import selected_score_curve

    t = pd.DataFrame(
        {
            "generation": [0, 0, 0, 1, 1, 1],
            "arm": ["amr", "amr", "baseline", "amr", "amr", "baseline"],
            "status": ["ok", "ok", "ok", "ok", "error", "ok"],
            "fitness": [-10.0, -12.0, -11.0, -9.0, None, -10.0],
            "augmented_fitness": [-20.0, -14.0, -11.0, 5.0, None, -10.0],
        }
    )
    c = selected_score_curve(t)
    assert c.generation.tolist() == [0, 1]
    assert c.amr_augmented_mean.tolist() == [-17.0, 5.0]
    assert c.amr_raw_mean.tolist() == [-11.0, -9.0]
    assert c.baseline_raw_mean.tolist() == [-11.0, -10.0]
    assert c.n_amr.tolist() == [2, 1]  # the errored agent is left out
