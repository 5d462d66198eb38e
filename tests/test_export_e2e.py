"""`amr-ray run` for real (a tiny Reacher experiment on an embedded Ray), then `amr-ray render`
and `amr-ray export` of its best trial: the video shows the stored final actor, whose
noise-free returns are the ones the run's final evaluation stored."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from amr_ray import cli
from amr_ray.learner import kernels
from amr_ray.results.query import Results
from tests._service import SMOKE, ray_tmpdir, run_amr, sets, table

pytestmark = pytest.mark.e2e


@pytest.fixture(scope="module")
def results(tmp_path_factory: pytest.TempPathFactory) -> Path:
    storage = tmp_path_factory.mktemp("runs")
    over = [
        "ga.generations=1",
        "ga.population=2",
        "ga.parents=2",
        "ga.baseline_per_generation=1",
        "agent.episodes=4",
        "agent.learning_starts=100",
        "agent.eval_episodes=2",
    ]
    with ray_tmpdir() as tmp:
        proc = run_amr("run", str(SMOKE), "--local", "--storage", str(storage),
                       "--name", "exp", *sets(over), tmp=tmp)  # fmt: skip
    assert proc.returncode == 0, proc.stderr[-3000:]
    return storage / "exp" / "results"


def test_render_and_export_of_a_real_run(results: Path, tmp_path: Path) -> None:
    imageio = pytest.importorskip("imageio.v2")
    torch = pytest.importorskip("torch")
    res = Results.open(str(results))
    best = str(res.best_trial().trial_id)
    agent = res.agent(best)
    res.close()
    assert agent is not None and agent["actor"] is not None

    out = tmp_path / "best.mp4"
    argv = ["render", str(results), "--trial", "best", "--episodes", "2", "--out", str(out),
            "--width", "160", "--height", "128"]  # fmt: skip
    assert cli.main(argv) == 0
    side = json.loads(Path(f"{out}.json").read_text())
    assert side["trial_id"] == best
    with imageio.get_reader(str(out)) as r:
        frames = [np.asarray(f) for f in r]
    assert len(frames) == side["frames"] == sum(e["steps"] + 1 for e in side["episodes"])
    assert len(frames) == 2 * 51  # Reacher: 50 steps
    f = np.stack(frames).astype(float)
    assert np.abs(np.diff(f, axis=0)).mean(axis=(1, 2, 3)).min() > 0  # no frozen frames

    # the rendered episodes are the final evaluation's first two episodes, same returns
    ev = table(results, "evaluations")
    ev = ev[(ev.trial_id == best) & (ev.eval_index == ev[ev.trial_id == best].eval_index.max())]
    ev = ev.sort_values("eval_episode").head(2)
    assert [e["seed"] for e in side["episodes"]] == list(ev.env_seed)
    np.testing.assert_allclose([e["return"] for e in side["episodes"]], ev["return"], atol=1e-9)

    # export: the TorchScript actor is the stored one
    assert cli.main(["export", str(results), "--trial", best, "--out", str(tmp_path / "t")]) == 0
    actor = torch.jit.load(str(tmp_path / "t" / "actor.pt"))
    theta = np.asarray(agent["actor"], float)
    low, high = np.asarray(agent["action_low"]), np.asarray(agent["action_high"])
    obs = np.random.default_rng(0).normal(size=(64, agent["obs_dim"]))
    want = np.array([kernels.act(theta, o, agent["actor_hidden"], low, high) for o in obs])
    with torch.no_grad():
        got = actor(torch.as_tensor(obs)).numpy()
    assert np.abs(got - want).max() <= 1e-6
    assert (tmp_path / "t" / "amr.pt").exists()
