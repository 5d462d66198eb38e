"""The agent's random draws inside compiled code, from its own `np.random.Generator`.

A fused DDPG step (step.py) draws a minibatch's uniforms and the next action's normals. Drawn
in Python (`rng.random(32)`, `rng.standard_normal(k)`) they cost ~2.6 us a Reacher step, more
than the AMR's features; drawn here they cost a few hundred nanoseconds. They are the *same*
numbers from the *same* stream: compiled code advances the generator's own PCG64 state, in
place, through a view of its memory (`LiveState`), with NumPy's algorithms copied exactly:

- `next_uint64`: PCG64 (XSL-RR 128/64, NumPy's default bit generator): the 128-bit LCG
  step, then the output of the new state (numpy/random/src/pcg64/pcg64.h).
- `next_double`: (next_uint64 >> 11) * 2**-53, as `Generator.random`.
- `standard_normal`: NumPy's 256-step ziggurat (`random_standard_normal`,
  numpy/random/src/distributions/distributions.c), with its tables as numba ships them.

So a run is bit for bit the run the Python draws gave (tests/test_draws.py checks the streams
against NumPy over millions of draws, the ziggurat's rare branches included;
benchmarks/learner_digest.py the runs), the Generator's `state` (checkpoints, resume) stays
the one truth, and Python draws before and after continue the same stream.
"""

from __future__ import annotations

import ctypes

import numpy as np
from numba.np.random._constants import (  # NumPy's ziggurat tables, as numba's Generator uses
    fi_double,
    ki_double,
    wi_double,
    ziggurat_nor_inv_r,
    ziggurat_nor_r,
)

from amr_ray.learner.jit import helper

_U32 = np.uint64(0xFFFFFFFF)
_S32 = np.uint64(32)
# PCG_DEFAULT_MULTIPLIER_128, high and low 64 bits
_MUL_HI = np.uint64(2549297995355413924)
_MUL_LO = np.uint64(4865540595714422341)
_TO_DOUBLE = 1.0 / 9007199254740992.0  # 2**-53


class LiveState:
    """A uint64[4] view (state low, state high, increment low, increment high) of a PCG64
    generator's state *in its own memory*, so compiled code advances the generator itself.

    `LiveState.of(rng)` is None when it cannot be had: another bit generator, or a NumPy
    whose PCG64 state is not laid out as a native 128-bit pair (checked against
    `bit_generator.state`); the caller then draws in Python. Copying or pickling a LiveState
    rebuilds the view on the copied generator (a copied array would alias nothing)."""

    __slots__ = ("bit_generator", "words")

    def __init__(self, bit_generator: np.random.PCG64, words: np.ndarray) -> None:
        self.bit_generator = bit_generator  # keeps the memory `words` points into alive
        self.words = words

    @classmethod
    def of(cls, rng: np.random.Generator) -> LiveState | None:
        bg = rng.bit_generator
        if type(bg) is not np.random.PCG64:
            return None
        try:
            # pcg64_state's first member points to the {state, inc} pair of 128-bit words
            pair = ctypes.c_void_p.from_address(bg.ctypes.state_address).value
            if not pair:
                return None
            words = np.ctypeslib.as_array((ctypes.c_uint64 * 4).from_address(pair))
        except (AttributeError, TypeError, ValueError):
            return None
        live = cls(bg, words)
        return live if live._matches() else None

    def _matches(self) -> bool:
        st = self.bit_generator.state["state"]
        lo, hi, inc_lo, inc_hi = (int(w) for w in self.words)
        return st["state"] == (hi << 64) | lo and st["inc"] == (inc_hi << 64) | inc_lo

    def __reduce__(self):
        return _rebuild, (self.bit_generator,)


def _rebuild(bit_generator: np.random.PCG64) -> LiveState | None:
    return LiveState.of(np.random.Generator(bit_generator))


@helper
def _mulhi(a, b):
    """The high 64 bits of the 128-bit product a * b of two uint64."""
    a_lo, a_hi = a & _U32, a >> _S32
    b_lo, b_hi = b & _U32, b >> _S32
    t = a_hi * b_lo + ((a_lo * b_lo) >> _S32)
    w = (t & _U32) + a_lo * b_hi
    return a_hi * b_hi + (t >> _S32) + (w >> _S32)


@helper
def next_uint64(st):
    """PCG64's next output: state = state * MUL + inc (mod 2**128), then XSL-RR of it."""
    lo, hi = st[0], st[1]
    new_hi = _mulhi(lo, _MUL_LO) + lo * _MUL_HI + hi * _MUL_LO
    new_lo = lo * _MUL_LO
    out_lo = new_lo + st[2]
    carry = np.uint64(1) if out_lo < new_lo else np.uint64(0)
    out_hi = new_hi + st[3] + carry
    st[0] = out_lo
    st[1] = out_hi
    value = out_hi ^ out_lo
    rot = out_hi >> np.uint64(58)
    return (value >> rot) | (value << ((np.uint64(64) - rot) & np.uint64(63)))


@helper
def next_double(st):
    """`Generator.random()`: a uniform in [0, 1) of 53 random bits."""
    return np.float64(next_uint64(st) >> np.uint64(11)) * _TO_DOUBLE


@helper
def standard_normal(st):
    """`Generator.standard_normal()`: NumPy's ziggurat, line for line."""
    while True:
        r = next_uint64(st)
        idx = np.intp(r & np.uint64(0xFF))
        r >>= np.uint64(8)
        rabs = (r >> np.uint64(1)) & np.uint64(0x000FFFFFFFFFFFFF)
        x = np.float64(rabs) * wi_double[idx]
        if r & np.uint64(1):
            x = -x
        if rabs < ki_double[idx]:
            return x  # 99.3% of draws end here
        if idx == 0:  # the tail beyond ziggurat_nor_r
            while True:
                xx = -ziggurat_nor_inv_r * np.log1p(-next_double(st))
                yy = -np.log1p(-next_double(st))
                if yy + yy > xx * xx:
                    if (rabs >> np.uint64(8)) & np.uint64(1):
                        return -(ziggurat_nor_r + xx)
                    return ziggurat_nor_r + xx
        elif (fi_double[idx - 1] - fi_double[idx]) * next_double(st) + fi_double[idx] < np.exp(
            -0.5 * x * x
        ):
            return x
