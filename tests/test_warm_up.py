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
