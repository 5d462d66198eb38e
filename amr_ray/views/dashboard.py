"""`amr-ray dashboard RESULTS [--host 127.0.0.1] [--port N]`: the Streamlit dashboard.

Launches `streamlit run dashboard_app.py` headless, bound to 127.0.0.1 unless told otherwise,
with usage statistics off. The app only reads the store (through `amr_ray.results.query`).
"""

from __future__ import annotations

import argparse
import contextlib
import ipaddress
import os
import signal
import subprocess
import sys
from collections.abc import Sequence
from pathlib import Path

DEFAULT_HOST = "127.0.0.1"
DEFAULT_PORT = 8501
APP = Path(__file__).with_name("dashboard_app.py")


def _absolute(results: str) -> str:
    return results if "://" in results else os.path.abspath(os.path.expanduser(results))


def build_command(results: str, host: str = DEFAULT_HOST, port: int = DEFAULT_PORT) -> list[str]:
    """The streamlit command line (no telemetry, no file watcher, no browser)."""
    return [
        sys.executable,
        "-m",
        "streamlit",
        "run",
        str(APP),
        "--server.address",
        host,
        "--server.port",
        str(port),
        "--server.headless",
        "true",
        "--server.fileWatcherType",
        "none",
        "--server.runOnSave",
        "false",
        "--browser.gatherUsageStats",
        "false",
        "--global.developmentMode",
        "false",
        "--client.toolbarMode",
        "viewer",
        "--",
        _absolute(results),
    ]


def dashboard_env() -> dict[str, str]:
    env = dict(os.environ)
    env["STREAMLIT_BROWSER_GATHER_USAGE_STATS"] = "false"
    env["STREAMLIT_SERVER_HEADLESS"] = "true"
    return env


def _die_with_parent() -> None:  # pragma: no cover - runs in the child before exec
    """Linux: the server gets SIGTERM when `amr-ray dashboard` dies, even by SIGKILL."""
    with contextlib.suppress(Exception):
        import ctypes

        ctypes.CDLL(None, use_errno=True).prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG


def start(results: str, host: str = DEFAULT_HOST, port: int = DEFAULT_PORT) -> subprocess.Popen:
    """Start the dashboard server; the caller owns (and must stop) the process."""
    return subprocess.Popen(
        build_command(results, host, port),
        env=dashboard_env(),
        preexec_fn=_die_with_parent if sys.platform.startswith("linux") else None,
    )


class _Terminated(Exception):
    pass


def _raise_terminated(signum: int, frame: object) -> None:
    raise _Terminated(signum)


def stop(proc: subprocess.Popen, grace_s: float = 10.0) -> None:
    """SIGTERM the server, SIGKILL it if it has not exited after `grace_s`; reap it."""
    if proc.poll() is not None:
        return
    proc.terminate()
    try:
        proc.wait(timeout=grace_s)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()


def missing_results(results: str) -> str | None:
    """Why `results` cannot be served (one line), or None. A missing local path is an
    error; an existing empty directory is not (the page waits for a run to write)."""
    if "://" not in results:
        path = os.path.abspath(os.path.expanduser(results))
        if not os.path.exists(path):
            return f"no such directory: {path}"
        if not os.path.isdir(path):
            return f"not a directory: {path}"
        return None
    from amr_ray.results.query import store_exists

    try:
        found = store_exists(results)
    except Exception as e:
        first = (str(e).strip().splitlines() or [type(e).__name__])[0]
        return f"cannot read {results.partition('?')[0]}: {first[:200]}"
    return None if found else f"no results at {results.partition('?')[0]}"


def _is_loopback(host: str) -> bool:
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("results", metavar="RESULTS", help="results dir or a storage root")
    parser.add_argument(
        "--host", default=DEFAULT_HOST, help=f"address to listen on (default {DEFAULT_HOST})"
    )
    parser.add_argument("--port", type=int, default=DEFAULT_PORT, help="port (default 8501)")


def run(args: argparse.Namespace) -> int:
    if not 0 < args.port < 65536:
        print(f"amr-ray dashboard: --port must be 1-65535, got {args.port}", file=sys.stderr)
        return 2
    if not _is_loopback(args.host):
        print(
            f"amr-ray dashboard: warning: listening on {args.host}, reachable from other hosts",
            file=sys.stderr,
        )
    problem = missing_results(args.results)
    if problem:
        print(f"amr-ray dashboard: {problem}", file=sys.stderr)
        return 2
    print(f"amr-ray dashboard: http://{args.host}:{args.port}/  (Ctrl-C stops it)", flush=True)
    # SIGTERM (kill, systemd, docker stop) stops the server like Ctrl-C does
    previous = signal.signal(signal.SIGTERM, _raise_terminated)
    proc = start(args.results, args.host, args.port)
    try:
        return proc.wait()
    except KeyboardInterrupt:
        stop(proc)
        return 130
    except _Terminated:
        stop(proc)
        return 143
    finally:
        stop(proc)
        signal.signal(signal.SIGTERM, previous)


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="amr-ray dashboard", description=__doc__.splitlines()[0])
    add_arguments(parser)
    return run(parser.parse_args(argv))


if __name__ == "__main__":
    raise SystemExit(main())
