"""An evolved genome and its beta, from an `amr-ray export` directory or a results store.

Neither torch nor any RL library is needed here: the 25 floats are in the export's
meta.json (written by `amr_ray.export.torch_modules.export_agent`) and in the `genome` column
of the store's `trials/` table, with beta in its population's config (the run's plan,
results/plan.py).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from amr_ray.export.source import SourceError, open_results, resolve_trial, run_settings
from amr_ray.learner.amr import check_genome

EXPORT_META = "meta.json"  # torch_modules.META, named here so that torch is not imported


@dataclass(frozen=True)
class StoredGenome:
    """An evolved AMR genome with the beta it was evolved with."""

    genome: np.ndarray  # 25 floats: W1 (4x4, row = hidden unit) | b1 | W2 | b2
    beta: float
    # the run's agent.reward_scale: the genome was evolved on features of reward_scale * r
    reward_scale: float = 1.0
    trial_id: str | None = None
    env_id: str | None = None
    # The discount of the run that evolved it (information: an SB3 model's TD error uses
    # the model's own gamma, which its critic was trained with).
    gamma: float | None = None

    def buffer_kwargs(self) -> dict[str, Any]:
        """`replay_buffer_kwargs` for `amr_ray.integrations.sb3.AMRReplayBuffer`."""
        return {
            "genome": self.genome.tolist(),
            "beta": self.beta,
            "reward_scale": self.reward_scale,
        }


def load_genome(source: str | Path, trial: str = "best") -> StoredGenome:
    """The genome of `trial` ('best': the best ok AMR trial; or an id such as g002-amr-01) in
    the results store at `source` (`<storage>/<name>/results`, a path or URI), or the genome
    of the `amr-ray export` directory `source` (then `trial` is ignored: an export holds one).

    SourceError (a ValueError, one line) when there is no such store, trial or genome.
    """
    meta = Path(str(source)) / EXPORT_META
    if meta.is_file():
        return _from_export(meta)
    res = open_results(str(source))
    try:
        row = resolve_trial(res, trial)
        settings = run_settings(res)
    finally:
        res.close()
    tid = str(row["trial_id"])
    genome = row.get("genome")
    if genome is None or (not isinstance(genome, list | np.ndarray)):
        raise SourceError(f"trial {tid} is a {row.get('arm')} trial: it has no genome")
    # the trial's population's settings (a study's population may set its own beta)
    pop = settings.population(row)
    own = pop.config if pop is not None else settings.config
    beta = (own.get("amr") or {}).get("beta", 1.0)
    scale = (own.get("agent") or {}).get("reward_scale", 1.0)
    return StoredGenome(
        genome=_genome(genome, f"trial {tid}"),
        beta=float(beta),
        reward_scale=float(scale),
        trial_id=tid,
        env_id=row.get("env_id") or settings.env_id,
        gamma=settings.gamma,
    )


def _from_export(meta: Path) -> StoredGenome:
    try:
        info = json.loads(meta.read_text())
    except ValueError as e:
        raise SourceError(f"{meta}: not JSON ({e})") from None
    if info.get("genome") is None:
        raise SourceError(f"{meta}: a {info.get('arm')} export has no genome")
    return StoredGenome(
        genome=_genome(info["genome"], str(meta)),
        beta=float(info.get("beta", 1.0)),
        reward_scale=float(info.get("reward_scale", 1.0)),  # exports before it: 1, the default
        trial_id=info.get("trial_id"),
        env_id=info.get("env_id"),
        gamma=None if info.get("gamma") is None else float(info["gamma"]),
    )


def _genome(values: Any, where: str) -> np.ndarray:
    try:
        return check_genome(np.asarray(values, dtype=np.float64).reshape(-1))
    except ValueError as e:
        raise SourceError(f"{where}: {e}") from None
