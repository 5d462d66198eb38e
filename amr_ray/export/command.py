"""`amr-ray export RESULTS --trial ID|best [--out DIR]`: a trial's final actor and its AMR
network as torch modules (see `amr_ray.export.torch_modules` and docs/export.md).

Writes actor.pt (TorchScript: `torch.jit.load` is all it needs), actor_state_dict.pt, and for
an AMR trial amr.pt (TorchScript of the 4-4-1 network with `features`, `td_error` and
`augment`) and amr_state_dict.pt, plus meta.json. torch is imported only when this runs.
"""

from __future__ import annotations

import argparse
import importlib.util
import sys
from pathlib import Path

# torch is the [export] extra, not a dependency of amr-ray (nodes and the image run without it)
NO_TORCH = "amr-ray export: needs torch, which is not installed: pip install 'amr-ray[export]'"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("results", metavar="RESULTS", help="a run's results dir")
    parser.add_argument("--trial", default="best", help="trial id (g003-amr-07) or 'best'")
    parser.add_argument("--out", help="output directory (default ./<run>-<trial>-torch)")


def run(args: argparse.Namespace) -> int:
    if importlib.util.find_spec("torch") is None:
        print(NO_TORCH, file=sys.stderr)
        return 2
    from amr_ray.export.source import SourceError, trial_agent
    from amr_ray.outputs import out_problem

    problem = args.out and out_problem(args.out, directory=True)
    if problem:
        print(f"amr-ray export: {problem}", file=sys.stderr)
        return 2
    try:
        row, agent, settings = trial_agent(args.results, args.trial)
    except SourceError as e:
        print(f"amr-ray export: {e}", file=sys.stderr)
        return 2
    from amr_ray.export.torch_modules import export_agent  # imports torch

    tid = str(row["trial_id"])
    out = Path(args.out or f"{settings.name}-{tid}-torch")
    try:
        paths = export_agent(
            agent,
            out,
            gamma=settings.gamma,
            meta={"results": args.results, "fitness": row.get("fitness"), "seed": row.get("seed")},
        )
    except ValueError as e:
        print(f"amr-ray export: trial {tid}: {e}", file=sys.stderr)
        return 2
    names = ", ".join(p.name for p in paths.values())
    print(f"amr-ray export: {tid} ({agent.get('arm')}, {agent.get('env_id')}) -> {out}/: {names}")
    return 0
