"""The stronger controls of `amr-ray evaluate` (issue 16) in the comparisons and the report:
pure, over hand-made trials/ rows."""

from __future__ import annotations

import json

import gymnasium as gym
import numpy as np
import pandas as pd
import pytest

from amr_ray.analysis import compare
from amr_ray.analysis import evaluation as ev
from amr_ray.config import AgentConfig, AMRConfig
from amr_ray.evolution.genetics import Member
from amr_ray.learner.controls import FeatureFreeze, RewardControl
from amr_ray.learner.ddpg import AgentRun
from amr_ray.views import report

SEEDS = (11, 22, 33, 44, 55)
SELECTION = (901, 902, 903)
GENOME = "g002-amr-03"


def _row(arm: str, member: int, seed: int, fitness: float | None, **kw) -> dict:
    return {
        "trial_id": f"g000-{arm}-{member:02d}",
        "generation": 0,
        "member": member,
        "arm": arm,
        "seed": seed,
        "status": "ok" if fitness is not None else "error",
        "fitness": fitness,
        "source_trial_id": kw.pop("source", None),
        "reward_shift": kw.pop("shift", None),
        **kw,
    }


def heldout_trials() -> pd.DataFrame:
    """amr = baseline + 10 + s, bestshift = baseline + 4 (on the evaluation seeds), and a
    sweep of -1 / +1 on the selection seeds, -1 better, one +1 trial failed."""
    rows = []
    for s, seed in enumerate(SEEDS):
        base = -100.0 + 3 * s
        rows += [
            _row("baseline", s, seed, base),
            _row("amr", s, seed, base + 10 + s, source=GENOME),
            _row("bestshift", s, seed, base + 4, shift=-1.0),
        ]
    for v, c in enumerate((-1.0, 1.0)):
        for s, seed in enumerate(SELECTION):
            value = None if (c == 1.0 and s == 2) else -90.0 - 5 * v + s
            rows.append(_row("sweep", v * 3 + s, seed, value, shift=c))
    return pd.DataFrame(rows)


def test_best_shift_contrasts_pair_on_the_evaluation_seeds_only() -> None:
    comps = compare.heldout_comparisons(heldout_trials(), n_resamples=99)
    by = {(c.labels["arm"], c.labels["against"]): c for c in comps}
    amr_best = by[("amr", "bestshift")]
    assert amr_best.labels["genome"] == GENOME and amr_best.labels["contrast"] == "AMR - best shift"
    assert amr_best.n == len(SEEDS)  # the selection seeds have no pair
    assert amr_best.mean_diff == pytest.approx(6 + 2)  # (10 + s) - 4, s = 0..4
    best_base = by[("bestshift", "baseline")]
    assert best_base.labels["genome"] is None and best_base.mean_diff == pytest.approx(4)
    assert not any("sweep" in (c.labels["arm"], c.labels["against"]) for c in comps)
    # a run without those controls gets none of their rows
    plain = heldout_trials()
    plain = plain[~plain.arm.isin(["bestshift", "sweep"])]
    assert {c.labels["against"] for c in compare.heldout_comparisons(plain, n_resamples=99)} == {
        "baseline"
    }


def test_sweep_summary_and_its_report_line() -> None:
    sw = compare.sweep_summary(heldout_trials())
    assert sw is not None and sw["chosen"] == -1.0 and sw["selection_seeds"] == 3
    assert sw["values"] == [
        {"shift": -1.0, "n": 3, "ok": 3, "mean": pytest.approx(-89.0)},
        {"shift": 1.0, "n": 3, "ok": 2, "mean": pytest.approx(-94.5)},
    ]
    assert compare.sweep_summary(heldout_trials().query("arm != 'sweep'")) is None
    (line,) = report._control_lines({"sweep": sw})
    assert "-1: -89.00" in line and "+1: -94.50 (2/3 ok)" in line and "best shift -1" in line
    assert "3 selection seeds" in line


# --- the affine fit and the realised offset (analysis/evaluation.py) ----------------------
def synthetic_trial(
    k: float, c: float, *, scale: float = 1.0, noise: float = 0.0, seed: int = 0
) -> pd.DataFrame:
    """episodes/ rows of a logged AMR trial whose genome gives beta*A = k * r_s + c (+ noise
    independent of r) on every transition, r_s = scale * r the reward the agent saw; the
    episodes differ in length and in their reward level (learning)."""
    rng = np.random.default_rng(seed)
    rows = []
    for e in range(12):
        steps = 40 + 5 * e
        r = rng.normal(-2.0 + 0.3 * e, 1.0, steps)  # raw env rewards
        aug = k * scale * r + c + noise * rng.standard_normal(steps)
        rows.append(
            {
                "trial_id": "g002-amr-03",
                "episode": e,
                "steps": steps,
                "return": float(r.sum()),
                "augmented_return": float((scale * r + aug).sum()),
            }
        )
    return pd.DataFrame(rows)


@pytest.mark.parametrize(
    ("k", "c", "scale"), [(-0.4, -0.9, 1.0), (0.25, 0.3, 0.1), (0.0, -1.0, 1.0)]
)
def test_affine_fit_recovers_known_k_and_c(k: float, c: float, scale: float) -> None:
    n, rho, a = ev.episode_means(synthetic_trial(k, c, scale=scale), scale)
    got_k, got_c = ev.fit_affine(n, rho, a)
    assert got_k == pytest.approx(k, abs=1e-9) and got_c == pytest.approx(c, abs=1e-9)
    # with noise in A that r does not explain: still close (12 episodes of 40-95 steps)
    n, rho, a = ev.episode_means(synthetic_trial(k, c, scale=scale, noise=0.5, seed=3), scale)
    got_k, got_c = ev.fit_affine(n, rho, a)
    assert got_k == pytest.approx(k, abs=0.15 / scale) and got_c == pytest.approx(c, abs=0.15)


def test_affine_fit_weights_episodes_by_their_steps() -> None:
    n = np.array([1.0, 1.0, 98.0])
    rho, a = np.array([0.0, 1.0, 2.0]), np.array([0.0, 1.0, 0.0])
    k, c = ev.fit_affine(n, rho, a)
    mr = (0 * 1 + 1 * 1 + 2 * 98) / 100
    ma = 1 / 100
    cov = (1 * (0 - mr) * (0 - ma) + 1 * (1 - mr) * (1 - ma) + 98 * (2 - mr) * (0 - ma)) / 100
    var = (1 * mr**2 + (1 - mr) ** 2 + 98 * (2 - mr) ** 2) / 100
    assert k == pytest.approx(cov / var) and c == pytest.approx(ma - cov / var * mr)
    assert ev.fit_affine(n, np.ones(3), a) == (0.0, pytest.approx(ma))  # no spread in r


def _logged_spec(controls=("affine", "realised"), run_episodes=10, **kw):
    from tests.test_evaluation_plan import source_trials

    spec = ev.plan_spec(source_trials(), top=1, seeds=3, seed=2)
    logged = synthetic_trial(-0.4, -0.9).assign(trial_id=spec.genomes[0].trial_id)
    return ev.with_logged_controls(spec, logged, controls, run_episodes=run_episodes, **kw), logged


def test_logged_controls_become_members() -> None:
    spec, logged = _logged_spec()
    g = spec.genomes[0]
    assert spec.controls == ("affine", "realised") and spec.trials == 4 * 3 + 2 * 3
    assert g.affine_gain == pytest.approx(-0.4) and g.affine_shift == pytest.approx(-0.9)
    # the realised offset: the mean beta*A of each of the run's 10 episodes, in order
    expected = (logged.augmented_return - logged["return"]) / logged.steps
    assert g.offsets == pytest.approx(tuple(expected[:10]))
    members = ev.build_members(spec)
    affine = [m for m in members if m.arm == "affine"]
    realised = [m for m in members if m.arm == "realised"]
    assert [m.seed for m in affine] == [m.seed for m in realised] == list(spec.seeds)
    assert all(m.genome is None and m.source_trial_id == g.trial_id for m in affine + realised)
    assert all((m.reward_gain, m.reward_shift) == (g.affine_gain, g.affine_shift) for m in affine)
    assert all(m.episode_shifts == g.offsets and m.reward_shift == 0.0 for m in realised)
    assert ev.EvaluationSpec.from_dict(json.loads(json.dumps(spec.to_dict()))) == spec
    for m in affine + realised:
        assert Member.from_dict(json.loads(json.dumps(m.to_dict()))) == m
    only, _ = _logged_spec(controls=("realised",))
    assert only.controls == ("realised",) and only.genomes[0].affine_gain is None


def test_logged_controls_refuse_what_they_cannot_fit() -> None:
    with pytest.raises(ev.PlanError, match=r"agent\.episodes"):
        _logged_spec(controls=("realised",), run_episodes=13)  # the log has 12
    spec, logged = _logged_spec(controls=())
    with pytest.raises(ev.PlanError, match="no episodes"):
        ev.with_logged_controls(spec, logged.iloc[0:0], ["affine"], run_episodes=5)
    with pytest.raises(ev.PlanError, match="gaps"):
        ev.with_logged_controls(
            spec, logged.assign(trial_id=spec.genomes[0].trial_id).drop(index=3), ["affine"],
            run_episodes=5,
        )  # fmt: skip
    with pytest.raises(ev.PlanError, match="unknown"):
        ev.with_logged_controls(spec, logged, ["freeze"], run_episodes=5)


# --- the learner's hook (learner/controls.py) ----------------------------------------------
def test_reward_control_transforms_what_replay_stores_and_scores_stay_raw() -> None:
    # float64: replay then holds r' exactly as computed, which the check below recomputes
    cfg = AgentConfig(
        episodes=3, max_episode_steps=20, learning_starts=10_000, eval_every=0, precision="float64"
    )
    base = AgentRun("Pendulum-v1", cfg, AMRConfig(), None, 7)
    shifts = (0.5, -1.0, 2.0)
    ctl = RewardControl(gain=-0.25, episode_shifts=shifts)
    run = AgentRun("Pendulum-v1", cfg, AMRConfig(), None, 7, reward_shift=0.1, control=ctl)
    rb, rc = list(base), list(run)
    per_episode = np.repeat(shifts, 20)
    np.testing.assert_allclose(
        run.agent.replay.rewards[:60].ravel(),
        0.75 * base.agent.replay.rewards[:60].ravel() + per_episode + 0.1,
        rtol=0,
        atol=1e-12,
    )
    for b, r, c in zip(rb, rc, shifts, strict=True):
        assert r.ret == b.ret  # the score is raw
        assert r.augmented_return == pytest.approx(0.75 * b.ret + (c + 0.1) * r.steps)
    # a control that cannot cover the run, and a checkpoint of another control
    with pytest.raises(ValueError, match=r"agent\.episodes"):
        AgentRun("Pendulum-v1", cfg, AMRConfig(), None, 7, control=RewardControl(0, (1.0,)))
    with pytest.raises(ValueError, match="control"):
        AgentRun("Pendulum-v1", cfg, AMRConfig(), None, 7).load_state_dict(run.state_dict())
    other = AgentRun("Pendulum-v1", cfg, AMRConfig(), None, 7, reward_shift=0.1, control=ctl)
    other.load_state_dict(run.state_dict())  # its own control: fine


def test_a_member_carries_its_control_to_the_trial() -> None:
    assert RewardControl.of_member({"arm": "baseline", "reward_shift": 0.0}) is None
    assert RewardControl.of_member({"arm": "shift", "reward_shift": -1.0}) is None
    assert RewardControl.of_member({"reward_gain": 0.5}) == RewardControl(gain=0.5)
    assert RewardControl.of_member({"episode_shifts": [1, 2]}) == RewardControl(0.0, (1.0, 2.0))
    with pytest.raises(ValueError, match="finite"):
        RewardControl(gain=float("nan"))


def test_trials_rows_record_the_controls() -> None:
    from amr_ray.results.writer import trial_row

    for arm, extra, shift, gain in (
        ("affine", {"reward_gain": -0.4, "reward_shift": -0.9}, -0.9, -0.4),
        ("realised", {"episode_shifts": [-1.0, -0.5, 0.0]}, -0.5, None),
        ("amr", {"reward_gain": 0.0}, None, None),
    ):
        member = {"key": f"g000-{arm}-00", "generation": 0, "member": 0, "arm": arm, **extra}
        row = trial_row({"member": member, "run_id": "r"}, {}, [], status="ok")
        assert row["reward_shift"] == shift and row["reward_gain"] == gain


def test_logged_control_contrasts_pair_per_genome() -> None:
    t = heldout_trials()
    rows = [
        _row(arm, 10 * k + s, seed, -100.0 + 3 * s + d + k, source=g)
        for k, g in enumerate((GENOME, "g002-amr-01"))
        for arm, d in (("affine", 1.0), ("realised", 7.0))
        for s, seed in enumerate(SEEDS)
    ]
    rows += [_row("amr", 10 + s, seed, -100.0 + 3 * s, source="g002-amr-01") for s, seed in
             enumerate(SEEDS)]  # fmt: skip
    comps = compare.heldout_comparisons(pd.concat([t, pd.DataFrame(rows)]), n_resamples=99)
    by = {(c.labels["genome"], c.labels["arm"], c.labels["against"]): c for c in comps}
    assert by[(GENOME, "affine", "baseline")].mean_diff == pytest.approx(1.0)
    assert by[("g002-amr-01", "affine", "baseline")].mean_diff == pytest.approx(2.0)
    assert by[(GENOME, "amr", "realised")].mean_diff == pytest.approx(12 - 7)
    assert by[("g002-amr-01", "amr", "realised")].mean_diff == pytest.approx(-8)
    assert by[(GENOME, "amr", "affine")].labels["contrast"] == "AMR - affine"
    assert all(by[(g, a, b)].n == len(SEEDS) for g, a, b in by if g is not None)


# --- amr.freeze (learner/controls.py FeatureFreeze) ----------------------------------------
def test_a_frozen_feature_is_its_running_mean_including_the_current_one() -> None:
    f = FeatureFreeze([1, 3])
    xs = np.array([[1.0, 2.0, 3.0, 4.0], [5.0, 6.0, 7.0, 8.0], [0.5, -8.0, 1.5, 0.0]])
    got = np.array([f.features(x) for x in xs])
    np.testing.assert_array_equal(got[:, [0, 2]], xs[:, [0, 2]])  # the others as they are
    np.testing.assert_allclose(got[:, 1], [2.0, 4.0, 0.0])  # running means of 2, 6, -8
    np.testing.assert_allclose(got[:, 3], [4.0, 6.0, 4.0])
    assert f.count == 3 and list(f.sums) == list(xs.sum(axis=0))


# float64: the check recomputes A from replay's rows, which float32 would have rounded
FREEZE_CFG = AgentConfig(
    episodes=2, max_episode_steps=40, learning_starts=10_000, eval_every=0, precision="float64"
)
FREEZE_GENOME = np.random.default_rng(5).uniform(-1, 1, 25)


def test_a_frozen_run_feeds_the_network_the_running_mean() -> None:
    """Without learning the networks stay as initialised and every arm sees the same
    transitions, so the A stored by the frozen run can be recomputed by hand."""
    from amr_ray.learner import kernels
    from amr_ray.learner.amr import augmentation, features

    base = AgentRun("Pendulum-v1", FREEZE_CFG, AMRConfig(), None, 9)
    frozen = AgentRun("Pendulum-v1", FREEZE_CFG, AMRConfig(freeze=["r"]), FREEZE_GENOME, 9)
    list(base), list(frozen)
    ag, rb = frozen.agent, base.agent.replay
    n = len(rb)
    assert n == 80 and ag.frozen is not None and ag.frozen.count == n
    xs = np.array([
        features(
            kernels.td_error(ag.actor_target, ag.critic, ag.critic_target, rb.obs[t],
                             rb.actions[t], float(rb.rewards[t, 0]), rb.next_obs[t],
                             float(rb.terminated[t, 0]), FREEZE_CFG.actor_hidden,
                             FREEZE_CFG.critic_hidden, ag.low, ag.high, FREEZE_CFG.gamma),
            float(rb.rewards[t, 0]), rb.obs[t], rb.next_obs[t],
        )
        for t in range(n)
    ])  # fmt: skip
    fed = xs.copy()
    fed[:, 1] = np.cumsum(xs[:, 1]) / np.arange(1, n + 1)
    expected = [augmentation(FREEZE_GENOME, x) for x in fed]
    np.testing.assert_allclose(
        ag.replay.rewards[:n, 0] - rb.rewards[:n, 0], expected, rtol=0, atol=1e-9
    )
    plain = AgentRun("Pendulum-v1", FREEZE_CFG, AMRConfig(), FREEZE_GENOME, 9)
    list(plain)
    assert not np.allclose(plain.agent.replay.rewards[:n], ag.replay.rewards[:n])  # it bites


def test_without_freeze_a_run_is_bit_identical() -> None:
    """freeze empty takes the fused kernel as before; and the frozen path with nothing frozen
    computes the very same bits (so a frozen arm differs in the frozen inputs only)."""
    cfg = AgentConfig(episodes=3, max_episode_steps=50, learning_starts=64, buffer_size=500,
                      eval_every=0)  # fmt: skip
    runs = []
    for amr, hook in ((AMRConfig(), False), (AMRConfig(freeze=[]), False), (AMRConfig(), True)):
        run = AgentRun("Pendulum-v1", cfg, amr, FREEZE_GENOME, 4)
        assert run.agent.frozen is None
        if hook:
            run.agent.frozen = FeatureFreeze([])
        list(run)
        runs.append(run)
    for run in runs[1:]:
        np.testing.assert_array_equal(run.agent.replay.rewards, runs[0].agent.replay.rewards)
        np.testing.assert_array_equal(run.agent.actor, runs[0].agent.actor)
        np.testing.assert_array_equal(run.agent.critic, runs[0].agent.critic)
        assert run.result().fitness == runs[0].result().fitness


def test_a_frozen_run_restores_its_running_means_from_a_checkpoint() -> None:
    amr = AMRConfig(freeze=[0, 2])
    full = AgentRun("Pendulum-v1", FREEZE_CFG, amr, FREEZE_GENOME, 3)
    list(full)
    part = AgentRun("Pendulum-v1", FREEZE_CFG, amr, FREEZE_GENOME, 3)
    part.run_episode()
    state = part.state_dict()
    resumed = AgentRun("Pendulum-v1", FREEZE_CFG, amr, FREEZE_GENOME, 3)
    resumed.load_state_dict(state)
    list(resumed)
    np.testing.assert_array_equal(resumed.agent.replay.rewards, full.agent.replay.rewards)
    assert resumed.agent.frozen.count == full.agent.frozen.count == 80
    with pytest.raises(ValueError, match="freeze"):
        AgentRun(
            "Pendulum-v1", FREEZE_CFG, AMRConfig(freeze=[1]), FREEZE_GENOME, 3
        ).load_state_dict(state)


def test_freeze_arms_in_the_plan_and_the_store() -> None:
    from amr_ray.evolution.genetics import Arm
    from amr_ray.learner.amr import N_FEATURES
    from amr_ray.learner.features import FEATURE_NAMES
    from amr_ray.results.member_id import parse_member_key
    from amr_ray.results.schema import ARMS
    from tests.test_evaluation_plan import source_trials

    assert len(FEATURE_NAMES) == N_FEATURES  # the names are amr.py's features, in order
    assert set(ARMS) == set(Arm.__args__) == set(ev.EVAL_ARMS)  # one arm list, three views
    spec = ev.plan_spec(source_trials(), top=2, seeds=3, seed=2, freeze=["hs2", 1, "r"])
    assert spec.freeze == (1, 3) and spec.trials == 4 * 2 * 3 + 2 * 3
    frozen = [m for m in ev.build_members(spec) if m.freeze]
    assert sorted({m.arm for m in frozen}) == ["freeze_hs2", "freeze_r"]
    for m in frozen:
        g = spec.genomes[m.member // 3]
        assert m.genome == g.genome and m.source_trial_id == g.trial_id
        assert m.seed == spec.seeds[m.member % 3] and m.freeze == (
            (1,) if m.arm == "freeze_r" else (3,)
        )
        assert parse_member_key(m.key) == (0, m.arm, m.member)
    assert ev.EvaluationSpec.from_dict(json.loads(json.dumps(spec.to_dict()))) == spec
    with pytest.raises(ev.PlanError, match="--freeze"):
        ev.plan_spec(source_trials(), freeze=["entropy"])


def test_a_freeze_member_runs_with_its_own_amr_freeze() -> None:
    from amr_ray.config import from_dict
    from amr_ray.service.trial import _new_run

    exp = from_dict({"env": "Pendulum-v1", "agent": {"episodes": 1, "max_episode_steps": 5}})
    member = {"genome": list(FREEZE_GENOME), "seed": 1, "freeze": [2]}
    run = _new_run(exp, member)
    assert run.agent.frozen is not None and list(run.agent.frozen.frozen) == [2]
    assert _new_run(exp, {**member, "freeze": []}).agent.frozen is None
    run.close()


# --- learning diagnostics of the evaluation episodes (learner/evaluate.py) -----------------
class _Rewards(gym.Wrapper):
    """Records each episode's first observation, rewards and actions."""

    def __init__(self, env):
        super().__init__(env)
        self.episodes = []

    def reset(self, **kw):
        obs, info = self.env.reset(**kw)
        self.episodes.append({"s0": np.asarray(obs, np.float64), "r": [], "a": []})
        return obs, info

    def step(self, action):
        obs, r, *rest = self.env.step(action)
        self.episodes[-1]["r"].append(float(r))
        self.episodes[-1]["a"].append(np.array(action))
        return obs, r, *rest


def test_evaluation_records_q0_discounted_return_and_saturation() -> None:
    from amr_ray.learner import kernels
    from amr_ray.learner.evaluate import evaluate

    cfg = AgentConfig(episodes=3, max_episode_steps=50, learning_starts=64, buffer_size=500,
                      eval_every=0, reward_scale=0.5)  # fmt: skip
    run = AgentRun("Pendulum-v1", cfg, AMRConfig(), FREEZE_GENOME, 2)
    list(run)
    recs = run.evaluate()
    ag = run.agent
    env = _Rewards(gym.make("Pendulum-v1", max_episode_steps=50))
    again = evaluate(
        env, ag.actor, cfg.actor_hidden, ag.low, ag.high, [r.env_seed for r in recs],
        eval_index=0, after_episode=3, critic=ag.critic, critic_hidden=cfg.critic_hidden,
        gamma=cfg.gamma, reward_scale=0.5,
    )  # fmt: skip
    assert again == recs  # the learner's own records are these
    for rec, ep in zip(recs, env.episodes, strict=True):
        s0 = np.asarray(ep["s0"], dtype=ag.dtype)  # as the evaluation sees it
        a0 = kernels.act(ag.actor, s0, cfg.actor_hidden, ag.low, ag.high)
        x = np.concatenate([s0, a0])[None, :]
        assert rec.q0 == kernels.critic_forward(ag.critic, x, cfg.critic_hidden)[2][0, 0]
        expected = sum(0.9**t * 0.5 * r for t, r in enumerate(ep["r"]))
        assert rec.discounted_return == pytest.approx(expected, rel=1e-12)
        acts = np.array(ep["a"])  # Pendulum: one action in [-2, 2]
        assert rec.saturation == pytest.approx(np.mean(np.abs(acts / 2.0) > 0.98))
    # an actor pinned at its bound saturates fully, one at the middle not at all
    pinned, middle = ag.actor.copy(), np.zeros_like(ag.actor)
    pinned[-1] = 50.0  # the output bias: tanh(50) = 1
    for actor, share in ((pinned, 1.0), (middle, 0.0)):
        (rec,) = evaluate(env, actor, cfg.actor_hidden, ag.low, ag.high, [recs[0].env_seed],
                          eval_index=0, after_episode=3)  # fmt: skip
        assert rec.saturation == share and np.isnan(rec.q0)  # no critic given: no q0


def test_evaluation_rows_carry_the_diagnostics() -> None:
    from amr_ray.results.schema import EVALUATION_COLUMNS
    from amr_ray.results.writer import evaluation_rows

    config = {"run_id": "r", "member": {"key": "g000-amr-00", "generation": 0, "member": 0,
                                        "arm": "amr"}}  # fmt: skip
    rec = {"eval_index": 0, "after_episode": 2, "eval_episode": 0, "env_seed": 2**31,
           "return": -5.0, "steps": 50, "q0": -3.0, "discounted_return": -4.0,
           "saturation": 0.25}  # fmt: skip
    old = {k: v for k, v in rec.items() if k not in ("q0", "discounted_return", "saturation")}
    new_row, old_row = evaluation_rows(config, [rec, {**old, "eval_episode": 1}])
    assert (new_row["q0"], new_row["discounted_return"], new_row["saturation"]) == (-3, -4, 0.25)
    assert old_row["q0"] is None and old_row["saturation"] is None  # records from before
    assert {"q0", "discounted_return", "saturation"} <= set(EVALUATION_COLUMNS)


def test_final_diagnostics_per_arm_from_the_store(tmp_path) -> None:
    from amr_ray.results.heldout import final_diagnostics
    from amr_ray.results.query import Results
    from amr_ray.results.schema import results_uri
    from amr_ray.results.writer import write_trial
    from tests._results_data import experiment

    uri = results_uri(str(tmp_path), "diag")
    exp = experiment("diag", generations=1, population=2, baseline=2, episodes=2)
    # q0 - G at the last point (index 1) is what counts; the first point is ignored
    for arm, j, source, last_bias, sat in (
        ("amr", 0, GENOME, 3.0, 0.5), ("amr", 1, GENOME, 5.0, 0.0),
        ("baseline", 0, None, -1.0, 0.25), ("baseline", 1, None, -2.0, 0.25),
    ):  # fmt: skip
        member = {"key": f"g000-{arm}-{j:02d}", "generation": 0, "member": j, "arm": arm,
                  "genome": [0.0] * 25 if arm == "amr" else None, "seed": j, "parent_ids": [],
                  "mutated_genes": 0, "source_trial_id": source}  # fmt: skip
        evals = [
            {"eval_index": i, "after_episode": i + 1, "eval_episode": e, "env_seed": 2**31 + e,
             "return": -1.0, "steps": 50, "q0": (last_bias if i else 99.0) + e,
             "discounted_return": float(e), "saturation": sat if i else 1.0}
            for i in range(2) for e in range(2)
        ]  # fmt: skip
        history = [{"episode": e, "return": -1.0, "augmented_return": -1.0, "steps": 50,
                    "noise_sigma": 0.0, "mean_abs_aug": 0.0, "critic_loss": 1.0,
                    "actor_loss": 1.0, "wall_s": 0.0} for e in range(2)]  # fmt: skip
        last = {"status": "ok", "env_steps": 100, "trial_done": True, "history": history,
                "evaluations": evals}  # fmt: skip
        write_trial(uri, {"experiment": exp, "run_id": "diag-run", "member": member}, last)
    res = Results.open(uri)
    try:
        d = final_diagnostics(res).set_index("arm")
    finally:
        res.close()
    assert d.loc["amr", "genome"] == GENOME and pd.isna(d.loc["baseline", "genome"])
    assert d.loc["amr", "q_bias"] == pytest.approx(4.0) and d.loc["amr", "n"] == 2
    assert d.loc["amr", "q_bias_se"] == pytest.approx(1.0)  # sd sqrt(2) over sqrt(2) trials
    assert d.loc["baseline", "q_bias"] == pytest.approx(-1.5)
    assert d.loc["amr", "saturation"] == pytest.approx(0.25)
    (line,) = report._diagnostic_lines(report._records(d.reset_index()))
    assert "AMR g002-amr-03 +4.00 (se 1.00) sat 0.25" in line and "baseline -1.50" in line


def test_freezing_family_is_holm_over_the_inputs_of_one_genome_and_measure():
    """The "which input carries it" family (results.md §7.3): per genome and measure the
    AMR - frozen contrasts only, Holm over those inputs; other contrasts stay out of it."""
    from amr_ray.analysis.compare import freezing_families
    from amr_ray.analysis.stats import holm, paired_comparison

    rng = np.random.default_rng(0)
    base = rng.normal(0.0, 1.0, 12)
    comps = []
    for g, rank in (("p.g1", 0), ("p.g2", 1)):
        for k, against in enumerate(("freeze_delta", "freeze_r", "baseline", "freeze_hs")):
            comps.append(paired_comparison(
                base + 0.3 * k + rng.normal(0.0, 0.5, 12), base, measure="score",
                n_resamples=200, labels={"genome": g, "genome_rank": rank, "arm": "amr",
                                         "against": against}))  # fmt: skip
    fam = freezing_families(comps)
    assert [(f["genome"], f["measure"]) for f in fam] == [("p.g1", "score"), ("p.g2", "score")]
    for f in fam:
        mine = [c for c in comps if c.labels["genome"] == f["genome"]
                and c.labels["against"] != "baseline"]  # fmt: skip
        assert [x["arm"] for x in f["inputs"]] == ["freeze_delta", "freeze_r", "freeze_hs"]
        assert [x["p_holm_inputs"] for x in f["inputs"]] == pytest.approx(
            holm([c.p_t for c in mine])
        )
        assert f["inputs"][1]["label"] == "r frozen"
    assert freezing_families([c for c in comps if c.labels["against"] == "baseline"]) == []
    from amr_ray.views.report import freezing_lines

    first = freezing_lines(fam[:1])
    assert len(first) == 1 and "#0 p.g1, learning score" in first[0]
    assert "(Holm over the 3 inputs): |delta| frozen" in first[0]
