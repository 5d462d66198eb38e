"""Fixtures shared by several test files. Plain helpers they share are importable from
tests/_service.py (running `amr-ray`, holding a trial, SIGKILL and waiting on a run, reading
a store), tests/_ray_cluster.py (a throwaway multi-node cluster, `ray job submit`) and
tests/_s3.py (a moto S3 server); fixtures live here so that no test file imports another (a
test module imported by another is loaded twice, under two names)."""

from __future__ import annotations

from collections.abc import Iterator

import pandas as pd
import pytest

from tests._ray_cluster import LocalCluster, cluster_root, running
from tests._service import TINY, check_complete, ray_tmpdir, run_amr, smoke_run


@pytest.fixture(scope="module")
def tiny_clean(tmp_path_factory: pytest.TempPathFactory) -> pd.DataFrame:
    """An uninterrupted tiny run: the reference the failure runs are compared with."""
    storage = tmp_path_factory.mktemp("clean")
    with ray_tmpdir() as tmp:
        p = run_amr(*smoke_run(storage, "clean", TINY), tmp=tmp)
    assert p.returncode == 0, p.stdout + p.stderr
    trials, _ = check_complete(storage / "clean" / "results", 2, 3, 1)
    return trials.set_index("trial_id")


@pytest.fixture(scope="module")
def cluster(tmp_path_factory: pytest.TempPathFactory) -> Iterator[LocalCluster]:
    """A two-node cluster (head and one worker, 1 CPU each) for the tests of one module."""
    with running(LocalCluster(cluster_root(tmp_path_factory, "rc"), workers=1, num_cpus=1)) as c:
        yield c
