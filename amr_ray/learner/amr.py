"""Augmented Memory Replay (SPEC §2): the transition features and the 4-4-1 AMR network.

features x = [|delta|, r, H(s), H(s')], H(v) = Shannon entropy (nats) of softmax(v);
A = W2 . tanh(W1 x + b1) + b2, and the reward stored in replay is r' = r + beta * A.
The genome is the network flattened: W1 (4x4, row = hidden unit) | b1 (4) | W2 (4) | b2 (1).
"""

from __future__ import annotations

import numpy as np

from amr_ray.learner.jit import entry, helper
from amr_ray.learner.kernels import _td_error

N_FEATURES = 4
N_HIDDEN = 4
GENOME_SIZE = N_HIDDEN * N_FEATURES + N_HIDDEN + N_HIDDEN + 1  # 25


@helper
def _softmax_entropy(v):
    m = v[0]
    for i in range(1, v.shape[0]):
        if v[i] > m:
            m = v[i]
    z = 0.0
    ev = 0.0
    for i in range(v.shape[0]):
        e = np.exp(v[i] - m)
        z += e
        ev += e * v[i]
    return np.log(z) + m - ev / z


@helper
def _augmentation(genome, features):
    k = N_HIDDEN * N_FEATURES
    out = genome[GENOME_SIZE - 1]  # b2
    for j in range(N_HIDDEN):  # row j of W1 (4x4) is hidden unit j
        pre = genome[k + j]  # b1[j]
        for i in range(N_FEATURES):
            pre += genome[j * N_FEATURES + i] * features[i]
        out += genome[k + N_HIDDEN + j] * np.tanh(pre)  # W2[j]
    return out


@helper
def _features(delta, r, s, s2):
    x = np.empty(N_FEATURES)
    x[0] = abs(delta)
    x[1] = r
    x[2] = _softmax_entropy(s)
    x[3] = _softmax_entropy(s2)
    return x


@entry
def softmax_entropy(v: np.ndarray) -> float:
    """H(softmax(v)) = logsumexp(v) - sum_i softmax(v)_i v_i, stable for any scale of v."""
    return _softmax_entropy(v)


@entry
def augmentation(genome: np.ndarray, features: np.ndarray) -> float:
    """A(x) = W2 . tanh(W1 x + b1) + b2 of the AMR network whose weights are `genome`."""
    return _augmentation(genome, features)


@entry
def features(delta: float, r: float, s: np.ndarray, s2: np.ndarray) -> np.ndarray:
    """x = [|delta|, r, H(s), H(s')]."""
    return _features(delta, r, s, s2)


@entry
def transition_augmentation(
    genome, actor_t, critic, critic_t, s, a, r, s2, terminated, ha, hc, low, high, gamma
):
    """A for one observed transition, its TD error taken with the current networks."""
    delta = _td_error(actor_t, critic, critic_t, s, a, r, s2, terminated, ha, hc, low, high, gamma)
    return _augmentation(genome, _features(delta, r, s, s2))


def genome_to_network(genome: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
    """(W1 (4, 4), b1 (4,), W2 (4,), b2) views of a 25-float genome."""
    g = check_genome(genome)
    k = N_HIDDEN * N_FEATURES
    return g[:k].reshape(N_HIDDEN, N_FEATURES), g[k : k + N_HIDDEN], g[k + N_HIDDEN : -1], g[-1]


def network_to_genome(w1: np.ndarray, b1: np.ndarray, w2: np.ndarray, b2: float) -> np.ndarray:
    return np.concatenate(
        [np.asarray(w1, float).reshape(-1), np.ravel(b1), np.ravel(w2), [float(b2)]]
    )


def check_genome(genome: np.ndarray | list[float]) -> np.ndarray:
    g = np.ascontiguousarray(genome, dtype=np.float64)
    if g.shape != (GENOME_SIZE,):
        raise ValueError(f"an AMR genome has {GENOME_SIZE} floats, got shape {g.shape}")
    if not np.all(np.isfinite(g)):
        raise ValueError("an AMR genome must be finite")
    return g


# -- the same features and network over a batch, in plain numpy ----------------------------------
# For callers outside the compiled learner (amr_ray.integrations): one numpy call per batch of
# transitions instead of one kernel call each. tests/test_integrations.py ties them to the
# kernels above.
def batch_softmax_entropy(v: np.ndarray) -> np.ndarray:
    """H(softmax(v_b)) of each row of v (B, n), as `softmax_entropy`."""
    v = np.asarray(v, dtype=np.float64)
    m = v.max(axis=1, keepdims=True)
    e = np.exp(v - m)
    z = e.sum(axis=1)
    return np.log(z) + m[:, 0] - (e * v).sum(axis=1) / z


def batch_features(delta: np.ndarray, r: np.ndarray, s: np.ndarray, s2: np.ndarray) -> np.ndarray:
    """x (B, 4) = [|delta|, r, H(s), H(s')] of B transitions; s, s2 (B, obs) raw observations."""
    n = len(s)
    s = np.asarray(s, dtype=np.float64).reshape(n, -1)
    s2 = np.asarray(s2, dtype=np.float64).reshape(n, -1)
    return np.stack(
        [
            np.abs(np.asarray(delta, dtype=np.float64).reshape(n)),
            np.asarray(r, dtype=np.float64).reshape(n),
            batch_softmax_entropy(s),
            batch_softmax_entropy(s2),
        ],
        axis=1,
    )


def batch_augmentation(genome: np.ndarray, x: np.ndarray) -> np.ndarray:
    """A (B,) of features x (B, 4): W2 . tanh(W1 x + b1) + b2, as `augmentation`."""
    w1, b1, w2, b2 = genome_to_network(genome)
    return np.tanh(np.asarray(x, dtype=np.float64) @ w1.T + b1) @ w2 + b2
