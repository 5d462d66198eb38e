"""The exploration noise schedule (SPEC §1, §3b): one owner for what sigma a step uses.

Pure arithmetic on the config: the learner (`ddpg.py`) draws with it and the room check
(`analysis/room.py`) replays it to compute the noise ceiling.
"""

from __future__ import annotations

from amr_ray.config import AgentConfig


def noise_sigma(cfg: AgentConfig, episode: int, updates: int = 0) -> float:
    """Exploration noise sigma at a step of `episode`, after `updates` gradient updates.

    linear_episode (the paper's text): linear from noise_start (first episode) to noise_end
    (last), constant within an episode. exponential_update (the tutorial's `var *= .9995`
    after each learning step): noise_start * noise_decay**updates, floored at noise_end;
    updates only begin once replay holds learning_starts transitions.
    """
    if cfg.noise_schedule == "exponential_update":
        return max(cfg.noise_end, cfg.noise_start * cfg.noise_decay**updates)
    if cfg.episodes == 1:
        return cfg.noise_start
    frac = episode / (cfg.episodes - 1)
    return cfg.noise_start + (cfg.noise_end - cfg.noise_start) * frac
