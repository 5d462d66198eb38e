"""The AMR learner (SPEC §1-§2): features, genome, replay, noise, terminal handling, state."""

import math
import pickle

import gymnasium as gym
import numpy as np
import pytest

from amr_ray.config import AgentConfig, AMRConfig
from amr_ray.learner.amr import (
    GENOME_SIZE,
    augmentation,
    check_genome,
    genome_to_network,
    network_to_genome,
    softmax_entropy,
)
from amr_ray.learner.ddpg import AgentRun, episode_seed, noise_sigma
from amr_ray.learner.replay import ReplayBuffer

FAST = AgentConfig(episodes=4, max_episode_steps=50, learning_starts=64, buffer_size=500)


# --- features -------------------------------------------------------------------------------
def test_entropy_uniform_is_log_n():
    assert softmax_entropy(np.zeros(4)) == pytest.approx(math.log(4))
    assert softmax_entropy(np.full(7, 3.3)) == pytest.approx(math.log(7))


def test_entropy_hand_computed():
    v = np.array([1.0, 2.0, 3.0])
    p = np.exp(v) / np.exp(v).sum()  # 0.0900306, 0.2447285, 0.6652410
    assert softmax_entropy(v) == pytest.approx(-(p * np.log(p)).sum(), rel=1e-12)
    assert softmax_entropy(v) == pytest.approx(0.8323953, rel=1e-6)


def test_entropy_is_stable_for_large_values():
    v = np.array([1000.0, 0.0, -1000.0])  # softmax is one-hot: entropy 0, no overflow
    assert softmax_entropy(v) == pytest.approx(0.0, abs=1e-12)
    assert softmax_entropy(v + 1e6) == pytest.approx(softmax_entropy(v), abs=1e-6)


# --- genome -----------------------------------------------------------------------------------
def test_genome_round_trip_and_order():
    g = np.arange(GENOME_SIZE, dtype=float)
    w1, b1, w2, b2 = genome_to_network(g)
    assert w1.shape == (4, 4) and w1[1, 0] == 4.0  # row = hidden unit
    assert b1.tolist() == [16, 17, 18, 19] and w2.tolist() == [20, 21, 22, 23] and b2 == 24
    np.testing.assert_array_equal(network_to_genome(w1, b1, w2, b2), g)


def test_augmentation_is_the_4_4_1_network():
    rng = np.random.default_rng(0)
    g = rng.uniform(-1, 1, GENOME_SIZE)
    x = rng.standard_normal(4)
    w1, b1, w2, b2 = genome_to_network(g)
    assert augmentation(g, x) == pytest.approx(w2 @ np.tanh(w1 @ x + b1) + b2, rel=1e-12)


@pytest.mark.parametrize("bad", [np.zeros(24), np.zeros((5, 5)), np.full(25, np.nan)])
def test_bad_genomes_rejected(bad):
    with pytest.raises(ValueError):
        check_genome(bad)


# --- replay -----------------------------------------------------------------------------------
def test_replay_fifo_wraps_around():
    rb = ReplayBuffer(3, obs_dim=1, act_dim=1)
    for i in range(5):
        rb.add(np.array([i]), np.array([i]), float(i), np.array([i + 1]), i == 4)
    assert len(rb) == 3
    # rows 0, 1 were overwritten by transitions 3, 4: the oldest kept is 2
    assert sorted(rb.rewards[:, 0].tolist()) == [2.0, 3.0, 4.0]
    assert rb.rewards[0, 0] == 3.0 and rb.rewards[1, 0] == 4.0 and rb.terminated[1, 0] == 1.0
    assert rb.pos == 2


def test_replay_samples_uniformly_with_replacement_from_filled_rows():
    rb = ReplayBuffer(100, 1, 1)
    for _ in range(10):
        rb.add(np.zeros(1), np.zeros(1), 0.0, np.zeros(1), False)
    idx = rb.sample_indices(np.random.default_rng(0), 10_000)
    assert idx.min() == 0 and idx.max() == 9
    counts = np.bincount(idx, minlength=10)
    assert np.all(np.abs(counts - 1000) < 150)


# --- noise ------------------------------------------------------------------------------------
def test_noise_falls_linearly_by_episode():
    cfg = AgentConfig(episodes=5)
    assert [noise_sigma(cfg, e) for e in range(5)] == pytest.approx([3.0, 2.25, 1.5, 0.75, 0.0])
    assert noise_sigma(AgentConfig(episodes=1), 0) == 3.0


def test_episode_noise_is_reported():
    run = AgentRun(
        "Pendulum-v1", AgentConfig(episodes=3, max_episode_steps=10), AMRConfig(), None, 0
    )
    assert [r.noise_sigma for r in run] == pytest.approx([3.0, 1.5, 0.0])


# --- terminal handling ------------------------------------------------------------------------
def test_time_limit_truncation_is_not_terminal():
    run = AgentRun(
        "Pendulum-v1", AgentConfig(episodes=2, max_episode_steps=20), AMRConfig(), None, 0
    )
    recs = list(run)
    assert [r.steps for r in recs] == [20, 20]  # capped by max_episode_steps
    assert run.agent.replay.terminated[:40].sum() == 0.0


class _Falls(gym.Env):
    """Terminates (falls) at step 3 unless truncated first."""

    observation_space = gym.spaces.Box(-1, 1, (2,))
    action_space = gym.spaces.Box(-1, 1, (1,))

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.t = 0
        return np.zeros(2, np.float32), {}

    def step(self, action):
        self.t += 1
        return np.full(2, self.t / 10, np.float32), 1.0, self.t == 3, False, {}


def test_termination_is_stored_as_terminal():
    gym.register("AmrTestFalls-v0", entry_point=_Falls, max_episode_steps=100)
    run = AgentRun("AmrTestFalls-v0", AgentConfig(episodes=2), AMRConfig(), None, 0)
    assert [r.steps for r in run] == [3, 3]
    assert run.agent.replay.terminated[:6, 0].tolist() == [0, 0, 1, 0, 0, 1]


# --- AMR reaches replay, the score stays raw ---------------------------------------------------
def test_augmentation_reaches_replay_but_return_stays_raw():
    cfg = AgentConfig(episodes=2, max_episode_steps=30, learning_starts=10_000)
    biased = np.zeros(GENOME_SIZE)
    biased[-1] = 5.0  # output bias: A = 5 for every transition
    base = AgentRun("Pendulum-v1", cfg, AMRConfig(), None, 7)
    amr = AgentRun("Pendulum-v1", cfg, AMRConfig(beta=1.0), biased, 7)
    rb, ra = list(base), list(amr)
    for b, a in zip(rb, ra, strict=True):
        assert a.ret == b.ret  # same seed, no learning yet: the same trajectory and score
        assert a.augmented_return == pytest.approx(b.ret + 5.0 * a.steps)
        assert a.mean_abs_aug == pytest.approx(5.0) and b.mean_abs_aug == 0.0
    n = len(amr.agent.replay)
    # float32 replay (agent.precision's default): r + 5 and r are each rounded to float32
    np.testing.assert_allclose(
        amr.agent.replay.rewards[:n], base.agent.replay.rewards[:n] + 5.0, rtol=0, atol=1e-6
    )
    assert amr.result().fitness == pytest.approx(sum(r.ret for r in ra))


def test_beta_scales_augmentation():
    cfg = AgentConfig(episodes=1, max_episode_steps=10, learning_starts=10_000)
    g = np.zeros(GENOME_SIZE)
    g[-1] = 2.0
    run = AgentRun("Pendulum-v1", cfg, AMRConfig(beta=0.5), g, 1)
    rec = run.run_episode()
    assert rec.augmented_return == pytest.approx(rec.ret + 0.5 * 2.0 * 10)


# --- determinism and checkpoint/restore ---------------------------------------------------------
def _returns(run):
    return [r.ret for r in run]


def test_same_seed_same_returns_and_different_seed_differs():
    g = np.random.default_rng(0).uniform(-1, 1, GENOME_SIZE)
    a = _returns(AgentRun("Pendulum-v1", FAST, AMRConfig(), g, 5))
    b = _returns(AgentRun("Pendulum-v1", FAST, AMRConfig(), g, 5))
    c = _returns(AgentRun("Pendulum-v1", FAST, AMRConfig(), g, 6))
    assert a == b
    assert a != c


def test_restore_mid_trial_continues_exactly():
    g = np.random.default_rng(1).uniform(-1, 1, GENOME_SIZE)
    whole = AgentRun("Pendulum-v1", FAST, AMRConfig(), g, 11)
    expected = _returns(whole)

    first = AgentRun("Pendulum-v1", FAST, AMRConfig(), g, 11)
    head = [first.run_episode().ret for _ in range(2)]  # learning has begun by now
    assert first.agent.updates > 0
    blob = pickle.dumps(first.state_dict())
    del first

    resumed = AgentRun("Pendulum-v1", FAST, AMRConfig(), g, 11)
    resumed.load_state_dict(pickle.loads(blob))
    tail = _returns(resumed)
    assert head + tail == expected
    assert resumed.result().fitness == pytest.approx(sum(expected))
    assert resumed.result().episodes == FAST.episodes


def test_restore_rejects_another_agents_state():
    run = AgentRun("Pendulum-v1", FAST, AMRConfig(), None, 1)
    other = AgentRun("Pendulum-v1", FAST, AMRConfig(), None, 2)
    with pytest.raises(ValueError):
        other.load_state_dict(run.state_dict())


def test_episode_seeds_are_distinct():
    assert len({episode_seed(0, e) for e in range(100)}) == 100


def test_divergence_is_reported_as_nan():
    g = np.zeros(GENOME_SIZE)
    g[-1] = 1e308  # r' overflows to inf
    cfg = AgentConfig(episodes=3, max_episode_steps=5, learning_starts=10_000)
    run = AgentRun("Pendulum-v1", cfg, AMRConfig(beta=10.0), g, 0)
    recs = list(run)
    assert run.status == "nan" and len(recs) == 1


def test_genome_size_agrees_across_layers():
    from amr_ray.evolution import genetics
    from amr_ray.results import schema

    assert genetics.GENOME_SIZE == GENOME_SIZE == schema.GENOME_LENGTH == 25


def test_a_checkpoint_restores_only_into_its_precision():
    """A float64 checkpoint (or one from before agent.precision, which ran at float64) never
    loads into a float32 agent: the values would be rounded silently."""
    f64 = FAST.model_copy(update={"precision": "float64"})
    run = AgentRun("Pendulum-v1", f64, AMRConfig(), None, 1)
    state = run.state_dict()
    assert run.agent.actor.dtype == np.float64 and run.agent.replay.obs.dtype == np.float64
    with pytest.raises(ValueError, match="precision"):
        AgentRun("Pendulum-v1", FAST, AMRConfig(), None, 1).load_state_dict(state)
    legacy = {k: v for k, v in state.items() if k != "precision"}
    AgentRun("Pendulum-v1", f64, AMRConfig(), None, 1).load_state_dict(legacy)
    with pytest.raises(ValueError, match="precision"):
        AgentRun("Pendulum-v1", FAST, AMRConfig(), None, 1).load_state_dict(legacy)


def test_float32_and_float64_learners_start_from_the_same_draws():
    """The same seed: the same initial weights (rounded to float32) and the same random
    stream after them, so the two precisions can be compared on paired seeds."""
    f64 = FAST.model_copy(update={"precision": "float64"})
    a = AgentRun("Pendulum-v1", FAST, AMRConfig(), None, 3).agent
    b = AgentRun("Pendulum-v1", f64, AMRConfig(), None, 3).agent
    assert a.actor.dtype == np.float32 and a.replay.rewards.dtype == np.float32
    np.testing.assert_array_equal(a.actor, b.actor.astype(np.float32))
    assert a.rng.random() == b.rng.random()


# --- DDPGAgent.observe: one compiled call or four, the same numbers ---------------------------
def _state_bytes(run: AgentRun) -> list[bytes]:
    agent = run.agent
    arrays = [getattr(agent, n) for n in agent._param_names()] + list(agent.adam.values())
    rb = agent.replay
    arrays += [x[: rb.size] for x in (rb.obs, rb.actions, rb.rewards, rb.next_obs, rb.terminated)]
    return [x.tobytes() for x in arrays]


@pytest.mark.parametrize("precision", ["float32", "float64"])
@pytest.mark.parametrize(
    "arm",
    ["amr", "baseline", "shift", "control", "exponential_update"],
)
def test_the_fused_step_learns_what_the_four_calls_learn_bit_for_bit(precision, arm):
    """step.observe (one compiled call per env step) against the four calls it replaces
    (augment, the replay write, learn, act): every parameter, Adam moment, replay row, record
    and the generator's state after learning episodes are identical, in both precisions and
    in each arm whose arithmetic differs (baseline A = 0, a reward shift, a reward control,
    the per-update noise schedule)."""
    from amr_ray.learner.controls import RewardControl

    cfg = FAST.model_copy(update={"precision": precision, "episodes": 3})
    if arm == "exponential_update":
        cfg = cfg.model_copy(update={"noise_schedule": "exponential_update"})
    g = None if arm == "baseline" else np.random.default_rng(4).uniform(-1, 1, GENOME_SIZE)
    kw = {
        "reward_shift": 0.7 if arm == "shift" else 0.0,
        "control": RewardControl(0.3, (0.1, -0.2, 0.4)) if arm == "control" else None,
    }
    runs = [AgentRun("Pendulum-v1", cfg, AMRConfig(), g, 9, **kw) for _ in range(2)]
    assert runs[0].agent.fused
    runs[1].agent.fused = False
    records = [[repr({**r.to_dict(), "wall_s": 0}) for r in run] for run in runs]  # NaN == NaN
    assert runs[0].agent.updates > 0
    assert records[0] == records[1]
    assert _state_bytes(runs[0]) == _state_bytes(runs[1])
    assert runs[0].agent.rng.bit_generator.state == runs[1].agent.rng.bit_generator.state


def test_the_fused_step_draws_the_next_rows_only_within_an_episode():
    """step.observe draws the next step's minibatch rows a step early (to prefetch them):
    never across an episode's end, so an agent between episodes holds no drawn rows and its
    state is whole; mid-episode, a checkpoint or a switch to the four calls refuses."""
    run = AgentRun("Pendulum-v1", FAST, AMRConfig(), [0.1] * GENOME_SIZE, 2)
    agent = run.agent
    for _ in range(2):  # 100 steps: learning from the 64th
        run.run_episode()
        assert not agent._rows_drawn
        agent.state_dict()  # between episodes: fine
    assert agent.updates > 0
    s = np.zeros(agent.obs_dim, agent.dtype)
    a = agent.act(s, 0.1)
    agent.observe(s, a, 0.0, s, False, last=False)
    assert agent._rows_drawn
    with pytest.raises(RuntimeError, match="between episodes"):
        agent.state_dict()
    agent.fused = False
    with pytest.raises(RuntimeError, match="within an episode"):
        agent.observe(s, a, 0.0, s, False, last=False)
    agent.fused = True
    agent.observe(s, a, 0.0, s, False, last=True)  # the episode's end: nothing drawn ahead
    assert not agent._rows_drawn


def test_td3_and_frozen_features_take_the_four_calls():
    td3 = AgentRun(
        "Pendulum-v1", FAST.model_copy(update={"algorithm": "td3"}), AMRConfig(), None, 1
    )
    frozen = AgentRun("Pendulum-v1", FAST, AMRConfig(freeze=[2]), [0.1] * GENOME_SIZE, 1)
    assert not td3.agent.fused and not frozen.agent.fused
