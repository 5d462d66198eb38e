"""A throwaway multi-node Ray cluster on this machine, and `ray job` helpers, for e2e tests.

Each node is a `ray start --block` child process in its own process group, with its own
--temp-dir, its own free ports and --node-ip-address=127.0.0.1 (Ray 2.61 resolves that to
the machine's own address, where the GCS and raylets then listen; the dashboard and job API
stay on 127.0.0.1). It never meets any other Ray on the machine: `ray.init()` elsewhere
looks for `ray_current_cluster` under /tmp/ray (ours is under our temp dir), and the cluster
has an auth token of its own (RAY_AUTH_TOKEN), not the machine's ~/.ray/auth_token.
Stopping kills exactly these process groups, then any process whose command line names our
root directory (raylet workers, job drivers); never `ray stop`, which would stop every Ray
on the machine.
"""

from __future__ import annotations

import contextlib
import importlib
import json
import os
import random
import re
import secrets
import signal
import socket
import subprocess
import sys
import tempfile
import time
import urllib.request
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from tests._service import ROOT, sets

try:
    import psutil
except ImportError:  # Ray vendors psutil (ray/thirdparty_files), on sys.path once ray is imported
    import ray  # noqa: F401

    psutil = importlib.import_module("psutil")

# the `ray` CLI of this interpreter's environment
RAY = [str(Path(sys.executable).with_name("ray"))]

# Ray's unix sockets live at <temp-dir>/session_<date>_<pid>/sockets/plasma_store and must
# fit in sun_path (107 bytes on Linux).
_SESSION_SUFFIX = len("/session_2026-01-01_00-00-00_000000_1234567/sockets/plasma_store")
MAX_TEMP_DIR = 107 - _SESSION_SUFFIX

TERMINAL = ("SUCCEEDED", "FAILED", "STOPPED")

# what deploy/README.md tells a user to submit a job with
RUNTIME_ENV = ROOT / "deploy" / "runtime_env.yaml"


class ClusterError(RuntimeError):
    pass


def _port_free(port: int) -> bool:
    with socket.socket() as s:
        try:
            s.bind(("127.0.0.1", port))
        except OSError:
            return False
    return True


class PortPool:
    """Free TCP ports on 127.0.0.1, never handing out the same one twice."""

    def __init__(self) -> None:
        self._taken: set[int] = set()

    def one(self) -> int:
        for _ in range(200):
            with socket.socket() as s:
                s.bind(("127.0.0.1", 0))
                port = s.getsockname()[1]
            if port not in self._taken:
                self._taken.add(port)
                return port
        raise ClusterError("no free port")

    def block(self, n: int) -> tuple[int, int]:
        """A contiguous run of n free ports (for --min-worker-port/--max-worker-port)."""
        rng = random.Random(os.getpid() ^ time.time_ns())
        for _ in range(200):
            lo = rng.randrange(20000, 60000 - n)
            span = range(lo, lo + n)
            if any(p in self._taken for p in span):
                continue
            if all(_port_free(p) for p in span):
                self._taken.update(span)
                return lo, lo + n - 1
        raise ClusterError(f"no block of {n} free ports")


@dataclass
class Node:
    name: str
    temp_dir: Path
    log: Path
    args: list[str]
    proc: subprocess.Popen | None = None


def clean_env(token: str, **extra: str) -> dict[str, str]:
    """This process's environment without anything that points Ray at another cluster or
    sets a job-stop behaviour behind the test's back, with this cluster's auth token.

    Ray 2.61 turns token authentication on for every cluster; the token normally comes from
    ~/.ray/auth_token, which every Ray on this machine shares. RAY_AUTH_TOKEN (highest
    precedence) gives our cluster, its CLI calls, drivers and workers a token of their own.
    """
    env = {
        k: v
        for k, v in os.environ.items()
        if k not in ("RAY_ADDRESS", "RAY_API_SERVER_ADDRESS", "RAY_AUTH_TOKEN_PATH")
        and not k.startswith("RAY_JOB_STOP")
    }
    # `ray`, `amr-ray` and the workers' python from this interpreter's environment (a venv
    # that was not activated included)
    bindir = str(Path(sys.executable).parent)
    env["PATH"] = os.pathsep.join([bindir, env.get("PATH", "")])
    env.update(
        RAY_USAGE_STATS_ENABLED="0",
        PYTHONUNBUFFERED="1",
        RAY_AUTH_MODE="token",
        RAY_AUTH_TOKEN=token,
    )
    env.update(extra)
    return env


@dataclass
class LocalCluster:
    """A head and `workers` worker nodes, each with `num_cpus` CPUs, all under `root`."""

    root: Path
    workers: int = 1
    num_cpus: int = 1
    object_store_bytes: int = 150 * 1024 * 1024
    nodes: list[Node] = field(default_factory=list)
    gcs_port: int = 0
    dashboard_port: int = 0
    token: str = field(default_factory=lambda: secrets.token_hex(32))
    # extra environment of a node's `ray start` (so of its raylet and workers), by node name
    # ("head", "w1", ...): e.g. a NUMBA_CACHE_DIR of its own, as a separate machine has
    node_env: dict[str, dict[str, str]] = field(default_factory=dict)
    _ports: PortPool = field(default_factory=PortPool)

    @property
    def gcs_address(self) -> str:
        return f"127.0.0.1:{self.gcs_port}"

    @property
    def dashboard_url(self) -> str:
        return f"http://127.0.0.1:{self.dashboard_port}"

    # -- lifecycle -----------------------------------------------------------------------------
    def _node_args(self, name: str, temp_dir: Path) -> list[str]:
        p = self._ports
        lo, hi = p.block(40)
        return [
            f"--temp-dir={temp_dir}",
            "--node-ip-address=127.0.0.1",
            f"--num-cpus={self.num_cpus}",
            "--num-gpus=0",
            f"--object-store-memory={self.object_store_bytes}",
            f"--node-manager-port={p.one()}",
            f"--object-manager-port={p.one()}",
            f"--min-worker-port={lo}",
            f"--max-worker-port={hi}",
            f"--dashboard-agent-listen-port={p.one()}",
            f"--dashboard-agent-grpc-port={p.one()}",
            f"--metrics-export-port={p.one()}",
            f"--runtime-env-agent-port={p.one()}",
            "--disable-usage-stats",
            "--log-style=record",
            "--block",
        ]

    def _spawn(self, name: str, extra: list[str]) -> Node:
        temp_dir = self.root / name
        if len(str(temp_dir)) > MAX_TEMP_DIR:
            raise ClusterError(f"temp dir {temp_dir} too long for Ray's unix sockets")
        temp_dir.mkdir(parents=True, exist_ok=True)
        args = ["start", *extra, *self._node_args(name, temp_dir)]
        log = self.root / f"{name}.log"
        node = Node(name=name, temp_dir=temp_dir, log=log, args=args)
        with open(log, "wb") as out:
            node.proc = subprocess.Popen(
                [*RAY, *args],
                stdout=out,
                stderr=subprocess.STDOUT,
                stdin=subprocess.DEVNULL,
                env=clean_env(self.token, **self.node_env.get(name, {})),
                cwd=self.root,
                start_new_session=True,  # its own process group: we kill exactly that
            )
        self.nodes.append(node)
        return node

    def start(self, timeout: float = 180.0) -> LocalCluster:
        self.gcs_port = self._ports.one()
        self.dashboard_port = self._ports.one()
        self._spawn(
            "head",
            [
                "--head",
                f"--port={self.gcs_port}",
                "--include-dashboard=true",  # the job server lives in the dashboard
                "--dashboard-host=127.0.0.1",
                f"--dashboard-port={self.dashboard_port}",
                f"--ray-client-server-port={self._ports.one()}",
            ],
        )
        deadline = time.monotonic() + timeout
        self._wait_nodes(1, deadline)
        for i in range(self.workers):
            self._spawn(f"w{i + 1}", [f"--address={self.gcs_address}"])
        self._wait_nodes(1 + self.workers, deadline)
        return self

    def _check_alive(self) -> None:
        for n in self.nodes:
            if n.proc is not None and n.proc.poll() is not None:
                raise ClusterError(
                    f"`ray start` for {n.name} exited with {n.proc.returncode}:\n{self.tail(n)}"
                )

    def tail(self, node: Node, n: int = 40) -> str:
        try:
            lines = node.log.read_text(errors="replace").splitlines()
        except OSError:
            return ""
        return "\n".join(lines[-n:])

    def _wait_nodes(self, n: int, deadline: float) -> None:
        last: object = None
        while time.monotonic() < deadline:
            self._check_alive()
            try:
                alive = self.alive_nodes()
                if len(alive) >= n and self._job_api_up():
                    return
                last = alive
            except (OSError, ValueError, KeyError) as e:
                last = e
            time.sleep(1.0)
        raise ClusterError(f"cluster did not reach {n} nodes in time (last: {last!r})")

    def _get_json(self, path: str) -> object:
        req = urllib.request.Request(
            self.dashboard_url + path, headers={"Authorization": f"Bearer {self.token}"}
        )
        with urllib.request.urlopen(req, timeout=10) as r:
            return json.load(r)

    def _job_api_up(self) -> bool:
        try:
            self._get_json("/api/version")
            return True
        except OSError:
            return False

    def alive_nodes(self) -> list[dict]:
        """Alive nodes from the state API: node_id, node_ip, resources_total, is_head_node."""
        data = self._get_json("/api/v0/nodes?limit=100&detail=1")
        rows = data["data"]["result"]["result"]  # type: ignore[index]
        return [r for r in rows if r.get("state") == "ALIVE"]

    def node_ids(self) -> set[str]:
        return {r["node_id"] for r in self.alive_nodes()}

    def own_processes(self) -> list[psutil.Process]:
        """Every live process whose command line mentions our root directory."""
        root = str(self.root)
        me = os.getpid()
        out = []
        for p in psutil.process_iter(["pid", "cmdline"]):
            try:
                cmd = " ".join(p.info["cmdline"] or [])
            except (psutil.NoSuchProcess, psutil.AccessDenied):
                continue
            if root in cmd and p.pid != me:
                out.append(p)
        return out

    def stop(self, grace: float = 10.0, settle: float = 15.0) -> list[str]:
        """Kill our nodes' process groups; return what outlived them (and then kill that).

        SIGTERM to each `ray start --block` process group (Ray's graceful shutdown), SIGKILL
        after `grace` seconds. Workers and job drivers sit in process groups of their own and
        exit once their raylet is gone; whatever still names our root after `settle` seconds
        is reported and killed by pid. An empty list: the process groups took everything.
        """
        live = [n for n in self.nodes if n.proc is not None]
        for n in live:
            with contextlib.suppress(ProcessLookupError, PermissionError):
                os.killpg(n.proc.pid, signal.SIGTERM)
        deadline = time.monotonic() + grace
        for n in live:
            with contextlib.suppress(subprocess.TimeoutExpired):
                n.proc.wait(timeout=max(0.1, deadline - time.monotonic()))
        for n in live:
            with contextlib.suppress(ProcessLookupError, PermissionError):
                os.killpg(n.proc.pid, signal.SIGKILL)
            with contextlib.suppress(subprocess.TimeoutExpired):
                n.proc.wait(timeout=5)
        deadline = time.monotonic() + settle
        while time.monotonic() < deadline and any(_alive(p) for p in self.own_processes()):
            time.sleep(0.5)
        survivors = [p for p in self.own_processes() if _alive(p)]
        report = []
        for p in survivors:
            with contextlib.suppress(psutil.Error):
                report.append(f"{p.pid} {' '.join(p.cmdline())[:200]}")
                p.kill()
        psutil.wait_procs(survivors, timeout=5)
        self.nodes.clear()
        return report

    # -- ray job CLI -----------------------------------------------------------------------
    def ray(self, *args: str, timeout: float = 120.0, check: bool = True) -> str:
        """`ray <args>` against this cluster's job server; returns stdout+stderr."""
        r = subprocess.run(
            [*RAY, *args],
            capture_output=True,
            text=True,
            timeout=timeout,
            env=clean_env(self.token),
            cwd=self.root,
        )
        out = r.stdout + r.stderr
        if check and r.returncode != 0:
            raise ClusterError(f"ray {' '.join(args)} exited with {r.returncode}:\n{out}")
        return out

    def submit(
        self,
        submission_id: str,
        entrypoint: list[str],
        *,
        working_dir: str | None = None,
        runtime_env: str | None = None,
    ) -> str:
        args = [
            "job",
            "submit",
            f"--address={self.dashboard_url}",
            f"--submission-id={submission_id}",
            "--no-wait",
            "--log-style=record",
        ]
        if working_dir:
            args.append(f"--working-dir={working_dir}")
        if runtime_env:
            args.append(f"--runtime-env={runtime_env}")
        return self.ray(*args, "--", *entrypoint, timeout=300)

    def submit_run(self, submission_id: str, name: str, overrides: list[str], *extra: str) -> str:
        """`ray job submit -- amr-ray run tune_configs/smoke.yaml` as run `name` under this
        cluster's `root/storage`, with `--set` overrides and `extra` arguments; from this
        checkout with deploy/runtime_env.yaml, as deploy/README.md tells a user."""
        entrypoint = ["amr-ray", "run", "tune_configs/smoke.yaml", "--storage",
                      str(self.root / "storage"), "--name", name, *sets(overrides), *extra]  # fmt: skip
        return self.submit(
            submission_id, entrypoint, working_dir=str(ROOT), runtime_env=str(RUNTIME_ENV)
        )

    def job_status(self, submission_id: str) -> str:
        out = self.ray(
            "job", "status", f"--address={self.dashboard_url}", "--log-style=record", submission_id
        )
        return parse_job_status(out)

    def wait_job(self, submission_id: str, want: tuple[str, ...], timeout: float) -> str:
        deadline = time.monotonic() + timeout
        status = "?"
        while time.monotonic() < deadline:
            self._check_alive()
            status = self.job_status(submission_id)
            if status in want or status in TERMINAL:
                return status
            time.sleep(2.0)
        return status

    def stop_job(self, submission_id: str) -> str:
        return self.ray(
            "job",
            "stop",
            f"--address={self.dashboard_url}",
            "--no-wait",
            "--log-style=record",
            submission_id,
        )

    def job_logs(self, submission_id: str) -> str:
        return self.ray(
            "job", "logs", f"--address={self.dashboard_url}", submission_id, check=False
        )

    def supervisor_log(self, submission_id: str) -> str:
        """The job supervisor's own log on the head node (where it says how it stopped)."""
        logs = sorted(
            (self.root / "head").glob(f"session_*/logs/jobs/supervisor-{submission_id}.log")
        )
        return logs[-1].read_text(errors="replace") if logs else ""


def _alive(p: psutil.Process) -> bool:
    try:
        return p.is_running() and p.status() != psutil.STATUS_ZOMBIE
    except psutil.Error:
        return False


_STATUS_RES = (
    (re.compile(r"Job '[^']*' succeeded"), "SUCCEEDED"),
    (re.compile(r"Job '[^']*' was stopped"), "STOPPED"),
    (re.compile(r"Job '[^']*' failed"), "FAILED"),
    (re.compile(r"Status for job '[^']*': (\w+)"), None),
)


def parse_job_status(out: str) -> str:
    """The status word from `ray job status` output (Ray 2.61 wording)."""
    for rx, fixed in _STATUS_RES:
        m = rx.search(out)
        if m:
            return fixed or m.group(1)
    raise ClusterError(f"cannot parse `ray job status` output:\n{out}")


def short_root(root: Path, prefix: str) -> Path:
    """`root` for a cluster's temp dirs, or a fresh directory under /tmp when `root` is so long
    that Ray's unix sockets would not fit (MAX_TEMP_DIR)."""
    if len(str(root / "head")) > MAX_TEMP_DIR:
        root = Path(tempfile.mkdtemp(prefix=f"amr-{prefix}-", dir="/tmp"))
    return root


def cluster_root(tmp_path_factory: Any, prefix: str) -> Path:
    """A fresh directory for a cluster's temp dirs (see `short_root`)."""
    return short_root(tmp_path_factory.mktemp(prefix), prefix)


@contextlib.contextmanager
def running(cluster: LocalCluster) -> Iterator[LocalCluster]:
    """`cluster` started; stopped on the way out even when it failed to start. stop() is
    idempotent, so a test may stop it itself and check what survived."""
    try:
        cluster.start()
        yield cluster
    finally:
        cluster.stop()
