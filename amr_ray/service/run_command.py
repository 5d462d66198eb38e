"""`amr-ray run`: the whole experiment of a config under one run lease, the GA
(service/experiment.py) and then, where the config has a `heldout` section, its held-out
stage (service/heldout.py, which runs `amr-ray evaluate`'s own code).

Kept apart from experiment.py so that the two stages sit side by side above the machinery
they share: evaluate drives its runs through experiment.py's `launch` too, and the held-out
stage calls evaluate, so putting the stages into experiment.py would tie the three modules
in a circle.
"""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Mapping

from amr_ray.config import ConfigError, ExperimentConfig
from amr_ray.service import heldout, preflight
from amr_ray.service.experiment import (
    _study_lines,
    _write_manifest,
    add_arguments,
    check_store,
    launch,
    read_plan,
    refuse,
    refuse_full,
    resolve_config,
    resumed,
    stored_state,
    take_lease,
)

__all__ = ["add_arguments", "run"]


def run(args: argparse.Namespace) -> int:
    from amr_ray.results.lease import LeaseError

    t0 = time.monotonic()
    try:
        cfg = resolve_config(args)
    except ConfigError as e:
        return refuse(e)
    try:
        preflight.check_storage(cfg)
        held = take_lease(cfg, resume=args.resume or getattr(args, "start_or_resume", False))
    except ConfigError as e:
        return refuse(e)
    except LeaseError as e:
        print(e, file=sys.stderr)
        return 2
    except OSError as e:
        code = refuse_full(cfg, e)
        if code is None:
            raise
        return code
    with held:
        return _run_leased(args, cfg, t0)


def _run_leased(args: argparse.Namespace, cfg: ExperimentConfig, t0: float) -> int:
    """`run` once this driver holds the lease: the store's verdict, then the run."""
    try:
        if getattr(args, "start_or_resume", False):
            args.resume = read_plan(cfg) is not None
        if args.resume:
            cfg = resumed(cfg)
        plan = check_store(cfg, args.resume)
        recorded = stored_state(cfg, plan)
    except (ConfigError, ValueError) as e:  # ValueError: a damaged trial file
        return refuse(e)

    def announce(where: str) -> list[str]:
        if cfg.is_study:
            lines = _study_lines(cfg, plan is not None, where, len(recorded))
            return lines + heldout.describe(cfg)
        total = cfg.ga.generations * cfg.trials_per_generation
        return [
            f"amr-ray: {'resuming' if plan else 'starting'} {cfg.name!r} on {cfg.env}: "
            f"{cfg.ga.generations} generations x ({cfg.ga.population} AMR + "
            f"{cfg.ga.baseline_per_generation} baseline) = {total} trials of "
            f"{cfg.agent.episodes} episodes, on {where}"
            + (f"; {len(recorded)} already in the store" if plan else ""),
            *heldout.describe(cfg),
        ]

    if cfg.heldout is not None and plan is not None and _ga_finished(cfg, recorded):
        # the store holds the whole GA: straight to the held-out stage (no Ray for nothing)
        print(
            f"amr-ray: the GA of {cfg.name!r} is complete in the store ({len(recorded)} trials)",
            flush=True,
        )
        code = 0
    else:
        code = launch(
            cfg,
            local=args.local,
            t0=t0,
            recorded=recorded,
            write_manifest=lambda: _write_manifest(cfg, plan),
            announce=announce,
        )
    if code != 0 or cfg.heldout is None:
        return code
    return heldout.run_stage(cfg, local=args.local)


def _ga_finished(cfg: ExperimentConfig, recorded: Mapping[str, float]) -> bool:
    """Every generation of every population has its fitness in the store (the plan replayed
    from it is finished), so the GA has nothing left to run."""
    from amr_ray.evolution.study import Study, replay

    return replay(Study.from_config(cfg), recorded).finished
