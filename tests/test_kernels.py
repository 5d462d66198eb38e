"""The compiled DDPG math against torch autograd and torch.optim.Adam, in both precisions
(agent.precision): at float64 to ~1e-10 relative (rounding only), at float32 against torch
in float32 to the tolerances `TOL` states (summation order differs from torch's, so the two
round differently; a float32 gradient sums ~B * fan-in products)."""

import numpy as np
import pytest
import torch

from amr_ray.learner import kernels
from amr_ray.learner.ddpg import init_mlp

OBS, ACT, HA, HC, B = 5, 2, 7, 9, 6
LOW = np.array([-2.0, -0.5])
HIGH = np.array([2.0, 1.5])

# (rtol, atol) of a forward pass or loss, and of a gradient or an updated parameter vector
TOL = {
    np.float64: {"value": (1e-12, 0.0), "grad": (1e-10, 1e-14)},
    np.float32: {"value": (2e-6, 1e-6), "grad": (1e-4, 1e-6)},
}
DTYPES = [np.float64, np.float32]


def close(actual, desired, dtype, kind="grad"):
    rtol, atol = TOL[dtype][kind]
    np.testing.assert_allclose(actual, desired, rtol=rtol, atol=atol)


def torch_mlp(theta, n_in, n_hidden, n_out):
    w1, b1, w2, b2 = (
        torch.tensor(p.copy(), requires_grad=True)
        for p in kernels.unpack(theta, n_in, n_hidden, n_out)
    )
    return [w1, b1, w2, b2]


def t_actor(p, s):
    w1, b1, w2, b2 = p
    u = torch.tanh(torch.relu(s @ w1 + b1) @ w2 + b2)
    low, high = torch.tensor(LOW, dtype=s.dtype), torch.tensor(HIGH, dtype=s.dtype)
    return low + (u + 1) * 0.5 * (high - low)


def t_critic(p, s, a):
    w1, b1, w2, b2 = p
    return torch.relu(torch.cat([s, a], 1) @ w1 + b1) @ w2 + b2


def flat(grads):
    return np.concatenate([g.detach().numpy().ravel() for g in grads])


@pytest.fixture(params=DTYPES, ids=lambda d: np.dtype(d).name)
def dtype(request):
    return request.param


@pytest.fixture
def nets(dtype):
    rng = np.random.default_rng(3)
    actor = init_mlp(rng, OBS, HA, ACT, dtype)
    critic = init_mlp(rng, OBS + ACT, HC, 1, dtype)
    s = rng.standard_normal((B, OBS)).astype(dtype)
    a = rng.uniform(LOW, HIGH, (B, ACT)).astype(dtype)
    y = rng.standard_normal((B, 1)).astype(dtype)
    return actor, critic, s, a, y


def bounds(dtype):
    return LOW.astype(dtype), HIGH.astype(dtype)


def test_unpack_views_write_through():
    theta = np.zeros(kernels.mlp_size(3, 4, 2))
    w1, b1, w2, b2 = kernels.unpack(theta, 3, 4, 2)
    assert (w1.shape, b1.shape, w2.shape, b2.shape) == ((3, 4), (4,), (4, 2), (2,))
    b2[:] = 7.0
    assert theta[-2:].tolist() == [7.0, 7.0]


def test_actor_forward_matches_torch_and_bounds(nets, dtype):
    actor, _, s, _, _ = nets
    low, high = bounds(dtype)
    a = kernels.actor_forward(actor, s, HA, low, high)[3]
    assert a.dtype == dtype
    expected = t_actor(torch_mlp(actor, OBS, HA, ACT), torch.tensor(s)).detach().numpy()
    close(a, expected, dtype, "value")
    big = kernels.actor_forward(actor * 100, s, HA, low, high)[3]
    assert np.all(big >= low) and np.all(big <= high)
    close(kernels.act(actor, s[0], HA, low, high), a[0], dtype, "value")


def test_critic_grad_matches_autograd(nets, dtype):
    _, critic, s, a, y = nets
    grad, loss = kernels.critic_grad(critic, np.concatenate([s, a], 1), y, HC)
    assert grad.dtype == dtype
    p = torch_mlp(critic, OBS + ACT, HC, 1)
    t_loss = ((t_critic(p, torch.tensor(s), torch.tensor(a)) - torch.tensor(y)) ** 2).mean()
    t_loss.backward()
    close(loss, t_loss.item(), dtype, "value")
    close(grad, flat(q.grad for q in p), dtype)


def test_actor_grad_matches_autograd(nets, dtype):
    actor, critic, s, _, _ = nets
    low, high = bounds(dtype)
    grad, loss = kernels.actor_grad(actor, critic, s, HA, HC, low, high)
    assert grad.dtype == dtype
    pa = torch_mlp(actor, OBS, HA, ACT)
    pc = torch_mlp(critic, OBS + ACT, HC, 1)
    st = torch.tensor(s)
    j = -t_critic(pc, st, t_actor(pa, st)).mean()
    j.backward()
    close(loss, j.item(), dtype, "value")
    close(grad, flat(q.grad for q in pa), dtype)


@pytest.mark.parametrize("dtype", DTYPES, ids=lambda d: np.dtype(d).name)
def test_adam_matches_torch(dtype):
    rng = np.random.default_rng(0)
    theta = rng.standard_normal(11).astype(dtype)
    m, v = np.zeros(11, dtype), np.zeros(11, dtype)
    tp = torch.tensor(theta.copy(), requires_grad=True)
    opt = torch.optim.Adam([tp], lr=0.01)
    for step in range(1, 6):
        g = rng.standard_normal(11).astype(dtype)
        kernels.adam_step(theta, g, m, v, step, 0.01)
        tp.grad = torch.tensor(g)
        opt.step()
    assert theta.dtype == dtype
    close(theta, tp.detach().numpy(), dtype, "value")


@pytest.mark.parametrize("dtype", DTYPES, ids=lambda d: np.dtype(d).name)
def test_soft_update(dtype):
    target, source = np.zeros(3, dtype), np.ones(3, dtype)
    kernels.soft_update(target, source, 0.01)
    close(target, np.full(3, 0.01), dtype, "value")


def test_td_error_by_hand(nets, dtype):
    actor, critic, s, a, _ = nets
    low, high = bounds(dtype)
    actor_t, critic_t = actor * dtype(0.5), critic * dtype(0.7)
    pa, pc, pct = (
        torch_mlp(actor_t, OBS, HA, ACT),
        torch_mlp(critic, OBS + ACT, HC, 1),
        torch_mlp(critic_t, OBS + ACT, HC, 1),
    )
    s0, a0, s1 = torch.tensor(s[:1]), torch.tensor(a[:1]), torch.tensor(s[1:2])
    for term in (0.0, 1.0):
        q2 = t_critic(pct, s1, t_actor(pa, s1)).item()
        expected = 0.3 + 0.9 * (1 - term) * q2 - t_critic(pc, s0, a0).item()
        got = kernels.td_error(
            actor_t, critic, critic_t, s[0], a[0], 0.3, s[1], term, HA, HC, low, high, 0.9
        )
        close(got, expected, dtype, "value")


def test_ddpg_update_order_critic_actor_targets(nets, dtype):
    """One update equals: critic Adam step, then actor step on the *new* critic, then targets."""
    actor, critic, s, a, _ = nets
    low, high = bounds(dtype)
    rng = np.random.default_rng(1)
    r = rng.standard_normal((B, 1)).astype(dtype)
    term = np.array([[0.0], [1.0], [0.0], [0.0], [1.0], [0.0]], dtype)
    s2 = rng.standard_normal((B, OBS)).astype(dtype)
    at, ct = actor + dtype(0.01), critic - dtype(0.01)
    zeros = [
        np.zeros_like(actor),
        np.zeros_like(actor),
        np.zeros_like(critic),
        np.zeros_like(critic),
    ]
    got = [x.copy() for x in (actor, critic, at, ct)]
    closs, aloss = kernels.ddpg_update(
        *got, *zeros, 1, s, a, r, s2, term, HA, HC, low, high, 0.9, 0.01, 1e-3, 2e-3
    )

    # the same step by hand with torch
    pa, pc = torch_mlp(actor, OBS, HA, ACT), torch_mlp(critic, OBS + ACT, HC, 1)
    pat, pct = torch_mlp(at, OBS, HA, ACT), torch_mlp(ct, OBS + ACT, HC, 1)
    st, s2t = torch.tensor(s), torch.tensor(s2)
    with torch.no_grad():
        yt = torch.tensor(r) + 0.9 * (1 - torch.tensor(term)) * t_critic(
            pct, s2t, t_actor(pat, s2t)
        )
    copt = torch.optim.Adam(pc, lr=2e-3)
    aopt = torch.optim.Adam(pa, lr=1e-3)
    lc = ((t_critic(pc, st, torch.tensor(a)) - yt) ** 2).mean()
    lc.backward()
    copt.step()
    la = -t_critic(pc, st, t_actor(pa, st)).mean()
    aopt.zero_grad()
    la.backward()
    aopt.step()
    close(closs, lc.item(), dtype, "value")
    close(aloss, la.item(), dtype)
    for mine in got:
        assert mine.dtype == dtype
    close(got[0], flat(pa), dtype)
    close(got[1], flat(pc), dtype)
    close(got[2], 0.99 * at + 0.01 * flat(pa), dtype)
    close(got[3], 0.99 * ct + 0.01 * flat(pc), dtype)


# --- compiling and caching (amr_ray/learner/jit.py, precompile.py) ---------------------------
def _signatures():
    from amr_ray.learner.precompile import TRIAL_KERNELS

    return {k.py_func.__name__: set(k.signatures) for k in TRIAL_KERNELS}


def test_precompile_covers_the_signatures_of_a_real_run():
    """What the Docker image compiles at build time is all a trial compiles: a short run of
    an AMR agent and a baseline adds no signature to those of `compile_all`."""
    from amr_ray.config import AgentConfig, AMRConfig
    from amr_ray.learner import compile_cache
    from amr_ray.learner.ddpg import AgentRun
    from amr_ray.learner.precompile import TRIAL_KERNELS, compile_all

    assert len(TRIAL_KERNELS) == compile_cache.KERNELS  # is_warm counts their index files
    compile_all()
    before = _signatures()
    assert all(before.values())
    cfg = AgentConfig(episodes=2, max_episode_steps=30, learning_starts=20, buffer_size=100)
    genome = np.random.default_rng(0).uniform(-1, 1, 25)
    for g in (genome, None):
        run = AgentRun("Pendulum-v1", cfg, AMRConfig(), g, 0)
        list(run)
        run.close()
    assert _signatures() == before


_PROBE = """
from amr_ray.learner import kernels
from amr_ray.learner.precompile import compile_all
compile_all()
st = kernels.explore.stats
print(sum(st.cache_hits.values()), sum(st.cache_misses.values()), kernels.__file__)
"""


def _probe(pkg_root, cache):
    import os
    import subprocess
    import sys

    env = {**os.environ, "PYTHONPATH": str(pkg_root), "NUMBA_CACHE_DIR": str(cache)}
    out = subprocess.run(
        [sys.executable, "-c", _PROBE],
        env=env,
        cwd=pkg_root,
        capture_output=True,
        text=True,
        check=True,
    ).stdout.split()
    hits, misses, file = out[-3:]
    assert file.startswith(str(pkg_root))  # the copy, not the checkout
    assert int(hits) + int(misses) == 2  # explore's two signatures: one per agent.precision
    return int(hits)


@pytest.mark.slow  # three fresh processes, two of them compiling
def test_cache_is_keyed_by_content_not_path(tmp_path):
    """The package at a new path (as `ray job submit --working-dir` unpacks it) loads what a
    copy elsewhere compiled; an edit to any compiled module compiles afresh."""
    import shutil
    from pathlib import Path

    src = Path(kernels.__file__).resolve().parents[1]  # .../amr_ray
    ignore = shutil.ignore_patterns("__pycache__")
    for name in ("a", "b", "c"):
        shutil.copytree(src, tmp_path / name / "amr_ray", ignore=ignore)
    with open(tmp_path / "c" / "amr_ray" / "learner" / "amr.py", "a") as f:
        f.write("\n# an edit\n")
    cache = tmp_path / "cache"
    assert _probe(tmp_path / "a", cache) == 0  # empty cache: compiled
    assert _probe(tmp_path / "b", cache) > 0  # same content, other path: loaded
    assert _probe(tmp_path / "c", cache) == 0  # amr.py edited: kernels.py's entries recompile


_HOLDER = """
import sys, time
from pathlib import Path
from amr_ray.learner import compile_cache
from amr_ray.learner.precompile import compile_all
held, go = Path(sys.argv[1]), Path(sys.argv[2])
with compile_cache.compile_lock(exclusive=True) as taken:
    assert taken
    held.write_text("held")
    deadline = time.monotonic() + 120
    while not go.exists() and time.monotonic() < deadline:
        time.sleep(0.02)
    compile_all()
"""


@pytest.mark.slow  # two fresh processes, one compiling
def test_a_kernel_waits_for_the_precompiler_then_loads_its_code(tmp_path, monkeypatch):
    """While a precompiler holds the cache's compile lock, a process about to compile waits
    for it and then loads from the cache what it compiled (none of its own compiling)."""
    import os
    import subprocess
    import sys
    import time
    from pathlib import Path

    from amr_ray.learner import compile_cache

    root = Path(kernels.__file__).resolve().parents[2]
    cache = tmp_path / "cache"
    env = {**os.environ, "PYTHONPATH": str(root), "NUMBA_CACHE_DIR": str(cache)}
    held, go = tmp_path / "held", tmp_path / "go"
    holder = subprocess.Popen([sys.executable, "-c", _HOLDER, str(held), str(go)], env=env)
    try:
        deadline = time.monotonic() + 120
        while not held.exists() and holder.poll() is None and time.monotonic() < deadline:
            time.sleep(0.02)
        assert held.exists(), "the holder never took the lock"
        monkeypatch.setenv("NUMBA_CACHE_DIR", str(cache))  # compile_cache reads it each call
        with compile_cache.compile_lock(exclusive=False, wait_s=0.0) as taken:
            assert not taken  # held elsewhere: not waited for with wait_s=0
        assert not compile_cache.is_warm()
        # the kernels are compiled only once `go` exists: a probe started now that found
        # them cached can only have waited for the holder
        probe = subprocess.Popen(
            [sys.executable, "-c", _PROBE], env=env, stdout=subprocess.PIPE, text=True
        )
        go.write_text("go")
        out, _ = probe.communicate(timeout=300)
        assert holder.wait(timeout=300) == 0
        hits, misses, _file = out.split()[-3:]
        assert int(hits) == 2 and int(misses) == 0  # both precisions' signatures
    finally:
        holder.kill()
    assert compile_cache.is_warm()
    from amr_ray.service import warm_up

    assert warm_up.start() is None  # a warm cache: nothing to start


def test_float32_tanh_is_within_one_ulp():
    """jit.tanh at float32 (the actor's output, computed by a series in float64 arithmetic)
    against tanh correctly rounded to float32; at float64 it is libm's (the golden check of a
    run)."""
    import numba

    from amr_ray.learner.jit import tanh

    @numba.njit
    def apply(x, out):
        for i in range(x.shape[0]):
            out[i] = tanh(x[i])

    rng = np.random.default_rng(0)
    scales = (1e-6, 1e-4, 2.0**-12, 1e-3, 0.1, 1.0, 5.0, 20.0)
    x = np.concatenate([rng.standard_normal(20_000) * s for s in scales]).astype(np.float32)
    x = np.concatenate([x, np.float32([0.0, 2.0**-12, -(2.0**-12), 1e-38, 100.0, -100.0])])
    got = np.empty_like(x)
    apply(x, got)
    want = np.tanh(x.astype(np.float64)).astype(np.float32)
    ulps = np.abs(got.view(np.int32).astype(np.int64) - want.view(np.int32).astype(np.int64))
    assert ulps.max() <= 1
    special = np.float32([np.nan, np.inf, -np.inf, -0.0])
    out = np.empty_like(special)
    apply(special, out)
    assert np.isnan(out[0]) and out[1] == 1.0 and out[2] == -1.0
    assert out[3] == 0.0 and np.signbit(out[3])


def test_one_row_passes_are_the_batch_passes_bit_for_bit(nets, dtype):
    """act / explore / td_error run one-row passes along the units (`_actor_forward1`,
    `_critic_q1`); each output adds the same terms in the same order as the batch passes, so
    they agree exactly, not to a tolerance."""
    actor, critic, s, a, _ = nets
    low, high = bounds(dtype)
    batch = kernels.actor_forward(actor, s, HA, low, high)[3]
    q = kernels.critic_forward(critic, np.concatenate([s, a], 1), HC)[2][:, 0]
    for i in range(B):
        np.testing.assert_array_equal(kernels.act(actor, s[i], HA, low, high), batch[i])
        zero = np.zeros(ACT)
        np.testing.assert_array_equal(kernels.explore(actor, s[i], zero, HA, low, high), batch[i])
        # td_error with gamma 0 and r 0 is -Q(s, a): the one-row critic
        got = kernels.td_error(
            actor, critic, critic, s[i], a[i], 0.0, s[i], 0.0, HA, HC, low, high, 0.0
        )
        assert -got == float(q[i])
