"""How the learner's kernels are compiled and cached: the numba decorators of kernels.py/amr.py.

Compiling everything takes a fresh process a few seconds (kernels.py says how it is kept
short); the result is cached on disk, in a directory keyed by the *content* of the modules
with compiled code (`compile_cache.SOURCES`), not by their path as numba's own cache is. So a
job shipped with `ray job submit --working-dir` (which unpacks the code at a new path)
loads what an earlier job, the Docker image build, or `python -m amr_ray.learner.precompile`
compiled on that node, and an edit to any of these modules (amr.py's compiled code calls
kernels.py's) recompiles all of them, where numba's cache would only see the edited file.

The cache lives under `$NUMBA_CACHE_DIR` if set, else `$XDG_CACHE_HOME/amr-ray/numba`
(default `~/.cache/amr-ray/numba`), in `learner-<digest>/` (compile_cache.py, which also holds
the lock a background precompiler takes); if that is not writable, numba's own locations are
used (next to the sources, then the user-wide numba cache).
"""

from __future__ import annotations

import math
import os
from typing import ClassVar

import numba as nb
import numpy as np
from numba.core import caching
from numba.core import config as nb_config
from numba.extending import intrinsic, overload

from amr_ray.learner import compile_cache
from amr_ray.learner.compile_cache import cache_dir, source_digest

__all__ = ["cache_dir", "entry", "helper", "inlined", "like", "prefetch", "source_digest", "tanh"]

# No fastmath: it lets LLVM reassociate sums, and every sum here has one fixed order, so a
# float64 run stays bit for bit what it was (and float32 and float64 run the same code).
_FLAGS = {"fastmath": False, "error_model": "numpy"}


class _ContentKeyedLocator(caching._CacheLocator):
    def __init__(self, py_func, py_file):
        self._py_file = py_file  # numba's warnings read it
        self._lineno = py_func.__code__.co_firstlineno
        self._cache_path = str(cache_dir())

    def get_cache_path(self):
        return self._cache_path

    def get_source_stamp(self):
        return source_digest()

    def get_disambiguator(self):
        return str(self._lineno)

    @classmethod
    def from_function(cls, py_func, py_file):
        self = cls(py_func, py_file)
        try:
            self.ensure_cache_path()
        except OSError:
            return None  # not writable: the next locator (numba's own) is tried
        return self


class _CacheImpl(caching.CompileResultCacheImpl):
    _locator_classes: ClassVar[list] = [
        _ContentKeyedLocator,
        *caching.CompileResultCacheImpl._locator_classes,
    ]


class _FunctionCache(caching.FunctionCache):
    _impl_class = _CacheImpl


# LLVM optimisation level for the kernels (numba's default is 3). Measured on the paper's
# sizes: the same update, act and augment times at 1 as at 3 (the loops are simple and the
# vectoriser runs at both), and about 1.5 s less compiling. NUMBA_OPT, if set, wins.
OPT_LEVEL = 1


def _compiling(compile_):
    """numba's `compile`, after waiting for a precompiler that holds the cache's lock, at
    OPT_LEVEL."""

    def compile_after_precompiler(sig):
        if not compile_cache.holding_lock():
            with compile_cache.compile_lock(exclusive=False):
                pass  # a precompiler running now: wait, then numba's compile loads its result
        if "NUMBA_OPT" in os.environ:
            return compile_(sig)
        saved = nb.config.OPT  # read by numba's pass builders while it compiles
        nb.config.OPT = nb_config._OptLevel(OPT_LEVEL)
        try:
            return compile_(sig)
        finally:
            nb.config.OPT = saved

    return compile_after_precompiler


def entry(fn):
    """A function Python calls: compiled on its first call (with the helpers it calls, at
    OPT_LEVEL), cached on disk by content."""
    dispatcher = nb.njit(nogil=True, **_FLAGS)(fn)
    dispatcher._cache = _FunctionCache(dispatcher.py_func)
    dispatcher.compile = _compiling(dispatcher.compile)
    return dispatcher


# A function only compiled code calls: compiled (with its callers) when one of them is, and
# without the Python and C wrappers numba would otherwise build for it.
helper = nb.njit(no_cpython_wrapper=True, no_cfunc_wrapper=True, **_FLAGS)

# A few lines of calls: copied into each caller's numba IR, so no library of its own is
# optimised and emitted. (Inlining large bodies this way compiles much slower than `helper`.)
inlined = nb.njit(inline="always", **_FLAGS)


def like(x, arr):
    """`x` as a scalar of `arr`'s dtype (or of the scalar `arr`'s type), in compiled code.

    Why: a kernel compiles once per dtype (agent.precision), and a Python float literal is
    float64 in numba, so `u + 1.0` on float32 data would compute in float64 and convert back
    on every element (and stop the loop vectorising 8-wide). At float64 `like(1.0, u)` is
    1.0 itself: the float64 kernels do exactly the arithmetic they did with literals."""
    return x


@overload(like, jit_options={"no_cpython_wrapper": True})
def _like(x, arr):
    from numba import types

    dtype = arr.dtype if isinstance(arr, types.Array) else arr  # an array or a scalar
    return lambda x, arr: dtype(x)


def tanh(x):
    """tanh(x) of a float32 or float64 scalar, in compiled code.

    float64: np.tanh itself (libm's), so float64 runs stay bit for bit what they were.
    float32: computed in float64 arithmetic with no call in it, so that a loop of them
    vectorises (libm's exp or tanh is a scalar call per element: ~2 us per batch of the
    paper's HalfCheetah actor, 32 x 6 outputs, of a ~30 us update). With t = -2|x| / 64
    (|x| clamped at 10, where tanh rounds to 1 in float32), e = exp(t) - 1 by its Taylor
    series to t**12 (truncation < 2e-16 relative on [-0.3125, 0]), six doublings
    e <- e (2 + e) to exp(-2|x|) - 1 (as expm1: no cancellation near 0), then
    tanh|x| = -e / (2 + e) and x's sign (NaN stays NaN, -0 stays -0). Relative error ~1e-15,
    ten million times under float32's half ulp, so the float32 result is tanh correctly
    rounded but for inputs within ~1e-15 of a rounding midpoint: within one ulp always
    (tests/test_kernels.py: 0 ulps on its 160,006 inputs)."""
    return np.tanh(x)


# (numpy's error model: python's checks each division for a zero divisor, a branch that keeps
# a loop of tanh from vectorising)
@overload(tanh, jit_options={"no_cpython_wrapper": True, "error_model": "numpy"})
def _tanh(x):
    from numba import types

    if x == types.float32:

        def tanh32(x):
            v = np.float64(x)
            a = abs(v)
            a = 10.0 if a > 10.0 else a  # (a select: NaN passes through)
            t = a * (-2.0 / 64.0)
            # expm1(t) = t sum_k t**k / (k + 1)!, by Horner's rule (written out: a loop over
            # a tuple of the constants kept the element loop from vectorising)
            p = 1.0 / 479001600.0
            p = p * t + 1.0 / 39916800.0
            p = p * t + 1.0 / 3628800.0
            p = p * t + 1.0 / 362880.0
            p = p * t + 1.0 / 40320.0
            p = p * t + 1.0 / 5040.0
            p = p * t + 1.0 / 720.0
            p = p * t + 1.0 / 120.0
            p = p * t + 1.0 / 24.0
            p = p * t + 1.0 / 6.0
            p = p * t + 0.5
            e = (p * t + 1.0) * t  # exp(t) - 1
            for _ in range(6):
                e = e * (2.0 + e)  # exp(2t) - 1 from exp(t) - 1
            return np.float32(math.copysign(-e / (2.0 + e), v))

        return tanh32
    return lambda x: np.tanh(x)


@intrinsic
def prefetch(typingctx, arr, i, j):
    """Ask the CPU to bring arr[i, j]'s cache line in (LLVM's prefetch: read, keep in all
    levels), for a 2-D C-contiguous array, without waiting for it. A hint: no value changes.
    Why: a minibatch is 32 rows at random in a 10,000-row replay memory, mostly not in cache.
    In a compiled loop of updates their misses cost a Reacher update here ~6 of ~21 us; known
    a step ahead (step.observe), they can arrive during env.step. In the learning loop that
    measured ~3% of a step (benchmarks/README.md)."""
    from llvmlite import ir
    from numba import types
    from numba.core import cgutils

    if not (isinstance(arr, types.Array) and arr.ndim == 2 and arr.layout == "C"):
        return None

    def codegen(context, builder, signature, args):
        aryty = signature.args[0]
        ary = context.make_array(aryty)(context, builder, args[0])
        index = [
            context.cast(builder, v, ty, types.intp)
            for v, ty in zip(args[1:], signature.args[1:], strict=True)
        ]
        ptr = cgutils.get_item_pointer2(
            context, builder, data=ary.data, shape=cgutils.unpack_tuple(builder, ary.shape),
            strides=cgutils.unpack_tuple(builder, ary.strides), layout=aryty.layout,
            inds=index, wraparound=False,
        )  # fmt: skip
        i8p, i32 = ir.IntType(8).as_pointer(), ir.IntType(32)
        fnty = ir.FunctionType(ir.VoidType(), [i8p, i32, i32, i32])
        fn = cgutils.get_or_insert_function(builder.module, fnty, "llvm.prefetch.p0")
        # (address, 0 = read, 3 = keep in every cache level, 1 = data)
        builder.call(fn, [builder.bitcast(ptr, i8p), *(ir.Constant(i32, c) for c in (0, 3, 1))])
        return context.get_dummy_value()

    return types.void(arr, i, j), codegen
