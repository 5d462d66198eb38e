"""The DDPG math as numba-compiled kernels over flat float64 parameter vectors.

Why not torch: the paper's networks are tiny (30 and 50 hidden units, batch 32), so an eager
torch update is ~40 small ops at several microseconds of dispatch each, and the learner, not
the simulator, dominates the run. Here every update is one call into compiled code, and
`tests/test_kernels.py` checks every gradient and the Adam step against torch autograd.

Layout of a one-hidden-layer MLP `n_in -> n_hidden -> n_out` in its flat vector `theta`:
`W1 (n_in, n_hidden) | b1 (n_hidden) | W2 (n_hidden, n_out) | b2 (n_out)`, so a layer is
`x @ W + b` on row-vector batches. The critic's input is x = [s, a]: the first obs rows of
its W1 take s, the rest take a.

Written to compile in a few seconds on a fresh worker (see `jit.py`): the matrix products
are explicit loops, one batch row at a time (numba's `@` goes through BLAS wrappers whose
shape checks and error messages took most of the ~25 s the array-expression version of this
file needed), and the call graph is shallow: the entry points Python calls (`explore`,
`act`, `replay_update`; `amr.transition_augmentation`) call the forward and backward passes,
which call only `_unpack`. numba optimises and emits each function together with everything
it calls, so every level of calls would compile the levels below it again.
"""

from __future__ import annotations

import numpy as np

from amr_ray.learner.jit import entry, helper, inlined

ADAM_BETA1 = 0.9
ADAM_BETA2 = 0.999
ADAM_EPS = 1e-8


def mlp_size(n_in: int, n_hidden: int, n_out: int) -> int:
    return n_in * n_hidden + n_hidden + n_hidden * n_out + n_out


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


@helper
def _unpack(theta, n_in, n_hidden, n_out):
    """`unpack` as flat views: W1[p, j] is w1[p * n_hidden + j], W2[j, k] is w2[j * n_out + k].

    (The critic passes n_out as np.int64(1): a literal 1 would compile a second `_unpack`.)"""
    o1 = n_in * n_hidden
    o2 = o1 + n_hidden
    o3 = o2 + n_hidden * n_out
    return theta[:o1], theta[o1:o2], theta[o2:o3], theta[o3 : o3 + n_out]


@helper
def _relu(z):
    """max(z, 0), NaN kept (as np.maximum)."""
    return 0.0 if z <= 0.0 else z


# -- the two matrix products that carry the work, unrolled by 4 ------------------------------
@helper
def _xw_acc(z, x, w):
    """z += x @ W for z (B, nh), x (B, k) and W (k, nh) flat.

    Four rows of W per pass over z (then two, then one): a quarter of the loads and stores of
    z a plain loop needs.
    """
    n, k = x.shape
    nh = z.shape[1]
    p = 0
    while p + 4 <= k:
        o0 = p * nh
        o1 = o0 + nh
        o2 = o1 + nh
        o3 = o2 + nh
        for i in range(n):
            x0, x1, x2, x3 = x[i, p], x[i, p + 1], x[i, p + 2], x[i, p + 3]
            for j in range(nh):
                z[i, j] += x0 * w[o0 + j] + x1 * w[o1 + j] + x2 * w[o2 + j] + x3 * w[o3 + j]
        p += 4
    if p + 2 <= k:
        o0 = p * nh
        o1 = o0 + nh
        for i in range(n):
            x0, x1 = x[i, p], x[i, p + 1]
            for j in range(nh):
                z[i, j] += x0 * w[o0 + j] + x1 * w[o1 + j]
        p += 2
    if p < k:
        o0 = p * nh
        for i in range(n):
            x0 = x[i, p]
            for j in range(nh):
                z[i, j] += x0 * w[o0 + j]


@helper
def _xtd_acc(g, x, d):
    """G += x.T @ d for x (B, k), d (B, nh) and the first k rows of a flat G (rows of nh).

    Four batch rows per pass over a row of G (as `_xw_acc`)."""
    n, k = x.shape
    nh = d.shape[1]
    for p in range(k):
        o = p * nh
        i = 0
        while i + 4 <= n:
            x0, x1, x2, x3 = x[i, p], x[i + 1, p], x[i + 2, p], x[i + 3, p]
            for j in range(nh):
                g[o + j] += x0 * d[i, j] + x1 * d[i + 1, j] + x2 * d[i + 2, j] + x3 * d[i + 3, j]
            i += 4
        while i < n:
            x0 = x[i, p]
            for j in range(nh):
                g[o + j] += x0 * d[i, j]
            i += 1


# -- forward passes ----------------------------------------------------------------------------
@helper
def _actor_forward(theta, s, n_hidden, low, high):
    """mu(s) for a batch s (B, obs). Returns (z1, h, u, a):
    z1 = s W1 + b1, h = relu(z1), u = tanh(h W2 + b2), a = low + (u + 1) (high - low) / 2."""
    n, n_obs = s.shape
    n_act = low.shape[0]
    w1, b1, w2, b2 = _unpack(theta, n_obs, n_hidden, n_act)
    z1 = np.empty((n, n_hidden))
    h = np.empty((n, n_hidden))
    u = np.empty((n, n_act))
    a = np.empty((n, n_act))
    for i in range(n):
        for j in range(n_hidden):
            z1[i, j] = b1[j]
    _xw_acc(z1, s, w1)
    for i in range(n):
        for j in range(n_hidden):
            h[i, j] = _relu(z1[i, j])
        for k in range(n_act):
            acc = b2[k]
            for j in range(n_hidden):
                acc += h[i, j] * w2[j * n_act + k]
            u[i, k] = np.tanh(acc)
            a[i, k] = low[k] + (u[i, k] + 1.0) * (0.5 * (high[k] - low[k]))
    return z1, h, u, a


@helper
def _critic_forward(theta, s, a, n_hidden):
    """Q([s, a]) for a batch of s (B, obs) and a (B, act). Returns (z, h, q), q (B, 1):
    z = [s, a] W1 + b1, h = relu(z), q = h W2 + b2."""
    n, n_obs = s.shape
    n_act = a.shape[1]
    w1, b1, w2, b2 = _unpack(theta, n_obs + n_act, n_hidden, np.int64(1))
    x = np.empty((n, n_obs + n_act))  # [s, a]: one pass of _xw_acc over z, not two
    z = np.empty((n, n_hidden))
    h = np.empty((n, n_hidden))
    q = np.empty((n, 1))
    for i in range(n):
        for p in range(n_obs):
            x[i, p] = s[i, p]
        for p in range(n_act):
            x[i, n_obs + p] = a[i, p]
        for j in range(n_hidden):
            z[i, j] = b1[j]
    _xw_acc(z, x, w1)
    for i in range(n):
        acc = b2[0]
        for j in range(n_hidden):
            h[i, j] = _relu(z[i, j])
            acc += h[i, j] * w2[j]
        q[i, 0] = acc
    return z, h, q


@inlined
def _td_error(actor_t, critic, critic_t, s, a, r, s2, terminated, ha, hc, low, high, gamma):
    s2b = s2.reshape((1, s2.shape[0]))
    a2 = _actor_forward(actor_t, s2b, ha, low, high)[3]
    q2 = _critic_forward(critic_t, s2b, a2, hc)[2][0, 0]
    q = _critic_forward(critic, s.reshape((1, s.shape[0])), a.reshape((1, a.shape[0])), hc)[2]
    return r + gamma * (1.0 - terminated) * q2 - q[0, 0]


# -- backward passes -----------------------------------------------------------------------------
@helper
def _critic_backward(critic, s, a, z, h, q, y, hc):
    """Gradient of L = mean((q - y)^2) w.r.t. the flat critic vector, and L, given the forward
    pass (z, h, q) of [s, a]. Per row: dq = 2 (q - y) / B, dW2 = h^T dq, db2 = dq,
    dz = dq W2^T * (z > 0), dW1 = [s, a]^T dz, db1 = dz."""
    n, n_obs = s.shape
    n_act = a.shape[1]
    w2 = _unpack(critic, n_obs + n_act, hc, np.int64(1))[2]
    grad = np.zeros(critic.shape[0])
    g_w1, g_b1, g_w2, g_b2 = _unpack(grad, n_obs + n_act, hc, np.int64(1))
    dz = np.empty((n, hc))
    loss = 0.0
    for i in range(n):
        err = q[i, 0] - y[i, 0]
        loss += err * err
        dq = err * (2.0 / n)
        g_b2[0] += dq
        for j in range(hc):
            g_w2[j] += h[i, j] * dq
            dz[i, j] = dq * w2[j] if z[i, j] > 0.0 else 0.0
            g_b1[j] += dz[i, j]
    _xtd_acc(g_w1, s, dz)
    _xtd_acc(g_w1[n_obs * hc :], a, dz)
    return grad, loss / n


@helper
def _actor_backward(actor, critic, s, z1, h, u, z, q, ha, hc, low, high):
    """Gradient of J = -mean(Q(s, mu(s))) w.r.t. the flat actor vector, and J, given the
    actor's forward pass (z1, h, u) of s and the critic's (z, q) of [s, mu(s)]. Per row:
    dq = -1/B, dzc = dq W2c^T * (z > 0), da = dzc W1c[act rows]^T,
    du = da (high - low) / 2 (1 - u^2), dW2 = h^T du, db2 = du,
    dz1 = du W2^T * (z1 > 0), dW1 = s^T dz1, db1 = dz1."""
    n, n_obs = s.shape
    n_act = low.shape[0]
    cw1, _, cw2, _ = _unpack(critic, n_obs + n_act, hc, np.int64(1))
    w2 = _unpack(actor, n_obs, ha, n_act)[2]
    grad = np.zeros(actor.shape[0])
    g_w1, g_b1, g_w2, g_b2 = _unpack(grad, n_obs, ha, n_act)
    dq = -1.0 / n
    dzc = np.empty(hc)
    du = np.empty(n_act)
    dz1 = np.empty((n, ha))
    q_sum = 0.0
    for i in range(n):
        q_sum += q[i, 0]
        for j in range(hc):
            dzc[j] = dq * cw2[j] if z[i, j] > 0.0 else 0.0
        for k in range(n_act):
            da = 0.0
            for j in range(hc):
                da += dzc[j] * cw1[(n_obs + k) * hc + j]
            du[k] = da * (0.5 * (high[k] - low[k])) * (1.0 - u[i, k] * u[i, k])
            g_b2[k] += du[k]
        for j in range(ha):
            d = 0.0
            for k in range(n_act):
                g_w2[j * n_act + k] += h[i, j] * du[k]
                d += du[k] * w2[j * n_act + k]
            dz1[i, j] = d if z1[i, j] > 0.0 else 0.0
            g_b1[j] += dz1[i, j]
    _xtd_acc(g_w1, s, dz1)
    return grad, -q_sum / n


# -- optimiser -------------------------------------------------------------------------------------
@helper
def _adam_step(theta, grad, m, v, step, lr):
    bias1 = 1.0 - ADAM_BETA1**step
    bias2_sqrt = np.sqrt(1.0 - ADAM_BETA2**step)
    for i in range(theta.shape[0]):
        g = grad[i]
        m[i] = m[i] * ADAM_BETA1 + (1.0 - ADAM_BETA1) * g
        v[i] = v[i] * ADAM_BETA2 + (1.0 - ADAM_BETA2) * g * g
        theta[i] -= (lr / bias1) * m[i] / (np.sqrt(v[i]) / bias2_sqrt + ADAM_EPS)


@helper
def _soft_update(target, source, tau):
    for i in range(target.shape[0]):
        target[i] = target[i] * (1.0 - tau) + tau * source[i]


@helper
def _gather(obs, actions, next_obs, idx):
    """The minibatch (s, a, s') of the replay rows `idx`, as new contiguous arrays."""
    n = idx.shape[0]
    s = np.empty((n, obs.shape[1]))
    a = np.empty((n, actions.shape[1]))
    s2 = np.empty((n, next_obs.shape[1]))
    for i in range(n):
        for p in range(obs.shape[1]):
            s[i, p] = obs[idx[i], p]
            s2[i, p] = next_obs[idx[i], p]
        for k in range(actions.shape[1]):
            a[i, k] = actions[idx[i], k]
    return s, a, s2


# -- entry points (what Python calls) ---------------------------------------------------------
@entry
def actor_forward(theta, s, n_hidden, low, high):
    """mu(s) for a batch s (B, obs): tanh output scaled to [low, high]. Returns (z1, h, u, a)."""
    return _actor_forward(theta, s, n_hidden, low, high)


@entry
def critic_forward(theta, x, n_hidden):
    """Q(x) for x = [s, a] (B, obs+act). Returns (z, h, q) with q (B, 1)."""
    return _critic_forward(theta, x, np.empty((x.shape[0], 0)), n_hidden)


@entry
def act(theta, obs, n_hidden, low, high):
    """The deterministic action mu(s) for one observation."""
    return _actor_forward(theta, obs.reshape((1, obs.shape[0])), n_hidden, low, high)[3][0]


@entry
def explore(theta, obs, noise, n_hidden, low, high):
    """clip(mu(s) + noise, low, high) for one observation."""
    a = _actor_forward(theta, obs.reshape((1, obs.shape[0])), n_hidden, low, high)[3][0]
    for k in range(a.shape[0]):  # NaN stays NaN, as with np.minimum/np.maximum
        a[k] += noise[k]
        if a[k] < low[k]:
            a[k] = low[k]
        if a[k] > high[k]:
            a[k] = high[k]
    return a


@entry
def td_error(actor_t, critic, critic_t, s, a, r, s2, terminated, ha, hc, low, high, gamma):
    """delta = r + gamma * (1 - terminated) * Q'(s', mu'(s')) - Q(s, a) for one transition."""
    return _td_error(actor_t, critic, critic_t, s, a, r, s2, terminated, ha, hc, low, high, gamma)


@entry
def critic_grad(critic, x, y, hc):
    """Gradient of L = mean((Q(x) - y)^2) w.r.t. the flat critic vector, and L."""
    none = np.empty((x.shape[0], 0))
    z, h, q = _critic_forward(critic, x, none, hc)
    return _critic_backward(critic, x, none, z, h, q, y, hc)


@entry
def actor_grad(actor, critic, s, ha, hc, low, high):
    """Gradient of J = -mean(Q(s, mu(s))) w.r.t. the flat actor vector, and J."""
    z1, h, u, a = _actor_forward(actor, s, ha, low, high)
    z, _, q = _critic_forward(critic, s, a, hc)
    return _actor_backward(actor, critic, s, z1, h, u, z, q, ha, hc, low, high)


@entry
def adam_step(theta, grad, m, v, step, lr):
    """One Adam step in place, as torch.optim.Adam (no weight decay, no amsgrad)."""
    _adam_step(theta, grad, m, v, step, lr)


@entry
def soft_update(target, source, tau):
    """target <- (1 - tau) target + tau source, in place."""
    _soft_update(target, source, tau)


@entry
def replay_update(
    actor, critic, actor_t, critic_t,
    m_actor, v_actor, m_critic, v_critic, step,
    obs, actions, rewards, next_obs, terminated, idx,
    ha, hc, low, high, gamma, tau, actor_lr, critic_lr,
):  # fmt: skip
    """One DDPG update (Algorithm 1) on the replay rows `idx`: critic, then actor, then both
    targets. `rewards` holds the (augmented) reward r', `rewards` and `terminated` are (N, 1).
    Returns (critic_loss, actor_loss)."""
    n = idx.shape[0]
    s, a, s2 = _gather(obs, actions, next_obs, idx)

    # y = r' + gamma (1 - terminated) Q'(s', mu'(s'))
    a2 = _actor_forward(actor_t, s2, ha, low, high)[3]
    q2 = _critic_forward(critic_t, s2, a2, hc)[2]
    y = np.empty((n, 1))
    for i in range(n):
        y[i, 0] = rewards[idx[i], 0] + gamma * (1.0 - terminated[idx[i], 0]) * q2[i, 0]
    # critic: Adam step on mean (y - Q(s, a))^2
    z, h, q = _critic_forward(critic, s, a, hc)
    g_critic, critic_loss = _critic_backward(critic, s, a, z, h, q, y, hc)
    _adam_step(critic, g_critic, m_critic, v_critic, step, critic_lr)
    # actor: Adam step on -mean Q(s, mu(s)), with the critic just updated
    z1, h1, u, mu = _actor_forward(actor, s, ha, low, high)
    zc, _, qc = _critic_forward(critic, s, mu, hc)
    g_actor, actor_loss = _actor_backward(actor, critic, s, z1, h1, u, zc, qc, ha, hc, low, high)
    _adam_step(actor, g_actor, m_actor, v_actor, step, actor_lr)
    # targets
    _soft_update(critic_t, critic, tau)
    _soft_update(actor_t, actor, tau)
    return critic_loss, actor_loss


def ddpg_update(
    actor, critic, actor_t, critic_t,
    m_actor, v_actor, m_critic, v_critic, step,
    s, a, r, s2, terminated,
    ha, hc, low, high, gamma, tau, actor_lr, critic_lr,
):  # fmt: skip
    """`replay_update` on a whole minibatch (B, ...) (r and terminated (B, 1)), in order."""
    return replay_update(
        actor, critic, actor_t, critic_t,
        m_actor, v_actor, m_critic, v_critic, step,
        s, a, r, s2, terminated, np.arange(s.shape[0]),
        ha, hc, low, high, gamma, tau, actor_lr, critic_lr,
    )  # fmt: skip


@entry
def td3_update(
    actor, critic1, critic2, actor_t, critic1_t, critic2_t,
    m_actor, v_actor, m_critic1, v_critic1, m_critic2, v_critic2, critic_step, actor_step,
    obs, actions, rewards, next_obs, terminated, idx, smoothing,
    ha, hc, low, high, gamma, tau, actor_lr, critic_lr, update_actor,
):  # fmt: skip
    """One TD3 update (Fujimoto et al. 2018, Algorithm 1) on the replay rows `idx`.

    Target policy smoothing: a~ = clip(mu'(s') + smoothing, low, high), with `smoothing`
    (B, act) the clipped Gaussian noise the caller drew; clipped double Q:
    y = r' + gamma (1 - terminated) min(Q1'(s', a~), Q2'(s', a~)); both critics take an Adam
    step on mean (y - Qi(s, a))^2 (step `critic_step`). Delayed policy updates: only when
    `update_actor`, the actor takes an Adam step on -mean Q1(s, mu(s)) (step `actor_step`,
    with the critics just updated) and all three targets are soft-updated.
    Returns (critic_loss, actor_loss): the two critics' mean loss, and NaN for the actor
    when it was not updated.
    """
    n = idx.shape[0]
    s, a, s2 = _gather(obs, actions, next_obs, idx)

    a2 = _actor_forward(actor_t, s2, ha, low, high)[3]
    for i in range(n):
        for k in range(a2.shape[1]):
            x = a2[i, k] + smoothing[i, k]
            a2[i, k] = low[k] if x < low[k] else (high[k] if x > high[k] else x)
    q1t = _critic_forward(critic1_t, s2, a2, hc)[2]
    q2t = _critic_forward(critic2_t, s2, a2, hc)[2]
    y = np.empty((n, 1))
    for i in range(n):
        qmin = q1t[i, 0] if q1t[i, 0] < q2t[i, 0] else q2t[i, 0]
        y[i, 0] = rewards[idx[i], 0] + gamma * (1.0 - terminated[idx[i], 0]) * qmin
    z, h, q = _critic_forward(critic1, s, a, hc)
    g1, loss1 = _critic_backward(critic1, s, a, z, h, q, y, hc)
    _adam_step(critic1, g1, m_critic1, v_critic1, critic_step, critic_lr)
    z, h, q = _critic_forward(critic2, s, a, hc)
    g2, loss2 = _critic_backward(critic2, s, a, z, h, q, y, hc)
    _adam_step(critic2, g2, m_critic2, v_critic2, critic_step, critic_lr)
    actor_loss = np.nan
    if update_actor:
        z1, h1, u, mu = _actor_forward(actor, s, ha, low, high)
        zc, _, qc = _critic_forward(critic1, s, mu, hc)
        g_actor, actor_loss = _actor_backward(
            actor, critic1, s, z1, h1, u, zc, qc, ha, hc, low, high
        )
        _adam_step(actor, g_actor, m_actor, v_actor, actor_step, actor_lr)
        _soft_update(critic1_t, critic1, tau)
        _soft_update(critic2_t, critic2, tau)
        _soft_update(actor_t, actor, tau)
    return 0.5 * (loss1 + loss2), actor_loss
