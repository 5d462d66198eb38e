"""The run lease end to end (issue 20): two `amr-ray run`s started together on one storage
and name, and a SIGKILLed holder whose lease the next `--resume` takes over.

Deterministic: a fault rule holds g000-amr-00 at episode 2 until the test writes its release
file, so the driver that got the lease cannot finish (or give it up) before the test has
seen what the other one did; the stale lease is waited for by its own heartbeat, not a
sleep."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from amr_ray.results.lease import LEASE, Holder
from tests._service import (
    TINY,
    check_complete,
    faults,
    hold_rule,
    ray_tmpdir,
    reap_session,
    run_amr,
    sigkill,
    smoke_run,
    start_amr,
    until,
)

pytestmark = [pytest.mark.e2e, pytest.mark.slow]


def _args(storage: Path, name: str, release: Path) -> list[str]:
    hold = faults(hold_rule(release, "generation: 0, member: 0", at_episode=2))
    return smoke_run(storage, name, [*TINY, hold])


def _same_as_clean(results: Path, clean) -> None:
    trials, _ = check_complete(results, 2, 3, 1)
    got = trials.set_index("trial_id")
    assert (got.status == "ok").all()
    np.testing.assert_allclose(got.fitness[clean.index], clean.fitness, rtol=1e-12)
    assert len(trials.run_id.unique()) == 1  # one driver's run, nobody else's rows


def test_two_drivers_together_one_runs_the_other_is_refused(tmp_path, tiny_clean):
    release = tmp_path / "release"
    args = _args(tmp_path, "twice", release)
    logs = [tmp_path / "a.log", tmp_path / "b.log"]
    with ray_tmpdir() as tmp_a, ray_tmpdir() as tmp_b:
        drivers = [
            start_amr(*args, tmp=t, log=log) for t, log in zip((tmp_a, tmp_b), logs, strict=True)
        ]
        try:
            # the winner cannot end while its trial is held: the first to exit is the loser
            until(lambda: any(d.poll() is not None for d in drivers), "one driver refused")
            loser = next(i for i, d in enumerate(drivers) if d.poll() is not None)
            winner = 1 - loser
            assert drivers[loser].returncode == 2, logs[loser].read_text()
            lines = logs[loser].read_text().strip().splitlines()
            holder = json.loads((tmp_path / "twice" / LEASE).read_text())
            assert holder["pid"] == drivers[winner].pid
            assert lines == [
                f"config error: name: {tmp_path / 'twice'} is in use by driver"
                f" {holder['driver_id']} (host {holder['host']}, pid {holder['pid']}, heartbeat"
                f" {lines[0].split('heartbeat ')[1].split(' s ago')[0]} s ago): one driver per"
                f" experiment; if that driver is dead, its lease is taken over once its"
                f" heartbeat is {holder['stale_after_s']:.0f} s old"
            ]
            release.write_text("go")
            assert drivers[winner].wait(timeout=600) == 0, logs[winner].read_text()
        finally:
            for d in drivers:
                if d.poll() is None:
                    d.kill()
                reap_session(d.pid)
    _same_as_clean(tmp_path / "twice" / "results", tiny_clean)
    assert not (tmp_path / "twice" / LEASE).exists()  # released at the end


def test_sigkilled_holder_is_taken_over_by_resume(tmp_path, tiny_clean, monkeypatch):
    from amr_ray.results.query import DRIVER_LOST, Results

    monkeypatch.setenv("AMR_RAY_LEASE_INTERVAL_S", "1")  # stale after 4 s
    release = tmp_path / "release"
    args = _args(tmp_path, "killed", release)
    exp = tmp_path / "killed"
    log = tmp_path / "first.log"
    with ray_tmpdir() as tmp:
        driver = start_amr(*args, tmp=tmp, log=log)
        try:
            reached = Path(f"{release}.reached")
            until(lambda: reached.exists() and (exp / "results" / "status.json").exists(),
                   "g000-amr-00 held", [driver])  # fmt: skip
            holder = Holder.from_bytes((exp / LEASE).read_bytes())
            assert holder is not None and holder.pid == driver.pid
            assert holder.stale_after_s == 4.0
        finally:
            sigkill(driver)  # the lease stays behind, its heartbeat stops
        dead = Holder.from_bytes((exp / LEASE).read_bytes())
        assert dead is not None and dead.driver_id == holder.driver_id
        until(lambda: dead.stale(), "the dead driver's lease is stale")
        res = Results.open(str(exp / "results"))
        try:
            assert json.loads((exp / "results" / "status.json").read_text())["state"] == "running"
            assert res.progress()["state"] == DRIVER_LOST
        finally:
            res.close()
        release.write_text("go")
        p = run_amr(*args, "--resume", tmp=tmp)
    assert p.returncode == 0, p.stdout + p.stderr
    assert (
        f"amr-ray: took over the run lease of {exp} from driver {holder.driver_id}" in p.stdout
    ), p.stdout
    _same_as_clean(exp / "results", tiny_clean)
    assert not (exp / LEASE).exists()
