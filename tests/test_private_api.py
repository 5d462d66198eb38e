"""Canaries for the private APIs the project relies on (issue 17).

learner/jit.py plugs a content-keyed cache into numba through numba's private cache classes
and sets numba's optimisation level while it compiles; service/results_callback.py trims the
payload out of the result dict Tune hands its callbacks, relying on Tune keeping that very
dict as the trial's last result; service/evaluate.py sets argparse's private negative-number
matcher so that `--shifts -3,-2` parses. Neither is a public API, so a new numba or Ray may change
them without notice, and the symptom would be far from the cause or silent: every trial
compiling again, the cache keyed by path again, OPT_LEVEL ignored, Tune's experiment state
growing with every report. Each test here fails naming the private API and the version it
was checked on; after an upgrade, re-check the named use and update CHECKED.
"""

from __future__ import annotations

import inspect
from collections.abc import Callable
from pathlib import Path
from typing import Any
from unittest import mock

import pytest

# the versions on which the private uses below were read and checked (pyproject.toml caps
# numba to this minor and pins Ray exactly, for these reasons)
CHECKED = {"numba": "0.68", "ray": "2.61.0"}


def _fail(api: str, package: str, why: str) -> str:
    import importlib

    version = importlib.import_module(package).__version__
    return (
        f"private API {api} ({package} {version}; checked on {CHECKED[package]}): {why}."
        " Re-check its use before upgrading, then update tests/test_private_api.py CHECKED."
    )


# -- numba: learner/jit.py ------------------------------------------------------------------
NUMBA_PRIVATE = (
    "numba.core.caching._CacheLocator (subclassed: _ContentKeyedLocator)",
    "numba.core.caching.CompileResultCacheImpl._locator_classes",
    "numba.core.caching.FunctionCache._impl_class",
    "Dispatcher._cache (replaced) and Dispatcher.compile (wrapped)",
    "numba.core.config._OptLevel and numba.config.OPT (set while compiling)",
)


def test_numba_is_the_version_jit_py_was_checked_on() -> None:
    import numba

    minor = ".".join(numba.__version__.split(".")[:2])
    assert minor == CHECKED["numba"], _fail(
        "; ".join(NUMBA_PRIVATE), "numba", "learner/jit.py uses all of these"
    )


def test_numba_cache_locator_abstract_methods_are_the_ones_jit_py_defines() -> None:
    from numba.core import caching

    from amr_ray.learner.jit import _ContentKeyedLocator

    api = "numba.core.caching._CacheLocator"
    assert issubclass(_ContentKeyedLocator, caching._CacheLocator), _fail(api, "numba", "gone")
    missing = set(caching._CacheLocator.__abstractmethods__) - set(vars(_ContentKeyedLocator))
    assert not missing, _fail(api, "numba", f"new abstract methods {sorted(missing)}")
    # jit.py's from_function calls it; numba calls from_function(py_func, py_file)
    assert list(inspect.signature(caching._CacheLocator.ensure_cache_path).parameters) == [
        "self"
    ], _fail(f"{api}.ensure_cache_path", "numba", "its signature changed")
    got = list(inspect.signature(caching._CacheLocator.from_function).parameters)
    assert got == ["py_func", "py_file"], _fail(
        f"{api}.from_function", "numba", f"its parameters are now {got}"
    )


def test_numba_cache_impl_takes_the_locator_and_impl_hooks_jit_py_sets() -> None:
    from numba.core import caching

    from amr_ray.learner import jit

    api = "numba.core.caching.CompileResultCacheImpl._locator_classes"
    classes = getattr(caching.CompileResultCacheImpl, "_locator_classes", None)
    assert isinstance(classes, list) and all(
        issubclass(c, caching._CacheLocator) for c in classes
    ), _fail(api, "numba", "no longer a list of locator classes")
    api = "numba.core.caching.FunctionCache._impl_class"
    assert getattr(caching.FunctionCache, "_impl_class", None) is caching.CompileResultCacheImpl, (
        _fail(api, "numba", "FunctionCache no longer names its impl there")
    )
    assert jit._CacheImpl._locator_classes[0] is jit._ContentKeyedLocator


def _square(x: float) -> float:
    return x * x


def test_entry_caches_by_content_through_the_private_hooks(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The whole chain in one process: jit.entry's dispatcher compiles through its wrapped
    `compile` at OPT_LEVEL, its cache file lands in the content-keyed directory, and a second
    dispatcher of the same function loads it from there instead of compiling."""
    import numba as nb

    from amr_ray.learner import compile_cache, jit

    monkeypatch.setenv("NUMBA_CACHE_DIR", str(tmp_path))  # compile_cache reads it each call
    monkeypatch.delenv("NUMBA_OPT", raising=False)
    seen: list[int] = []
    real_compile = nb.core.dispatcher.Dispatcher.compile

    def spy(self: Any, sig: Any) -> Any:
        seen.append(int(nb.config.OPT))  # the level numba's pass builders read right now
        return real_compile(self, sig)

    with mock.patch.object(nb.core.dispatcher.Dispatcher, "compile", spy):
        first = jit.entry(_square)
        api = "Dispatcher._cache"
        assert isinstance(first._cache, jit._FunctionCache), _fail(api, "numba", "not used")
        assert isinstance(first._cache._impl.locator, jit._ContentKeyedLocator), _fail(
            "numba.core.caching._CacheLocator", "numba", "jit.py's locator was not chosen"
        )
        assert first(3.0) == 9.0
        assert seen == [jit.OPT_LEVEL], _fail(
            "Dispatcher.compile / numba.config.OPT", "numba", f"compiled at {seen}"
        )
        assert sum(first.stats.cache_misses.values()) == 1
        assert list(compile_cache.cache_dir().glob("*_square*.nbi")), _fail(
            "numba.core.caching._CacheLocator.get_cache_path", "numba", "no index file there"
        )
        second = jit.entry(_square)
        assert second(4.0) == 16.0
    assert sum(second.stats.cache_hits.values()) == 1, _fail(
        "Dispatcher._cache", "numba", "a second dispatcher compiled instead of loading"
    )


def test_numba_reads_config_opt_when_it_compiles() -> None:
    """jit.py's OPT_LEVEL works by setting numba.config.OPT around each compile: numba must
    read it then (its codegen module), not once at import."""
    from numba.core import codegen
    from numba.core import config as nb_config

    assert int(nb_config._OptLevel(1)) == 1, _fail("numba.core.config._OptLevel", "numba", "?")
    assert "config.OPT" in inspect.getsource(codegen), _fail(
        "numba.config.OPT", "numba", "numba.core.codegen no longer reads it"
    )


# -- Ray Tune: service/results_callback.py ---------------------------------------------------
TUNE_PRIVATE = (
    "ray.tune.execution.tune_controller.TuneController._process_trial_result: the result"
    " dict a Callback's on_trial_result may edit in place is the one kept as last_result"
)


def test_ray_is_the_version_results_callback_was_checked_on() -> None:
    import ray

    assert ray.__version__ == CHECKED["ray"], _fail(
        TUNE_PRIVATE, "ray", "service/results_callback.py relies on it"
    )


def _process(callback_on_result: Callable[[dict], None], result: dict) -> list[dict]:
    """Tune's own `_process_trial_result` on a stand-in controller and trial: what the trial
    was given as its last result."""
    from ray.tune import Callback
    from ray.tune.callback import CallbackList
    from ray.tune.execution.tune_controller import TuneController
    from ray.tune.schedulers import TrialScheduler

    class Trim(Callback):
        def on_trial_result(self, iteration, trials, trial, result, **info):  # type: ignore[override]
            callback_on_result(result)

    kept: list[dict] = []
    trial = mock.MagicMock(trial_id="t0", is_saving=False)
    trial.should_stop.return_value = False
    trial.update_last_result.side_effect = kept.append
    ctl = mock.MagicMock(_iteration=0, _trials=[trial], _total_time=0.0)
    ctl._stopper.return_value = False
    ctl._scheduler_alg.on_trial_result.return_value = TrialScheduler.CONTINUE
    ctl._callbacks = CallbackList([Trim()])
    ctl._cached_trial_decisions = {}
    TuneController._process_trial_result(ctl, trial, result)
    return kept


def test_tune_keeps_the_result_a_callback_trimmed_in_place() -> None:
    result = {"training_iteration": 1, "return": 1.0, "history": [[1.0] * 8] * 4}
    kept = _process(lambda r: r.pop("history"), result)
    assert len(kept) == 1, _fail(TUNE_PRIVATE, "ray", f"last result set {len(kept)} times")
    assert kept[0] is result and "history" not in kept[0], _fail(
        TUNE_PRIVATE, "ray", "Tune keeps a copy taken before the callbacks ran"
    )
    assert kept[0]["return"] == 1.0


# -- argparse: service/evaluate.py ----------------------------------------------------------
def test_argparse_reads_a_negative_list_as_a_value_through_its_private_matcher() -> None:
    """evaluate sets ArgumentParser._negative_number_matcher (private) so that
    `--shifts -3,-2` reads "-3,-2" as the option's value, not as an unknown option; a new
    Python that renames or ignores it would break that form (`--shifts=-3,-2` keeps working)."""
    import argparse
    import sys

    from amr_ray.cli import build_parser

    assert hasattr(argparse.ArgumentParser(), "_negative_number_matcher"), (
        f"private API argparse.ArgumentParser._negative_number_matcher is gone in Python"
        f" {sys.version.split()[0]}: service/evaluate.py sets it"
    )
    args = build_parser("evaluate").parse_args(["evaluate", "x/results", "--shifts", "-3,-2"])
    assert args.shifts == [-3.0, -2.0], (
        "private API argparse.ArgumentParser._negative_number_matcher no longer makes"
        " `--shifts -3,-2` a value (service/evaluate.py)"
    )
