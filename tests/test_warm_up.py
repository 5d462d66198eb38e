"""service/warm_up.py without a cluster: which nodes get a warm-up task, and what a node's
warm-up reports in a process of its own (compiled into an empty cache, then loaded).
The cluster test (tests/test_cluster_warm_up_e2e.py) shows a worker node's trials loading."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

from amr_ray.learner.precompile import TRIAL_KERNELS
from amr_ray.service.warm_up import other_nodes

_WARM = (
    "import json; from amr_ray.service import warm_up; print(json.dumps(warm_up.warm_this_node()))"
)


def test_every_alive_node_but_the_drivers() -> None:
    nodes = [
        {"NodeID": "head", "Alive": True},
        {"NodeID": "w1", "Alive": True},
        {"NodeID": "w2", "Alive": False},  # dead nodes stay in ray.nodes()
        {"NodeID": "w3", "Alive": True},
    ]
    assert other_nodes(nodes, "head") == ["w1", "w3"]
    assert other_nodes(nodes, None) == ["head", "w1", "w3"]  # a driver outside the cluster


@pytest.mark.slow  # compiles every kernel once (~5 s on an idle core)
def test_a_nodes_warm_up_compiles_into_an_empty_cache_then_loads(tmp_path) -> None:
    env = {**os.environ, "NUMBA_CACHE_DIR": str(tmp_path)}

    def warm() -> dict:
        p = subprocess.run([sys.executable, "-c", _WARM], env=env, capture_output=True,
                           text=True, timeout=600)  # fmt: skip
        assert p.returncode == 0, p.stderr
        return json.loads(p.stdout.splitlines()[-1])

    cold = warm()
    assert sorted(cold["compiled"]) == sorted(k.py_func.__name__ for k in TRIAL_KERNELS)
    assert cold["cache_dir"].startswith(str(tmp_path))
    assert warm()["compiled"] == []


_WARM_ONE = (
    "import json; from amr_ray.learner import compile_cache; from amr_ray.service import warm_up;"
    " out = warm_up.warm_this_node(('float32',));"
    " out['warm'] = {p: compile_cache.is_warm((p,)) for p in compile_cache.PRECISIONS};"
    " out['start_f32'] = warm_up.start(('float32',)) is None; print(json.dumps(out))"
)


@pytest.mark.slow  # compiles every kernel once, float32 only
def test_a_warm_up_of_one_precision_marks_only_that_one_warm(tmp_path) -> None:
    """A run warms only its agent.precision: afterwards the cache counts as warm for it (no
    background compile is started) and not for the other, whose trials still need one."""
    env = {**os.environ, "NUMBA_CACHE_DIR": str(tmp_path)}
    p = subprocess.run([sys.executable, "-c", _WARM_ONE], env=env, capture_output=True,
                       text=True, timeout=600)  # fmt: skip
    assert p.returncode == 0, p.stderr
    out = json.loads(p.stdout.splitlines()[-1])
    assert sorted(out["compiled"]) == sorted(k.py_func.__name__ for k in TRIAL_KERNELS)
    assert out["warm"] == {"float32": True, "float64": False}
    assert out["start_f32"] is True
