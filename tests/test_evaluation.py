"""Noise-free evaluation in the learner (issue 8), reward shift and versioned checkpoints."""

import copy
import math
import pickle

import gymnasium as gym
import numpy as np
import pytest

from amr_ray.config import AgentConfig, AMRConfig
from amr_ray.learner import kernels
from amr_ray.learner.amr import GENOME_SIZE
from amr_ray.learner.ddpg import CHECKPOINT_VERSION, AgentRun, episode_seed
from amr_ray.learner.evaluate import SEED_SPLIT, eval_due, eval_seeds, evaluate
from amr_ray.learner.measures import eval_auc, eval_final, point_means

# learning starts in episode 2 (64 of 50-step episodes), so evaluations see a learning actor
FAST = AgentConfig(
    episodes=5, max_episode_steps=50, learning_starts=64, buffer_size=500, eval_every=2
)
GENOME = np.random.default_rng(3).uniform(-1, 1, GENOME_SIZE)


def _run(cfg=FAST, genome=GENOME, seed=11, **kw):
    return AgentRun("Pendulum-v1", cfg, AMRConfig(), genome, seed, **kw)


def _learning_state(run):
    """Everything a run learns from or with, as plain copies."""
    ag = run.agent
    rb = ag.replay
    return {
        "nets": [x.copy() for x in (ag.actor, ag.critic, ag.actor_target, ag.critic_target)],
        "adam": {k: v.copy() for k, v in ag.adam.items()},
        "updates": ag.updates,
        "replay": (rb.pos, rb.size, rb.obs.copy(), rb.actions.copy(), rb.rewards.copy()),
        "rng": copy.deepcopy(ag.rng.bit_generator.state),
        "env_rng": copy.deepcopy(run.env.unwrapped.np_random.bit_generator.state),
        "env_state": np.array(run.env.unwrapped.state, copy=True),
        "episode": run.episode,
        "env_steps": run.env_steps,
    }


def _assert_same(a, b):
    for x, y in zip(a["nets"], b["nets"], strict=True):
        np.testing.assert_array_equal(x, y)
    for k in a["adam"]:
        np.testing.assert_array_equal(a["adam"][k], b["adam"][k])
    assert a["updates"] == b["updates"]
    assert a["replay"][:2] == b["replay"][:2]
    for x, y in zip(a["replay"][2:], b["replay"][2:], strict=True):
        np.testing.assert_array_equal(x, y)
    assert a["rng"] == b["rng"] and a["env_rng"] == b["env_rng"]
    np.testing.assert_array_equal(a["env_state"], b["env_state"])
    assert (a["episode"], a["env_steps"]) == (b["episode"], b["env_steps"])


class _Recorder(gym.Wrapper):
    """Records every (observation, action) pair the policy sees and takes."""

    def __init__(self, env):
        super().__init__(env)
        self.pairs = []

    def reset(self, **kw):
        obs, info = self.env.reset(**kw)
        self._obs = obs
        return obs, info

    def step(self, action):
        self.pairs.append((np.asarray(self._obs, np.float64), np.array(action)))
        obs, *rest = self.env.step(action)
        self._obs = obs
        return obs, *rest


# --- noise-free, side-effect free ----------------------------------------------------------------
def test_evaluation_is_noise_free_and_leaves_the_learner_untouched():
    run = _run(FAST.model_copy(update={"eval_every": 0}))
    for _ in range(3):
        run.run_episode()
    assert run.agent.updates > 0 and len(run.agent.replay) == 150  # learning has begun
    before = _learning_state(run)
    recs = run.evaluate()
    _assert_same(before, _learning_state(run))
    assert [r.eval_episode for r in recs] == list(range(FAST.eval_episodes))
    assert all(r.after_episode == 3 and r.eval_index == 0 for r in recs)
    assert all(r.steps == 50 for r in recs)

    # sigma 0: every action taken is exactly mu(s)
    ag = run.agent
    env = _Recorder(gym.make("Pendulum-v1", max_episode_steps=50))
    again = evaluate(
        env, ag.actor, FAST.actor_hidden, ag.low, ag.high,
        [r.env_seed for r in recs], eval_index=0, after_episode=3,
    )  # fmt: skip
    assert [r.ret for r in again] == [r.ret for r in recs]  # deterministic
    assert len(env.pairs) == 5 * 50
    for s, a in env.pairs:
        s = np.asarray(s, dtype=ag.dtype)  # the observation as the policy sees it
        np.testing.assert_array_equal(
            a, kernels.act(ag.actor, s, FAST.actor_hidden, ag.low, ag.high)
        )
    _assert_same(before, _learning_state(run))


def test_evaluation_points_follow_eval_every_and_the_last_episode():
    assert [e for e in range(1, 6) if eval_due(e, 5, 2)] == [2, 4, 5]
    assert [e for e in range(1, 7) if eval_due(e, 6, 3)] == [3, 6]  # the last not twice
    assert not any(eval_due(e, 5, 0) for e in range(6))
    run = _run()
    list(run)
    res = run.result()
    assert sorted({r.after_episode for r in res.evaluations}) == [2, 4, 5]
    assert [r.eval_index for r in res.evaluations] == [i for i in range(3) for _ in range(5)]
    means = point_means(res.evaluations)
    assert res.eval_final == means[-1] and res.eval_auc == pytest.approx(np.mean(means))
    assert res.eval_final == eval_final([r.to_dict() for r in res.evaluations])
    assert res.eval_auc == eval_auc([r.to_dict() for r in res.evaluations])


def test_no_evaluation_when_eval_every_is_0():
    run = _run(FAST.model_copy(update={"eval_every": 0}))
    list(run)
    res = run.result()
    assert res.evaluations == [] and math.isnan(res.eval_final) and math.isnan(res.eval_auc)
    assert run.eval_env is None


def test_learning_is_bit_identical_with_and_without_evaluation():
    every = FAST.model_copy(update={"eval_every": 1})
    off = FAST.model_copy(update={"eval_every": 0})
    for genome in (GENOME, None):  # AMR and baseline
        a, b = _run(every, genome), _run(off, genome)
        ra, rb = list(a), list(b)
        assert len(a.evaluations) == 5 * FAST.eval_episodes and not b.evaluations

        def strip(recs):
            return np.array(
                [(r.ret, r.augmented_return, r.critic_loss, r.actor_loss) for r in recs]
            )

        np.testing.assert_array_equal(strip(ra), strip(rb))  # NaN losses before learning: equal
        assert a.result().fitness == b.result().fitness
        assert a.result().actor == b.result().actor
        _assert_same(_learning_state(a), _learning_state(b))


# --- seeds -------------------------------------------------------------------------------------
def test_eval_seeds_disjoint_from_training_seeds_and_shared_by_the_run():
    train = {episode_seed(s, e) for s in (0, 1, 2**31 - 1, 12345) for e in range(300)}
    assert max(train) < SEED_SPLIT
    ev = eval_seeds(0, 50)
    assert min(ev) >= SEED_SPLIT and max(ev) < 2**32 and len(set(ev)) == 50
    assert eval_seeds(0, 5) == ev[:5] and eval_seeds(1, 5) != ev[:5]

    # members with different trial seeds, genomes, arms: same evaluation episodes
    runs = [
        _run(genome=GENOME, seed=11, eval_seed=7),
        _run(genome=None, seed=11, eval_seed=7),  # its paired baseline
        _run(genome=-GENOME, seed=99, eval_seed=7),
        _run(genome=None, seed=5, eval_seed=7, reward_shift=-1.5),  # the shift control
    ]
    lists = []
    for run in runs:
        list(run)
        ev = run.evaluations
        per_point = {}
        for r in ev:
            per_point.setdefault(r.eval_index, []).append(r.env_seed)
        assert len({tuple(v) for v in per_point.values()}) == 1  # same at every point
        lists.append(per_point[0])
    assert all(s == eval_seeds(7, FAST.eval_episodes) for s in lists)
    assert not set(lists[0]) & {episode_seed(s, e) for s in (11, 99, 5) for e in range(5)}


# --- checkpoints -------------------------------------------------------------------------------
def test_restore_mid_trial_with_evaluations_continues_exactly():
    whole = _run()
    expected = [r.ret for r in whole]
    full = whole.result()

    first = _run()
    head = [first.run_episode().ret for _ in range(3)]  # one evaluation point done
    assert len(first.evaluations) == FAST.eval_episodes
    blob = pickle.dumps(first.state_dict())
    del first

    resumed = _run()
    resumed.load_state_dict(pickle.loads(blob))
    tail = [r.ret for r in resumed]
    assert head + tail == expected
    res = resumed.result()
    assert res.evaluations == full.evaluations
    assert (res.fitness, res.eval_final, res.eval_auc) == (
        full.fitness,
        full.eval_final,
        full.eval_auc,
    )
    assert res.actor == full.actor


def test_checkpoint_carries_a_version_and_mismatches_are_named():
    state = _run().state_dict()
    assert state["version"] == CHECKPOINT_VERSION
    cases = [
        (dict(cfg=FAST.model_copy(update={"actor_hidden": 7})), ["actor_hidden 30 (expected 7)"]),
        (dict(cfg=FAST.model_copy(update={"critic_hidden": 9})), ["critic_hidden 50 (expected 9)"]),
        (dict(genome=None), ["genome_size 25 (expected 0)"]),
        (dict(seed=12), ["seed 11 (expected 12)"]),
        (dict(eval_seed=3), ["eval_seed 0 (expected 3)"]),
        (dict(reward_shift=1.0), ["reward_shift 0.0 (expected 1.0)"]),
    ]
    for kw, parts in cases:
        with pytest.raises(ValueError) as err:
            _run(**kw).load_state_dict(state)
        msg = str(err.value)
        assert msg.startswith("checkpoint does not fit this agent: ") and "\n" not in msg
        for p in parts:
            assert p in msg

    other_env = AgentRun("MountainCarContinuous-v0", FAST, AMRConfig(), GENOME, 11)
    with pytest.raises(
        ValueError,
        match=r"env_id 'Pendulum-v1' \(expected 'MountainCarContinuous-v0'\).*obs_dim 3 \(expected 2\)",
    ):
        other_env.load_state_dict(state)

    old = {k: v for k, v in state.items() if k not in ("version", "obs_dim", "evaluations")}
    with pytest.raises(ValueError, match=rf"version 1 \(expected {CHECKPOINT_VERSION}\)"):
        _run().load_state_dict(old)

    run = _run()
    run.run_episode()
    with pytest.raises(ValueError):
        run.load_state_dict({**state, "act_dim": 2})
    assert run.episode == 1  # a refused checkpoint changes nothing


# --- reward shift --------------------------------------------------------------------------------
def test_reward_shift_is_stored_in_replay_and_scores_stay_raw():
    # float64: replay holds r + 2.5 exactly (float32 would round r and r + 2.5 each)
    cfg = AgentConfig(
        episodes=2, max_episode_steps=30, learning_starts=10_000, eval_every=1, precision="float64"
    )
    base = AgentRun("Pendulum-v1", cfg, AMRConfig(), None, 7)
    shift = AgentRun("Pendulum-v1", cfg, AMRConfig(), None, 7, reward_shift=2.5)
    rb, rs = list(base), list(shift)
    n = len(base.agent.replay)
    np.testing.assert_array_equal(
        shift.agent.replay.rewards[:n], base.agent.replay.rewards[:n] + 2.5
    )
    for b, s in zip(rb, rs, strict=True):
        assert s.ret == b.ret  # the score is the raw return
        assert s.augmented_return == pytest.approx(b.ret + 2.5 * s.steps)  # r' includes it
        assert s.mean_abs_aug == 0.0
    assert shift.result().fitness == base.result().fitness
    assert [r.ret for r in shift.evaluations] == [r.ret for r in base.evaluations]

    g = np.zeros(GENOME_SIZE)
    g[-1] = 1.0  # A = 1 everywhere: r' = r + beta * 1 + shift
    both = AgentRun("Pendulum-v1", cfg, AMRConfig(beta=2.0), g, 7, reward_shift=-0.5)
    list(both)
    np.testing.assert_allclose(
        both.agent.replay.rewards[:n], base.agent.replay.rewards[:n] + 2.0 - 0.5, rtol=0, atol=1e-12
    )


def test_actor_export_is_the_flat_actor():
    run = _run()
    list(run)
    a = run.result().actor
    assert set(a) == {"obs_dim", "act_dim", "actor_hidden", "action_low", "action_high", "actor"}
    assert (a["obs_dim"], a["act_dim"], a["actor_hidden"]) == (3, 1, FAST.actor_hidden)
    assert a["action_low"] == [-2.0] and a["action_high"] == [2.0]
    assert len(a["actor"]) == kernels.mlp_size(3, FAST.actor_hidden, 1)
    np.testing.assert_array_equal(np.array(a["actor"]), run.agent.actor)


def test_bench_reports_the_evaluation_cost():
    from amr_ray.bench import bench

    out = bench("Pendulum-v1", 400, eval_every=1, eval_episodes=2)  # 2 episodes of 200 steps
    assert (out["eval_points"], out["eval_steps"]) == (2, 2 * 2 * 200)
    assert out["eval_s"] > 0 and 0 < out["eval_share"] < 1 and out["eval_steps_per_s"] > 0
    off = bench("Pendulum-v1", 200, eval_every=0)
    assert (off["eval_points"], off["eval_steps"], off["eval_s"]) == (0, 0, 0.0)
    assert off["eval_steps_per_s"] is None  # strict JSON: no NaN
