"""A run whose storage fills up (issue 20), end to end on a real embedded Ray and a small
tmpfs: the driver stops with one line naming the file and where to free space, exit 74
(README), status.json `stopped`, no temp file left, nothing damaged; once the space is freed,
`--resume` completes the run as an uninterrupted one.

Deterministic: a fault rule holds g000-amr-00 at episode 2 until the test writes its release
file, and the test fills the disk while it is held. The trials write no checkpoints
(ray.checkpoint_s above a trial's length), so no write of theirs races the fill and then
frees what it had taken (a failed checkpoint's temp file, a committed trial's checkpoint):
once filled, the disk stays full until the driver's next write (its status.json, a trial's
row) meets it and stops the run. A checkpoint on a full disk: tests/test_storage_full.py."""

from __future__ import annotations

import json
import subprocess
from pathlib import Path

import numpy as np
import pytest

from amr_ray.results import integrity
from tests._disk import fill, tmpfs
from tests._service import (
    TINY,
    amr_cmd,
    amr_env,
    check_complete,
    faults,
    hold_rule,
    ray_tmpdir,
    reap_session,
    run_amr,
    smoke_run,
    until,
)

pytestmark = pytest.mark.e2e

EXIT_STORAGE_FULL = 74  # README, "run"


def test_a_full_disk_stops_in_one_line_and_resume_completes(tmp_path, tiny_clean):
    release = tmp_path / "release"
    hold = faults(hold_rule(release, "generation: 0, member: 0", at_episode=2))
    with tmpfs("64m") as disk, ray_tmpdir() as tmp:
        args = smoke_run(disk, "full", [*TINY, "ray.checkpoint_s=3600", hold])
        out, err = tmp_path / "out.log", tmp_path / "err.log"
        with out.open("wb") as o, err.open("wb") as e:
            driver = subprocess.Popen(amr_cmd(*args), env=amr_env(tmp), stdout=o, stderr=e,
                                      start_new_session=True)  # fmt: skip
        try:
            until(Path(f"{release}.reached").exists, "g000-amr-00 held", [driver])
            filler = fill(disk)
            release.write_text("go")
            rc = driver.wait(timeout=600)
        finally:
            if driver.poll() is None:
                driver.kill()
            reap_session(driver.pid)
        stderr = err.read_text().strip().splitlines()
        assert rc == EXIT_STORAGE_FULL, out.read_text() + err.read_text()
        (line,) = stderr
        exp = disk / "full"
        assert line.startswith(f"amr-ray: storage full: could not write {exp}/"), line
        assert f"(No space left on device); free space on {disk} (" in line, line
        assert line.endswith(
            f"not in {exp} (the run continues from it), then run the same command with --resume"
        ), line
        results = exp / "results"
        assert json.loads((results / "status.json").read_text())["state"] == "stopped"
        assert not list(disk.rglob(".*.tmp-*"))  # no temp file of a failed write
        assert integrity.scan(str(results)) == []  # what was written is whole
        written = list((results / "trials").glob("*/*.parquet"))
        assert len(written) < 8  # the disk stopped it before the end
        filler.unlink()
        p = run_amr(*args, "--resume", tmp=tmp)
        assert p.returncode == 0, p.stdout + p.stderr
        assert "2/2 generations complete: 8 trials ok, 0 failed" in p.stdout
        # the same run as an uninterrupted one: nothing lost, nothing twice
        trials, _ = check_complete(results, 2, 3, 1)
        got = trials.set_index("trial_id")
        assert (got.status == "ok").all()
        np.testing.assert_allclose(got.fitness[tiny_clean.index], tiny_clean.fitness, rtol=1e-12)
        assert integrity.scan(str(results)) == [] and not list(disk.rglob(".*.tmp-*"))
