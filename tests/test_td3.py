"""TD3 (agent.algorithm: td3, Fujimoto et al. 2018) against a torch TD3 update in both
precisions (float64 to 1e-9, float32 against torch in float32 to test_kernels.TOL), and the
learner's TD3 bookkeeping."""

import numpy as np
import pytest
import torch
from test_kernels import (
    ACT,
    DTYPES,
    HA,
    HC,
    HIGH,
    LOW,
    OBS,
    TOL,
    flat,
    t_actor,
    t_critic,
    torch_mlp,
)

from amr_ray.config import AgentConfig, AMRConfig
from amr_ray.learner import kernels
from amr_ray.learner.ddpg import AgentRun, init_mlp

B = 6


def _torch_td3_step(p, r, term, s, a, s2, smoothing, opts, update_actor, gamma, tau):
    """Fujimoto et al.'s TD3.train step, on torch parameter lists (in place)."""
    pa, pc1, pc2, pat, pct1, pct2 = p
    st, at, s2t = torch.tensor(s), torch.tensor(a), torch.tensor(s2)
    with torch.no_grad():
        low, high = torch.tensor(LOW, dtype=st.dtype), torch.tensor(HIGH, dtype=st.dtype)
        a2 = torch.clamp(t_actor(pat, s2t) + torch.tensor(smoothing), low, high)
        qmin = torch.minimum(t_critic(pct1, s2t, a2), t_critic(pct2, s2t, a2))
        y = torch.tensor(r) + gamma * (1 - torch.tensor(term)) * qmin
    losses = []
    for pc, opt in ((pc1, opts[1]), (pc2, opts[2])):
        opt.zero_grad()
        loss = ((t_critic(pc, st, at) - y) ** 2).mean()
        loss.backward()
        opt.step()
        losses.append(loss.item())
    la = None
    if update_actor:
        opts[0].zero_grad()
        loss = -t_critic(pc1, st, t_actor(pa, st)).mean()
        loss.backward()
        opts[0].step()
        la = loss.item()
        with torch.no_grad():
            for src, dst in ((pc1, pct1), (pc2, pct2), (pa, pat)):
                for x, xt in zip(src, dst, strict=True):
                    xt.mul_(1 - tau).add_(tau * x)
    return 0.5 * (losses[0] + losses[1]), la


@pytest.mark.parametrize("dtype", DTYPES, ids=lambda d: np.dtype(d).name)
def test_td3_update_matches_torch_over_a_delayed_and_a_full_step(dtype):
    rel, tol = (1e-9, 1e-12) if dtype == np.float64 else TOL[dtype]["grad"]
    rng = np.random.default_rng(5)
    actor = init_mlp(rng, OBS, HA, ACT, dtype)
    c1 = init_mlp(rng, OBS + ACT, HC, 1, dtype)
    c2 = init_mlp(rng, OBS + ACT, HC, 1, dtype)
    c2 = init_mlp(rng, OBS + ACT, HC, 1, dtype)
    nets = [actor, c1, c2, actor + dtype(0.01), c1 - dtype(0.01), c2 + dtype(0.02)]
    got = [x.copy() for x in nets]
    moments = [np.zeros_like(x) for x in (actor, actor, c1, c1, c2, c2)]
    p = [torch_mlp(x, *shape) for x, shape in zip(
        nets, [(OBS, HA, ACT), (OBS + ACT, HC, 1), (OBS + ACT, HC, 1)] * 2, strict=True)]  # fmt: skip
    opts = [torch.optim.Adam(p[0], lr=1e-3), torch.optim.Adam(p[1], lr=2e-3),
            torch.optim.Adam(p[2], lr=2e-3)]  # fmt: skip
    n = 10
    obs, nxt = rng.standard_normal((n, OBS)), rng.standard_normal((n, OBS))
    acts = rng.uniform(LOW, HIGH, (n, ACT))
    rew = rng.standard_normal((n, 1))
    term = (rng.random((n, 1)) < 0.3).astype(np.float64)
    obs, nxt, acts, rew, term = (x.astype(dtype) for x in (obs, nxt, acts, rew, term))
    low, high = LOW.astype(dtype), HIGH.astype(dtype)
    for step, update_actor in ((1, False), (2, True)):
        idx = rng.integers(0, n, B)
        half = 0.5 * (HIGH - LOW)
        smoothing = np.clip(rng.standard_normal((B, ACT)) * 0.2, -0.5, 0.5) * half
        smoothing = smoothing.astype(dtype)
        closs, aloss = kernels.td3_update(
            *got, *moments, step, 1, obs, acts, rew, nxt, term, idx, smoothing,
            HA, HC, low, high, 0.9, 0.01, 1e-3, 2e-3, update_actor,
        )  # fmt: skip
        tl, ta = _torch_td3_step(
            p, rew[idx], term[idx], obs[idx], acts[idx], nxt[idx], smoothing, opts,
            update_actor, 0.9, 0.01,
        )  # fmt: skip
        assert closs == pytest.approx(tl, rel=rel)
        if update_actor:
            assert aloss == pytest.approx(ta, rel=rel)
        else:
            assert np.isnan(aloss)
            for mine, before in zip(got[3:], nets[3:], strict=True):  # no target moves yet
                np.testing.assert_array_equal(mine, before)
        for mine, theirs in zip(got, p, strict=True):
            assert mine.dtype == dtype
            np.testing.assert_allclose(mine, flat(theirs), rtol=rel, atol=tol)


def test_td3_learner_delays_the_actor_and_restores_exactly():
    cfg = AgentConfig(
        algorithm="td3", episodes=3, max_episode_steps=60, learning_starts=40, eval_every=0
    )
    run = AgentRun("Pendulum-v1", cfg, AMRConfig(), np.linspace(-1, 1, 25), seed=1)
    first = run.run_episode()
    state = run.state_dict()
    rest = [run.run_episode() for _ in range(2)]
    agent = run.agent
    assert agent.updates == 180 - 40 + 1
    assert agent.actor_updates == agent.updates // 2  # policy_delay 2
    assert all(np.isfinite([r.critic_loss, r.actor_loss]).all() for r in rest)
    assert np.isfinite(first.critic_loss)
    again = AgentRun("Pendulum-v1", cfg, AMRConfig(), np.linspace(-1, 1, 25), seed=1)
    again.load_state_dict(state)

    def same(recs):  # everything but the wall clock
        return [{**r.to_dict(), "wall_s": None} for r in recs]

    assert same([again.run_episode() for _ in range(2)]) == same(rest)
    np.testing.assert_array_equal(again.agent.critic2, agent.critic2)
    ddpg = AgentRun("Pendulum-v1", cfg.model_copy(update={"algorithm": "ddpg"}), AMRConfig(),
                    None, seed=1)  # fmt: skip
    with pytest.raises(ValueError, match="algorithm"):
        ddpg.load_state_dict(state)


@pytest.mark.e2e
def test_td3_runs_through_the_ga_evaluate_and_the_report(tmp_path):
    """agent.algorithm: td3 end to end on a real embedded Ray: a tiny GA, its held-out
    evaluation and the report; every trial row records the learner."""
    import io

    from amr_ray.views import report
    from tests._service import ray_tmpdir, run_amr, table

    sets = [
        "--set", "env=Pendulum-v1", "--set", "agent.algorithm=td3", "--set", "ga.generations=2",
        "--set", "ga.population=2", "--set", "ga.parents=2", "--set", "ga.baseline_per_generation=1",
        "--set", "agent.episodes=2", "--set", "agent.max_episode_steps=50",
        "--set", "agent.learning_starts=40", "--set", "agent.eval_every=1",
    ]  # fmt: skip
    with ray_tmpdir() as tmp:
        p = run_amr("run", "tune_configs/smoke.yaml", "--local", "--storage", str(tmp_path),
                    "--name", "td3", *sets, tmp=tmp)  # fmt: skip
        assert p.returncode == 0, p.stdout + p.stderr
        p = run_amr("evaluate", str(tmp_path / "td3" / "results"), "--top", "1", "--seeds", "2",
                    "--local", tmp=tmp)  # fmt: skip
        assert p.returncode == 0, p.stdout + p.stderr
    ga = table(tmp_path / "td3" / "results", "trials")
    held = table(tmp_path / "td3-eval" / "results", "trials")
    assert len(ga) == 6 and (ga.status == "ok").all() and (ga.algorithm == "td3").all()
    assert len(held) == 8 and (held.algorithm == "td3").all()  # amr, shift x 2; baseline, random
    buf = io.StringIO()
    assert report.run_report(str(tmp_path), None, "text", stdout=buf) == 0
    assert "run td3 " in buf.getvalue() and "run td3-eval " in buf.getvalue()
