"""The held-out stage a run attaches to itself (`heldout:` in the config, issue 16).

`amr-ray run` of a config with a `heldout` section is the whole experiment in one command:
first the GA (a study of R GA seeds, or one population), then, per population, the held-out
re-run of its top K genomes on N fresh seeds with the run's `controls`: exactly the
`amr-ray evaluate RESULTS --population P --top K --seeds N` a user would type, made by that
command's own code (service/evaluate.py), into its usual store `<name>-<population>-eval`
(`<name>-eval` for a plain run) beside the run. Last, the across-replicates summary that
`amr-ray report` prints too (views/replicates.py).

Why separate evaluate runs and not more members of the GA's plan: an evaluate run is already
an ordinary, resumable amr-ray experiment with its own plan, manifest and report, and it is
what a user gets by hand; one more way to hold held-out rows would be a second owner of the
same fact.

Resuming: the store is the truth, stage by stage. The GA is continued unless its store holds
every generation; then, in config order, each population's evaluate run is skipped if its
store says it is complete, resumed if it has a manifest, else started. The run's lease is
held throughout, so no other driver runs either stage meanwhile.
"""

from __future__ import annotations

import argparse
import json
from collections.abc import Mapping

from amr_ray.config import ExperimentConfig
from amr_ray.results.schema import eval_run_name, results_uri


def eval_name(cfg: ExperimentConfig, population: str | None) -> str:
    """The evaluate run of a population: evaluate's default name (`--name` not given)."""
    return eval_run_name(cfg.name, population)


def stages(cfg: ExperimentConfig) -> list[tuple[str | None, ExperimentConfig]]:
    """(the population to name with `--population`, or None for a plain run; its own
    experiment) of every held-out run, in config order."""
    pops = cfg.population_configs()
    return [(name if cfg.is_study else None, pc) for name, pc in pops.items()]


def _state(results: str) -> str:
    """'new' (no evaluate run there), 'complete' (its one generation marked complete) or
    'partial', read through the store's own readers."""
    from amr_ray.results.query import Results, list_runs

    runs = list_runs(results)
    if not runs or runs[0].run_id is None:
        return "new"
    res = Results.open(runs[0].uri)
    try:
        prog = res.progress()
    finally:
        res.close()
    planned = prog["generations"] or 1
    return "complete" if prog["generations_complete"] >= planned else "partial"


def evaluate_args(
    cfg: ExperimentConfig,
    population: str | None,
    own: ExperimentConfig,
    *,
    resume: bool,
    local: bool,
) -> argparse.Namespace:
    """The `amr-ray evaluate` command line of one population's held-out run, parsed by that
    command's own parser (so every option it has keeps its default)."""
    from amr_ray.service import evaluate

    h = cfg.heldout
    assert h is not None
    argv = [results_uri(cfg.storage, cfg.name)]
    if population is not None:
        argv += ["--population", population]
    if resume:
        argv.append("--resume")  # the plan is the recorded one (evaluate checks nothing moved)
    else:
        argv += ["--top", str(h.top), "--seeds", str(h.seeds)]
        if h.measure is not None:
            argv += ["--measure", h.measure]
    if local:
        argv.append("--local")
    # always given, also []: a resume would otherwise keep the rules recorded by the first
    # attempt (a test's hold would hold again)
    rules = [{**r.model_dump(mode="json"), "population": None} for r in own.heldout.faults]  # type: ignore[union-attr]
    argv += ["--set", f"faults={json.dumps(rules)}"]
    parser = argparse.ArgumentParser(prog="amr-ray evaluate", add_help=False)
    evaluate.add_arguments(parser)
    return parser.parse_args(argv)


def run_stage(cfg: ExperimentConfig, *, local: bool) -> int:
    """Every population's held-out run, in config order, then the across-replicates
    summary. Exit code: the first held-out run's that is not 0, else 0."""
    from amr_ray.service import evaluate

    for population, own in stages(cfg):
        name = eval_name(cfg, population)
        state = _state(results_uri(cfg.storage, name))
        label = population or cfg.name
        if state == "complete":
            print(
                f"amr-ray: held-out stage of {label}: {name} is complete in the store", flush=True
            )
            continue
        print(f"amr-ray: held-out stage of {label}: {name} ({state})", flush=True)
        args = evaluate_args(cfg, population, own, resume=state != "new", local=local)
        code = evaluate.run(args)
        if code != 0:
            return code
    for line in summary_lines(cfg):
        print(line, flush=True)
    return 0


def summary_lines(cfg: ExperimentConfig) -> list[str]:
    """The across-replicates summary of this run's held-out runs, as the report prints it."""
    from amr_ray.views.replicates import replicate_lines, replicate_report

    rep = replicate_report(results_uri(cfg.storage, cfg.name), _eval_results(cfg))
    return ["amr-ray: " + x for x in replicate_lines(rep)]


def _eval_results(cfg: ExperimentConfig) -> Mapping[str, str]:
    """population -> the results dir of its held-out run."""
    return {(p or cfg.name): results_uri(cfg.storage, eval_name(cfg, p)) for p, _ in stages(cfg)}


def describe(cfg: ExperimentConfig) -> list[str]:
    """The console's line about the held-out stage to come."""
    h = cfg.heldout
    if h is None:
        return []
    names = [eval_name(cfg, p) for p, _ in stages(cfg)]
    return [
        f"amr-ray: then held out: top {h.top} genomes x {h.seeds} fresh seeds per population"
        f" with its controls, into {', '.join(names)}"
    ]
