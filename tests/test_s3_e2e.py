"""`amr-ray run --storage s3://bucket/prefix` against a real S3 API on loopback (moto's server).

The experiment runs in a subprocess (embedded `--local` Ray with its own RAY_TMPDIR) and
reaches S3 through `AWS_ENDPOINT_URL`, which Arrow's S3 filesystem honours, for both Tune's
storage (experiment state, checkpoints) and the results store. While it runs, the bucket is
listed again and again: every `.parquet` key that is ever listed must be complete Parquet
(the writer puts each final key once; S3 lists an object only once its upload completed).
Then `amr-ray report s3://.../results --format json` must count every trial exactly once,
and no temp name may be left under trials/ or episodes/.
"""

from __future__ import annotations

import io
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from tests._s3 import client as _client
from tests._s3 import moto_server
from tests._service import ROOT, SMOKE, faults, hold_rule, sets, small_experiment

pytestmark = [pytest.mark.e2e, pytest.mark.slow]

BUCKET = "amr-bucket"
PREFIX = "exp"
NAME = "s3smoke"

G, P, B, E = 2, 2, 1, 10
SMALL = [*small_experiment(G, P, B, E), "ray.checkpoint_s=0"]


def _patch_moto_complete_multipart() -> None:
    """moto 5.2's server answers CompleteMultipartUpload with a <CompleteMultipartUploadResponse>
    root element; S3 (and the AWS C++ SDK inside pyarrow, which checks for an error embedded in
    a 200 reply) uses <CompleteMultipartUploadResult>. Unpatched, every multipart upload
    pyarrow makes (Tune's checkpoints and experiment state) fails against moto after ~25 s of
    retries. Real S3 needs no such thing; this fixes the stand-in only."""
    from moto.s3.responses import S3Response

    if getattr(S3Response, "_amr_patched", False):
        return
    orig = S3Response.serialized

    def serialized(self: Any, action_result: Any) -> Any:
        status, headers, body = orig(self, action_result)
        if self.data.get("Action") == "CompleteMultipartUpload":
            old, new = "CompleteMultipartUploadResponse", "CompleteMultipartUploadResult"
            if isinstance(body, bytes):
                body = body.replace(old.encode(), new.encode())
            elif isinstance(body, str):
                body = body.replace(old, new)
        return status, headers, body

    S3Response.serialized = serialized
    S3Response._amr_patched = True


@pytest.fixture(scope="module")
def s3() -> Iterator[dict[str, str]]:
    """A moto S3 server on 127.0.0.1 with one bucket; yields the environment to reach it."""
    pytest.importorskip("moto.server")
    _patch_moto_complete_multipart()
    with moto_server(BUCKET) as env:
        yield env


def _keys(client: Any, prefix: str) -> list[str]:
    out: list[str] = []
    for page in client.get_paginator("list_objects_v2").paginate(Bucket=BUCKET, Prefix=prefix):
        out += [o["Key"] for o in page.get("Contents", [])]
    return out


def _is_temp(key: str) -> bool:
    return any(part.startswith((".", "_")) or ".tmp-" in part for part in key.split("/"))


def _read_parquet(client: Any, key: str) -> Any:
    import pyarrow.parquet as pq

    data = client.get_object(Bucket=BUCKET, Key=key)["Body"].read()
    assert data[:4] == b"PAR1" and data[-4:] == b"PAR1", f"{key}: not a whole Parquet file"
    return pq.read_table(io.BytesIO(data))


def _amr_env(s3env: dict[str, str], ray_tmp: str) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if k not in ("RAY_ADDRESS", "AWS_PROFILE")}
    env.update(s3env)
    env.update(RAY_TMPDIR=ray_tmp, PYTHONUNBUFFERED="1", RAY_USAGE_STATS_ENABLED="0")
    return env


def test_run_on_s3_every_trial_once_never_half_written(s3: dict[str, str]) -> None:
    t0 = time.monotonic()
    storage = f"s3://{BUCKET}/{PREFIX}"
    results_uri = f"{storage}/{NAME}/results"
    results_prefix = f"{PREFIX}/{NAME}/results/"
    client = _client(s3)
    ray_tmp = tempfile.mkdtemp(prefix="amr-s3-", dir="/tmp")  # short: Ray's unix sockets
    log = Path(ray_tmp) / "run.log"
    cmd = [
        sys.executable,
        "-m",
        "amr_ray",
        "run",
        str(SMOKE),
        "--local",
        "--storage",
        storage,
        "--name",
        NAME,
        *sets(SMALL),
        # hold g000-amr-00 at episode 2: its checkpoint must then be on S3 (deterministic)
        "--set",
        faults(hold_rule(Path(f"{ray_tmp}/go"), "generation: 0, member: 0", at_episode=2)),
    ]
    checked: set[str] = set()
    seen_temp: set[str] = set()
    held_checkpoint: list[str] = []
    ckpt_key = f"{PREFIX}/{NAME}/checkpoints/g000-amr-00.ckpt"
    try:
        with log.open("wb") as out:
            proc = subprocess.Popen(
                cmd,
                env=_amr_env(s3, ray_tmp),
                stdout=out,
                stderr=subprocess.STDOUT,
                cwd=ROOT,
                start_new_session=True,
            )
        deadline = time.monotonic() + 600
        try:
            while proc.poll() is None:
                assert time.monotonic() < deadline, "amr-ray run did not finish in 600s"
                for key in _keys(client, results_prefix):
                    rel = key[len(results_prefix) :]
                    if rel.startswith(("trials/", "episodes/")) and _is_temp(rel):
                        seen_temp.add(key)
                    if key.endswith(".parquet") and not _is_temp(rel) and key not in checked:
                        _read_parquet(client, key)  # complete the moment it is listed
                        checked.add(key)
                if not held_checkpoint and Path(f"{ray_tmp}/go.reached").exists():
                    held_checkpoint = [k for k in _keys(client, ckpt_key) if k == ckpt_key]
                    Path(f"{ray_tmp}/go").write_text("go")
                time.sleep(0.2)
        finally:
            if proc.poll() is None:
                os.killpg(proc.pid, 9)
                proc.wait(timeout=30)
        out_text = log.read_text(errors="replace")
        assert proc.returncode == 0, f"amr-ray run exited {proc.returncode}\n{out_text[-6000:]}"
        t_run = time.monotonic() - t0

        # Tune's own state and the trials' checkpoints went to S3 too (same URI)
        exp_keys = _keys(client, f"{PREFIX}/{NAME}/")
        assert any(k.rsplit("/", 1)[-1].startswith("experiment_state") for k in exp_keys)
        assert held_checkpoint == [ckpt_key], "no trial checkpoint on S3 while it was held"
        assert not [k for k in exp_keys if k.endswith(".ckpt")], "checkpoints left behind"

        # the report reads the results back from S3: every trial, once
        rep = subprocess.run(
            [sys.executable, "-m", "amr_ray", "report", results_uri, "--format", "json"],
            env=_amr_env(s3, ray_tmp),
            capture_output=True,
            text=True,
            timeout=300,
            cwd=ROOT,
        )
        assert rep.returncode == 0, rep.stdout + rep.stderr
        report = json.loads(rep.stdout)
        (run,) = report["runs"]
        n = G * (P + B)
        assert run["trials"] == {"ok": n, "failed": 0, "total": n}, run["trials"]
        assert run["generations"]["complete"] == G

        # every trial exactly once, read straight from the bucket
        keys = _keys(client, results_prefix)
        trial_keys = [k for k in keys if k.startswith(results_prefix + "trials/")]
        rows = [
            r
            for k in trial_keys
            if k.endswith(".parquet")
            for r in _read_parquet(client, k).to_pylist()
        ]
        ids = [(r["generation"], r["member"], r["arm"]) for r in rows]
        assert len(ids) == len(set(ids)) == n
        eps = [
            (r["trial_id"], r["episode"])
            for k in keys
            if k.startswith(results_prefix + "episodes/") and k.endswith(".parquet")
            for r in _read_parquet(client, k).to_pylist()
        ]
        assert len(eps) == len(set(eps)) == n * E

        # no temp names under trials/ or episodes/, at the end or ever
        leftovers = [
            k
            for k in keys
            if k[len(results_prefix) :].startswith(("trials/", "episodes/"))
            and _is_temp(k[len(results_prefix) :])
        ]
        assert not leftovers, leftovers
        assert not seen_temp, f"temp names listed during the run: {sorted(seen_temp)}"
        assert len(checked) >= n  # the poll saw files appear while the run wrote them
        print(
            f"\ns3 e2e: run {t_run:.0f}s, {len(checked)} parquet objects checked as they "
            f"appeared, total {time.monotonic() - t0:.0f}s"
        )
    finally:
        shutil.rmtree(ray_tmp, ignore_errors=True)


def test_two_drivers_on_one_s3_name_one_runs(s3: dict[str, str]) -> None:
    """The run lease on S3 (a conditional PutObject): two `amr-ray run`s started together on
    one bucket prefix and name; exactly one runs, the other exits 2 naming the holder. The
    winner holds g000-amr-00 until the loser has exited (deterministic, no sleeps raced)."""
    name = "s3twice"
    storage = f"s3://{BUCKET}/{PREFIX}"
    client = _client(s3)
    tmps = [tempfile.mkdtemp(prefix="amr-s3-", dir="/tmp") for _ in range(2)]
    release = Path(tmps[0]) / "go"  # one release file for both: only the winner ever holds
    cmd = [sys.executable, "-m", "amr_ray", "run", str(SMOKE), "--local", "--storage", storage,
           "--name", name, *sets(SMALL), "--set",
           faults(hold_rule(release, "generation: 0, member: 0", at_episode=2))]  # fmt: skip
    logs = [Path(t) / "run.log" for t in tmps]
    procs = []
    try:
        for t, log in zip(tmps, logs, strict=True):
            with log.open("wb") as out:
                procs.append(subprocess.Popen(cmd, env=_amr_env(s3, t), stdout=out,
                                              stderr=subprocess.STDOUT, cwd=ROOT,
                                              start_new_session=True))  # fmt: skip
        deadline = time.monotonic() + 600
        while all(p.poll() is None for p in procs):
            assert time.monotonic() < deadline, "neither driver was refused"
            time.sleep(0.2)
        loser = next(i for i, p in enumerate(procs) if p.poll() is not None)
        winner = procs[1 - loser]
        lines = logs[loser].read_text().strip().splitlines()
        assert procs[loser].returncode == 2, lines
        lease = json.loads(
            client.get_object(Bucket=BUCKET, Key=f"{PREFIX}/{name}/lease.json")["Body"].read()
        )
        assert lease["pid"] == winner.pid
        assert len(lines) == 1 and lines[0].startswith(
            f"config error: name: {storage}/{name} is in use by driver {lease['driver_id']}"
            f" (host {lease['host']}, pid {winner.pid}, heartbeat "
        ), lines
        release.write_text("go")
        assert winner.wait(timeout=600) == 0, logs[1 - loser].read_text()[-6000:]
        results_prefix = f"{PREFIX}/{name}/results/"
        rows = [r for k in _keys(client, results_prefix + "trials/") if k.endswith(".parquet")
                for r in _read_parquet(client, k).to_pylist()]  # fmt: skip
        n = G * (P + B)
        assert len({r["trial_id"] for r in rows}) == len(rows) == n
        assert len({r["run_id"] for r in rows}) == 1  # one driver's run
        assert not _keys(client, f"{PREFIX}/{name}/lease.json")  # released
    finally:
        for p in procs:
            if p.poll() is None:
                os.killpg(p.pid, 9)
                p.wait(timeout=30)
        for t in tmps:
            shutil.rmtree(t, ignore_errors=True)
