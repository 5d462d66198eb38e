"""`amr-ray export`'s torch modules against the learner they come from."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).parent))

from _agents import GENOME, agent_record, trained_run

from amr_ray.export.agent import check_agent
from amr_ray.learner import kernels
from amr_ray.learner.amr import augmentation, features

torch = pytest.importorskip("torch")

from amr_ray.export import torch_modules as tm  # noqa: E402


def _mlp(theta: np.ndarray, n_in: int, hidden: int, n_out: int) -> torch.nn.Sequential:
    """A torch MLP with the learner's flat parameters (kernels' layout: Linear weight = W.T)."""
    w1, b1, w2, b2 = kernels.unpack(np.ascontiguousarray(theta), n_in, hidden, n_out)
    m = torch.nn.Sequential(
        torch.nn.Linear(n_in, hidden, dtype=torch.float64),
        torch.nn.ReLU(),
        torch.nn.Linear(hidden, n_out, dtype=torch.float64),
    )
    with torch.no_grad():
        m[0].weight.copy_(torch.as_tensor(w1.T))
        m[0].bias.copy_(torch.as_tensor(b1))
        m[2].weight.copy_(torch.as_tensor(w2.T))
        m[2].bias.copy_(torch.as_tensor(b2))
    return m


@pytest.fixture(scope="module")
def run():
    return trained_run()


def test_actor_equals_learner_on_random_observations(run) -> None:
    rec = agent_record(run)
    actor = tm.actor_module(rec)
    agent = run.agent
    rng = np.random.default_rng(0)
    obs = rng.normal(0.0, 3.0, size=(256, rec["obs_dim"]))
    want = np.array(
        [kernels.act(agent.actor, o, run.cfg.actor_hidden, agent.low, agent.high) for o in obs]
    )
    with torch.no_grad():
        got = actor(torch.as_tensor(obs)).numpy()
        one = actor(torch.as_tensor(obs[0])).numpy()
        f32 = actor(torch.as_tensor(obs, dtype=torch.float32)).numpy()
    assert np.abs(got - want).max() <= 1e-6
    assert np.abs(one - want[0]).max() <= 1e-6
    assert np.abs(f32 - want).max() <= 1e-5  # float32 observations are cast up
    # the actions span the bounds, not a constant: the test can see a wrong layout
    assert np.ptp(want, axis=0).min() > 0.05
    # a transposed (wrong) layout would not match
    bad = dict(rec, actor=np.asarray(rec["actor"])[::-1].copy())
    with torch.no_grad():
        assert np.abs(tm.actor_module(bad)(torch.as_tensor(obs)).numpy() - want).max() > 1e-3


def test_actor_of_a_float32_learner_equals_it_to_float32_rounding() -> None:
    """The torch actor is float64; a float32 learner's actions (its parameters are exact in
    float64) agree to float32's rounding of the learner's own arithmetic."""
    run = trained_run(precision="float32")
    rec = agent_record(run)
    assert rec["precision"] == "float32"
    agent = run.agent
    obs = np.random.default_rng(0).normal(0.0, 3.0, size=(256, rec["obs_dim"]))
    want = np.array(
        [
            kernels.act(
                agent.actor, o.astype(np.float32), run.cfg.actor_hidden, agent.low, agent.high
            )
            for o in obs
        ]
    )
    with torch.no_grad():
        got = tm.actor_module(rec)(torch.as_tensor(obs.astype(np.float32))).numpy()
    assert np.abs(got - want).max() <= 1e-5
    assert np.ptp(want, axis=0).min() > 0.05


def test_amr_equals_learner_augmentation_on_random_features() -> None:
    amr = tm.amr_module(GENOME, beta=0.7)
    rng = np.random.default_rng(1)
    x = rng.normal(0.0, 2.0, size=(500, 4))
    x[:, 0] = np.abs(x[:, 0])
    want = np.array([augmentation(np.asarray(GENOME), xi) for xi in x])
    with torch.no_grad():
        got = amr(torch.as_tensor(x)).numpy()
    assert np.abs(got - want).max() <= 1e-9
    assert np.std(want) > 0.1
    # features: the learner's [|delta|, r, H(s), H(s')]
    s, s2 = rng.normal(0, 5, size=(50, 11)), rng.normal(0, 5, size=(50, 11))
    delta, r = rng.normal(size=50), rng.normal(size=50)
    want_x = np.array([features(d, ri, a, b) for d, ri, a, b in zip(delta, r, s, s2, strict=True)])
    with torch.no_grad():
        got_x = amr.features(*map(torch.as_tensor, (delta, r, s, s2))).numpy()
        got_aug = amr.augment(*map(torch.as_tensor, (delta, r, s, s2))).numpy()
    assert np.abs(got_x - want_x).max() <= 1e-9
    want_aug = r + 0.7 * np.array([augmentation(np.asarray(GENOME), xi) for xi in want_x])
    assert np.abs(got_aug - want_aug).max() <= 1e-9
    np.testing.assert_allclose(tm.amr_genome(amr), GENOME, atol=0)


def test_amr_pipeline_equals_learner_on_real_transitions(run) -> None:
    """td_error + features + A with torch copies of the learner's networks reproduce
    `DDPGAgent.augment` (what the learner stores as r' - r) on real transitions."""
    agent, cfg = run.agent, run.cfg
    obs_dim, act_dim = agent.replay.obs.shape[1], agent.low.shape[0]
    amr = tm.amr_module(agent.genome, beta=agent.beta, gamma=cfg.gamma)
    actor_t = tm.actor_module(dict(agent_record(run), actor=agent.actor_target))
    critic = _mlp(agent.critic, obs_dim + act_dim, cfg.critic_hidden, 1)
    critic_t = _mlp(agent.critic_target, obs_dim + act_dim, cfg.critic_hidden, 1)
    rb = agent.replay
    n = len(rb)
    s, a, s2 = rb.obs[:n], rb.actions[:n], rb.next_obs[:n]
    r = np.random.default_rng(2).normal(-1.0, 0.5, size=n)  # raw rewards are not stored
    term = (np.arange(n) % 7 == 0).astype(float)
    want = np.array([agent.augment(s[i], a[i], r[i], s2[i], bool(term[i])) for i in range(n)])
    S, A, R, S2, T = map(torch.as_tensor, (s, a, r, s2, term))
    with torch.no_grad():
        q = critic(torch.cat([S, A], dim=1)).squeeze(-1)
        q_next = critic_t(torch.cat([S2, actor_t(S2)], dim=1)).squeeze(-1)
        delta = amr.td_error(R, T, q, q_next)
        r_aug = amr.augment(delta, R, S, S2).numpy()
    assert np.abs((r_aug - r) / agent.beta - want).max() <= 1e-9
    assert np.std(want) > 1e-3


def test_export_files_load_in_plain_torch_process(run, tmp_path: Path) -> None:
    rec = agent_record(run, trial_id="g000-amr-00", run_id="r1", arm="amr", generation=0)
    paths = tm.export_agent(rec, tmp_path / "out", gamma=run.cfg.gamma)
    assert {p.name for p in paths.values()} == {
        "actor.pt", "actor_state_dict.pt", "amr.pt", "amr_state_dict.pt", "meta.json",
    }  # fmt: skip
    meta = json.loads(paths["meta"].read_text())
    assert meta["obs_dim"] == rec["obs_dim"] and meta["trial_id"] == "g000-amr-00"
    assert meta["genome"] == pytest.approx(list(GENOME))
    obs = np.random.default_rng(3).normal(size=(8, rec["obs_dim"]))
    with torch.no_grad():
        want = tm.actor_module(rec)(torch.as_tensor(obs)).numpy()
        x = torch.as_tensor(np.random.default_rng(4).normal(size=(8, 4)))
        want_a = tm.amr_module(rec["genome"])(x).numpy()
    np.save(tmp_path / "obs.npy", obs)
    np.save(tmp_path / "x.npy", x.numpy())
    # a fresh interpreter that imports torch and numpy only (amr_ray is not importable there)
    code = f"""
import sys, json
import numpy as np, torch
assert not any(m.startswith("amr_ray") for m in sys.modules)
actor = torch.jit.load({str(paths["actor"])!r})
amr = torch.jit.load({str(paths["amr"])!r})
obs = torch.as_tensor(np.load({str(tmp_path / "obs.npy")!r}))
x = torch.as_tensor(np.load({str(tmp_path / "x.npy")!r}))
extra = {{"meta.json": ""}}
torch.jit.load({str(paths["actor"])!r}, _extra_files=extra)
with torch.no_grad():
    out = {{
        "a": actor(obs).tolist(), "A": amr(x).tolist(),
        "obs_dim": actor.obs_dim, "low": actor.action_low.tolist(),
        "aug": amr.augment(torch.zeros(2), torch.ones(2), obs[:2], obs[2:4]).tolist(),
        "meta_trial": json.loads(extra["meta.json"])["trial_id"],
        "amr_ray_loaded": any(m.startswith("amr_ray") for m in sys.modules),
    }}
try:
    actor(torch.zeros(3, {rec["obs_dim"]} + 1))
    out["size_check"] = False
except Exception as e:
    out["size_check"] = "observations must have size" in str(e)
print(json.dumps(out))
"""
    env = {"PATH": "/usr/bin:/bin", "PYTHONPATH": "", "HOME": str(tmp_path)}
    proc = subprocess.run(
        [sys.executable, "-I", "-c", code], capture_output=True, text=True, env=env, cwd=tmp_path
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    got = json.loads(proc.stdout.strip().splitlines()[-1])
    assert np.abs(np.array(got["a"]) - want).max() <= 1e-12
    assert np.abs(np.array(got["A"]) - want_a).max() <= 1e-12
    assert got["obs_dim"] == rec["obs_dim"]
    assert got["low"] == list(rec["action_low"])
    assert len(got["aug"]) == 2
    assert got["meta_trial"] == "g000-amr-00"
    assert got["amr_ray_loaded"] is False
    assert got["size_check"] is True
    # the state_dicts load into the module classes
    sd = torch.load(paths["actor_state_dict"], weights_only=True)
    fresh = tm.Actor(rec["obs_dim"], rec["act_dim"], rec["actor_hidden"], [0.0] * 2, [1.0] * 2)
    fresh.load_state_dict(sd)
    with torch.no_grad():
        assert np.abs(fresh(torch.as_tensor(obs)).numpy() - want).max() == 0.0
    amr = tm.AMR()
    amr.load_state_dict(torch.load(paths["amr_state_dict"], weights_only=True))
    np.testing.assert_array_equal(tm.amr_genome(amr), np.asarray(GENOME))


def test_baseline_exports_actor_only(run, tmp_path: Path) -> None:
    rec = dict(agent_record(run), genome=None, arm="baseline")
    paths = tm.export_agent(rec, tmp_path)
    assert set(paths) == {"actor", "actor_state_dict", "meta"}
    assert json.loads(paths["meta"].read_text())["genome"] is None


@pytest.mark.parametrize(
    ("change", "message"),
    [
        ({"obs_dim": None}, "missing obs_dim"),
        ({"actor": [0.0] * 5}, "actor must have"),
        ({"action_low": [0.0]}, "action_low must be"),
        ({"genome": [0.0] * 3}, "genome must be 25"),
    ],
)
def test_bad_agent_records_are_refused(run, change: dict, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        check_agent(dict(agent_record(run), **change))


def test_torch_and_video_libraries_are_imported_lazily() -> None:
    """The learner, the service, the CLI and the dashboard's modules do not import torch
    or the video libraries; only running export (torch) or writing a video does."""
    code = """
import sys
import amr_ray.cli as c
for cmd in c.COMMANDS:
    c.build_parser(cmd)
import amr_ray.learner.ddpg, amr_ray.service.trial, amr_ray.service.experiment
import amr_ray.views.report, amr_ray.views.dashboard, amr_ray.export.render, amr_ray.export.source
import amr_ray.export.command, amr_ray.export.videos
heavy = ("torch", "imageio", "imageio_ffmpeg", "mujoco", "PIL")
print(sorted(m for m in heavy if m in sys.modules))
"""
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert proc.stdout.strip().splitlines()[-1] == "[]"
