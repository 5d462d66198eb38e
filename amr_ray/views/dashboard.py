"""`amr-ray dashboard RESULTS [--host 127.0.0.1] [--port N]`: the Streamlit dashboard.

Launches `streamlit run dashboard_app.py` headless, bound to 127.0.0.1 unless told otherwise,
with usage statistics off. The app only reads the store (through `amr_ray.results.query`).
"""

from __future__ import annotations

import argparse
import ipaddress
import os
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


def start(results: str, host: str = DEFAULT_HOST, port: int = DEFAULT_PORT) -> subprocess.Popen:
    """Start the dashboard server; the caller owns (and must stop) the process."""
    return subprocess.Popen(build_command(results, host, port), env=dashboard_env())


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
    print(f"amr-ray dashboard: http://{args.host}:{args.port}/  (Ctrl-C stops it)", flush=True)
    proc = start(args.results, args.host, args.port)
    try:
        return proc.wait()
    except KeyboardInterrupt:
        proc.terminate()
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
        return 130


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="amr-ray dashboard", description=__doc__.splitlines()[0])
    add_arguments(parser)
    return run(parser.parse_args(argv))


if __name__ == "__main__":
    raise SystemExit(main())
