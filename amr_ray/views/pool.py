"""`amr-ray pool EVAL_RESULTS EVAL_RESULTS [...] [--measure M] [--format text|markdown|json]`.

Pools several held-out evaluations (`amr-ray evaluate` runs) of one source run: the same
genomes re-run on more fresh seeds. Refuses, in one line and before any statistics, runs that
are not evaluate runs, runs of different source runs, and runs whose held-out seeds overlap
(a seed counted twice would be two "independent" pairs of one experiment). Pairs stay within
each run (`analysis.compare.pair_trials`), the comparisons are `compare.pooled_heldout_
comparisons`: the primary family AMR - baseline on the measure, Holm over the genomes only;
the secondary family AMR - shift and shift - baseline, Holm over its own rows.

Pooling is post hoc unless the plan said beforehand that the runs would be pooled: the
output says so. Reads only.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, TextIO

import pandas as pd

from amr_ray.analysis import compare
from amr_ray.analysis.stats import N_RESAMPLES, PairedComparison
from amr_ray.results.query import FileCache, Results, list_runs
from amr_ray.views import report

FORMATS = ("text", "markdown", "json")


class PoolError(ValueError):
    """The runs cannot be pooled (one line)."""


@dataclass(frozen=True)
class PooledRun:
    name: str
    results: str
    source_run_id: str
    seeds: tuple[int, ...]  # the trial seeds its rows were run on


def _evaluate_run(results: str) -> tuple[PooledRun, pd.DataFrame]:
    """The one `amr-ray evaluate` run at `results` and its trials rows, or PoolError."""
    problem = report._store_problem(results)
    if problem:
        raise PoolError(problem)
    runs = list_runs(results)
    if len(runs) != 1:
        raise PoolError(f"{results}: holds {len(runs)} runs; name one evaluate run's results")
    info = runs[0]
    res = Results.open(info.uri, FileCache())
    try:
        trials = res.trials()
    finally:
        res.close()
    evaluate = info.evaluation or {}
    source = evaluate.get("source") or {}
    src = source.get("run_id") or (evaluate.get("spec") or {}).get("source_run_id")
    if not evaluate or not src:
        raise PoolError(f"{info.uri}: not an `amr-ray evaluate` run (no config.evaluate)")
    seeds = tuple(sorted({int(s) for s in trials.seed.dropna()}))
    return PooledRun(info.name, info.uri, str(src), seeds), trials


def check_poolable(runs: Sequence[PooledRun]) -> None:
    """One source run, pairwise disjoint held-out seeds; else PoolError naming the runs."""
    if len(runs) < 2:
        raise PoolError("pooling needs at least two evaluate runs")
    sources = sorted({r.source_run_id for r in runs})
    if len(sources) > 1:
        raise PoolError(f"the runs evaluate different source runs ({', '.join(sources)})")
    for i, a in enumerate(runs):
        for b in runs[i + 1 :]:
            shared = sorted(set(a.seeds) & set(b.seeds))
            if shared:
                more = f" and {len(shared) - 3} more" if len(shared) > 3 else ""
                raise PoolError(
                    f"held-out seeds overlap: {a.results} and {b.results} share"
                    f" {len(shared)} seed(s) ({', '.join(map(str, shared[:3]))}{more})"
                )


def pool(
    results: Sequence[str], measure: str = "score", *, seed: int = 0, n_resamples: int = N_RESAMPLES
) -> dict[str, Any]:
    """The pooled comparisons of the evaluate runs at `results`, JSON-ready; PoolError when
    they cannot be pooled."""
    if measure not in compare.MEASURE_COLUMNS:
        raise PoolError(f"--measure: must be one of {', '.join(compare.MEASURE_COLUMNS)}")
    loaded = [_evaluate_run(r) for r in results]
    runs = [r for r, _ in loaded]
    check_poolable(runs)
    trials = pd.concat([t for _, t in loaded], ignore_index=True)
    primary, secondary = compare.pooled_heldout_comparisons(
        trials, measure, seed=seed, n_resamples=n_resamples
    )

    def dicts(cs: list[PairedComparison]) -> list[dict[str, Any]]:
        return [report._clean_dict(c.to_dict()) for c in cs]

    return {
        "source_run_id": runs[0].source_run_id,
        "measure": measure,
        "runs": [{"name": r.name, "results": r.results, "seeds": len(r.seeds)} for r in runs],
        "genomes": compare.genome_ids(trials),
        "primary": {
            "family": "AMR - baseline per genome, Holm over the genomes only",
            "comparisons": dicts(primary),
        },
        "secondary": {
            "family": "AMR - shift and shift - baseline per genome, Holm over these rows",
            "comparisons": dicts(secondary),
        },
    }


def render_text(doc: dict[str, Any]) -> str:
    lines = [
        f"pooled held-out evaluation of source run {doc['source_run_id']} (fresh seeds, not "
        f"selection-biased; pooled post hoc unless planned): {len(doc['runs'])} runs, held-out "
        "seeds checked disjoint",
    ]
    lines += [f"  run {r['name']}: {r['seeds']} seeds, {r['results']}" for r in doc["runs"]]
    for key in ("primary", "secondary"):
        fam = doc[key]
        lines.append(f"{key}: {fam['family']}")
        lines += ["  " + x for x in report.comparison_table(fam["comparisons"], "text")]
    lines.append(report.stat_legend(doc["primary"]["comparisons"], "text"))
    return "\n".join(lines) + "\n"


def render_markdown(doc: dict[str, Any]) -> str:
    lines = [
        f"**Pooled held-out evaluation** of source run `{doc['source_run_id']}` (fresh seeds, "
        "not selection-biased; pooled post hoc unless planned; held-out seeds checked "
        "disjoint)",
        "",
    ]
    lines += [f"- run `{r['name']}`: {r['seeds']} seeds, `{r['results']}`" for r in doc["runs"]]
    for key in ("primary", "secondary"):
        fam = doc[key]
        lines += ["", f"{key.capitalize()}: {fam['family']}.", ""]
        lines += report.comparison_table(fam["comparisons"], "markdown")
    lines += ["", report.stat_legend(doc["primary"]["comparisons"], "markdown")]
    return "\n".join(lines) + "\n"


def run_pool(
    results: Sequence[str],
    measure: str = "score",
    fmt: str = "text",
    *,
    seed: int = 0,
    n_resamples: int = N_RESAMPLES,
    stdout: TextIO | None = None,
    stderr: TextIO | None = None,
) -> int:
    """Print the pooled comparisons; exit 2 with one line when the runs cannot be pooled."""
    stdout = stdout or sys.stdout
    stderr = stderr or sys.stderr
    try:
        doc = pool(results, measure, seed=seed, n_resamples=n_resamples)
    except PoolError as e:
        print(f"amr-ray pool: {e}", file=stderr)
        return 2
    if fmt == "json":
        stdout.write(json.dumps(doc, indent=2, allow_nan=False) + "\n")
    else:
        stdout.write(render_text(doc) if fmt == "text" else render_markdown(doc))
    return 0


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "results", metavar="EVAL_RESULTS", nargs="+", help="results dirs of `amr-ray evaluate` runs"
    )
    parser.add_argument(
        "--measure",
        choices=list(compare.MEASURE_COLUMNS),
        default="score",
        help="the measure compared (default score: the learning score)",
    )
    parser.add_argument("--format", choices=FORMATS, default="text", help="output format")
    parser.add_argument("--seed", type=int, default=0, help="seed of the bootstrap (default 0)")


def run(args: argparse.Namespace) -> int:
    return run_pool(args.results, args.measure, args.format, seed=args.seed)


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="amr-ray pool", description=__doc__.splitlines()[0])
    add_arguments(parser)
    return run(parser.parse_args(argv))


if __name__ == "__main__":
    raise SystemExit(main())
