"""The held-out stage across GA replicates (issue 16), for `amr-ray report` and the driver of
a run with `heldout:`: reads only.

A GA run's replicates are its populations of one protocol (`query.study_summary`'s grouping:
the env and settings but the seed); a plain run is one replicate. Each replicate's held-out
run is an `amr-ray evaluate` run of it, found by its manifest's source (run id and
population). Per protocol, measure and control (plain DDPG, the best shift), the figures are
`analysis/replicates.py`'s: per replicate the mean over its seeds of (mean over its K genomes
of AMR - control), then the IQM over replicates with a stratified bootstrap CI (seeds
resampled within each replicate) and P(gain > 0).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from amr_ray.results.aggregate import study_summary
from amr_ray.results.query import Results, RunInfo, list_runs
from amr_ray.results.schema import eval_run_name

# the measures shown: the paper's learning score and the final noise-free return (issue 16
# asks about both); others stay in each evaluate run's own table
MEASURES: tuple[str, ...] = ("score", "eval_final")


def evaluations_of(source: RunInfo, runs: Sequence[RunInfo]) -> dict[str, RunInfo]:
    """population (the run's name for a plain run) -> its held-out run among `runs`: an
    evaluate run whose manifest names `source`'s run id (and the population). Several of one
    population: the one with evaluate's default name, else the first by name."""
    from amr_ray.results.heldout import heldout_runs_of, source_of

    found: dict[str, list[RunInfo]] = {}
    for r in heldout_runs_of(runs, source.run_id):
        src = source_of(r) or {}
        found.setdefault(str(src.get("population") or source.name), []).append(r)
    out = {}
    for pop, cands in found.items():
        default = eval_run_name(source.name, pop if pop != source.name else None)
        cands = sorted(cands, key=lambda r: (r.name != default, r.name))
        out[pop] = cands[0]
    return out


def _protocols(res: Results) -> dict[str, str]:
    """population -> its protocol label (a plain run: its env)."""
    if not res.is_study:
        return {res.info.name: res.info.env_id or "unknown"}
    pops = study_summary(res)["populations"]
    if pops.empty:
        return {}
    return dict(zip(pops.population, pops.protocol, strict=True))


@dataclass(frozen=True)
class HeldoutSource:
    """A GA run and its replicates' held-out runs, read once: what `replicate_report` and
    `searches_across_runs` compute from (the report needs both, from the same reads)."""

    results: str  # the GA run's results dir
    info: RunInfo
    protocols: dict[str, str]  # population -> its protocol label
    evals: dict[str, str | None]  # population -> its held-out results dir (None: none known)
    replicates: list[dict[str, Any]]  # per population its held-out run's state row
    trials: dict[str, Any]  # population -> its held-out run's trials/ rows (where it exists)


def load_source(source: str, evals: Mapping[str, str | None]) -> HeldoutSource:
    """Read a GA run's protocols and each replicate's held-out run (state and trials)."""
    res = Results.open(source)
    try:
        info, protocols = res.info, _protocols(res)
    finally:
        res.close()
    replicates: list[dict[str, Any]] = []
    trials: dict[str, Any] = {}
    for pop, uri in evals.items():
        row: dict[str, Any] = {"population": pop, "protocol": protocols.get(pop), "results": uri}
        runs = list_runs(uri) if uri is not None else []
        if not runs or runs[0].run_id is None:
            replicates.append({**row, "run": None, "state": "not run"})
            continue
        ev = Results.open(runs[0].uri)
        try:
            prog = ev.progress()
            trials[pop] = ev.trials()
        finally:
            ev.close()
        done = prog["generations_complete"] >= (prog["generations"] or 1)
        replicates.append({**row, "run": runs[0].name, "state": "complete" if done else "partial"})
    return HeldoutSource(source, info, protocols, dict(evals), replicates, trials)


def replicate_report(
    source: str, evals: Mapping[str, str | None], *, seed: int = 0, n_resamples: int = 2_000
) -> dict[str, Any]:
    """Per replicate (population -> its held-out run's results dir, None: none known) its
    state, and per protocol the across-replicates summaries. JSON-ready."""
    return report_of(load_source(source, evals), seed=seed, n_resamples=n_resamples)


def report_of(src: HeldoutSource, *, seed: int = 0, n_resamples: int = 2_000) -> dict[str, Any]:
    """`replicate_report` of what `load_source` read."""
    groups = _groups(src.protocols, src.trials, src.evals, (seed,), n_resamples)
    return {
        "name": src.info.name,
        "run_id": src.info.run_id,
        "results": src.results,
        "replicates": src.replicates,
        "groups": groups,
        "searches": _searches(
            src.protocols, src.trials, src.evals, seed=seed, n_resamples=n_resamples
        ),
    }


def _groups(
    protocols: Mapping[str, str | None],
    trials: Mapping[str, Any],
    evals: Mapping[str, str | None],
    stream: tuple[int, ...],
    n_resamples: int,
) -> list[dict[str, Any]]:
    """Per protocol (in the order of `evals`) its across-replicates summaries, one per
    (measure, control) with held-out pairs: the shared controls (plain DDPG, the best
    shift), then each genome's own (its shift, realised offset, affine fit); `stream` seeds
    their bootstraps."""
    from amr_ray.analysis.replicates import (
        PER_GENOME_CONTROLS,
        REPLICATE_CONTROLS,
        replicate_summary,
    )

    groups = []
    for i, proto in enumerate(dict.fromkeys(protocols.get(p) for p in evals)):
        members = {p: t for p, t in trials.items() if protocols.get(p) == proto}
        summaries = []
        for j, measure in enumerate(MEASURES):
            for k, against in enumerate(REPLICATE_CONTROLS + PER_GENOME_CONTROLS):
                s = replicate_summary(
                    members,
                    against=against,
                    measure=measure,
                    rng=np.random.default_rng([*stream, i, j, k]),
                    n_resamples=n_resamples,
                )
                if s is not None:
                    summaries.append(s)
        groups.append({"protocol": proto, "summaries": summaries})
    return groups


@dataclass(frozen=True)
class _Pooled:
    """The populations of several GA runs keyed `run/population` (one name space)."""

    protocols: dict[str, str | None]
    trials: dict[str, Any]
    evals: dict[str, str | None]
    run_of: dict[str, str]

    def runs_of(self, protocol: str | None) -> set[str]:
        return {self.run_of[k] for k in self.evals if self.protocols.get(k) == protocol}


def _pool(sources: Sequence[HeldoutSource]) -> _Pooled:
    pooled = _Pooled({}, {}, {}, {})
    for src in sources:
        for pop, uri in src.evals.items():
            key = f"{src.info.name}/{pop}"
            pooled.protocols[key] = src.protocols.get(pop)
            pooled.evals[key], pooled.run_of[key] = uri, src.info.name
            if pop in src.trials:
                pooled.trials[key] = src.trials[pop]
    return pooled


def replicates_across_runs(
    sources: Sequence[HeldoutSource], *, seed: int = 0, n_resamples: int = 2_000
) -> list[dict[str, Any]]:
    """The across-replicates summaries of the protocols whose replicates are in more than one
    GA run (a study run in sittings, tune_configs/replicates/: three seeds in one run, a
    fourth in another), over all of them, keyed `run/population`: `report_of`'s `groups`.
    A protocol whose replicates are all in one run is in that run's own report only."""
    pooled = _pool(sources)
    groups = _groups(pooled.protocols, pooled.trials, pooled.evals, (seed, 98), n_resamples)
    return [g for g in groups if len(pooled.runs_of(g["protocol"])) > 1]


def searches_across_runs(
    sources: Sequence[HeldoutSource], *, seed: int = 0, n_resamples: int = 2_000
) -> list[dict[str, Any]]:
    """The AMR search against the affine search when the two ran as separate GA runs (the
    halves of a study run in sittings, tune_configs/replicates/): `replicate_report`'s
    `searches` over the populations of all `sources`, keyed `run/population`. Only the
    contrasts whose AMR and affine replicates are not all in one run: those are in that
    run's own report."""
    pooled = _pool(sources)
    found = _searches(
        pooled.protocols, pooled.trials, pooled.evals, seed=seed, n_resamples=n_resamples
    )
    return [c for c in found if len(pooled.runs_of(c["x"]) | pooled.runs_of(c["y"])) > 1]


AFFINE = "amr.kind=affine"  # query._protocol's label of the affine search's override


def _without_affine(protocol: str) -> str | None:
    """The protocol an affine search's protocol is matched against (its label without
    `amr.kind=affine`: the same env and settings, the AMR's search); None if not affine."""
    env, sep, rest = protocol.partition(" (")
    settings = rest.removesuffix(")").split(", ") if sep else []
    if AFFINE not in settings:
        return None
    others = [x for x in settings if x != AFFINE]
    return f"{env} ({', '.join(others)})" if others else env


def _searches(
    protocols: Mapping[str, str],
    trials: Mapping[str, Any],
    evals: Mapping[str, str | None],
    *,
    seed: int,
    n_resamples: int,
) -> list[dict[str, Any]]:
    """The AMR's replicates against the compute-matched affine search's of the same protocol
    (`analysis.replicates.contrast_searches`), per measure and control, where both have
    held-out pairs."""
    from amr_ray.analysis.replicates import (
        REPLICATE_CONTROLS,
        contrast_searches,
        heldout_replicate,
    )

    labels = list(dict.fromkeys(protocols.get(p) for p in evals))
    out = []
    for i, affine in enumerate(labels):
        amr = _without_affine(affine or "")
        if amr is None or amr not in labels:
            continue
        for j, measure in enumerate(MEASURES):
            for k, against in enumerate(REPLICATE_CONTROLS):
                sides = [
                    [
                        r
                        for p, t in trials.items()
                        if protocols.get(p) == proto
                        and (r := heldout_replicate(p, t, against, measure)) is not None
                    ]
                    for proto in (amr, affine)
                ]
                if not all(sides):
                    continue
                c = contrast_searches(*sides, np.random.default_rng([seed, 99, i, j, k]),
                                      n_resamples=n_resamples)  # fmt: skip
                out.append({"x": amr, "y": affine, "measure": measure, "against": against,
                            **c.to_dict()})  # fmt: skip
    return out


def _num(x: float | None, spec: str = "+.2f") -> str:
    return "n/a" if x is None else format(x, spec)


def replicate_lines(rep: Mapping[str, Any]) -> list[str]:
    """The text of `replicate_report`: the replicates' held-out runs, then per protocol one
    line per (measure, control)."""

    lines = [
        f"held out across GA replicates: run {rep['name']} (run_id {rep['run_id']}),"
        f" {len(rep['replicates'])} replicate(s)"
    ]
    for r in rep["replicates"]:
        lines.append(
            f"  {r['population']}: {r['run'] or r['results'] or 'no held-out run'} ({r['state']})"
            + (f", protocol {r['protocol']}" if r.get("protocol") else "")
        )
    lines += group_lines(rep["groups"])
    lines += search_lines(rep.get("searches") or [])
    lines.append(GAIN_NOTE)
    return lines


def group_lines(groups: Sequence[Mapping[str, Any]]) -> list[str]:
    """Per protocol one line per (measure, control): per replicate its gain, then the IQM."""
    from amr_ray.analysis.compare import ARM_LABELS, MEASURE_LABELS

    lines = []
    for g in groups:
        if not g["summaries"]:
            lines.append(f"  {g['protocol']}: no held-out pairs yet")
            continue
        for s in g["summaries"]:
            per = ", ".join(
                f"{x['replicate']} {_num(x['gain'])}"
                f" ({_num(x['gain_pct'], '+.1f')}%, {x['genomes']} x {x['seeds']})"
                for x in s["replicates"]
            )
            lo, hi = s["ci_low"], s["ci_high"]
            lines.append(
                f"  {g['protocol']}, {MEASURE_LABELS.get(s['measure'], s['measure'])},"
                f" AMR - {ARM_LABELS.get(s['against'], s['against'])}: per replicate"
                f" (genomes x seeds) {per}; IQM over {s['n_replicates']}"
                f" {_num(s['iqm'])} [{round(s['level'] * 100)}% CI {_num(lo)}, {_num(hi)}],"
                f" P(gain > 0) {s['p_gain_positive']:.2f}, gain > 0 in"
                f" {s['positive']}/{s['n_replicates']}"
                + (f"; no pairs: {', '.join(s['without_pairs'])}" if s["without_pairs"] else "")
            )
    return lines


GAIN_NOTE = (
    "  gain of a replicate: mean over its seeds of (mean over its genomes of AMR - control"
    " on that seed); IQM over replicates; CI: stratified bootstrap (seeds resampled within"
    " each replicate), percentile; P(gain > 0): share of bootstrap IQMs above 0"
)


def search_lines(searches: Sequence[Mapping[str, Any]]) -> list[str]:
    """One line per AMR search vs affine search contrast (`_searches`' rows)."""
    from amr_ray.analysis.compare import ARM_LABELS, MEASURE_LABELS

    return [
        f"  AMR search ({c['x']}, {c['n_x']}) vs affine search ({c['y']}, {c['n_y']}),"
        f" {MEASURE_LABELS.get(c['measure'], c['measure'])} gain over"
        f" {ARM_LABELS.get(c['against'], c['against'])}: IQM {_num(c['iqm_x'])} vs"
        f" {_num(c['iqm_y'])}, difference {_num(c['diff'])} [95% CI {_num(c['ci_low'])},"
        f" {_num(c['ci_high'])}], P(difference > 0) {c['p_diff_positive']:.2f},"
        f" P(AMR replicate > affine replicate) {c['prob_x_beats_y']:.2f}"
        for c in searches
    ]


# -- the forest plot: AMR - control per genome, per replicate, and across them -------------
FOREST_COLUMNS = ("protocol", "measure", "against", "level", "row", "diff", "ci_low", "ci_high")


def forest_rows(rep: Mapping[str, Any]) -> list[dict[str, Any]]:
    """One row per (protocol, measure, control) and per genome of each replicate, the
    replicate's gain, and the IQM over the replicates: `row` is the y label (a replicate's
    genomes under it, the IQM last); `ci_low`/`ci_high` None where n is too small."""
    from amr_ray.analysis.compare import ARM_LABELS, MEASURE_LABELS

    out = []
    for g in rep["groups"]:
        for s in g["summaries"]:
            common = {
                "protocol": g["protocol"],
                "measure": MEASURE_LABELS.get(s["measure"], s["measure"]),
                "against": f"AMR - {ARM_LABELS.get(s['against'], s['against'])}",
            }
            for r in s["replicates"]:
                for x in r["per_genome"]:
                    genome = str(x["genome"]).removeprefix(f"{r['replicate']}.")
                    out.append(_forest_row(common, "genome", f"{r['replicate']} {genome}",
                                           x["diff"], x))  # fmt: skip
                out.append(_forest_row(common, "replicate", f"{r['replicate']} (replicate)",
                                       r["gain"], r))  # fmt: skip
            out.append(_forest_row(common, "across", f"IQM over {s['n_replicates']}", s["iqm"], s))
    return out


def _forest_row(
    common: Mapping[str, Any], level: str, row: str, diff: float, ci: Mapping[str, Any]
) -> dict[str, Any]:
    return {**common, "level": level, "row": row, "diff": diff,
            "ci_low": ci.get("ci_low"), "ci_high": ci.get("ci_high")}  # fmt: skip


def write_forest(rep: Mapping[str, Any], out_dir: str) -> list[str]:
    """heldout_replicates.png: per protocol and measure, AMR - control (points) with their
    95% CIs (lines; BCa per genome and replicate, stratified bootstrap for the IQM), one
    colour per control. Returns the path (none without rows)."""
    import os

    from matplotlib.figure import Figure

    rows = forest_rows(rep)
    if not rows:
        return []
    panels = list(dict.fromkeys((r["protocol"], r["measure"]) for r in rows))
    labels = {p: list(dict.fromkeys(r["row"] for r in rows if (r["protocol"], r["measure"]) == p))
              for p in panels}  # fmt: skip
    height = max(3.0, 0.32 * max(len(v) for v in labels.values()) + 1.2)
    fig = Figure(figsize=(6.5 * len(panels), height), dpi=110, layout="constrained")
    axes = fig.subplots(1, len(panels), squeeze=False)[0]
    controls = list(dict.fromkeys(r["against"] for r in rows))
    # tab10's colours in turn, cycling: any number of controls gets one each (repeating
    # after ten, when the offsets still tell the rows apart)
    colors = {c: f"C{j % 10}" for j, c in enumerate(controls)}
    for ax, panel in zip(axes, panels, strict=True):
        ys = {lab: i for i, lab in enumerate(labels[panel])}
        for j, c in enumerate(controls):
            sub = [r for r in rows if (r["protocol"], r["measure"]) == panel and r["against"] == c]
            off = (j - (len(controls) - 1) / 2) * 0.18
            for r in sub:
                y = ys[r["row"]] + off
                if r["ci_low"] is not None:
                    ax.plot([r["ci_low"], r["ci_high"]], [y, y], color=colors[c], linewidth=1.6)
                marker = {"genome": "o", "replicate": "s", "across": "D"}[r["level"]]
                ax.plot([r["diff"]], [y], marker=marker, color=colors[c], linestyle="none",
                        label=c if r is sub[0] else None)  # fmt: skip
        ax.axvline(0, color="black", linewidth=0.8)
        ax.set_yticks(range(len(ys)), list(ys))
        ax.invert_yaxis()
        ax.set_xlabel("AMR - control (95% CI where n allows)")
        ax.set_title(f"{panel[0]}: {panel[1]}")
        ax.grid(alpha=0.3, axis="x")
        ax.legend(loc="best", fontsize="small")
    fig.suptitle(f"held out across GA replicates: run {rep['name']}")
    os.makedirs(out_dir, exist_ok=True)
    path = os.path.join(out_dir, "heldout_replicates.png")
    fig.savefig(path)
    return [path]
