"""Keep Tune's trial actors warm across a GA generation barrier.

With `reuse_actors=True`, Tune (2.61) caches a finished trial's actor only while trials are
staged that need one, plus one actor at most otherwise. At a generation barrier nothing is
staged (the Searcher cannot breed before the generation's last trial completes), so all but
one actor are stopped; in the next generation that one cached actor takes each staged trial
before a new actor can finish starting (~4 s here), and trials shorter than that run one at
a time. Measured before this patch: a paper-scale Reacher generation (12 trials of ~4 s)
took ~56 s on 2 CPUs, i.e. serially; on a cluster all but one CPU would idle.

This cache keeps up to one generation's worth of idle actors instead. Their CPUs would be
idle at the barrier anyway, and Tune still empties the cache when the search is finished.
It replaces the `_ObjectCache` name that `TuneController` instantiates, in this driver
process only, and only for the Ray version it was written against.
"""

from __future__ import annotations

import logging
from collections.abc import Generator
from typing import Any

import ray

log = logging.getLogger(__name__)

_FOR_RAY = "2.61.0"


def _cache_class(keep: int) -> type:
    from ray.tune.utils.object_cache import _ObjectCache

    class KeepWarmActorCache(_ObjectCache):
        """Tune's `_ObjectCache`, keeping up to `keep` idle actors however few are staged."""

        def cache_object(self, key: Any, obj: Any) -> bool:
            if self._num_cached_objects < keep:
                self._cached_objects[key].append(obj)
                self._num_cached_objects += 1
                return True
            return super().cache_object(key, obj)

        def flush_cached_objects(self, force_all: bool = False) -> Generator[Any, None, None]:
            if force_all:
                yield from super().flush_cached_objects(force_all=True)
                return
            for objs in self._cached_objects.values():
                while objs and self._num_cached_objects > keep:
                    self._num_cached_objects -= 1
                    yield objs.pop(0)

    return KeepWarmActorCache


def keep_actors_warm(keep: int) -> bool:
    """Make Tune keep up to `keep` idle trial actors. Returns whether it was installed."""
    if ray.__version__ != _FOR_RAY:
        log.warning(
            "Ray %s: actor cache patch written for %s, not installed", ray.__version__, _FOR_RAY
        )
        return False
    from ray.tune.execution import tune_controller

    if not hasattr(tune_controller, "_ObjectCache"):
        log.warning("ray.tune.execution.tune_controller has no _ObjectCache: not patched")
        return False
    tune_controller._ObjectCache = _cache_class(keep)
    return True
