"""`amr-ray render` and `amr-ray export` on a briefly trained real Reacher agent: the video
decodes, has the expected frames, shows motion and the return; the commands read the store."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).parent))

from _agents import actor_of, agent_record, trained_run
from _results_data import write_run

from amr_ray import cli
from amr_ray.export import render
from amr_ray.learner import kernels
from amr_ray.learner.ddpg import make_env

imageio = pytest.importorskip("imageio.v2")

W, H = 160, 128  # small frames keep the test fast


@pytest.fixture(scope="module")
def run():
    return trained_run()


def _decode(path: Path) -> list[np.ndarray]:
    with imageio.get_reader(str(path)) as r:
        return [np.asarray(f) for f in r]


def _noise_free_returns(run, seeds: list[int], limit: int) -> list[float]:
    """The policy's returns without rendering, straight from the learner's act()."""
    agent = run.agent
    env = make_env(run.env_id, run.cfg.model_copy(update={"max_episode_steps": limit}))
    out = []
    for seed in seeds:
        obs, _ = env.reset(seed=seed)
        ret = 0.0
        while True:
            a = kernels.act(agent.actor, np.asarray(obs, float).ravel(), run.cfg.actor_hidden,
                            agent.low, agent.high)  # fmt: skip
            obs, r, term, trunc, _ = env.step(a)
            ret += float(r)
            if term or trunc:
                break
        out.append(ret)
    env.close()
    return out


@pytest.mark.parametrize("ext", [".mp4", ".gif"])
def test_rendered_video_of_a_trained_agent(run, tmp_path: Path, ext: str) -> None:
    rec = agent_record(run, trial_id="g000-amr-00", arm="amr")
    seeds = render.episode_seeds(0, 2)
    assert all(s >= 2**31 for s in seeds) and len(set(seeds)) == 2
    out = tmp_path / f"agent{ext}"
    res = render.render_agent(rec, out, seeds=seeds, max_episode_steps=12, width=W, height=H)
    # one frame after each reset and one per step
    assert [e.steps for e in res.episodes] == [12, 12]
    assert res.frames == 2 * (12 + 1)
    frames = _decode(out)
    assert len(frames) == res.frames
    assert frames[0].shape[:2] == (H, W)
    f = np.stack(frames).astype(float)
    scene = f[:, render.BAR :]
    assert scene.std() > 5.0  # not a blank image
    diffs = np.abs(np.diff(scene, axis=0)).mean(axis=(1, 2, 3))
    assert (diffs > 0.05).mean() > 0.8, diffs  # it moves: not a frozen image
    bar = f[:, : render.BAR]
    assert (bar > 200).any(axis=(1, 2, 3)).all()  # the caption (white text) on every frame
    assert not np.array_equal(bar[1], bar[-1])  # ... and it changes (step, return)
    # the returns beside the video are the policy's true noise-free returns
    side = json.loads(render.sidecar(out).read_text())
    want = _noise_free_returns(run, seeds, 12)
    assert [e["return"] for e in side["episodes"]] == pytest.approx(want, abs=1e-9)
    assert side["frames"] == res.frames and side["trial_id"] == "g000-amr-00"
    assert [p.name for p in tmp_path.iterdir() if p.name.startswith(".")] == []


def test_write_video_refuses_other_formats(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match=r"\.mp4 or \.gif"):
        render.write_video(tmp_path / "x.avi", iter([np.zeros((64, 64, 3), np.uint8)]), 10)


@pytest.fixture(scope="module")
def store(run, tmp_path_factory: pytest.TempPathFactory) -> str:
    """A run's store written by the real writer, the trials' final actors in agents/."""
    root = tmp_path_factory.mktemp("store")
    w = write_run(str(root), generations=1, population=2, baseline=1, episodes=3,
                  actor_of=actor_of(run, without=("g000-amr-00",)))  # fmt: skip
    return w.results  # g000-amr-00 has no stored actor


def test_render_command_best(store: str, tmp_path: Path, capsys) -> None:
    out = tmp_path / "best.mp4"
    argv = ["render", store, "--trial", "best", "--out", str(out), "--episodes", "2",
            "--max-steps", "5", "--width", str(W), "--height", str(H)]  # fmt: skip
    assert cli.main(argv) == 0
    msg = capsys.readouterr().out
    assert "g000-amr-01" in msg and "12 frames" in msg  # best = member 1 (fitness grows with j)
    assert len(_decode(out)) == 12
    side = json.loads(render.sidecar(out).read_text())
    assert side["trial_id"] == "g000-amr-01" and len(side["episodes"]) == 2


def test_export_command(store: str, tmp_path: Path, capsys) -> None:
    torch = pytest.importorskip("torch")
    assert cli.main(["export", store, "--trial", "best", "--out", str(tmp_path / "e")]) == 0
    assert "g000-amr-01" in capsys.readouterr().out
    meta = json.loads((tmp_path / "e" / "meta.json").read_text())
    assert meta["trial_id"] == "g000-amr-01" and meta["arm"] == "amr"
    assert meta["gamma"] == 0.9 and meta["env_id"] == "Reacher-v5"
    actor = torch.jit.load(str(tmp_path / "e" / "actor.pt"))
    assert actor.obs_dim == meta["obs_dim"]
    assert (
        cli.main(["export", store, "--trial", "g000-baseline-00", "--out", str(tmp_path / "b")])
        == 0
    )
    assert not (tmp_path / "b" / "amr.pt").exists() and (tmp_path / "b" / "actor.pt").exists()


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--trial", "g009-amr-00"], "no trial 'g009-amr-00'"),
        (["--trial", "g000-amr-00"], "no stored final actor"),
    ],
)
@pytest.mark.parametrize("command", ["export", "render"])
def test_commands_explain_missing_trials(
    store: str, tmp_path: Path, capsys, command: str, argv: list[str], message: str
) -> None:
    out = ["--out", str(tmp_path / ("x.mp4" if command == "render" else "x"))]
    assert cli.main([command, store, *argv, *out]) == 2
    err = capsys.readouterr().err
    assert message in err and len(err.strip().splitlines()) == 1
    assert list(tmp_path.iterdir()) == []


def test_commands_on_a_missing_store(tmp_path: Path, capsys) -> None:
    assert cli.main(["render", str(tmp_path / "nope")]) == 2
    assert "no trial results" in capsys.readouterr().err


def test_docs_example(run, store: str, tmp_path: Path) -> None:
    """docs/export.md's code blocks, run as written against a real export, in a fresh
    process; the actor's return there is the learner's noise-free return."""
    import re
    import subprocess

    pytest.importorskip("torch")
    doc = (Path(__file__).resolve().parents[1] / "docs" / "export.md").read_text()
    blocks = re.findall(r"```python\n(.*?)```", doc, flags=re.S)
    assert len(blocks) == 2
    assert cli.main(["export", store, "--trial", "best", "--out", str(tmp_path / "exported")]) == 0
    proc = subprocess.run(
        [sys.executable, "-c", "\n".join(blocks)], cwd=tmp_path, capture_output=True, text=True
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    lines = proc.stdout.strip().splitlines()
    ret = float(lines[0].removeprefix("return "))
    assert ret == pytest.approx(_noise_free_returns(run, [0], 50)[0], abs=1e-5)
    assert lines[1].startswith("augmented (32,) mean |r' - r|")
    assert float(lines[1].rsplit(" ", 1)[1]) > 0


def test_walkers_are_filmed_by_their_tracking_camera() -> None:
    """gymnasium 1.4 uses a free camera unless one is named, and a HalfCheetah runs out of
    the picture; render names the model's tracking camera where there is one."""
    env = render._make_env("HalfCheetah-v5", 5, 64, 64)
    try:
        assert env.unwrapped.mujoco_renderer.camera_id != -1
    finally:
        env.close()
    env = render._make_env("Reacher-v5", 5, 64, 64)  # no tracking camera: the default view
    try:
        assert env.unwrapped.mujoco_renderer.camera_id == -1
    finally:
        env.close()
