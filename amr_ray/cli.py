"""`amr-ray run | evaluate | report | pool | dashboard | bench | export | render`: argument parsing
only.

Each command's module is imported only when that command runs, so `amr-ray bench` does not
pay for Ray and `amr-ray run` reports a bad config before Ray is imported.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Sequence

COMMANDS = {
    "run": ("amr_ray.service.run_command", "run a GA experiment on Ray Tune"),
    "evaluate": ("amr_ray.service.evaluate", "re-run a run's best genomes on fresh seeds"),
    "report": ("amr_ray.views.report", "compare AMR with the baseline; write figures"),
    "pool": ("amr_ray.views.pool", "pool held-out evaluations of one run (disjoint seeds)"),
    "dashboard": ("amr_ray.views.dashboard", "serve the dashboard over a results store"),
    "bench": ("amr_ray.bench", "time one trial's learner loop on one core"),
    "export": ("amr_ray.export.command", "write a trial's actor and AMR network as torch modules"),
    "render": ("amr_ray.export.render", "render a video of a trial's final policy"),
}


def build_parser(command: str | None = None) -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="amr-ray",
        description="Evolve Augmented Replay Memory for DDPG agents with a GA on Ray Tune.",
    )
    sub = p.add_subparsers(dest="command", required=True, metavar="{" + ",".join(COMMANDS) + "}")
    for name, (module, help_text) in COMMANDS.items():
        sp = sub.add_parser(name, help=help_text)
        if name == command:
            mod = importlib.import_module(module)
            mod.add_arguments(sp)
            sp.set_defaults(func=mod.run)
    return p


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    command = next((a for a in argv if a in COMMANDS), None)
    args = build_parser(command).parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130
