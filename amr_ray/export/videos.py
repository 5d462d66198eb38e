"""The dashboard's agent videos: rendered on demand, cached next to the results.

A run's results are `<storage>/<name>/results`; its videos go to `<storage>/<name>/videos/`
(a results dir not named `results`: `<dir>-videos` beside it), never into the results tables.
Object-store results (s3://, gs://) cache their videos locally under
`$XDG_CACHE_HOME/amr-ray/videos/<hash of the URI>/`. `AMR_RAY_VIDEO_DIR` overrides both.
A video is `<trial>-<run_id>-e<episodes>-<w>x<h>.mp4` with its `.json` sidecar (returns);
written under a temp name and renamed, so a reader never sees half a file.

Every video of a run uses the same env seeds (from the experiment seed), so an AMR agent and
its same-seed baseline face the same episodes side by side.
"""

from __future__ import annotations

import hashlib
import os
import threading
from collections import defaultdict
from pathlib import Path
from typing import Any

from amr_ray.results.store import Store

DASHBOARD_EPISODES = 1
DASHBOARD_WIDTH = 480
DASHBOARD_HEIGHT = 352

_locks: defaultdict[str, threading.Lock] = defaultdict(threading.Lock)
_locks_guard = threading.Lock()


def video_dir(results_uri: str) -> Path:
    override = os.environ.get("AMR_RAY_VIDEO_DIR")
    if override:
        return Path(override).expanduser()
    if "://" in results_uri and not results_uri.startswith("file://"):
        cache = Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache")
        return cache / "amr-ray" / "videos" / hashlib.sha1(results_uri.encode()).hexdigest()[:16]
    p = Path(results_uri.removeprefix("file://")).expanduser().resolve()
    return p.parent / "videos" if p.name == "results" else p.parent / f"{p.name}-videos"


def video_file(
    results_uri: str,
    trial_id: str,
    run_id: str | None,
    *,
    episodes: int = DASHBOARD_EPISODES,
    width: int = DASHBOARD_WIDTH,
    height: int = DASHBOARD_HEIGHT,
) -> Path:
    name = f"{trial_id}-{run_id or 'run'}-e{episodes}-{width}x{height}.mp4"
    return video_dir(results_uri) / name


def cached(path: Path) -> dict[str, Any] | None:
    """The sidecar of a finished video at `path`, or None if it is not (yet) there."""
    from amr_ray.export.render import read_sidecar

    if not path.is_file():
        return None
    return read_sidecar(path)


def stored_agents(results_uri: str) -> set[str]:
    """Trial ids with an `agents/` file (one listing, no reads; a failed trial's row may
    still hold no actor, which rendering then reports)."""
    files = Store.open(results_uri).list_files("agents", ".parquet")
    return {f.rsplit("/", 1)[-1].removesuffix(".parquet") for f in files}


def ensure_video(
    results_uri: str,
    trial_id: str,
    run_id: str | None,
    *,
    episodes: int = DASHBOARD_EPISODES,
    width: int = DASHBOARD_WIDTH,
    height: int = DASHBOARD_HEIGHT,
) -> tuple[Path, dict[str, Any]]:
    """The video of `trial_id`, rendered now unless cached. Raises SourceError or ValueError
    (no stored actor, rendering failed) with a one-line message."""
    path = video_file(results_uri, trial_id, run_id, episodes=episodes, width=width, height=height)
    with _locks_guard:
        lock = _locks[str(path)]
    with lock:  # one render per video at a time in this process; the rename is atomic
        meta = cached(path)
        if meta is not None:
            return path, meta
        from amr_ray.export.render import episode_seeds, render_agent
        from amr_ray.export.source import trial_agent

        row, agent, settings = trial_agent(results_uri, trial_id)
        res = render_agent(
            agent, path, env_id=agent.get("env_id") or settings.env_id,
            seeds=episode_seeds(settings.seed, episodes),
            max_episode_steps=settings.max_episode_steps,
            width=width, height=height,
            meta={"results": results_uri, "fitness": row.get("fitness"), "seed": row.get("seed")},
        )  # fmt: skip
        return path, res.to_dict()
