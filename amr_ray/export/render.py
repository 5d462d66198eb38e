"""`amr-ray render RESULTS --trial ID|best [--episodes N] [--out FILE]`: a video of a final policy.

The trial's final actor (its `agents/` row) acts without noise, mu(s) exactly as the learner
computes it (`kernels.act`), in the run's environment with the run's episode cap; MuJoCo
renders offscreen on the CPU (`MUJOCO_GL=egl` unless set; `osmesa` where only libOSMesa is
there). Each frame carries the trial, episode, step and running return; the finished
episodes' returns are also written beside the video (`<FILE>.json`). MP4 (H.264, via
imageio-ffmpeg's bundled ffmpeg) or GIF, by the file's extension.

Episode k is evaluation episode k: the run's evaluation env seeds (`evaluate.eval_seeds` of
the experiment seed, >= 2**31, never a training seed) and a = clip(mu(s), low, high) as the
evaluation runs it, so a rendered return equals the stored final evaluation's return for that
episode. Frames: one after each reset and one after each step.
"""

from __future__ import annotations

import argparse
import ctypes.util
import json
import os
import sys
import uuid
import warnings
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

DEFAULT_WIDTH = 480
DEFAULT_HEIGHT = 352  # multiples of 16: H.264 macro blocks, no rescaling
DEFAULT_EPISODES = 1
FORMATS = (".mp4", ".gif")
BAR = 22  # pixels of the caption bar on top of each frame


def configure_gl() -> str:
    """MUJOCO_GL for offscreen CPU rendering (set before mujoco is imported), unless set."""
    if "MUJOCO_GL" not in os.environ:
        egl = ctypes.util.find_library("EGL")
        osmesa = ctypes.util.find_library("OSMesa")
        os.environ["MUJOCO_GL"] = "egl" if egl or not osmesa else "osmesa"
    if os.environ["MUJOCO_GL"] == "osmesa":
        os.environ.setdefault("PYOPENGL_PLATFORM", "osmesa")
    elif os.environ["MUJOCO_GL"] == "egl":
        os.environ.setdefault("PYOPENGL_PLATFORM", "egl")
    return os.environ["MUJOCO_GL"]


def episode_seeds(experiment_seed: int, n: int) -> list[int]:
    """The env seeds of n rendered episodes: the run's evaluation seeds (all >= 2**31)."""
    from amr_ray.learner.evaluate import eval_seeds

    return eval_seeds(int(experiment_seed), n)


@dataclass
class RenderedEpisode:
    seed: int
    ret: float
    steps: int
    terminated: bool

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["return"] = d.pop("ret")
        return d


@dataclass
class Rendered:
    path: str
    frames: int
    fps: float
    width: int
    height: int
    episodes: list[RenderedEpisode] = field(default_factory=list)
    meta: dict[str, Any] = field(default_factory=dict)

    @property
    def mean_return(self) -> float:
        return float(np.mean([e.ret for e in self.episodes])) if self.episodes else float("nan")

    def to_dict(self) -> dict[str, Any]:
        return {
            "path": self.path,
            "frames": self.frames,
            "fps": self.fps,
            "width": self.width,
            "height": self.height,
            "mean_return": self.mean_return,
            "episodes": [e.to_dict() for e in self.episodes],
            **self.meta,
        }


def sidecar(path: str | Path) -> Path:
    return Path(f"{path}.json")


def read_sidecar(path: str | Path) -> dict[str, Any] | None:
    try:
        return json.loads(sidecar(path).read_text())
    except (OSError, ValueError):
        return None


# -- frames ------------------------------------------------------------------------------------
def _make_env(env_id: str, limit: int | None, width: int, height: int) -> Any:
    configure_gl()
    import gymnasium as gym

    spec = gym.spec(env_id)
    caps = [x for x in (spec.max_episode_steps, limit) if x]
    kw: dict[str, Any] = {"render_mode": "rgb_array", "disable_env_checker": True}
    if caps:
        kw["max_episode_steps"] = min(caps)
    try:
        env = gym.make(env_id, width=width, height=height, **kw)
    except TypeError:  # not a MuJoCo env: no width/height
        return gym.make(env_id, **kw)
    if _has_camera(env, "track"):
        # gymnasium 1.4 renders MuJoCo envs with a free camera unless one is named: the
        # model's tracking camera keeps a walker (HalfCheetah, Ant, Swimmer) in the picture
        env.close()
        env = gym.make(env_id, width=width, height=height, camera_name="track", **kw)
    return env


def _has_camera(env: Any, name: str) -> bool:
    try:
        import mujoco

        model = env.unwrapped.model
        return mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, name) != -1
    except (AttributeError, ImportError, TypeError):
        return False


def _plain_scene(env: Any) -> None:
    """No shadows or reflections: 3-4x faster software rendering (measured on HalfCheetah)."""
    try:
        import mujoco

        viewer = env.unwrapped.mujoco_renderer._get_viewer("rgb_array")
        viewer.scn.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = 0
        viewer.scn.flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = 0
    except (AttributeError, ImportError, TypeError):  # not a MuJoCo env, or another gymnasium
        pass


class _Caption:
    def __init__(self, width: int) -> None:
        from PIL import ImageFont

        try:
            self.font = ImageFont.load_default(size=14)
        except TypeError:  # Pillow < 10.1
            self.font = ImageFont.load_default()
        self.width = width

    def __call__(self, frame: np.ndarray, text: str) -> np.ndarray:
        from PIL import Image, ImageDraw

        h, w = frame.shape[:2]
        img = Image.new("RGB", (w, h + BAR), (24, 24, 24))
        img.paste(Image.fromarray(np.ascontiguousarray(frame[..., :3])), (0, BAR))
        ImageDraw.Draw(img).text((6, 3), text, fill=(255, 255, 255), font=self.font)
        return np.asarray(img)


def policy_frames(
    agent: Mapping[str, Any],
    env_id: str,
    seeds: Sequence[int],
    *,
    max_episode_steps: int | None = None,
    width: int = DEFAULT_WIDTH,
    height: int = DEFAULT_HEIGHT,
    label: str = "",
    episodes_out: list[RenderedEpisode] | None = None,
    shadows: bool = False,
) -> Iterator[np.ndarray]:
    """Frames (uint8, (height, width, 3); the caption bar included) of the agent's noise-free
    policy over one episode per seed; each finished episode is appended to `episodes_out`."""
    from amr_ray.export.agent import check_agent
    from amr_ray.learner import kernels

    a = check_agent(agent)
    theta, low, high, hidden = a["actor"], a["action_low"], a["action_high"], a["actor_hidden"]
    zero = np.zeros(low.shape[0])  # no exploration noise: exactly the evaluation's policy
    env = _make_env(env_id, max_episode_steps, width, height - BAR)
    if not shadows:
        _plain_scene(env)
    caption = _Caption(width)
    n = len(seeds)
    try:
        for k, seed in enumerate(seeds):
            obs, _ = env.reset(seed=int(seed))
            s = np.asarray(obs, dtype=theta.dtype).ravel()
            if s.shape[0] != a["obs_dim"]:
                raise ValueError(f"{env_id} has {s.shape[0]} observations, the actor expects "
                                 f"{a['obs_dim']}")  # fmt: skip
            ret, steps, terminated = 0.0, 0, False
            head = f"{label}  episode {k + 1}/{n}" if label else f"episode {k + 1}/{n}"
            yield caption(env.render(), f"{head}  step 0  return {ret:.2f}")
            while True:
                act = kernels.explore(theta, s, zero, hidden, low, high)
                obs, r, terminated, truncated, _ = env.step(act)
                ret += float(r)
                steps += 1
                s = np.asarray(obs, dtype=theta.dtype).ravel()
                done = terminated or truncated
                tail = "  (final)" if done else ""
                yield caption(env.render(), f"{head}  step {steps}  return {ret:.2f}{tail}")
                if done:
                    break
            if episodes_out is not None:
                episodes_out.append(RenderedEpisode(int(seed), ret, steps, bool(terminated)))
    finally:
        env.close()


def rendering_problem(env_id: str) -> str | None:
    """Why `env_id` cannot be rendered in this process (one line), or None.

    One tiny frame is rendered to find out, before anything is written: an invalid or
    unusable MUJOCO_GL (no EGL/OSMesa, glfw without a display) or a missing extra (pygame for
    the classic-control envs) fail here, in gymnasium's or MuJoCo's words."""
    try:
        with warnings.catch_warnings():  # glfw warns once per failed call: the error says it
            warnings.simplefilter("ignore")
            env = _make_env(env_id, 1, 64, 64)
            try:
                env.reset(seed=0)
                env.render()
            finally:
                env.close()
    except Exception as e:  # whatever the GL stack or a missing extra raises
        first = (str(e).strip().splitlines() or [""])[0]
        return f"cannot render {env_id} here ({type(e).__name__}: {first})"[:400]
    return None


# -- files -------------------------------------------------------------------------------------
def _temp_beside(path: Path) -> Path:
    return path.with_name(f".{path.stem}.tmp-{uuid.uuid4().hex}{path.suffix}")


def write_video(path: str | Path, frames: Iterator[np.ndarray], fps: float) -> int:
    """Write frames to an MP4 (H.264, yuv420p) or GIF at `path`, atomically; frame count."""
    import imageio.v2 as imageio

    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in FORMATS:
        raise ValueError(f"--out: a video is .mp4 or .gif, got {path.name!r}")
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = _temp_beside(path)
    n = 0
    try:
        if suffix == ".mp4":
            w = imageio.get_writer(
                tmp, format="FFMPEG", mode="I", fps=fps, codec="libx264",
                pixelformat="yuv420p", macro_block_size=16, ffmpeg_log_level="error",
                output_params=["-movflags", "+faststart"],
            )  # fmt: skip
            with w:
                for f in frames:
                    w.append_data(f)
                    n += 1
        else:
            import imageio.v3 as iio

            stack = list(frames)
            n = len(stack)
            if n:
                iio.imwrite(tmp, np.stack(stack), extension=".gif", duration=1000.0 / fps, loop=0)
        if n == 0:
            raise ValueError("no frames to write")
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)
    return n


def render_agent(
    agent: Mapping[str, Any],
    out: str | Path,
    *,
    env_id: str | None = None,
    seeds: Sequence[int],
    max_episode_steps: int | None = None,
    width: int = DEFAULT_WIDTH,
    height: int = DEFAULT_HEIGHT,
    fps: float | None = None,
    label: str | None = None,
    meta: Mapping[str, Any] | None = None,
    shadows: bool = False,
) -> Rendered:
    """Render the agent's policy over one episode per seed into `out` and `<out>.json`."""
    env_id = env_id or agent.get("env_id")
    if not env_id:
        raise ValueError("render: no env id (the agent record has none)")
    if width % 16 or height % 16 or width < 64 or height < 64:
        raise ValueError("--width/--height: multiples of 16, at least 64")
    if fps is None:
        fps = _env_fps(env_id)
    if label is None:
        tid, arm = agent.get("trial_id"), agent.get("arm")
        label = " ".join(str(x) for x in (tid, f"({arm})" if arm else None) if x)
    done: list[RenderedEpisode] = []
    frames = policy_frames(
        agent, env_id, seeds, max_episode_steps=max_episode_steps,
        width=width, height=height, label=label, episodes_out=done, shadows=shadows,
    )  # fmt: skip
    n = write_video(out, frames, fps)
    res = Rendered(
        path=str(out), frames=n, fps=fps, width=width, height=height, episodes=done,
        meta={
            "env_id": env_id,
            "max_episode_steps": max_episode_steps,
            **{k: agent.get(k) for k in ("run_id", "trial_id", "generation", "member", "arm")},
            **dict(meta or {}),
        },
    )  # fmt: skip
    sc = sidecar(out)
    tmp = _temp_beside(sc)
    tmp.write_text(json.dumps(res.to_dict(), indent=2, default=_plain) + "\n")
    os.replace(tmp, sc)
    return res


def _plain(o: Any) -> Any:
    if isinstance(o, np.generic):
        return o.item()
    raise TypeError(type(o).__name__)


def _env_fps(env_id: str) -> float:
    """The env's own render_fps (MuJoCo: 1 / its control step), 30 if it has none."""
    import gymnasium as gym

    try:
        env = gym.make(env_id, disable_env_checker=True)
    except Exception:
        return 30.0
    try:
        fps = env.metadata.get("render_fps")
    finally:
        env.close()
    return float(fps) if fps else 30.0


# -- command -----------------------------------------------------------------------------------
def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("results", metavar="RESULTS", help="a run's results dir")
    parser.add_argument("--trial", default="best", help="trial id (g003-amr-07) or 'best'")
    parser.add_argument(
        "--episodes", type=int, default=DEFAULT_EPISODES, help="episodes to show (default 1)"
    )
    parser.add_argument("--out", help="video file, .mp4 or .gif (default <run>-<trial>.mp4)")
    parser.add_argument("--width", type=int, default=DEFAULT_WIDTH)
    parser.add_argument("--height", type=int, default=DEFAULT_HEIGHT)
    parser.add_argument("--fps", type=float, help="frames per second (default: the env's)")
    parser.add_argument(
        "--max-steps", type=int, help="cap each episode at this many steps (default: the run's)"
    )
    parser.add_argument(
        "--shadows", action="store_true", help="shadows and reflections (3-4x slower on CPU)"
    )


def run(args: argparse.Namespace) -> int:
    from amr_ray.export.source import SourceError, trial_agent
    from amr_ray.outputs import out_problem

    def fail(msg: str) -> int:
        print(f"amr-ray render: {msg}", file=sys.stderr)
        return 2

    if args.episodes < 1:
        return fail("--episodes must be >= 1")
    if args.max_steps is not None and args.max_steps < 1:
        return fail("--max-steps must be >= 1")
    if args.fps is not None and not args.fps > 0:
        return fail("--fps must be > 0")
    if args.out and Path(args.out).suffix.lower() not in FORMATS:
        return fail(f"--out: a video is .mp4 or .gif, got {args.out!r}")
    problem = args.out and out_problem(args.out, directory=False)
    if problem:
        return fail(problem)
    try:
        row, agent, settings = trial_agent(args.results, args.trial)
    except SourceError as e:
        return fail(str(e))
    tid = str(row["trial_id"])
    out = Path(args.out or f"{settings.name}-{tid}.mp4")
    caps = [x for x in (settings.max_episode_steps, args.max_steps) if x]
    env_id = agent.get("env_id") or settings.env_id
    problem = rendering_problem(env_id)
    if problem:
        return fail(problem)
    try:
        res = render_agent(
            agent, out, env_id=env_id,
            seeds=episode_seeds(settings.seed, args.episodes),
            max_episode_steps=min(caps) if caps else None,
            width=args.width, height=args.height, fps=args.fps, shadows=args.shadows,
            meta={"results": args.results, "fitness": row.get("fitness")},
        )  # fmt: skip
    except ValueError as e:
        return fail(str(e))
    rets = ", ".join(f"{e.ret:.2f}" for e in res.episodes)
    print(
        f"amr-ray render: {tid} -> {out} ({res.frames} frames at {res.fps:g} fps; "
        f"episode returns {rets}; mean {res.mean_return:.2f}; details in {sidecar(out)})"
    )
    return 0
