"""`amr-ray run | report | dashboard | bench`: argument parsing only."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="amr-ray",
        description="Evolve Augmented Replay Memory for DDPG agents with a GA on Ray Tune.",
    )
    sub = p.add_subparsers(dest="command", required=True)

    from amr_ray import bench

    b = sub.add_parser("bench", help="time one trial's learner loop on one core")
    bench.add_arguments(b)
    b.set_defaults(func=bench.run)

    try:
        from amr_ray.service import experiment
    except ImportError:  # pragma: no cover - during development only
        experiment = None
    if experiment is not None:
        r = sub.add_parser("run", help="run a GA experiment on Ray Tune")
        experiment.add_arguments(r)
        r.set_defaults(func=experiment.run)

    try:
        from amr_ray.views import report
    except ImportError:  # pragma: no cover
        report = None
    if report is not None:
        rp = sub.add_parser("report", help="compare AMR with the baseline; write figures")
        report.add_arguments(rp)
        rp.set_defaults(func=report.run)

    try:
        from amr_ray.views import dashboard
    except ImportError:  # pragma: no cover
        dashboard = None
    if dashboard is not None:
        d = sub.add_parser("dashboard", help="serve the live dashboard over a results store")
        dashboard.add_arguments(d)
        d.set_defaults(func=dashboard.run)
    return p


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130
