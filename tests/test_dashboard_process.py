"""`amr-ray dashboard` as a process: a missing path is an error, and SIGTERM, SIGINT or even
SIGKILL of it takes its Streamlit server down with it (the port is free, the child gone)."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

import psutil
import pytest

from tests._service import free_port


def _dashboard(*args: str, timeout: float = 120) -> subprocess.CompletedProcess[str]:
    # a subprocess with a timeout: a regression (serving anyway) fails instead of hanging
    return subprocess.run(
        [sys.executable, "-m", "amr_ray", "dashboard", *args],
        capture_output=True,
        text=True,
        timeout=timeout,
    )


def test_missing_path_is_an_error(tmp_path):
    missing = tmp_path / "nope" / "results"
    p = _dashboard(str(missing), "--port", str(free_port()))
    assert p.returncode == 2
    assert p.stderr.strip().splitlines() == [f"amr-ray dashboard: no such directory: {missing}"]
    f = tmp_path / "afile"
    f.write_text("x")
    p = _dashboard(str(f), "--port", str(free_port()))
    assert p.returncode == 2
    assert p.stderr.strip().splitlines() == [f"amr-ray dashboard: not a directory: {f}"]


def _port_free(port: int) -> bool:
    with socket.socket() as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind(("127.0.0.1", port))
        except OSError:
            return False
        return True


def _serve(store: Path, port: int) -> tuple[subprocess.Popen, psutil.Process]:
    """`amr-ray dashboard` in a subprocess, up and answering; and its Streamlit child."""
    proc = subprocess.Popen(
        [sys.executable, "-m", "amr_ray", "dashboard", str(store), "--port", str(port)],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    deadline = time.monotonic() + 120  # a bound on start-up, not a timing assertion
    while True:
        assert proc.poll() is None, f"dashboard exited with {proc.returncode}"
        try:
            url = f"http://127.0.0.1:{port}/_stcore/health"
            with urllib.request.urlopen(url, timeout=2) as r:
                if r.status == 200:
                    break
        except OSError:
            pass
        if time.monotonic() > deadline:
            proc.kill()
            pytest.fail("dashboard did not come up")
        time.sleep(0.3)
    children = psutil.Process(proc.pid).children(recursive=True)
    assert len(children) == 1, children
    return proc, children[0]


def _gone(p: psutil.Process, timeout: float = 30.0) -> bool:
    try:
        p.wait(timeout=timeout)
    except psutil.TimeoutExpired:
        return p.status() == psutil.STATUS_ZOMBIE
    except psutil.NoSuchProcess:
        pass
    return True


@pytest.mark.e2e
@pytest.mark.parametrize(("sig", "code"), [(signal.SIGTERM, 143), (signal.SIGINT, 130)])
def test_signal_takes_the_server_down(tmp_path, sig, code):
    port = free_port()
    proc, server = _serve(tmp_path, port)
    try:
        os.kill(proc.pid, sig)
        assert proc.wait(timeout=60) == code
        assert _gone(server)
        assert _port_free(port)
    finally:
        for p in (proc, server):
            if p.is_running() if isinstance(p, psutil.Process) else p.poll() is None:
                p.kill()


@pytest.mark.e2e
def test_sigkill_of_the_launcher_still_stops_the_server(tmp_path):
    """PR_SET_PDEATHSIG: the server gets SIGTERM when its parent dies without a word."""
    port = free_port()
    proc, server = _serve(tmp_path, port)
    try:
        proc.kill()
        proc.wait(timeout=30)
        assert _gone(server)
        assert _port_free(port)
    finally:
        if server.is_running() and server.status() != psutil.STATUS_ZOMBIE:
            server.kill()
