"""draws.py: compiled code draws NumPy's own stream from the generator's own state."""

from __future__ import annotations

import copy
import pickle

import numba as nb
import numpy as np
import pytest

from amr_ray.learner.draws import LiveState, next_double, standard_normal, ziggurat_nor_r


@nb.njit
def _draw(words, n_u, n_z):
    u = np.empty(n_u)
    for i in range(n_u):
        u[i] = next_double(words)
    z = np.empty(n_z)
    for i in range(n_z):
        z[i] = standard_normal(words)
    return u, z


@pytest.mark.parametrize("seed", [0, 1, 12345, 2**63 + 7])
def test_compiled_draws_are_numpys_stream_exactly(seed):
    """A million normals reach the ziggurat's rarer branches (the wedges, ~0.7% of draws, and
    the tail beyond r, ~0.03%): every draw equals NumPy's, and so does the state after."""
    ours, numpys = np.random.default_rng(seed), np.random.default_rng(seed)
    live = LiveState.of(ours)
    assert live is not None
    u, z = _draw(live.words, 1000, 1_000_000)
    np.testing.assert_array_equal(u, numpys.random(1000))
    np.testing.assert_array_equal(z, numpys.standard_normal(1_000_000))
    assert (np.abs(z) > ziggurat_nor_r).sum() > 50  # the tail branch ran, many times
    assert ours.bit_generator.state == numpys.bit_generator.state


def test_python_and_compiled_draws_continue_one_stream():
    ours, numpys = np.random.default_rng(5), np.random.default_rng(5)
    words = LiveState.of(ours).words
    got = [ours.random(3), *_draw(words, 32, 6), ours.standard_normal(4), *_draw(words, 1, 0)]
    want = [numpys.random(3), numpys.random(32), numpys.standard_normal(6)]
    want += [numpys.standard_normal(4), numpys.random(1), np.empty(0)]
    for g, w in zip(got, want, strict=True):
        np.testing.assert_array_equal(g, w)


def test_a_restored_state_is_seen_through_the_same_view():
    """Checkpoints restore `bit_generator.state` in place (AgentRun.load_state_dict)."""
    rng = np.random.default_rng(8)
    words = LiveState.of(rng).words
    saved = rng.bit_generator.state
    first = _draw(words, 4, 4)
    rng.bit_generator.state = saved
    again = _draw(words, 4, 4)
    for a, b in zip(first, again, strict=True):
        np.testing.assert_array_equal(a, b)


@pytest.mark.parametrize("how", ["deepcopy", "pickle"])
def test_a_copied_live_state_views_the_copied_generator(how):
    rng = np.random.default_rng(2)
    live = LiveState.of(rng)
    pair = (
        copy.deepcopy((rng, live)) if how == "deepcopy" else pickle.loads(pickle.dumps((rng, live)))
    )
    rng2, live2 = pair
    assert live2.words.ctypes.data != live.words.ctypes.data
    assert live2.bit_generator is rng2.bit_generator
    u2, _ = _draw(live2.words, 5, 0)
    np.testing.assert_array_equal(u2, rng.random(5))  # the copy's stream: the original's
    np.testing.assert_array_equal(rng2.random(3), rng.random(3))  # and it advanced the copy


def test_other_bit_generators_have_no_live_state_and_the_agent_takes_the_four_calls():
    from amr_ray.config import AgentConfig, AMRConfig
    from amr_ray.learner.ddpg import DDPGAgent

    mt = np.random.Generator(np.random.MT19937(0))
    assert LiveState.of(mt) is None
    low, high = -np.ones(2), np.ones(2)
    slow = DDPGAgent(4, low, high, AgentConfig(), AMRConfig(), None, mt)
    fast = DDPGAgent(4, low, high, AgentConfig(), AMRConfig(), None, np.random.default_rng(0))
    assert not slow.fused and fast.fused
