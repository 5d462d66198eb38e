"""amr_ray.integrations.sb3: the AMR buffer in Stable-Baselines3's DDPG and TD3.

The augmentation is checked against amr-ray's own compiled learner (`transition_augmentation`)
on the same transitions and the same networks, their weights copied into
the learner's flat layout; and a short SB3 TD3 run learns with the buffer.
"""

from __future__ import annotations

import json
import pickle
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

sb3 = pytest.importorskip("stable_baselines3")  # the [sb3] extra; the dev install has it
th = pytest.importorskip("torch")

import gymnasium as gym  # noqa: E402
from _results_data import write_run  # noqa: E402
from stable_baselines3.common.monitor import Monitor  # noqa: E402

from amr_ray.integrations.sb3 import AMRCallback, AMRReplayBuffer, load_genome  # noqa: E402
from amr_ray.learner.amr import transition_augmentation  # noqa: E402

GENOME = np.random.default_rng(3).uniform(-1.0, 1.0, 25)
ACTOR_HIDDEN, CRITIC_HIDDEN = 30, 50  # the paper's: one hidden layer each, as the learner's


@pytest.fixture(autouse=True)
def one_torch_thread() -> Iterator[None]:
    """One intra-op thread: on a shared 2-core machine torch's default thread pool makes small
    SB3 updates tens of times slower."""
    before = th.get_num_threads()
    th.set_num_threads(1)
    yield
    th.set_num_threads(before)


def model(algo: str, beta: float = 1.0, **kw):
    cls = {"ddpg": sb3.DDPG, "td3": sb3.TD3}[algo]
    return cls(
        "MlpPolicy",
        "Pendulum-v1",
        replay_buffer_class=AMRReplayBuffer,
        replay_buffer_kwargs={"genome": GENOME, "beta": beta},
        policy_kwargs={"net_arch": {"pi": [ACTOR_HIDDEN], "qf": [CRITIC_HIDDEN]}},
        gamma=0.95,
        seed=0,
        device="cpu",
        **kw,
    )


def flat(mlp: th.nn.Sequential) -> np.ndarray:
    """An SB3 Linear-ReLU-Linear(-Tanh) as kernels.py's W1 (in, hidden) | b1 | W2 | b2."""
    lin1, lin2 = mlp[0], mlp[2]
    parts = [lin1.weight.T, lin1.bias, lin2.weight.T, lin2.bias]
    return np.concatenate([p.detach().double().reshape(-1).numpy() for p in parts])


def perturb(net: th.nn.Module, rng: np.random.Generator, scale: float = 0.3) -> None:
    """Targets different from the current networks (as after learning), deterministically."""
    with th.no_grad():
        for p in net.parameters():
            p.add_(th.as_tensor(rng.normal(0.0, scale, p.shape), dtype=p.dtype))


def transitions(n: int, n_envs: int, rng: np.random.Generator):
    """Pendulum-shaped transitions (obs 3, actions 1 in SB3's [-1, 1]) with terminations,
    time-limit truncations and both at once (truncated is then not set, as SB3's VecEnvs do)."""
    for _ in range(n):
        obs = rng.normal(0.0, 2.0, (n_envs, 3)).astype(np.float32)
        nxt = rng.normal(0.0, 2.0, (n_envs, 3)).astype(np.float32)
        act = rng.uniform(-1.0, 1.0, (n_envs, 1)).astype(np.float32)
        rew = rng.normal(-5.0, 3.0, n_envs).astype(np.float32)
        kind = rng.integers(0, 3, n_envs)  # 0 running, 1 terminated, 2 truncated
        done = kind > 0
        infos = [{"TimeLimit.truncated": bool(k == 2)} for k in kind]
        yield obs, nxt, act, rew, done, infos, kind == 1


def reference(m, obs, nxt, act, rew, terminated, scale: float = 1.0) -> np.ndarray:
    """A of each transition by amr-ray's compiled learner, on the SB3 model's weights; for TD3
    the learner's (agent.algorithm: td3) choice: Q_1 and its target, the twin unused."""
    pol = m.policy
    actor_t = flat(pol.actor_target.mu)
    critic = flat(pol.critic.q_networks[0])
    critic_t = flat(pol.critic_target.q_networks[0])
    low, high = -np.ones(1), np.ones(1)  # SB3's actor: tanh, i.e. the bounds [-1, 1]
    out = []
    for i in range(obs.shape[0]):
        s, s2 = obs[i].astype(np.float64), nxt[i].astype(np.float64)
        a, r, d = act[i].astype(np.float64), scale * float(rew[i]), float(terminated[i])
        out.append(transition_augmentation(
            GENOME, actor_t, critic, critic_t, s, a, r, s2, d,
            ACTOR_HIDDEN, CRITIC_HIDDEN, low, high, m.gamma,
        ))  # fmt: skip
    return np.array(out)


@pytest.mark.parametrize(("algo", "scale"), [("ddpg", 1.0), ("td3", 0.1)])
def test_augmented_rewards_equal_the_learners_augmentation(algo: str, scale: float) -> None:
    """With the learner's agent.reward_scale too: the features and r' use scale * r."""
    m = model(algo, beta=0.7)
    rng = np.random.default_rng(11)
    perturb(m.policy.actor_target, rng)
    perturb(m.policy.critic_target, rng)
    assert len(m.policy.critic_target.q_networks) == (1 if algo == "ddpg" else 2)
    n_envs = 3  # a buffer of several envs, fed as a VecEnv feeds it
    buf = AMRReplayBuffer(
        64, m.observation_space, m.action_space, device="cpu", n_envs=n_envs,
        genome=GENOME, beta=0.7, reward_scale=scale,
    )  # fmt: skip
    buf.attach(m)
    data = list(transitions(20, n_envs, rng))
    for obs, nxt, act, rew, done, infos, _ in data:
        buf.add(obs, nxt, act, rew, done, infos)
    got = buf.augmentations[:20]
    want = np.stack([reference(m, o, n, a, r, t, scale) for o, n, a, r, _, _, t in data])
    assert np.abs(want).max() > 0.1  # a non-trivial genome and networks
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-6)
    raw = np.stack([d[3] for d in data])
    np.testing.assert_array_equal(buf.raw_rewards[:20], raw)
    stored = (scale * raw.astype(np.float64) + 0.7 * got).astype(np.float32)
    np.testing.assert_array_equal(buf.rewards[:20], stored)
    # terminated, not truncated, masks the bootstrap: the two give different A
    assert set(np.unique(np.stack([d[6] for d in data]))) == {False, True}


def test_truncation_is_not_termination() -> None:
    """The same transition, once truncated by the time limit and once terminated: only the
    terminated one loses gamma * Q'(s', mu'(s')), i.e. delta as the learner computes it."""
    m = model("ddpg")
    buf = m.replay_buffer
    buf.attach(m)
    obs = np.array([[0.3, -0.2, 1.0]], np.float32)
    nxt = np.array([[0.1, 0.5, -1.0]], np.float32)
    act, rew = np.array([[0.4]], np.float32), np.array([-2.0], np.float32)
    done = np.array([True])
    buf.add(obs, nxt, act, rew, done, [{"TimeLimit.truncated": True}])
    buf.add(obs, nxt, act, rew, done, [{"TimeLimit.truncated": False}])
    np.testing.assert_allclose(
        buf.augmentations[:2, 0],
        [reference(m, obs, nxt, act, rew, [t])[0] for t in (0.0, 1.0)],
        atol=1e-6,
    )
    assert buf.augmentations[0, 0] != buf.augmentations[1, 0]


def test_td3_learns_with_augmented_rewards() -> None:
    """A short SB3 TD3 run on Pendulum-v1 completes, and what its buffer holds is r + beta*A
    with the env's own rewards (as the Monitor saw them) and a non-zero A."""
    env = Monitor(gym.make("Pendulum-v1"))
    m = sb3.TD3(
        "MlpPolicy", env, learning_starts=1000, batch_size=64, seed=0, device="cpu",
        replay_buffer_class=AMRReplayBuffer,
        replay_buffer_kwargs={"genome": GENOME, "beta": 0.5},
        policy_kwargs={"net_arch": [32]},
    )  # fmt: skip
    steps = 2000
    m.learn(steps, callback=AMRCallback())
    buf = m.replay_buffer
    assert buf.pos == steps and m.num_timesteps == steps
    assert m._n_updates > 0  # TD3 trained on what the buffer holds
    raw, aug = buf.raw_rewards[:steps, 0], buf.augmentations[:steps, 0]
    np.testing.assert_array_equal(buf.rewards[:steps, 0], (raw + 0.5 * aug).astype(np.float32))
    assert np.all(aug != 0.0) and np.abs(aug).mean() > 0.01  # A was there, not a no-op
    # Pendulum's episodes are 200 steps: the raw rewards sum to the Monitor's returns
    returns = np.array(env.get_episode_rewards())
    assert len(returns) == steps // 200
    np.testing.assert_allclose(raw.reshape(-1, 200).sum(axis=1), returns, rtol=1e-5)
    assert buf.timeouts[:steps, 0].sum() == steps // 200  # truncations, none terminal


def test_an_unattached_buffer_refuses_to_add() -> None:
    m = model("td3")
    obs = np.zeros((1, 3), np.float32)
    with pytest.raises(RuntimeError, match="not attached to a model"):
        m.replay_buffer.add(obs, obs, np.zeros((1, 1)), np.zeros(1), np.array([False]), [{}])


def test_only_deterministic_actor_critics_are_accepted() -> None:
    sac = sb3.SAC("MlpPolicy", "Pendulum-v1", device="cpu",
                  replay_buffer_class=AMRReplayBuffer,
                  replay_buffer_kwargs={"genome": GENOME})  # fmt: skip
    with pytest.raises(TypeError, match="has no actor_target"):
        sac.replay_buffer.attach(sac)
    with pytest.raises(ValueError, match="25 floats"):
        model("td3").replay_buffer.__class__(
            10, sac.observation_space, sac.action_space, genome=GENOME[:24]
        )


def test_pickled_buffer_drops_the_model() -> None:
    m = model("ddpg")
    buf = m.replay_buffer
    buf.attach(m)
    again = pickle.loads(pickle.dumps(buf))
    assert again._model is None and buf._model is m
    np.testing.assert_array_equal(again.genome, GENOME)


def test_buffer_kwargs_from_a_results_store(tmp_path) -> None:
    run = write_run(str(tmp_path), name="pend", env="Pendulum-v1", generations=1, population=2)
    stored = load_genome(run.results)
    m = sb3.DDPG("MlpPolicy", "Pendulum-v1", device="cpu", replay_buffer_class=AMRReplayBuffer,
                 replay_buffer_kwargs=stored.buffer_kwargs())  # fmt: skip
    np.testing.assert_array_equal(m.replay_buffer.genome, stored.genome)
    assert m.replay_buffer.beta == stored.beta == 1.0


def test_the_example_trains_td3_with_a_stored_genome(tmp_path) -> None:
    """examples/sb3_td3.py, as docs/sb3.md runs it, on a results store's best genome."""
    run = write_run(str(tmp_path), name="pend", env="Pendulum-v1", generations=1, population=2)
    script = Path(__file__).parents[1] / "examples" / "sb3_td3.py"
    # SB3's default TD3 networks (400, 300): a few updates only, to keep the test short
    args = ["--steps", "400", "--learning-starts", "300", "--eval-episodes", "1"]
    proc = subprocess.run(
        [sys.executable, str(script), run.results, *args],
        capture_output=True, text=True, timeout=600,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr[-2000:]
    head, amr = (json.loads(line) for line in proc.stdout.splitlines())
    assert head["trial"] == load_genome(run.results).trial_id
    assert head["evolved_on"] == "Pendulum-v1"
    assert amr["arm"] == "amr" and amr["episodes"] == 2 and amr["mean_abs_beta_A"] > 0
    assert np.isfinite(amr["eval_return_mean"])
