"""The DDPG math as numba-compiled kernels over flat float64 parameter vectors.

Why not torch: the paper's networks are tiny (30 and 50 hidden units, batch 32), so an eager
torch update is ~40 small ops at several microseconds of dispatch each, and the learner, not
the simulator, dominates the run. Here every update is one call into compiled code; the
expressions are kept in numpy style so they can be read against the equations, and
`tests/test_kernels.py` checks every gradient and the Adam step against torch autograd.

Layout of a one-hidden-layer MLP `n_in -> n_hidden -> n_out` in its flat vector `theta`:
`W1 (n_in, n_hidden) | b1 (n_hidden) | W2 (n_hidden, n_out) | b2 (n_out)`, so a layer is
`x @ W + b` on row-vector batches.

Compiled code is cached on disk (numba `cache=True`, see `NUMBA_CACHE_DIR`), so only the
first process on a machine pays the compile time.
"""

from __future__ import annotations

import numba as nb
import numpy as np

ADAM_BETA1 = 0.9
ADAM_BETA2 = 0.999
ADAM_EPS = 1e-8

_jit = nb.njit(cache=True, fastmath=False, nogil=True)


def mlp_size(n_in: int, n_hidden: int, n_out: int) -> int:
    return n_in * n_hidden + n_hidden + n_hidden * n_out + n_out


@_jit
def unpack(theta, n_in, n_hidden, n_out):
    """Views (W1, b1, W2, b2) into `theta`; writing to them writes to `theta`."""
    o1 = n_in * n_hidden
    o2 = o1 + n_hidden
    o3 = o2 + n_hidden * n_out
    w1 = theta[:o1].reshape((n_in, n_hidden))
    b1 = theta[o1:o2]
    w2 = theta[o2:o3].reshape((n_hidden, n_out))
    b2 = theta[o3 : o3 + n_out]
    return w1, b1, w2, b2


@_jit
def actor_forward(theta, s, n_hidden, low, high):
    """mu(s) for a batch s (B, obs): tanh output scaled to [low, high]. Returns (z1, h, u, a)."""
    w1, b1, w2, b2 = unpack(theta, s.shape[1], n_hidden, low.shape[0])
    z1 = s @ w1 + b1
    h = np.maximum(z1, 0.0)
    u = np.tanh(h @ w2 + b2)
    a = low + (u + 1.0) * (0.5 * (high - low))
    return z1, h, u, a


@_jit
def critic_forward(theta, x, n_hidden):
    """Q(x) for x = [s, a] (B, obs+act). Returns (z, h, q) with q (B, 1)."""
    w1, b1, w2, b2 = unpack(theta, x.shape[1], n_hidden, 1)
    z = x @ w1 + b1
    h = np.maximum(z, 0.0)
    return z, h, h @ w2 + b2


@_jit
def act(theta, obs, n_hidden, low, high):
    """The deterministic action mu(s) for one observation."""
    return actor_forward(theta, obs.reshape((1, obs.shape[0])), n_hidden, low, high)[3][0]


@_jit
def explore(theta, obs, noise, n_hidden, low, high):
    """clip(mu(s) + noise, low, high) for one observation."""
    return np.minimum(np.maximum(act(theta, obs, n_hidden, low, high) + noise, low), high)


@_jit
def td_error(actor_t, critic, critic_t, s, a, r, s2, terminated, ha, hc, low, high, gamma):
    """delta = r + gamma * (1 - terminated) * Q'(s', mu'(s')) - Q(s, a) for one transition."""
    s2b = s2.reshape((1, s2.shape[0]))
    a2 = actor_forward(actor_t, s2b, ha, low, high)[3]
    q2 = critic_forward(critic_t, np.concatenate((s2b, a2), axis=1), hc)[2][0, 0]
    x = np.concatenate((s, a)).reshape((1, s.shape[0] + a.shape[0]))
    q = critic_forward(critic, x, hc)[2][0, 0]
    return r + gamma * (1.0 - terminated) * q2 - q


@_jit
def critic_grad(critic, x, y, hc):
    """Gradient of L = mean((Q(x) - y)^2) w.r.t. the flat critic vector, and L."""
    w2 = unpack(critic, x.shape[1], hc, 1)[2]
    z, h, q = critic_forward(critic, x, hc)
    err = q - y
    dq = err * (2.0 / x.shape[0])
    grad = np.empty_like(critic)
    g_w1, g_b1, g_w2, g_b2 = unpack(grad, x.shape[1], hc, 1)
    g_w2[:] = h.T @ dq
    g_b2[:] = dq.sum()
    dz = (dq @ w2.T) * (z > 0.0)
    g_w1[:] = x.T @ dz
    g_b1[:] = dz.sum(axis=0)
    return grad, np.mean(err * err)


@_jit
def actor_grad(actor, critic, s, ha, hc, low, high):
    """Gradient of J = -mean(Q(s, mu(s))) w.r.t. the flat actor vector, and J."""
    z1, h, u, a = actor_forward(actor, s, ha, low, high)
    x = np.concatenate((s, a), axis=1)
    cw1, _, cw2, _ = unpack(critic, x.shape[1], hc, 1)
    z, _, q = critic_forward(critic, x, hc)
    dq = np.full(q.shape, -1.0 / s.shape[0])
    dx = ((dq @ cw2.T) * (z > 0.0)) @ cw1.T
    da = dx[:, s.shape[1] :]
    du = da * (0.5 * (high - low)) * (1.0 - u * u)
    w2 = unpack(actor, s.shape[1], ha, low.shape[0])[2]
    grad = np.empty_like(actor)
    g_w1, g_b1, g_w2, g_b2 = unpack(grad, s.shape[1], ha, low.shape[0])
    g_w2[:] = h.T @ du
    g_b2[:] = du.sum(axis=0)
    dz1 = (du @ w2.T) * (z1 > 0.0)
    g_w1[:] = s.T @ dz1
    g_b1[:] = dz1.sum(axis=0)
    return grad, -np.mean(q)


@_jit
def adam_step(theta, grad, m, v, step, lr):
    """One Adam step in place, as torch.optim.Adam (no weight decay, no amsgrad)."""
    m *= ADAM_BETA1
    m += (1.0 - ADAM_BETA1) * grad
    v *= ADAM_BETA2
    v += (1.0 - ADAM_BETA2) * grad * grad
    bias1 = 1.0 - ADAM_BETA1**step
    bias2_sqrt = np.sqrt(1.0 - ADAM_BETA2**step)
    theta -= (lr / bias1) * m / (np.sqrt(v) / bias2_sqrt + ADAM_EPS)


@_jit
def soft_update(target, source, tau):
    target *= 1.0 - tau
    target += tau * source


@_jit
def ddpg_update(
    actor, critic, actor_t, critic_t,
    m_actor, v_actor, m_critic, v_critic, step,
    s, a, r, s2, terminated,
    ha, hc, low, high, gamma, tau, actor_lr, critic_lr,
):  # fmt: skip
    """One DDPG update on a minibatch (Algorithm 1): critic, then actor, then both targets.

    r is the (augmented) reward stored in replay, r and terminated are (B, 1).
    Returns (critic_loss, actor_loss).
    """
    a2 = actor_forward(actor_t, s2, ha, low, high)[3]
    q2 = critic_forward(critic_t, np.concatenate((s2, a2), axis=1), hc)[2]
    y = r + gamma * (1.0 - terminated) * q2
    g_critic, critic_loss = critic_grad(critic, np.concatenate((s, a), axis=1), y, hc)
    adam_step(critic, g_critic, m_critic, v_critic, step, critic_lr)

    g_actor, actor_loss = actor_grad(actor, critic, s, ha, hc, low, high)
    adam_step(actor, g_actor, m_actor, v_actor, step, actor_lr)

    soft_update(critic_t, critic, tau)
    soft_update(actor_t, actor, tau)
    return critic_loss, actor_loss


@_jit
def replay_update(
    actor, critic, actor_t, critic_t,
    m_actor, v_actor, m_critic, v_critic, step,
    obs, actions, rewards, next_obs, terminated, idx,
    ha, hc, low, high, gamma, tau, actor_lr, critic_lr,
):  # fmt: skip
    """`ddpg_update` on the replay rows `idx` (gathered here to save a round of dispatch)."""
    return ddpg_update(
        actor, critic, actor_t, critic_t,
        m_actor, v_actor, m_critic, v_critic, step,
        obs[idx], actions[idx], rewards[idx], next_obs[idx], terminated[idx],
        ha, hc, low, high, gamma, tau, actor_lr, critic_lr,
    )  # fmt: skip
