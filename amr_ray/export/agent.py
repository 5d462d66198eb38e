"""A trial's final agent as a plain dict: the `agents/` row of the results store.

Keys (docs/contracts.md, `agents/generation=N/<key>.parquet`): obs_dim, act_dim,
actor_hidden, action_low, action_high, actor (the flat actor vector in
`amr_ray.learner.kernels`' layout: W1 (obs, hidden) | b1 | W2 (hidden, act) | b2), genome
(25 floats, None for a baseline), beta; and the ids run_id, trial_id, generation, member, arm,
env_id. This module is pure (numpy only): it checks such a dict and splits the actor vector.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np

from amr_ray.config import PRECISIONS
from amr_ray.learner.amr import GENOME_SIZE

REQUIRED = ("obs_dim", "act_dim", "actor_hidden", "action_low", "action_high", "actor")


def actor_size(obs_dim: int, hidden: int, act_dim: int) -> int:
    return obs_dim * hidden + hidden + hidden * act_dim + act_dim


def check_agent(agent: Mapping[str, Any]) -> dict[str, Any]:
    """A validated copy with numpy arrays; ValueError with one line naming the field."""
    missing = [k for k in REQUIRED if agent.get(k) is None]
    if missing:
        raise ValueError(f"agent record: missing {', '.join(missing)}")
    out = dict(agent)
    for k in ("obs_dim", "act_dim", "actor_hidden"):
        v = int(agent[k])
        if v <= 0:
            raise ValueError(f"agent record: {k} must be > 0, got {v}")
        out[k] = v
    n_in, hid, n_out = out["obs_dim"], out["actor_hidden"], out["act_dim"]
    # the learner's precision (run.json's agent.precision, float64 for older runs): the
    # actor and its bounds in that dtype act exactly as the learner's evaluations did
    precision = agent.get("precision") or "float64"
    if precision not in PRECISIONS:
        raise ValueError(f"agent record: precision must be float32 or float64, got {precision!r}")
    out["precision"] = precision
    dtype = np.dtype(precision)
    for k in ("action_low", "action_high"):
        a = np.asarray(agent[k], dtype=dtype).reshape(-1)
        if a.shape != (n_out,) or not np.all(np.isfinite(a)):
            raise ValueError(f"agent record: {k} must be {n_out} finite floats")
        out[k] = a
    if not np.all(out["action_low"] < out["action_high"]):
        raise ValueError("agent record: action_low must be < action_high")
    theta = np.ascontiguousarray(agent["actor"], dtype=dtype).reshape(-1)
    want = actor_size(n_in, hid, n_out)
    if theta.shape != (want,):
        raise ValueError(f"agent record: actor must have {want} floats, got {theta.size}")
    if not np.all(np.isfinite(theta)):
        raise ValueError("agent record: actor has non-finite parameters")
    out["actor"] = theta
    genome = agent.get("genome")
    if genome is not None:
        g = np.asarray(genome, dtype=np.float64).reshape(-1)
        if g.shape != (GENOME_SIZE,) or not np.all(np.isfinite(g)):
            raise ValueError(f"agent record: genome must be {GENOME_SIZE} finite floats")
        out["genome"] = g
    beta = agent.get("beta")
    out["beta"] = 1.0 if beta is None or beta != beta else float(beta)  # null/NaN: default
    return out


def actor_layers(agent: Mapping[str, Any]) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(W1 (obs, hidden), b1, W2 (hidden, act), b2) of the actor, as `kernels.unpack`."""
    a = check_agent(agent)
    n_in, hid, n_out = a["obs_dim"], a["actor_hidden"], a["act_dim"]
    theta = a["actor"]
    o1 = n_in * hid
    o2 = o1 + hid
    o3 = o2 + hid * n_out
    return (
        theta[:o1].reshape(n_in, hid),
        theta[o1:o2],
        theta[o2:o3].reshape(hid, n_out),
        theta[o3 : o3 + n_out],
    )


def agent_from_learner(run: Any, **ids: Any) -> dict[str, Any]:
    """The agent record of a live `AgentRun` (what a trial stores), plus `ids`."""
    agent = run.agent
    return {
        "env_id": run.env_id,
        "obs_dim": int(agent.replay.obs.shape[1]),
        "act_dim": int(agent.low.shape[0]),
        "actor_hidden": int(run.cfg.actor_hidden),
        "action_low": agent.low.tolist(),
        "action_high": agent.high.tolist(),
        "actor": agent.actor.tolist(),
        "genome": None if agent.genome is None else agent.genome.tolist(),
        "beta": float(agent.beta),
        "precision": run.cfg.precision,
        **ids,
    }
