"""The DDPG math as numba-compiled kernels over flat parameter vectors, in float32 or
float64 (agent.precision: each kernel compiles once per dtype; `jit.like` gives literals the
data's dtype).

Why not torch: the paper's networks are tiny (30 and 50 hidden units, batch 32), so an eager
torch update is ~40 small ops at several microseconds of dispatch each, and the learner, not
the simulator, dominates the run. Here every update is one call into compiled code, and
`tests/test_kernels.py` checks every gradient and the Adam step against torch autograd (in
both dtypes).

Layout of a one-hidden-layer MLP `n_in -> n_hidden -> n_out` in its flat vector `theta`:
`W1 (n_in, n_hidden) | b1 (n_hidden) | W2 (n_hidden, n_out) | b2 (n_out)`, so a layer is
`x @ W + b` on row-vector batches. The critic's input is x = [s, a]: the first obs rows of
its W1 take s, the rest take a.

Inside the kernels a batch is held transposed (`*_t`: one row per feature or unit, one
column per batch row; `_xw_acc` says why): the forward passes vectorise along the batch.
Every sum adds its terms in one fixed order (no fastmath, which would let LLVM reorder
them), the same order as the row-at-a-time float64 kernels this layout replaced: at float64
a run is the same bit for bit.

A single observation (act, explore, the TD error of an observed transition) goes through
one-row passes (`_actor_forward1`, `_critic_q1`) whose loops run along the units instead:
a batch of one has nothing to vectorise along. The weight gradients' sums over the batch
(`_dots_acc`) run eight outputs side by side, each still in batch order. So each change of
loop order here kept every sum's order: the runs of this file's earlier versions are
reproduced bit for bit in both precisions (benchmarks/learner_digest.py; benchmarks/README.md,
"One call per step").

Written to compile in a few seconds on a fresh worker (see `jit.py`): the matrix products
are explicit loops (numba's `@` goes through BLAS wrappers whose shape checks and error
messages took most of the ~25 s the array-expression version of this file needed), and the
call graph is shallow: the entry points Python calls (`explore`, `act`, `replay_update`;
`amr.transition_augmentation`) call the forward and backward passes (the updates through
`_critic_step` / `_actor_step`), which call only small helpers. numba optimises and emits
each function together with everything it calls, so every level of calls would compile the
levels below it again.
"""

from __future__ import annotations

import numpy as np

from amr_ray.learner.jit import entry, helper, inlined, like, tanh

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
    zero = like(0.0, z)
    return zero if z <= zero else z


@helper
def _hidden(z_t):
    """h = relu(z) of a layer's pre-activations z_t (units, B)."""
    h_t = np.empty_like(z_t)
    for j in range(z_t.shape[0]):
        zj, hj = z_t[j], h_t[j]
        for i in range(z_t.shape[1]):
            hj[i] = _relu(zj[i])
    return h_t


@helper
def _gate(w, z):
    """w where the unit is active (z > 0), else 0: a ReLU's backward, as a select."""
    zero = like(0.0, w)
    return w if z > zero else zero


# -- the two matrix products that carry the work, unrolled by 4 ------------------------------
# Layout: a batch of vectors is held transposed, one row per feature and one column per batch
# row (`x_t` is (features, B)), so that the forward passes' inner loops run along the batch:
# contiguous, a multiple of the vector width at the paper's B = 32, and with no sums across
# the loop (each batch row's sums are independent), so they vectorise. The weight gradients
# sum over the batch; their inner loops run along a layer's units instead (`d` row-major).
@helper
def _xw_acc(z_t, x_t, w):
    """z_t += (x @ W).T for z_t (nh, B), x_t (k, B) and W (k, nh) flat.

    Four rows of W per pass over z (then two, then one): a quarter of the loads and stores of
    z a plain loop needs. Each z[j, i] adds its terms in this order whatever the loop order:
    the float64 results are those of the row-at-a-time kernels this replaced, bit for bit."""
    k, n = x_t.shape
    nh = z_t.shape[0]
    p = 0
    while p + 4 <= k:
        x0, x1, x2, x3 = x_t[p], x_t[p + 1], x_t[p + 2], x_t[p + 3]
        for j in range(nh):
            w0, w1 = w[p * nh + j], w[(p + 1) * nh + j]
            w2, w3 = w[(p + 2) * nh + j], w[(p + 3) * nh + j]
            zj = z_t[j]
            for i in range(n):
                zj[i] += x0[i] * w0 + x1[i] * w1 + x2[i] * w2 + x3[i] * w3
        p += 4
    if p + 2 <= k:
        x0, x1 = x_t[p], x_t[p + 1]
        for j in range(nh):
            w0, w1 = w[p * nh + j], w[(p + 1) * nh + j]
            zj = z_t[j]
            for i in range(n):
                zj[i] += x0[i] * w0 + x1[i] * w1
        p += 2
    if p < k:
        x0 = x_t[p]
        for j in range(nh):
            w0 = w[p * nh + j]
            zj = z_t[j]
            for i in range(n):
                zj[i] += x0[i] * w0


@helper
def _xtd_acc(g, x_t, d_t):
    """G += x.T @ d for x_t (k, B) and d_t (nh, B) (both transposed) and the first k rows of a
    flat G (rows of nh). Four batch rows per pass over a row of G (as `_xw_acc`), along the
    units: so d is copied to rows (B, nh) first, where those passes read it contiguously."""
    k, n = x_t.shape
    nh = d_t.shape[0]
    d = np.empty((n, nh), d_t.dtype)
    for i in range(n):
        for j in range(nh):
            d[i, j] = d_t[j, i]
    for p in range(k):
        o = p * nh
        xp = x_t[p]
        i = 0
        while i + 4 <= n:
            x0, x1, x2, x3 = xp[i], xp[i + 1], xp[i + 2], xp[i + 3]
            for j in range(nh):
                g[o + j] += x0 * d[i, j] + x1 * d[i + 1, j] + x2 * d[i + 2, j] + x3 * d[i + 3, j]
            i += 4
        while i < n:
            x0 = xp[i]
            for j in range(nh):
                g[o + j] += x0 * d[i, j]
            i += 1


@helper
def _xw_acc1(z, x, w):
    """z += x @ W for one vector x (k,), z (nh,) and W (k, nh) flat: `_xw_acc` for a batch of
    one. Its inner loop runs along the units (a row of W, contiguous), so it vectorises, where
    `_xw_acc`'s batch loop would be one iteration long; each z[j] adds the same terms in the
    same order as there, so a one-row pass gives the batch pass's numbers bit for bit."""
    k = x.shape[0]
    nh = z.shape[0]
    p = 0
    while p + 4 <= k:
        x0, x1, x2, x3 = x[p], x[p + 1], x[p + 2], x[p + 3]
        o0, o1, o2, o3 = p * nh, (p + 1) * nh, (p + 2) * nh, (p + 3) * nh
        for j in range(nh):
            z[j] += x0 * w[o0 + j] + x1 * w[o1 + j] + x2 * w[o2 + j] + x3 * w[o3 + j]
        p += 4
    if p + 2 <= k:
        x0, x1 = x[p], x[p + 1]
        o0, o1 = p * nh, (p + 1) * nh
        for j in range(nh):
            z[j] += x0 * w[o0 + j] + x1 * w[o1 + j]
        p += 2
    if p < k:
        x0 = x[p]
        o0 = p * nh
        for j in range(nh):
            z[j] += x0 * w[o0 + j]


@helper
def _dots_acc(g, a_t, b_t):
    """G += a @ b.T for a_t (m, B), b_t (mb, B) and G (m, mb) flat: G[j, k] adds
    a_t[j, i] * b_t[k, i] for i = 0, 1, ... in batch order, as the row-at-a-time kernels did.

    Each G[j, k] is a chain of dependent adds, so eight of them run side by side (eight rows
    of a_t against one of b_t): a lone chain waits an add's latency at every term."""
    m, n = a_t.shape
    mb = b_t.shape[0]
    for k in range(mb):
        bk = b_t[k]
        j = 0
        while j + 8 <= m:
            r0, r1, r2, r3 = a_t[j], a_t[j + 1], a_t[j + 2], a_t[j + 3]
            r4, r5, r6, r7 = a_t[j + 4], a_t[j + 5], a_t[j + 6], a_t[j + 7]
            o = j * mb + k
            s0, s1, s2, s3 = g[o], g[o + mb], g[o + 2 * mb], g[o + 3 * mb]
            s4, s5, s6, s7 = g[o + 4 * mb], g[o + 5 * mb], g[o + 6 * mb], g[o + 7 * mb]
            for i in range(n):
                b = bk[i]
                s0 += r0[i] * b
                s1 += r1[i] * b
                s2 += r2[i] * b
                s3 += r3[i] * b
                s4 += r4[i] * b
                s5 += r5[i] * b
                s6 += r6[i] * b
                s7 += r7[i] * b
            g[o], g[o + mb], g[o + 2 * mb], g[o + 3 * mb] = s0, s1, s2, s3
            g[o + 4 * mb], g[o + 5 * mb], g[o + 6 * mb], g[o + 7 * mb] = s4, s5, s6, s7
            j += 8
        while j < m:
            r0 = a_t[j]
            o = j * mb + k
            s0 = g[o]
            for i in range(n):
                s0 += r0[i] * bk[i]
            g[o] = s0
            j += 1


# -- forward passes ----------------------------------------------------------------------------
@helper
def _actor_forward(theta, s_t, n_hidden, low, high):
    """mu(s) for a batch s_t (obs, B), transposed. Returns (z1_t, h_t, u_t, a_t), transposed:
    z1 = s W1 + b1, h = relu(z1), u = tanh(h W2 + b2), a = low + (u + 1) (high - low) / 2."""
    n_obs, n = s_t.shape
    n_act = low.shape[0]
    dt = theta.dtype
    w1, b1, w2, b2 = _unpack(theta, n_obs, n_hidden, n_act)
    z1_t = np.empty((n_hidden, n), dt)
    u_t = np.empty((n_act, n), dt)
    a_t = np.empty((n_act, n), dt)
    for j in range(n_hidden):
        for i in range(n):
            z1_t[j, i] = b1[j]
    _xw_acc(z1_t, s_t, w1)
    h_t = _hidden(z1_t)
    one, half = like(1.0, theta), like(0.5, theta)
    for k in range(n_act):
        uk = u_t[k]
        for i in range(n):
            uk[i] = b2[k]
        # sum_j h[:, j] W2[j, k] from b2[k], in j order, four terms per pass over the batch
        # (each added in turn, as a loop of one term per pass: the same sum bit for bit)
        j = 0
        while j + 4 <= n_hidden:
            w0, w1 = w2[j * n_act + k], w2[(j + 1) * n_act + k]
            w2_, w3 = w2[(j + 2) * n_act + k], w2[(j + 3) * n_act + k]
            h0, h1, h2, h3 = h_t[j], h_t[j + 1], h_t[j + 2], h_t[j + 3]
            for i in range(n):
                uk[i] = (((uk[i] + h0[i] * w0) + h1[i] * w1) + h2[i] * w2_) + h3[i] * w3
            j += 4
        while j < n_hidden:
            w = w2[j * n_act + k]
            hj = h_t[j]
            for i in range(n):
                uk[i] += hj[i] * w
            j += 1
        scale = half * (high[k] - low[k])
        for i in range(n):
            uk[i] = tanh(uk[i])
            a_t[k, i] = low[k] + (uk[i] + one) * scale
    return z1_t, h_t, u_t, a_t


@helper
def _actor_forward1(theta, s, n_hidden, low, high):
    """mu(s) of one observation s (obs,): `_actor_forward` for a batch of one, along the units
    (the same numbers bit for bit)."""
    n_obs = s.shape[0]
    n_act = low.shape[0]
    w1, b1, w2, b2 = _unpack(theta, n_obs, n_hidden, n_act)
    h = b1.copy()
    _xw_acc1(h, s, w1)  # z1 = s W1 + b1
    for j in range(n_hidden):
        h[j] = _relu(h[j])
    u = b2.copy()
    for j in range(n_hidden):  # sum_j h[j] W2[j, k] from b2[k], in j order
        hj = h[j]
        o = j * n_act
        for k in range(n_act):
            u[k] += hj * w2[o + k]
    one, half = like(1.0, theta), like(0.5, theta)
    a = np.empty(n_act, theta.dtype)
    for k in range(n_act):
        u[k] = tanh(u[k])
        a[k] = low[k] + (u[k] + one) * (half * (high[k] - low[k]))
    return a


@helper
def _critic_q1(theta, s, a, n_hidden):
    """Q(s, a) of one transition: `_critic_forward` for a batch of one, along the units (the
    same number bit for bit)."""
    n_obs = s.shape[0]
    x = np.empty(n_obs + a.shape[0], theta.dtype)
    x[:n_obs] = s
    x[n_obs:] = a
    w1, b1, w2, b2 = _unpack(theta, x.shape[0], n_hidden, np.int64(1))
    z = b1.copy()
    _xw_acc1(z, x, w1)  # z = x W1 + b1
    q = b2[0]
    for j in range(n_hidden):  # sum_j relu(z[j]) W2[j] from b2, in j order
        q += _relu(z[j]) * w2[j]
    return q


@helper
def _stack(s_t, a_t):
    """The critic's input x_t = [s, a] (obs + act, B) of s_t (obs, B) and a_t (act, B)."""
    n_obs, n = s_t.shape
    x_t = np.empty((n_obs + a_t.shape[0], n), s_t.dtype)
    # explicit loops: slice assignment compiled numba's general broadcasting copy (5,153
    # lines of assembly at float32, the most of any helper here; these loops: 498)
    for p in range(n_obs):
        xp, sp = x_t[p], s_t[p]
        for i in range(n):
            xp[i] = sp[i]
    _put_actions(x_t, a_t)
    return x_t


@helper
def _put_actions(x_t, a_t):
    """x_t's action rows (those after the observation's) = a_t (act, B)."""
    n_obs = x_t.shape[0] - a_t.shape[0]
    for k in range(a_t.shape[0]):
        xk, ak = x_t[n_obs + k], a_t[k]
        for i in range(x_t.shape[1]):
            xk[i] = ak[i]


@helper
def _critic_forward(theta, x_t, n_hidden):
    """Q(x) for a batch x_t = [s, a] (obs + act, B), transposed. Returns (z_t, q), q (B,):
    z = x W1 + b1, q = relu(z) W2 + b2. (h = relu(z) is not stored: of the three critic
    passes of an update only the critic's own backward needs it, `_hidden` there.)"""
    n_in, n = x_t.shape
    dt = theta.dtype
    w1, b1, w2, b2 = _unpack(theta, n_in, n_hidden, np.int64(1))
    z_t = np.empty((n_hidden, n), dt)
    q = np.empty(n, dt)
    for j in range(n_hidden):
        for i in range(n):
            z_t[j, i] = b1[j]
    _xw_acc(z_t, x_t, w1)
    for i in range(n):
        q[i] = b2[0]
    # sum_j relu(z[:, j]) W2[j] from b2, in j order, four terms per pass (as _actor_forward)
    j = 0
    while j + 4 <= n_hidden:
        w0, w1, w2_, w3 = w2[j], w2[j + 1], w2[j + 2], w2[j + 3]
        z0, z1, z2, z3 = z_t[j], z_t[j + 1], z_t[j + 2], z_t[j + 3]
        for i in range(n):
            d = (q[i] + _relu(z0[i]) * w0) + _relu(z1[i]) * w1
            q[i] = (d + _relu(z2[i]) * w2_) + _relu(z3[i]) * w3
        j += 4
    while j < n_hidden:
        w, zj = w2[j], z_t[j]
        for i in range(n):
            q[i] += _relu(zj[i]) * w
        j += 1
    return z_t, q


@inlined
def _td_error(actor_t, critic, critic_t, s, a, r, s2, terminated, ha, hc, low, high, gamma):
    q2 = _critic_q1(critic_t, s2, _actor_forward1(actor_t, s2, ha, low, high), hc)
    q = _critic_q1(critic, s, a, hc)
    return r + gamma * (1.0 - terminated) * q2 - q


# -- backward passes -----------------------------------------------------------------------------
@helper
def _critic_backward(critic, x_t, z_t, q, y, hc):
    """Gradient of L = mean((q - y)^2) w.r.t. the flat critic vector, and L, given the forward
    pass (z_t, q) of x_t = [s, a] (transposed). Per row: dq = 2 (q - y) / B,
    dW2 = h^T dq, db2 = dq, dz = dq W2^T * (z > 0), dW1 = [s, a]^T dz, db1 = dz."""
    n_in, n = x_t.shape
    w2 = _unpack(critic, n_in, hc, np.int64(1))[2]
    grad = np.zeros(critic.shape[0], critic.dtype)
    g_w1, g_b1, g_w2, g_b2 = _unpack(grad, n_in, hc, np.int64(1))
    zero = like(0.0, critic)
    scale = like(2.0 / n, critic)
    loss = zero
    dq = np.empty(n, critic.dtype)
    for i in range(n):  # the sums over the batch, in batch order
        err = q[i] - y[i]
        loss += err * err
        dq[i] = err * scale
        g_b2[0] += dq[i]
    _dots_acc(g_w2, _hidden(z_t), dq.reshape((1, n)))
    # dz along the batch, as the forward pass holds z: a loop along the units read z_t
    # strided and branched on each unit's sign, a branch that random replay rows make
    # unpredictable (~6 us of a Reacher update, against the same rows every time); along the
    # batch the mask is a vector select.
    dz_t = np.empty((hc, n), critic.dtype)
    for j in range(hc):
        w = w2[j]
        zj, dj = z_t[j], dz_t[j]
        for i in range(n):
            g = dq[i] * w  # read before the select: a load under a condition stays a branch
            dj[i] = g if zj[i] > zero else zero
        acc = g_b1[j]
        for i in range(n):  # in batch order
            acc += dj[i]
        g_b1[j] = acc
    _xtd_acc(g_w1, x_t, dz_t)
    return grad, loss / like(n, critic)


@helper
def _actor_backward(actor, critic, s_t, z1_t, h_t, u_t, zc_t, q, ha, hc, low, high):
    """Gradient of J = -mean(Q(s, mu(s))) w.r.t. the flat actor vector, and J, given the
    actor's forward pass (z1_t, h_t, u_t) of s_t and the critic's (zc_t, q) of [s, mu(s)]
    (all transposed). Per row: dq = -1/B, dzc = dq W2c^T * (z > 0),
    da = dzc W1c[act rows]^T, du = da (high - low) / 2 (1 - u^2), dW2 = h^T du, db2 = du,
    dz1 = du W2^T * (z1 > 0), dW1 = s^T dz1, db1 = dz1."""
    n_obs, n = s_t.shape
    n_act = low.shape[0]
    dt = actor.dtype
    cw1, _, cw2, _ = _unpack(critic, n_obs + n_act, hc, np.int64(1))
    w2 = _unpack(actor, n_obs, ha, n_act)[2]
    grad = np.zeros(actor.shape[0], dt)
    g_w1, g_b1, g_w2, g_b2 = _unpack(grad, n_obs, ha, n_act)
    zero, one, half = like(0.0, actor), like(1.0, actor), like(0.5, actor)
    dq = like(-1.0 / n, actor)
    # da and du for all rows at once, along the batch (sums over units, in unit order)
    du_t = np.empty((n_act, n), dt)
    for k in range(n_act):
        dk = du_t[k]
        for i in range(n):
            dk[i] = zero
        o = (n_obs + k) * hc
        j = 0
        while j + 4 <= hc:  # four units per pass, each term added in turn (as one per pass)
            w0, w1, w2_, w3 = dq * cw2[j], dq * cw2[j + 1], dq * cw2[j + 2], dq * cw2[j + 3]
            c0, c1, c2, c3 = cw1[o + j], cw1[o + j + 1], cw1[o + j + 2], cw1[o + j + 3]
            z0, z1, z2, z3 = zc_t[j], zc_t[j + 1], zc_t[j + 2], zc_t[j + 3]
            for i in range(n):
                d = (dk[i] + _gate(w0, z0[i]) * c0) + _gate(w1, z1[i]) * c1
                dk[i] = (d + _gate(w2_, z2[i]) * c2) + _gate(w3, z3[i]) * c3
            j += 4
        while j < hc:
            w, c, zj = dq * cw2[j], cw1[o + j], zc_t[j]
            for i in range(n):
                dk[i] += _gate(w, zj[i]) * c
            j += 1
        scale = half * (high[k] - low[k])
        uk = u_t[k]
        for i in range(n):
            dk[i] = dk[i] * scale * (one - uk[i] * uk[i])
    # dz1 = du W2^T * (z1 > 0), along the batch too (each sum over k from 0, in k order)
    d_t = np.empty((ha, n), dt)
    for j in range(ha):
        dj = d_t[j]
        for i in range(n):
            dj[i] = zero
        o = j * n_act
        k = 0
        while k + 4 <= n_act:  # four actions per pass, each term added in turn
            w0, w1, w2_, w3 = w2[o + k], w2[o + k + 1], w2[o + k + 2], w2[o + k + 3]
            d0, d1, d2, d3 = du_t[k], du_t[k + 1], du_t[k + 2], du_t[k + 3]
            for i in range(n):
                dj[i] = (((dj[i] + d0[i] * w0) + d1[i] * w1) + d2[i] * w2_) + d3[i] * w3
            k += 4
        while k < n_act:
            w, dk = w2[o + k], du_t[k]
            for i in range(n):
                dj[i] += dk[i] * w
            k += 1
        zj = z1_t[j]
        for i in range(n):
            # dj[i] read before the select: LLVM keeps a load under a condition as a branch
            # (it cannot prove the load safe to hoist), which random replay rows mispredict;
            # a select of two values vectorises
            d = dj[i]
            dj[i] = d if zj[i] > zero else zero
    # the sums over the batch, each in batch order
    q_sum = zero
    for i in range(n):
        q_sum += q[i]
    for k in range(n_act):
        acc = g_b2[k]
        dk = du_t[k]
        for i in range(n):
            acc += dk[i]
        g_b2[k] = acc
    _dots_acc(g_w2, h_t, du_t)
    for j in range(ha):
        acc = g_b1[j]
        dj = d_t[j]
        for i in range(n):  # in batch order
            acc += dj[i]
        g_b1[j] = acc
    _xtd_acc(g_w1, s_t, d_t)
    return grad, -q_sum / like(n, actor)


# -- optimiser -------------------------------------------------------------------------------------
@helper
def _adam_step(theta, grad, m, v, step, lr):
    # the bias corrections in float64 (as torch, which computes them as Python floats), then
    # in theta's dtype
    bias1 = 1.0 - ADAM_BETA1**step
    bias2_sqrt = np.sqrt(1.0 - ADAM_BETA2**step)
    beta1, beta2 = like(ADAM_BETA1, theta), like(ADAM_BETA2, theta)
    c1, c2 = like(1.0 - ADAM_BETA1, theta), like(1.0 - ADAM_BETA2, theta)
    step_size, b2_sqrt, eps = (
        like(lr / bias1, theta),
        like(bias2_sqrt, theta),
        like(ADAM_EPS, theta),
    )
    for i in range(theta.shape[0]):
        g = grad[i]
        m[i] = m[i] * beta1 + c1 * g
        v[i] = v[i] * beta2 + c2 * g * g
        theta[i] -= step_size * m[i] / (np.sqrt(v[i]) / b2_sqrt + eps)


@helper
def _soft_update(target, source, tau):
    keep, take = like(1.0 - tau, target), like(tau, target)
    for i in range(target.shape[0]):
        target[i] = target[i] * keep + take * source[i]


@helper
def _gather(obs, actions, next_obs, idx):
    """The minibatch of the replay rows `idx` as the critic's inputs, transposed:
    x_t = [s, a] and x2_t = [s', .] (obs + act, B), x2_t's action rows left for mu'(s').
    The first rows of each (x_t[:obs]) are s_t and s2_t, the actor's inputs: written here
    where the critic reads them, so no pass copies [s, a] together (`_stack`)."""
    n = idx.shape[0]
    n_obs = obs.shape[1]
    x_t = np.empty((n_obs + actions.shape[1], n), obs.dtype)
    x2_t = np.empty((n_obs + actions.shape[1], n), obs.dtype)
    for i in range(n):
        for p in range(n_obs):
            x_t[p, i] = obs[idx[i], p]
            x2_t[p, i] = next_obs[idx[i], p]
        for k in range(actions.shape[1]):
            x_t[n_obs + k, i] = actions[idx[i], k]
    return x_t, x2_t


@helper
def _rows(x_t):
    """A transposed batch back to rows (B, features), for callers outside the kernels."""
    return np.ascontiguousarray(x_t.T)


# -- entry points (what Python calls) ---------------------------------------------------------
@entry
def actor_forward(theta, s, n_hidden, low, high):
    """mu(s) for a batch s (B, obs): tanh output scaled to [low, high]. Returns (z1, h, u, a),
    each (B, .)."""
    z1_t, h_t, u_t, a_t = _actor_forward(theta, _rows(s), n_hidden, low, high)
    return _rows(z1_t), _rows(h_t), _rows(u_t), _rows(a_t)


@entry
def critic_forward(theta, x, n_hidden):
    """Q(x) for x = [s, a] (B, obs+act). Returns (z, h, q) with q (B, 1)."""
    z_t, q = _critic_forward(theta, _rows(x), n_hidden)
    h_t = _hidden(z_t)
    return _rows(z_t), _rows(h_t), q.reshape((q.shape[0], 1))


@entry
def act(theta, obs, n_hidden, low, high):
    """The deterministic action mu(s) for one observation."""
    return _actor_forward1(theta, obs, n_hidden, low, high)


@entry
def explore(theta, obs, noise, n_hidden, low, high):
    """clip(mu(s) + noise, low, high) for one observation."""
    return _explore(theta, obs, noise, n_hidden, low, high)


@helper
def _explore(theta, obs, noise, n_hidden, low, high):
    a = _actor_forward1(theta, obs, n_hidden, low, high)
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
    """Gradient of L = mean((Q(x) - y)^2) w.r.t. the flat critic vector, and L; y (B, 1)."""
    x_t = _rows(x)
    z_t, q = _critic_forward(critic, x_t, hc)
    return _critic_backward(critic, x_t, z_t, q, y.reshape(y.shape[0]), hc)


@entry
def actor_grad(actor, critic, s, ha, hc, low, high):
    """Gradient of J = -mean(Q(s, mu(s))) w.r.t. the flat actor vector, and J."""
    s_t = _rows(s)
    z1_t, h_t, u_t, a_t = _actor_forward(actor, s_t, ha, low, high)
    zc_t, q = _critic_forward(critic, _stack(s_t, a_t), hc)
    return _actor_backward(actor, critic, s_t, z1_t, h_t, u_t, zc_t, q, ha, hc, low, high)


@entry
def adam_step(theta, grad, m, v, step, lr):
    """One Adam step in place, as torch.optim.Adam (no weight decay, no amsgrad)."""
    _adam_step(theta, grad, m, v, step, lr)


@entry
def soft_update(target, source, tau):
    """target <- (1 - tau) target + tau source, in place."""
    _soft_update(target, source, tau)


@helper
def _targets(rewards, terminated, idx, q_next, gamma):
    """y = r' + gamma (1 - terminated) q_next for the replay rows `idx`."""
    n = idx.shape[0]
    y = np.empty(n, q_next.dtype)
    g, one = like(gamma, q_next), like(1.0, q_next)
    for i in range(n):
        y[i] = rewards[idx[i], 0] + g * (one - terminated[idx[i], 0]) * q_next[i]
    return y


@helper
def _critic_step(critic, m, v, step, lr, x_t, y, hc):
    """The critic's Adam step on mean (y - Q(x))^2; returns the loss."""
    z_t, q = _critic_forward(critic, x_t, hc)
    grad, loss = _critic_backward(critic, x_t, z_t, q, y, hc)
    _adam_step(critic, grad, m, v, step, lr)
    return loss


@helper
def _actor_step(actor, critic, m, v, step, lr, x_t, ha, hc, low, high):
    """The actor's Adam step on -mean Q(s, mu(s)) (with `critic` as it is now); returns -J.
    x_t is the critic's input [s, .] (obs + act, B): its action rows are overwritten with
    mu(s) (the critic's steps, which read a there, are done)."""
    s_t = x_t[: x_t.shape[0] - low.shape[0]]
    z1_t, h_t, u_t, mu_t = _actor_forward(actor, s_t, ha, low, high)
    _put_actions(x_t, mu_t)
    zc_t, qc = _critic_forward(critic, x_t, hc)
    grad, loss = _actor_backward(actor, critic, s_t, z1_t, h_t, u_t, zc_t, qc, ha, hc, low, high)
    _adam_step(actor, grad, m, v, step, lr)
    return loss


@helper
def _replay_update(
    actor, critic, actor_t, critic_t,
    m_actor, v_actor, m_critic, v_critic, step,
    obs, actions, rewards, next_obs, terminated, idx,
    ha, hc, low, high, gamma, tau, actor_lr, critic_lr,
):  # fmt: skip
    """One DDPG update (Algorithm 1) on the replay rows `idx`: critic, then actor, then both
    targets. `rewards` holds the (augmented) reward r', `rewards` and `terminated` are (N, 1).
    Returns (critic_loss, actor_loss). (`replay_update` is this, for Python; compiled
    callers, step.py, call this.)"""
    x_t, x2_t = _gather(obs, actions, next_obs, idx)  # [s, a] and [s', .]
    n_obs = obs.shape[1]
    # y = r' + gamma (1 - terminated) Q'(s', mu'(s'))
    _put_actions(x2_t, _actor_forward(actor_t, x2_t[:n_obs], ha, low, high)[3])
    q2 = _critic_forward(critic_t, x2_t, hc)[1]
    y = _targets(rewards, terminated, idx, q2, gamma)
    # critic: Adam step on mean (y - Q(s, a))^2
    critic_loss = _critic_step(critic, m_critic, v_critic, step, critic_lr, x_t, y, hc)
    # actor: Adam step on -mean Q(s, mu(s)), with the critic just updated (x_t's a rows: mu)
    actor_loss = _actor_step(
        actor, critic, m_actor, v_actor, step, actor_lr, x_t, ha, hc, low, high
    )
    # targets
    _soft_update(critic_t, critic, tau)
    _soft_update(actor_t, actor, tau)
    return critic_loss, actor_loss


# what Python calls: the same function, with the wrappers and the disk cache of an entry
replay_update = entry(_replay_update.py_func)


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
    x_t, x2_t = _gather(obs, actions, next_obs, idx)  # [s, a] and [s', .]

    a2_t = _actor_forward(actor_t, x2_t[: obs.shape[1]], ha, low, high)[3]
    for k in range(a2_t.shape[0]):
        lo, hi = low[k], high[k]  # values, not loads, in the selects (see _actor_backward)
        for i in range(n):
            x = a2_t[k, i] + smoothing[i, k]
            a2_t[k, i] = lo if x < lo else (hi if x > hi else x)
    _put_actions(x2_t, a2_t)
    q1t = _critic_forward(critic1_t, x2_t, hc)[1]
    q2t = _critic_forward(critic2_t, x2_t, hc)[1]
    for i in range(n):
        q1, q2 = q1t[i], q2t[i]
        q1t[i] = q1 if q1 < q2 else q2  # min(Q1', Q2')
    y = _targets(rewards, terminated, idx, q1t, gamma)
    loss1 = _critic_step(critic1, m_critic1, v_critic1, critic_step, critic_lr, x_t, y, hc)
    loss2 = _critic_step(critic2, m_critic2, v_critic2, critic_step, critic_lr, x_t, y, hc)
    actor_loss = np.nan
    if update_actor:
        actor_loss = _actor_step(
            actor, critic1, m_actor, v_actor, actor_step, actor_lr, x_t, ha, hc, low, high
        )
        _soft_update(critic1_t, critic1, tau)
        _soft_update(critic2_t, critic2, tau)
        _soft_update(actor_t, actor, tau)
    return 0.5 * (loss1 + loss2), actor_loss
