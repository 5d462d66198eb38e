"""The run lease (amr_ray/results/lease.py): one driver per `<storage>/<name>`, on a local
path and on S3 (moto's server on loopback). No Ray: these take a second or two."""

from __future__ import annotations

import json
import multiprocessing as mp
import os
import time
from pathlib import Path

import pytest

from amr_ray.results import lease
from amr_ray.results.lease import LEASE, Holder, LeaseHeld
from tests._s3 import moto_server


def _stale_holder(driver_id: str = "deadbeef0001", age_s: float = 3600.0) -> Holder:
    then = time.time() - age_s
    return Holder(driver_id=driver_id, host="elsewhere", pid=4242, started_at=then,
                  heartbeat=then, interval_s=10.0, stale_after_s=40.0)  # fmt: skip


def test_one_holder_then_refused_naming_it_then_released(tmp_path: Path) -> None:
    exp = tmp_path / "store" / "run"
    held = lease.acquire(str(exp))
    on_disk = json.loads((exp / LEASE).read_text())
    assert on_disk["driver_id"] == held.holder.driver_id and on_disk["pid"] == os.getpid()
    assert on_disk["stale_after_s"] == lease.STALE_INTERVALS * on_disk["interval_s"]
    with pytest.raises(LeaseHeld) as e:
        lease.acquire(str(exp))
    msg = str(e.value)
    assert len(msg.splitlines()) == 1 and msg.startswith(f"config error: name: {exp} is in use")
    assert f"driver {held.holder.driver_id} (host " in msg and f"pid {os.getpid()}," in msg
    held.release()
    # nothing left: not the lease, not the directories the lease made
    assert not (tmp_path / "store").exists()
    lease.acquire(str(exp)).release()  # free again


def test_release_keeps_what_others_wrote(tmp_path: Path) -> None:
    exp = tmp_path / "run"
    held = lease.acquire(str(exp))
    (exp / "results").mkdir()
    held.release()
    assert sorted(p.name for p in exp.iterdir()) == ["results"]


def test_a_stale_lease_is_taken_over_and_logged(tmp_path: Path) -> None:
    exp = tmp_path / "run"
    exp.mkdir()
    (exp / LEASE).write_bytes(_stale_holder().to_bytes())
    lines: list[str] = []
    held = lease.acquire(str(exp), log=lines.append)
    assert lines == [
        f"amr-ray: took over the run lease of {exp} from driver deadbeef0001 (host elsewhere,"
        f" pid 4242, heartbeat 3600 s ago): that driver is gone"
    ]
    assert lease.read_holder(str(exp)) == held.holder
    held.release()
    assert sorted(p.name for p in exp.iterdir()) == []  # lease and takeover claim removed


def test_a_fresh_lease_of_another_host_is_not_taken_over(tmp_path: Path) -> None:
    exp = tmp_path / "run"
    exp.mkdir()
    (exp / LEASE).write_bytes(_stale_holder(age_s=1.0).to_bytes())
    with pytest.raises(LeaseHeld, match=r"driver deadbeef0001 .*pid 4242, heartbeat 1 s ago"):
        lease.acquire(str(exp))


def test_renewal_moves_the_heartbeat_and_notices_a_takeover(tmp_path: Path) -> None:
    exp = tmp_path / "run"
    held = lease.acquire(str(exp))
    try:
        before = held.holder.heartbeat
        assert held.renew() and lease.read_holder(str(exp)).heartbeat >= before
        # another driver replaced it (this one looked dead to it): renewal says so
        (exp / LEASE).write_bytes(_stale_holder("other0000002", age_s=0.0).to_bytes())
        assert not held.renew() and held.lost
        assert lease.read_holder(str(exp)).driver_id == "other0000002"  # left alone
    finally:
        held.release()
    assert lease.read_holder(str(exp)).driver_id == "other0000002"  # release kept it too


def _contend(exp: str, barrier: object, done: object, out: object) -> None:
    barrier.wait()  # type: ignore[attr-defined]
    try:
        held = lease.acquire(exp, log=lambda line: None)
    except LeaseHeld as e:
        out.put(("refused", e.holder.driver_id))  # type: ignore[attr-defined]
        return
    out.put(("held", held.holder.driver_id))  # type: ignore[attr-defined]
    done.wait(60)  # type: ignore[attr-defined]  # hold it until every contender has tried
    held.release()


@pytest.mark.parametrize("stale_first", [False, True])
def test_of_drivers_started_together_exactly_one_holds(tmp_path: Path, stale_first: bool) -> None:
    """Six processes released by one barrier onto a free (or a dead driver's) lease."""
    exp = tmp_path / "run"
    if stale_first:
        exp.mkdir()
        (exp / LEASE).write_bytes(_stale_holder().to_bytes())
    n = 6
    ctx = mp.get_context("fork")
    barrier, done, out = ctx.Barrier(n), ctx.Event(), ctx.Queue()
    procs = [ctx.Process(target=_contend, args=(str(exp), barrier, done, out)) for _ in range(n)]
    for p in procs:
        p.start()
    got = [out.get(timeout=60) for _ in range(n)]
    done.set()
    for p in procs:
        p.join(timeout=60)
    held = [d for what, d in got if what == "held"]
    assert len(held) == 1, got
    assert all(d == held[0] for what, d in got if what == "refused"), got  # named the holder
    assert not (exp / LEASE).exists()


def test_readers_see_a_dead_driver(tmp_path: Path) -> None:
    from amr_ray.results.query import DRIVER_LOST, Results
    from tests._results_data import write_run

    w = write_run(str(tmp_path), generations=2, written_generations=1, finish=False)
    results = Path(w.results)
    exp = results.parent
    status = json.loads((results / "status.json").read_text())
    assert status["state"] == "running"

    def state() -> str:
        res = Results.open(str(results))
        try:
            return res.progress()["state"]
        finally:
            res.close()

    assert state() == DRIVER_LOST  # no lease at all: a copied store, or a driver long gone
    held = lease.acquire(str(exp))
    try:
        assert state() == "running"
    finally:
        held.release()
    (exp / LEASE).write_bytes(_stale_holder().to_bytes())  # a SIGKILLed driver's lease
    assert state() == DRIVER_LOST == "stopped (driver lost)"


def test_experiment_of_results() -> None:
    assert lease.experiment_of("/a/b/run/results") == "/a/b/run"
    assert lease.experiment_of("s3://bkt/p/run/results?endpoint_override=h:1") == (
        "s3://bkt/p/run?endpoint_override=h:1"
    )


# -- S3 ------------------------------------------------------------------------------------------
@pytest.fixture()
def s3_uri(monkeypatch: pytest.MonkeyPatch) -> str:
    """A moto S3 server on loopback with one bucket, reached through AWS_ENDPOINT_URL (as
    pyarrow and boto3 both honour it)."""
    with moto_server("lease-bucket") as env:
        for k, v in env.items():
            monkeypatch.setenv(k, v)
        yield "s3://lease-bucket/prefix/run"


def test_s3_lease_is_conditional(s3_uri: str) -> None:
    import boto3

    s3 = boto3.client("s3")
    key = "prefix/run/lease.json"
    held = lease.acquire(s3_uri)
    assert lease.read_holder(s3_uri) == held.holder  # read back through pyarrow.fs
    with pytest.raises(LeaseHeld, match=f"driver {held.holder.driver_id} "):
        lease.acquire(s3_uri)
    assert held.renew()
    held.release()
    assert "Contents" not in s3.list_objects_v2(Bucket="lease-bucket", Prefix="prefix/")
    # a dead driver's lease is taken over; a second taker (a stale read of the same lease)
    # cannot swap it any more: If-Match on the old ETag fails
    s3.put_object(Bucket="lease-bucket", Key=key, Body=_stale_holder().to_bytes())
    stale_etag = s3.head_object(Bucket="lease-bucket", Key=key)["ETag"]
    lines: list[str] = []
    taker = lease.acquire(s3_uri, log=lines.append)
    assert len(lines) == 1 and "from driver deadbeef0001" in lines[0]
    backend = lease._backend(s3_uri)
    assert backend.take_over(_stale_holder("late00000003").to_bytes(), stale_etag) is None
    assert lease.read_holder(s3_uri) == taker.holder
    taker.release()


def _fresh_dead_holder(exp: Path, left_s: float) -> Holder:
    """A lease written as a driver that just died would leave it: fresh for `left_s` more."""
    now = time.time()
    h = Holder(driver_id="dead00000004", host="elsewhere", pid=4242, started_at=now,
               heartbeat=now - (1.0 - left_s), interval_s=0.25, stale_after_s=1.0)  # fmt: skip
    exp.mkdir(parents=True, exist_ok=True)
    (exp / LEASE).write_bytes(h.to_bytes())
    return h


def test_a_resume_waits_out_a_dead_drivers_fresh_lease(tmp_path: Path) -> None:
    exp = tmp_path / "run"
    dead = _fresh_dead_holder(exp, left_s=0.5)
    lines: list[str] = []
    held = lease.acquire(str(exp), wait=True, log=lines.append)
    try:
        assert dead.stale()  # it was taken over only once stale, never before
        assert lines[0].startswith(f"amr-ray: {exp} is held by driver dead00000004 (host")
        assert lines[1].startswith(f"amr-ray: took over the run lease of {exp} from driver dead")
        assert lease.read_holder(str(exp)) == held.holder
    finally:
        held.release()


def test_a_resume_is_refused_when_the_holder_renews(tmp_path: Path) -> None:
    """The holder's heartbeat moves while the resume watches it: alive, so refused."""
    exp = tmp_path / "run"
    dead = _fresh_dead_holder(exp, left_s=60.0)
    dead = Holder(**{**dead.__dict__, "stale_after_s": 61.0})
    (exp / LEASE).write_bytes(dead.to_bytes())

    def renew(line: str) -> None:  # called as the watch begins: the holder beats once
        (exp / LEASE).write_bytes(Holder(**{**dead.__dict__, "heartbeat": time.time()}).to_bytes())

    with pytest.raises(LeaseHeld, match="driver dead00000004 "):
        lease.acquire(str(exp), wait=True, log=renew)


def test_a_dead_drivers_lease_on_this_machine_is_taken_over_at_once(tmp_path: Path) -> None:
    """Same host, boot and pid namespace, and its pid is not running: no need to wait."""
    import subprocess
    import sys

    exp = tmp_path / "run"
    child = subprocess.run(
        [sys.executable, "-c", "import sys; from amr_ray.results import lease;"
         f" lease.acquire({str(exp)!r}); sys.stdout.flush(); import os; os._exit(0)"],
        capture_output=True, text=True, timeout=120,
    )  # fmt: skip  # exits holding the lease, as a SIGKILL would leave it
    assert child.returncode == 0, child.stderr
    dead = lease.read_holder(str(exp))
    assert dead is not None and not dead.stale() and lease.gone_here(dead)
    assert lease.driver_lost(str(exp / "results"))
    lines: list[str] = []
    held = lease.acquire(str(exp), log=lines.append)  # not even a resume: no wait at all
    try:
        assert len(lines) == 1 and lines[0].endswith(": that driver is gone"), lines
        assert lines[0].startswith(
            f"amr-ray: took over the run lease of {exp} from driver {dead.driver_id}"
            f" (host {dead.host}, pid {dead.pid}, heartbeat "
        ), lines
        assert not lease.gone_here(held.holder)  # this process is alive
    finally:
        held.release()
