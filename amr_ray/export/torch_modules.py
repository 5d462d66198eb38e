"""A trial's final actor and its evolved AMR network as torch modules (`amr-ray export`).

- `Actor`: obs -> Linear -> ReLU -> Linear -> tanh, scaled to the action bounds; the
  observation size and the bounds are part of the module (constants and buffers), so the
  TorchScript file needs nothing but `torch.jit.load`. Same arithmetic as the learner's
  `kernels.actor_forward` (a Linear's weight is the learner's W.T).
- `AMR`: the 4-4-1 tanh network of SPEC §2 with its feature function
  x = [|delta|, r, H(s), H(s')] (H = entropy in nats of softmax of the raw observation),
  `td_error` (delta = r + gamma * (1 - terminated) * Q'(s', mu'(s')) - Q(s, a), the learner's
  definition: current critic, target actor and target critic) and `augment`
  (r' = r + beta * A(x)), so it drops into any torch DDPG/TD3 replay.

Parameters are float64 (the learner's precision, so actions match it exactly); inputs of any
float dtype are cast to it, and `.float()` turns a module to float32.
This module imports torch: only `amr-ray export` and its callers import it. (No
`from __future__ import annotations` here: TorchScript reads the annotations.)
"""

import json
import warnings
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from amr_ray.export.agent import actor_layers, check_agent
from amr_ray.learner.amr import N_FEATURES, N_HIDDEN, check_genome, genome_to_network

FORMAT_VERSION = 1
ACTOR_SCRIPT = "actor.pt"
ACTOR_STATE = "actor_state_dict.pt"
AMR_SCRIPT = "amr.pt"
AMR_STATE = "amr_state_dict.pt"
META = "meta.json"


def softmax_entropy(v: torch.Tensor) -> torch.Tensor:
    """H(softmax(v)) in nats over the last dimension: logsumexp(v) - sum softmax(v) * v."""
    return torch.logsumexp(v, dim=-1) - (torch.softmax(v, dim=-1) * v).sum(dim=-1)


def amr_features(
    delta: torch.Tensor, r: torch.Tensor, s: torch.Tensor, s2: torch.Tensor
) -> torch.Tensor:
    """x = [|delta|, r, H(s), H(s')] for a batch: delta, r (B,) or (B, 1); s, s2 (B, obs).

    Returns (B, 4) (a single transition: delta and r scalars, s and s2 (obs,) -> (4,)).
    """
    batch = s.shape[:-1]
    delta = delta.to(s.dtype).reshape(batch)
    r = r.to(s.dtype).reshape(batch)
    return torch.stack([delta.abs(), r, softmax_entropy(s), softmax_entropy(s2)], dim=-1)


class Actor(nn.Module):
    """mu(s) = low + (tanh(W2 relu(W1 s + b1) + b2) + 1) * (high - low) / 2."""

    obs_dim: torch.jit.Final[int]
    act_dim: torch.jit.Final[int]
    hidden: torch.jit.Final[int]

    def __init__(
        self,
        obs_dim: int,
        act_dim: int,
        hidden: int,
        action_low: Any,
        action_high: Any,
        dtype: torch.dtype = torch.float64,
    ) -> None:
        super().__init__()
        self.obs_dim = int(obs_dim)
        self.act_dim = int(act_dim)
        self.hidden = int(hidden)
        self.net = nn.Sequential(
            nn.Linear(self.obs_dim, self.hidden, dtype=dtype),
            nn.ReLU(),
            nn.Linear(self.hidden, self.act_dim, dtype=dtype),
            nn.Tanh(),
        )
        self.register_buffer("action_low", torch.as_tensor(action_low, dtype=dtype).reshape(-1))
        self.register_buffer("action_high", torch.as_tensor(action_high, dtype=dtype).reshape(-1))

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        """Actions for obs (..., obs_dim) -> (..., act_dim), deterministic (no noise)."""
        if obs.shape[-1] != self.obs_dim:
            raise ValueError(
                "Actor: observations must have size "
                + str(self.obs_dim)
                + " in the last dimension, got "
                + str(obs.shape[-1])
            )
        u = self.net(obs.to(self.action_low.dtype))
        return self.action_low + (u + 1.0) * (0.5 * (self.action_high - self.action_low))


class AMR(nn.Module):
    """The evolved 4-4-1 AMR network: A(x) = W2 . tanh(W1 x + b1) + b2, with its features."""

    beta: torch.jit.Final[float]
    gamma: torch.jit.Final[float]

    def __init__(
        self,
        genome: Any | None = None,
        beta: float = 1.0,
        gamma: float = 0.9,
        dtype: torch.dtype = torch.float64,
    ) -> None:
        super().__init__()
        self.beta = float(beta)
        self.gamma = float(gamma)
        self.hidden = nn.Linear(N_FEATURES, N_HIDDEN, dtype=dtype)
        self.out = nn.Linear(N_HIDDEN, 1, dtype=dtype)
        if genome is not None:
            w1, b1, w2, b2 = genome_to_network(check_genome(genome))
            with torch.no_grad():
                self.hidden.weight.copy_(torch.as_tensor(w1))  # row = hidden unit, as W1
                self.hidden.bias.copy_(torch.as_tensor(b1))
                self.out.weight.copy_(torch.as_tensor(w2).reshape(1, N_HIDDEN))
                self.out.bias.copy_(torch.as_tensor([float(b2)], dtype=torch.float64))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """A for features x (..., 4) -> (...)."""
        x = x.to(self.out.weight.dtype)
        return self.out(torch.tanh(self.hidden(x))).squeeze(-1)

    @torch.jit.export
    def features(
        self, delta: torch.Tensor, r: torch.Tensor, s: torch.Tensor, s2: torch.Tensor
    ) -> torch.Tensor:
        """x = [|delta|, r, H(s), H(s')] (see `amr_features`)."""
        return amr_features(delta, r, s, s2)

    @torch.jit.export
    def td_error(
        self, r: torch.Tensor, terminated: torch.Tensor, q: torch.Tensor, q_next: torch.Tensor
    ) -> torch.Tensor:
        """delta = r + gamma * (1 - terminated) * q_next - q, with q = Q(s, a) of the current
        critic and q_next = Q'(s', mu'(s')) of the target critic and target actor."""
        return r + self.gamma * (1.0 - terminated.to(r.dtype)) * q_next - q

    @torch.jit.export
    def augment(
        self, delta: torch.Tensor, r: torch.Tensor, s: torch.Tensor, s2: torch.Tensor
    ) -> torch.Tensor:
        """r' = r + beta * A([|delta|, r, H(s), H(s')]): the reward to store in replay."""
        a = self.forward(self.features(delta, r, s, s2))
        return r + self.beta * a.reshape(r.shape)


def actor_module(agent: Mapping[str, Any]) -> Actor:
    """The torch Actor of an agent record (see `amr_ray.export.agent`)."""
    a = check_agent(agent)
    w1, b1, w2, b2 = actor_layers(a)
    m = Actor(a["obs_dim"], a["act_dim"], a["actor_hidden"], a["action_low"], a["action_high"])
    with torch.no_grad():
        m.net[0].weight.copy_(torch.as_tensor(w1.T))
        m.net[0].bias.copy_(torch.as_tensor(b1))
        m.net[2].weight.copy_(torch.as_tensor(w2.T))
        m.net[2].bias.copy_(torch.as_tensor(b2))
    return m.eval()


def amr_module(genome: Any, beta: float = 1.0, gamma: float = 0.9) -> AMR:
    return AMR(genome, beta=beta, gamma=gamma).eval()


def amr_genome(module: AMR) -> np.ndarray:
    """The 25-float genome of an AMR module (inverse of `amr_module`)."""
    with torch.no_grad():
        parts = [
            module.hidden.weight.reshape(-1),
            module.hidden.bias,
            module.out.weight.reshape(-1),
            module.out.bias,
        ]
        return torch.cat([p.to(torch.float64) for p in parts]).numpy().copy()


def save_script(module: nn.Module, path: Path, extra: Mapping[str, str]) -> None:
    """Save the TorchScript of a module. torch 2.13 marks `torch.jit.script/save` deprecated in
    favour of torch.export, but TorchScript is what loads with plain `torch.jit.load`."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)
        torch.jit.save(torch.jit.script(module), str(path), _extra_files=dict(extra))


def _json(obj: Mapping[str, Any]) -> str:
    def default(o: Any) -> Any:
        if isinstance(o, np.ndarray):
            return o.tolist()
        if isinstance(o, np.generic):
            return o.item()
        raise TypeError(f"not JSON serialisable: {type(o).__name__}")

    return json.dumps(obj, indent=2, sort_keys=True, default=default)


def export_agent(
    agent: Mapping[str, Any],
    out_dir: str | Path,
    *,
    gamma: float = 0.9,
    meta: Mapping[str, Any] | None = None,
) -> dict[str, Path]:
    """Write an agent record's torch files into `out_dir`; returns {name: path}.

    actor.pt (TorchScript) and actor_state_dict.pt always; amr.pt and amr_state_dict.pt when
    the agent has a genome (AMR arm); meta.json describing all of them. The TorchScript files
    carry meta.json as an extra file too.
    """
    a = check_agent(agent)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    has_amr = a.get("genome") is not None
    info: dict[str, Any] = {
        "format_version": FORMAT_VERSION,
        **{k: a.get(k) for k in ("run_id", "trial_id", "generation", "member", "arm", "env_id")},
        "obs_dim": a["obs_dim"],
        "act_dim": a["act_dim"],
        "actor_hidden": a["actor_hidden"],
        "action_low": a["action_low"],
        "action_high": a["action_high"],
        "dtype": "float64",
        "genome": a.get("genome"),
        "beta": a["beta"],
        "gamma": float(gamma),
        "files": {
            "actor": ACTOR_SCRIPT,
            "actor_state_dict": ACTOR_STATE,
            **({"amr": AMR_SCRIPT, "amr_state_dict": AMR_STATE} if has_amr else {}),
        },
        **dict(meta or {}),
    }
    text = _json(info)
    extra = {META: text}
    paths: dict[str, Path] = {}
    actor = actor_module(a)
    torch.save(actor.state_dict(), out / ACTOR_STATE)
    save_script(actor, out / ACTOR_SCRIPT, extra)
    paths["actor"], paths["actor_state_dict"] = out / ACTOR_SCRIPT, out / ACTOR_STATE
    if has_amr:
        amr = amr_module(a["genome"], beta=a["beta"], gamma=gamma)
        torch.save(amr.state_dict(), out / AMR_STATE)
        save_script(amr, out / AMR_SCRIPT, extra)
        paths["amr"], paths["amr_state_dict"] = out / AMR_SCRIPT, out / AMR_STATE
    (out / META).write_text(text + "\n")
    paths["meta"] = out / META
    return paths
