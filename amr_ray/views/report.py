"""`amr-ray report RESULTS [--out DIR] [--format text|markdown|json]`.

Per environment and run: generations done, AMR and baseline mean/std per generation,
improvement % at the last and the best generation, paired same-seed comparisons per measure
(analysis/compare.py; every CI and p from analysis/stats.py), next to the paper's own
figures; with `--out DIR`, PNG figures like the paper's Figs 4-7 (average score per
generation) and per-generation learning curves under `DIR/<run name>/`. Reads only
(through `amr_ray.results.query`).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
from collections.abc import Sequence
from typing import Any, Literal, TextIO

from amr_ray.analysis.stats import MIN_N, N_RESAMPLES, PRIMARY_TEST, ROBUSTNESS_TEST
from amr_ray.outputs import out_problem
from amr_ray.results.aggregate import STUDY_METRICS, study_summary
from amr_ray.results.heldout import final_diagnostics
from amr_ray.results.query import FileCache, Results, RunInfo, list_runs, store_exists
from amr_ray.views.room import room_dict, room_lines
from amr_ray.views.selection import selected_lines, selected_on

# The paper's reported improvement of AMR over the baseline after 75 generations (§5).
PAPER_IMPROVEMENT_PCT: dict[str, float] = {"Reacher": 35.4, "Ant": 18.9}
PAPER_QUALITATIVE = {"HalfCheetah", "Swimmer"}  # improved, no number given
FORMATS = ("text", "markdown", "json")
# the GA run's own figures, after its held-out ones: which of them are selection-biased
IN_RUN_FIGURES = (
    "in-run figures (selection-biased) where they pick a best (AMR best, best generation);"
    " the paired rows compare unselected offspring with their same-seed baselines and are not"
)
# one test per contrast, fixed before the data (analysis/stats.py)
FAMILY = (
    f"one test per contrast, chosen before the data: the {PRIMARY_TEST}; Holm over every "
    f"comparison of this table on its p; the {ROBUSTNESS_TEST} p beside it, uncorrected, "
    "as a robustness check only"
)


def paper_reference(env_id: str | None) -> dict[str, Any] | None:
    family = (env_id or "").split("-")[0]
    if family in PAPER_IMPROVEMENT_PCT:
        return {"env": family, "improvement_pct": PAPER_IMPROVEMENT_PCT[family], "generation": 75}
    if family in PAPER_QUALITATIVE:
        return {"env": family, "improvement_pct": None, "generation": 75}
    return None


def _clean(x: Any) -> Any:
    """JSON-safe scalars: NaN -> None, numpy -> python."""
    if hasattr(x, "item"):
        x = x.item()
    if isinstance(x, float) and not math.isfinite(x):
        return None
    return x


_GEN_COLUMNS = (
    "generation", "trials", "complete", "failed",
    "amr_n", "amr_mean", "amr_std", "amr_best",
    "baseline_n", "baseline_mean", "baseline_std",
    "pct_vs_pooled", "pct_vs_generation",
)  # fmt: skip


def build_run_report(res: Results, *, n_boot: int = N_RESAMPLES, seed: int = 0) -> dict[str, Any]:
    """Everything the report prints for one run, as JSON-ready data."""
    info = res.info
    summary = res.generation_summary()
    rows = [
        {c: _clean(v) for c, v in zip(_GEN_COLUMNS, vals, strict=True)}
        for vals in summary[list(_GEN_COLUMNS)].itertuples(index=False, name=None)
    ]
    mean, std, n = res.baseline_pooled()
    imp = res.improvement()
    sections = statistics_sections(res, seed=seed, n_resamples=n_boot)
    prog = res.progress()
    return {
        "name": info.name,
        "results": info.uri,
        "run_id": info.run_id,
        "env_id": info.env_id or _first_env(res),
        "generations": {
            "complete": prog["generations_complete"],
            "with_data": prog["generations_with_data"],
            "planned": prog["generations"],
        },
        "trials": {"ok": prog["ok"], "failed": prog["failed"], "total": prog["total"]},
        "state": prog["state"],
        "per_generation": rows,
        "baseline_pooled": {"mean": _clean(mean), "std": _clean(std), "n": n},
        "improvement": {k: (v.to_dict() if v else None) for k, v in imp.items()},
        "paired": _headline_pairs(sections["in_run"]),
        "paper": paper_reference(info.env_id or _first_env(res)),
        "room": room_dict(res),  # SPEC §3b: printed before any comparison
        "selected_on": selected_on(res),
        "figures": [],
        **sections,
    }


def _headline_pairs(in_run: dict[str, Any] | None) -> dict[str, Any]:
    """The learning score's in-run comparisons (the same ones as in the in-run table): all
    generations, and the last generation with pairs (one in progress may have none yet)."""
    score = [c for c in (in_run or {}).get("comparisons", []) if c["measure"] == "score"]
    pooled = next((c for c in score if c["labels"]["scope"] == "all generations"), None)
    last = next((c for c in score if c["labels"]["scope"] != "all generations"), None)
    return {"all": pooled, "last": last}


def _first_env(res: Results) -> str | None:
    """The env id from the rows, for a store without run.json."""
    envs = res.trials().env_id.dropna()
    return None if envs.empty else str(envs.iloc[0])


# -- statistics per measure (analysis/stats.py, analysis/compare.py) ------------------------
def statistics_sections(
    res: Results, *, seed: int = 0, n_resamples: int = N_RESAMPLES
) -> dict[str, Any]:
    """`in_run` (GA runs) and `heldout` (`amr-ray evaluate` runs), and `heldout_runs`
    (filled by `link_heldout`: evaluations of this run found beside it)."""
    from amr_ray.analysis import compare

    trials = res.trials()
    manifest = res.info.manifest
    measures = compare.available_measures(trials)
    out: dict[str, Any] = {"measures": measures, "in_run": None, "heldout": None}
    out["heldout_runs"] = []
    if compare.is_heldout(trials, manifest):
        evaluate = res.info.evaluation or {}
        comps = compare.heldout_comparisons(trials, seed=seed, n_resamples=n_resamples)
        # what the run's searcher chose the best shift on: the plan's measure
        fitness = res.info.plan.measure if res.info.plan is not None else "score"
        out["heldout"] = {
            "source": evaluate.get("source") or {},
            "spec": evaluate.get("spec") or {},
            "sweep": compare.sweep_summary(
                trials, fitness if fitness in compare.MEASURE_COLUMNS else "score"
            ),
            "diagnostics": _records(final_diagnostics(res)),
            "genomes": compare.genome_ids(trials),
            "family": FAMILY,
            "comparisons": [_clean_dict(c.to_dict()) for c in comps],
            "freezing": [_clean_dict(f) for f in compare.freezing_families(comps)],
        }
    else:
        comps = compare.in_run_comparisons(trials, seed=seed, n_resamples=n_resamples)
        out["in_run"] = {
            "note": compare.IN_RUN_NOTE,
            "family": FAMILY,
            "comparisons": [_clean_dict(c.to_dict()) for c in comps],
        }
    return out


def _clean_dict(d: dict[str, Any]) -> dict[str, Any]:
    return {k: (_clean_dict(v) if isinstance(v, dict) else _clean(v)) for k, v in d.items()}


def link_heldout(reports: Sequence[dict[str, Any]]) -> None:
    """Give each GA run's report the held-out evaluations of it (by source run id)."""
    # by run id and population: a study's populations share its run id, and an evaluate
    # run of one of them names it (source.population)
    by_run = {
        (r["run_id"], r.get("population")): r
        for r in reports
        if r.get("run_id") and r.get("heldout") is None
    }
    for r in reports:
        h = r.get("heldout")
        src = (h or {}).get("source") or {}
        target = by_run.get((src.get("run_id"), src.get("population")))
        if h is None or target is None:
            continue
        target["heldout_runs"].append(
            {
                "name": r["name"],
                "results": r["results"],
                "env_id": r["env_id"],
                "spec": h["spec"],
                "comparisons": [
                    c
                    for c in h["comparisons"]
                    if c["labels"].get("arm") == "amr" and c["labels"].get("against") == "baseline"
                ],
            }
        )


# -- figures ---------------------------------------------------------------------------------
def write_figures(res: Results, out_dir: str) -> list[str]:
    """fitness.png (Figs 4-7 style), improvement.png, learning_curves.png; returns paths."""
    from matplotlib import ticker
    from matplotlib.figure import Figure  # Agg canvas, no pyplot state

    os.makedirs(out_dir, exist_ok=True)
    s = res.generation_summary()
    if s.empty:
        return []
    env = res.info.env_id or _first_env(res) or ""
    g = s.generation.to_numpy(float)
    paths = []

    fig = Figure(figsize=(8, 4.8), dpi=110, layout="constrained")
    ax = fig.subplots()
    for prefix, label, color in (
        ("baseline", "baseline DDPG", "tab:gray"),
        ("amr", "AMR", "tab:blue"),
    ):
        m = s[f"{prefix}_mean"].to_numpy(float)
        sd = s[f"{prefix}_std"].fillna(0.0).to_numpy(float)
        ok = ~(s[f"{prefix}_mean"].isna().to_numpy())
        ax.fill_between(g[ok], (m - sd)[ok], (m + sd)[ok], color=color, alpha=0.2, linewidth=0)
        ax.plot(g[ok], m[ok], color=color, marker="o", markersize=3, label=f"{label} mean ± std")
    amr_best = s.amr_best.to_numpy(float)
    ok = ~s.amr_best.isna().to_numpy()
    ax.plot(g[ok], amr_best[ok], color="tab:orange", linestyle="--", label="AMR best")
    ax.set_xlabel("generation")
    ax.xaxis.set_major_locator(ticker.MaxNLocator(integer=True))
    ax.set_ylabel("total reward over the episodes (fitness)")
    ax.set_title(f"{env}: average score per generation ({res.info.name})")
    ax.grid(alpha=0.3)
    ax.legend(loc="best", fontsize="small")
    paths.append(_save(fig, out_dir, "fitness.png"))

    fig = Figure(figsize=(8, 3.6), dpi=110, layout="constrained")
    ax = fig.subplots()
    pct = s.pct_vs_pooled.astype(float)
    colors = ["tab:green" if v >= 0 else "tab:red" for v in pct.fillna(0)]
    ax.bar(g, pct.fillna(0), color=colors)
    ax.axhline(0, color="black", linewidth=0.8)
    ref = paper_reference(env)
    if ref and ref["improvement_pct"] is not None:
        ax.axhline(ref["improvement_pct"], color="tab:purple", linestyle=":", label="paper")
        ax.legend(loc="best", fontsize="small")
    ax.set_xlabel("generation")
    ax.xaxis.set_major_locator(ticker.MaxNLocator(integer=True))
    ax.set_ylabel("AMR vs baseline (%)")
    ax.set_title(f"{env}: improvement of the AMR mean over the pooled baseline")
    ax.grid(alpha=0.3, axis="y")
    paths.append(_save(fig, out_dir, "improvement.png"))

    ep = res.episodes()
    if not ep.empty:
        from matplotlib import cm, colormaps, colors

        fig = Figure(figsize=(11, 4.2), dpi=110, layout="constrained")
        axes = fig.subplots(1, 2, sharey=True)
        lo, hi = float(ep.generation.min()), float(ep.generation.max())
        norm = colors.Normalize(vmin=lo, vmax=max(hi, lo + 1))
        cmap = colormaps["viridis"]
        for ax, arm in zip(axes, ("amr", "baseline"), strict=True):
            sub = ep[ep.arm == arm]
            for (_, gen), tr in sub.groupby(["trial_id", "generation"], sort=False):
                ax.plot(tr.episode, tr["return"], color=cmap(norm(gen)), alpha=0.6, linewidth=0.8)
            ax.set_title(f"{arm} trials")
            ax.set_xlabel("episode")
            ax.xaxis.set_major_locator(ticker.MaxNLocator(integer=True))
            ax.grid(alpha=0.3)
        axes[0].set_ylabel("episode return")
        fig.colorbar(cm.ScalarMappable(norm=norm, cmap=cmap), ax=axes, label="generation")
        fig.suptitle(f"{env}: learning curves, coloured by generation ({res.info.name})")
        paths.append(_save(fig, out_dir, "learning_curves.png"))
    return paths


def _save(fig: Any, out_dir: str, name: str) -> str:
    path = os.path.join(out_dir, name)
    fig.savefig(path)
    return path


# -- rendering -------------------------------------------------------------------------------
def _f(x: Any, spec: str = ".2f") -> str:
    return "n/a" if x is None else format(x, spec)


def _pct(x: Any) -> str:
    return "n/a" if x is None else f"{x:+.1f}%"


def _mean_std(m: Any, s: Any) -> str:
    return "n/a" if m is None else f"{m:.2f} +/- {_f(s)}"


def _paper_line(r: dict[str, Any]) -> str:
    p = r["paper"]
    if p is None:
        return "paper: no figure for this environment"
    if p["improvement_pct"] is None:
        return f"paper (Ramicic & Bonarini): {p['env']} improved, no number given"
    pct = _pct(p["improvement_pct"])
    return f"paper (Ramicic & Bonarini): {pct} on {p['env']} after 75 generations"


def _improvement_lines(r: dict[str, Any]) -> list[str]:
    out = []
    for which in ("last", "best"):
        i = r["improvement"][which]
        if i is None:
            out.append(f"{which} generation: n/a")
            continue
        partial = "" if i["complete"] else " (partial)"
        if which == "best":
            partial += " (selection-biased: a max over noisy generation means)"
        out.append(
            f"{which} generation {i['generation']}{partial}: {_pct(i['pct_vs_pooled'])} vs pooled"
            f" baseline, {_pct(i['pct_vs_generation'])} vs same-generation baseline"
        )
    return out


def _paired_line(p: dict[str, Any] | None, what: str) -> str:
    """One line for a learning-score comparison of `_headline_pairs` (a stats.py dict)."""
    if p is None:
        return f"paired ({what}): no same-seed pairs"
    interval = (
        "[n too small for a CI]"
        if p["too_small"]
        else f"[{round(p['ci_level'] * 100)}% CI {p['ci_low']:+.2f}, {p['ci_high']:+.2f}]"
    )
    return (
        f"paired ({what}, same seed, AMR j vs baseline j): n={p['n']}, mean diff "
        f"{_f(p['mean_diff'], '+.2f')} {interval}, {_per_episode(p)} per episode,"
        f" d_z {_f(p['d_z'], '+.2f')}, {_pct(p['pct'])}, t-test p {_p(p['p_t'])},"
        f" AMR better in {p['wins']}/{p['n']}"
    )


def _last_paired(r: dict[str, Any]) -> str:
    p = r["paired"]["last"]
    return "last generation" if p is None else str(p["labels"]["scope"])


def _header(r: dict[str, Any]) -> list[str]:
    g = r["generations"]
    t = r["trials"]
    planned = g["planned"] if g["planned"] is not None else "?"
    return [
        f"generations: {g['complete']} of {planned} complete ({g['with_data']} with results),"
        f" trials ok {t['ok']}, failed {t['failed']}, state {r['state']}",
        f"baseline (pooled): {_mean_std(r['baseline_pooled']['mean'], r['baseline_pooled']['std'])}"
        f" over {r['baseline_pooled']['n']} trials",
    ]


def _p(x: Any) -> str:
    if x is None:
        return "n/a"
    return "<0.001" if x < 0.001 else f"{x:.3f}"


def _measure_label(m: str) -> str:
    from amr_ray.analysis.compare import MEASURE_LABELS

    return MEASURE_LABELS.get(m, m)


def _what(c: dict[str, Any]) -> str:
    lab = c["labels"]
    if "scope" in lab:
        return str(lab["scope"])
    if lab.get("genome") is None:
        return "all seeds"
    return f"#{lab['genome_rank']} {lab['genome']}"


def _contrast(c: dict[str, Any]) -> str:
    from amr_ray.analysis.compare import ARM_LABELS

    lab = c["labels"]
    return lab.get("contrast") or f"{ARM_LABELS[lab['arm']]} - {ARM_LABELS[lab['against']]}"


def _diff_ci(c: dict[str, Any]) -> str:
    if c["mean_diff"] is None:
        return "n/a"
    if c["too_small"]:
        return f"{c['mean_diff']:+.2f} [n too small]"
    return f"{c['mean_diff']:+.2f} [{c['ci_low']:+.2f}, {c['ci_high']:+.2f}]"


def _prob(c: dict[str, Any]) -> str:
    if c["prob_improvement"] is None:
        return "n/a"
    if c["prob_ci_low"] is None:
        return f"{c['prob_improvement']:.2f}"
    return f"{c['prob_improvement']:.2f} [{c['prob_ci_low']:.2f}, {c['prob_ci_high']:.2f}]"


def _per_episode(c: dict[str, Any]) -> str:
    """The mean difference per learning episode (stats.py's per_episode_diff), or n/a."""
    return _f(c.get("per_episode_diff"), "+.3f")


_STAT_HEAD = (
    f"{'measure':<16} {'what':<22} {'contrast':<26} {'n':>4} {'mean diff [95% CI]':>30}"
    f" {'/episode':>9} {'d_z':>6} {'vs |Y|':>8} {'t p':>7} {'t Holm':>7} {'Wilc. p':>7}"
    "  P(X>Y) [95% CI]"
)


def _stat_row(c: dict[str, Any]) -> str:
    return (
        f"{_measure_label(c['measure']):<16} {_what(c):<22} {_contrast(c):<26} {c['n']:>4}"
        f" {_diff_ci(c):>30} {_per_episode(c):>9} {_f(c['d_z'], '+.2f'):>6}"
        f" {_pct(c['pct']):>8} {_p(c['p_t']):>7} {_p(c['p_holm']):>7}"
        f" {_p(c['p_wilcoxon']):>7}  {_prob(c)}"
    )


_STAT_LEGEND = (
    "X - Y on the same trial seeds: mean difference, BCa bootstrap 95% CI (none below "
    "{min_n} pairs: 'n too small'); /episode: the same per learning episode (learning score "
    "/ episodes; the evaluation measures are per-episode means already); d_z: mean "
    "difference / SD of the differences; % of |mean Y|; the test of each contrast, chosen "
    f"before the data, is the {PRIMARY_TEST} (t p; t Holm: Holm-corrected over this table); "
    f"Wilc. p: the {ROBUSTNESS_TEST} test, uncorrected, a robustness check, not a second "
    "test; P(X > Y) with a stratified bootstrap CI"
)


def _spec_line(spec: dict[str, Any], source: dict[str, Any] | None) -> str:
    """What was re-run; `source` None: the source is the run being reported."""
    src = "" if source is None else (source.get("name") or source.get("results") or "?")
    rid = None if source is None else (source.get("run_id") or spec.get("source_run_id"))
    return (
        (f"source run {src} (run_id {rid}), " if source is not None else "")
        + f"generation {spec.get('generation')}, top {spec.get('top')} by"
        f" {spec.get('measure')}, {len(spec.get('seeds') or [])} fresh seeds"
        f" (evaluate seed {spec.get('seed')})"
    )


def _genome_lines(spec: dict[str, Any]) -> list[str]:
    return [
        f"genome #{g['rank']} {g['trial_id']}: source {spec.get('measure')} {g['value']:.2f},"
        f" reward shift {g['reward_shift']:+.4f} per step" + _fitted(g)
        for g in spec.get("genomes") or []
    ]


def _fitted(g: dict[str, Any]) -> str:
    """The controls fitted to a genome's source trial (affine k, c; realised offsets)."""
    out = ""
    if g.get("affine_gain") is not None:
        out += f"; affine r' = (1 {g['affine_gain']:+.4f}) r {g['affine_shift']:+.4f}"
    offsets = g.get("offsets") or []
    if offsets:
        out += (
            f"; realised offset per episode {min(offsets):+.4f} .. {max(offsets):+.4f}"
            f" (first {offsets[0]:+.4f}, last {offsets[-1]:+.4f})"
        )
    return out


def _control_lines(h: dict[str, Any]) -> list[str]:
    """The controls' own figures: the shift sweep's values on its selection seeds and the
    value confirmed on the evaluation seeds."""
    out = _diagnostic_lines(h.get("diagnostics") or [])
    sw = h.get("sweep")
    if not sw:
        return out
    per = ", ".join(
        f"{v['shift']:+g}: {_f(v['mean'])}"
        + (f" ({v['ok']}/{v['n']} ok)" if v["ok"] < v["n"] else "")
        for v in sw["values"]
    )
    chosen = "pending" if sw["chosen"] is None else f"{sw['chosen']:+g}"
    return [
        f"shift sweep, mean {_measure_label(sw['measure'])} on {sw['selection_seeds']} selection"
        f" seeds (not the evaluation seeds): {per}; best shift {chosen}, confirmed on the"
        " evaluation seeds ('best shift' rows)",
        *out,
    ]


def _diagnostic_lines(rows: Sequence[dict[str, Any]]) -> list[str]:
    """The critic's over-estimate and the actor's saturation at the last evaluation point,
    per arm (and genome): optimism (a large q0 - G) tells a shift's effect from shaping."""
    from amr_ray.analysis.compare import ARM_LABELS

    if not rows:
        return []
    parts = [
        f"{ARM_LABELS.get(r['arm'], r['arm'])}"
        + (f" {r['genome']}" if r.get("genome") else "")
        + f" {r['q_bias']:+.2f}"
        + (f" (se {r['q_bias_se']:.2f})" if r.get("q_bias_se") is not None else "")
        + f" sat {r['saturation']:.2f}"
        for r in rows
    ]
    return [
        "learning diagnostics at the last evaluation point, mean over trials of Q(s0, mu(s0))"
        " - sum gamma^t r_s and the actor's saturation: " + "; ".join(parts)
    ]


def freezing_lines(families: Sequence[dict[str, Any]]) -> list[str]:
    """One line per genome and measure: AMR - each input frozen, Holm over the inputs."""
    out = []
    for f in families:
        parts = "; ".join(
            f"{x['label']} {_diff_ci(x)} (t p {_p(x['p_t'])}, Holm {_p(x['p_holm_inputs'])})"
            for x in f["inputs"]
        )
        out.append(
            f"which input carries the effect, #{f['genome_rank']} {f['genome']},"
            f" {_measure_label(f['measure'])}, AMR - the genome with one input frozen at its"
            f" running mean (Holm over the {len(f['inputs'])} inputs): {parts}"
        )
    return out


def _min_n(comps: Sequence[dict[str, Any]]) -> int:
    return int(comps[0]["min_n"]) if comps else MIN_N


# -- rendering: one renderer per section, the format a parameter ------------------------------
# Each section is worded once; "text" and "markdown" differ in layout only (text: lines
# indented under what they belong to, fixed-width tables; markdown: headings, bold leads,
# bullets, pipe tables, blank lines between blocks). Where the two formats have always shown
# different things (noted at the spot), that is kept: the output is unchanged by design.
Fmt = Literal["text", "markdown"]


def _cap(s: str) -> str:
    """Markdown headings and leads start with a capital; text keeps the lower-case line."""
    return s[:1].upper() + s[1:]


def _heading(title: str, fmt: Fmt) -> str:
    return f"== {title} ==" if fmt == "text" else f"## {title}"


def _code(s: Any, fmt: Fmt) -> str:
    """A name (run, population, path): in markdown as code."""
    return str(s) if fmt == "text" else f"`{s}`"


def _strong(s: str, fmt: Fmt) -> str:
    return s if fmt == "text" else f"**{_cap(s)}**"


def _items(lines: Sequence[str], fmt: Fmt) -> list[str]:
    """Lines that are list items in markdown."""
    return list(lines) if fmt == "text" else [f"- {x}" for x in lines]


def _end(fmt: Fmt) -> list[str]:
    """The blank line that ends a markdown block; text runs on."""
    return [] if fmt == "text" else [""]


def _paragraph(lead: str, parts: Sequence[Sequence[str]], fmt: Fmt) -> list[str]:
    """A lead line and the parts under it: in text each part's lines indented under the lead,
    in markdown the lead and every part ended by a blank line."""
    if fmt == "text":
        return [lead, *("  " + x for part in parts for x in part)]
    return [lead, "", *(x for part in parts for x in [*part, ""])]


def figure_lines(paths: Sequence[str], fmt: Fmt) -> list[str]:
    if fmt == "text":
        return [f"figure: {f}" for f in paths]
    return [f"![{os.path.basename(f)}]({f})" for f in paths]


def comparison_table(comps: Sequence[dict[str, Any]], fmt: Fmt) -> list[str]:
    """The paired comparisons (stats.py dicts), one row each, under a header. Text puts the
    mean difference and its CI in one column, markdown in two."""
    if fmt == "text":
        return [_STAT_HEAD, *(_stat_row(c) for c in comps)]
    return [
        "| measure | what | contrast | n | mean diff | 95% CI | per episode | d_z |"
        " vs \\|Y\\| | p (t-test) | p (t-test, Holm) | p Wilcoxon (robustness) | P(X>Y) |",
        "|---|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|",
        *(_md_row(c) for c in comps),
    ]


def _md_row(c: dict[str, Any]) -> str:
    if c["too_small"]:
        ci = "n too small"
    else:
        ci = "n/a" if c["ci_low"] is None else f"[{c['ci_low']:+.2f}, {c['ci_high']:+.2f}]"
    diff = "n/a" if c["mean_diff"] is None else f"{c['mean_diff']:+.2f}"
    return (
        f"| {_measure_label(c['measure'])} | {_what(c)} | {_contrast(c)} | {c['n']} |"
        f" {diff} | {ci} | {_per_episode(c)} | {_f(c['d_z'], '+.2f')} | {_pct(c['pct'])} |"
        f" {_p(c['p_t'])} | {_p(c['p_holm'])} | {_p(c['p_wilcoxon'])} | {_prob(c)} |"
    )


def stat_legend(comps: Sequence[dict[str, Any]], fmt: Fmt) -> str:
    """What the columns of `comparison_table` mean (a sentence in markdown)."""
    legend = _STAT_LEGEND.format(min_n=_min_n(comps))
    return legend if fmt == "text" else legend + "."


def heldout_section(r: dict[str, Any], fmt: Fmt) -> list[str]:
    """The held-out evaluations, which come first: the run's own (an evaluate run) or those
    of this GA run found beside it; then, over a GA run's own figures, a note that those
    are in-run."""
    out: list[str] = []
    h = r.get("heldout")
    if h is not None:
        comps = h["comparisons"]
        lead = f"{_strong('held-out evaluation', fmt)} (fresh seeds, not selection-biased): "
        freezing = freezing_lines(h.get("freezing") or [])
        if fmt == "markdown":
            freezing = [_cap(x) for x in freezing]
        parts = [
            _items(_genome_lines(h["spec"]) + _control_lines(h), fmt),
            comparison_table(comps, fmt),
            [stat_legend(comps, fmt)],
        ]
        if freezing:  # an empty part would still be a blank line in markdown
            parts.append(_items(freezing, fmt))
        out += _end(fmt) + _paragraph(lead + _spec_line(h["spec"], h["source"]), parts, fmt)
    for e in r.get("heldout_runs") or []:
        lead = (
            f"{_strong('held-out evaluation of this run', fmt)}: run {_code(e['name'], fmt)} on"
            f" {e['env_id']} (fresh seeds, not selection-biased), {_spec_line(e['spec'], None)}"
        )
        parts = [comparison_table(e["comparisons"], fmt)]
        if fmt == "text":  # markdown has never carried this note
            parts.append([f"(Holm over the whole table of run {e['name']})"])
        out += _end(fmt) + _paragraph(lead, parts, fmt)
    if out and r.get("in_run"):
        out += [f"{IN_RUN_FIGURES}:"] if fmt == "text" else [f"{_cap(IN_RUN_FIGURES)} follow.", ""]
    return out


def in_run_section(r: dict[str, Any], fmt: Fmt) -> list[str]:
    """The in-run paired comparisons per measure (a GA run with pairs)."""
    i = r.get("in_run")
    if i is None or not i["comparisons"]:
        return []
    comps = i["comparisons"]
    lead = f"{'per measure' if fmt == 'text' else 'Per measure'}, in-run ({i['note']}):"
    return _paragraph(lead, [comparison_table(comps, fmt), [stat_legend(comps, fmt)]], fmt)


def generations_section(r: dict[str, Any], fmt: Fmt) -> list[str]:
    """AMR and baseline per generation. Text: mean +/- std in one column and a mark on a
    generation not complete; markdown: a column each, and a `complete` column."""
    rows = r["per_generation"]
    if fmt == "markdown":
        return [
            "| gen | complete | AMR n | AMR mean | AMR std | AMR best | baseline n |"
            " baseline mean | baseline std | vs pooled baseline |",
            "|---:|:---:|---:|---:|---:|---:|---:|---:|---:|---:|",
            *(
                f"| {row['generation']} | {'yes' if row['complete'] else 'no'} |"
                f" {row['amr_n']} | {_f(row['amr_mean'])} | {_f(row['amr_std'])} |"
                f" {_f(row['amr_best'])} | {row['baseline_n']} |"
                f" {_f(row['baseline_mean'])} | {_f(row['baseline_std'])} |"
                f" {_pct(row['pct_vs_pooled'])} |"
                for row in rows
            ),
            "",
        ]
    out = [
        f"{'gen':>4} {'AMR n':>5} {'AMR mean +/- std':>22} {'AMR best':>10}"
        f" {'base n':>6} {'baseline mean +/- std':>24} {'vs pooled':>9}"
    ]
    out += [
        f"{row['generation']:>4} {row['amr_n']:>5}"
        f" {_mean_std(row['amr_mean'], row['amr_std']):>22}"
        f" {_f(row['amr_best']):>10} {row['baseline_n']:>6}"
        f" {_mean_std(row['baseline_mean'], row['baseline_std']):>24}"
        f" {_pct(row['pct_vs_pooled']):>9}{'' if row['complete'] else ' *'}"
        for row in rows
    ]
    if any(not row["complete"] for row in rows):
        out.append("(* generation not complete yet)")
    return out


def fitness_section(r: dict[str, Any], fmt: Fmt) -> list[str]:
    """The GA summary: improvement at the last and the best generation, and the headline
    paired comparisons of the learning score."""
    return _items(
        [
            *("improvement: " + x for x in _improvement_lines(r)),
            _paired_line(r["paired"]["all"], "all generations"),
            _paired_line(r["paired"]["last"], _last_paired(r)),
        ],
        fmt,
    )


def room_section(room: dict[str, Any] | None, fmt: Fmt) -> list[str]:
    """The room check (SPEC §3b): in markdown a bold title over its lines as a list."""
    lines = room_lines(room)
    if fmt == "text" or not lines:
        return lines
    return [f"**{lines[0]}**", "", *(f"- {x.strip()}" for x in lines[1:]), ""]


def run_section(r: dict[str, Any], fmt: Fmt) -> list[str]:
    """One run's or population's report. The two formats order the sections differently
    (markdown puts the per-generation table last) and only text shows what an augmented GA
    selected on; both as they always were."""
    body = [
        *room_section(r.get("room"), fmt),
        *_items(_header(r), fmt),
        *heldout_section(r, fmt),
    ]
    paper = [*_items([_paper_line(r)], fmt), *_end(fmt)]
    if r.get("heldout") is not None:  # an evaluate run: no GA generations to show
        body += paper
    elif fmt == "text":
        body += [
            *generations_section(r, fmt),
            *fitness_section(r, fmt),
            *in_run_section(r, fmt),
            *selected_lines(r.get("selected_on")),
            *paper,
        ]
    else:
        body += [
            *fitness_section(r, fmt),
            *paper,
            *in_run_section(r, fmt),
            *generations_section(r, fmt),
        ]
    body += figure_lines(r["figures"], fmt)
    if fmt == "text":
        title = f"{_run_title(r, fmt)} (run_id {r['run_id']}): {r['results']}"
        return [title, *("  " + x for x in body), ""]
    return [f"### {_cap(_run_title(r, fmt))}", "", f"Results: `{r['results']}`", "", *body, ""]


def render_runs(reports: Sequence[dict[str, Any]], fmt: Fmt) -> str:
    """Every run's and population's report, by environment."""
    lines = [] if fmt == "text" else ["# AMR vs baseline", ""]
    for env, runs in _by_env(reports):
        lines += [_heading(env, fmt), ""]
        for r in runs:
            lines += run_section(r, fmt)
    return "\n".join(lines).rstrip() + "\n"


def _by_env(reports: Sequence[dict[str, Any]]) -> list[tuple[str, list[dict[str, Any]]]]:
    envs: dict[str, list[dict[str, Any]]] = {}
    for r in reports:
        envs.setdefault(r["env_id"] or "unknown environment", []).append(r)
    return sorted(envs.items())


# -- entry points ----------------------------------------------------------------------------
def _figure_dirs(runs: Sequence[RunInfo], out: str) -> list[str]:
    seen: dict[str, int] = {}
    dirs = []
    for r in runs:
        n = seen.get(r.name, 0)
        seen[r.name] = n + 1
        dirs.append(os.path.join(out, r.name if n == 0 else f"{r.name}-{n + 1}"))
    return dirs


def _store_problem(results: str) -> str | None:
    """Why `results` cannot be reported on (one line), or None: missing, a file, or an
    object store that cannot be read (no traceback)."""
    if "://" not in results:
        path = os.path.abspath(os.path.expanduser(results))
        if not os.path.exists(path):
            return f"no results at {results}"
        return None if os.path.isdir(path) else f"not a directory: {results}"
    try:
        found = store_exists(results)
    except Exception as e:  # unreachable endpoint, no credentials, no such bucket
        first = (str(e).strip().splitlines() or [type(e).__name__])[0]
        return f"cannot read {results.partition('?')[0]}: {first[:200]}"
    return None if found else f"no results at {results}"


def run_report(
    results: str,
    out: str | None = None,
    fmt: str = "text",
    *,
    seed: int = 0,
    n_boot: int = 10_000,
    stdout: TextIO | None = None,
    stderr: TextIO | None = None,
) -> int:
    """Print the report for every run under `results`; figures under `out`. Exit code."""
    stdout = stdout or sys.stdout
    stderr = stderr or sys.stderr
    if fmt not in FORMATS:
        print(f"amr-ray report: --format must be one of {', '.join(FORMATS)}", file=stderr)
        return 2
    problem = _store_problem(results) or (out and out_problem(out, directory=True))
    if problem:
        print(f"amr-ray report: {problem}", file=stderr)
        return 2
    runs = list_runs(results)
    reports = []
    studies = []
    for info, fig_dir in zip(runs, _figure_dirs(runs, out or "."), strict=True):
        res = Results.open(info.uri, FileCache())
        try:
            # damaged, foreign or stray files: named, left out, the rest reported
            for line in res.damaged_lines():
                print(f"amr-ray report: warning: skipped {line}", file=stderr)
            if res.empty:
                continue
            if res.is_study:
                reps, study = _study_reports(res, fig_dir if out else None, n_boot, seed)
                reports += reps
                studies.append(study)
                continue
            rep = build_run_report(res, n_boot=n_boot, seed=seed)
            rep["skipped_files"] = res.damaged_lines()
            if out is not None:
                rep["figures"] = write_figures(res, fig_dir)
            reports.append(rep)
        finally:
            res.close()
    link_heldout(reports)
    replicates, pooled, across = replicate_reports(runs, seed=seed)
    if out is not None:
        from amr_ray.views.replicates import write_forest

        for rep in replicates:
            rep["figures"] = write_forest(rep, os.path.join(out, rep["name"]))
    doc: dict[str, Any] = {"results": results, "runs": reports}
    if studies:
        doc["studies"] = studies
    if replicates:
        doc["replicates"] = replicates
    if pooled:
        doc["replicates_across_runs"] = pooled
    if across:
        doc["searches_across_runs"] = across
    if fmt == "json":  # the data itself; text and markdown are renderings of it
        stdout.write(json.dumps(doc, indent=2, allow_nan=False))
        stdout.write("\n")
    else:
        stdout.write(render(doc, "text" if fmt == "text" else "markdown"))
    return 0


def render(doc: dict[str, Any], fmt: Fmt) -> str:
    """The text or markdown of `run_report`'s JSON document: the runs, then the studies, the
    held-out stage across replicates, pooled across runs, and the searches across runs."""
    if not doc["runs"]:
        return f"No results yet under {doc['results']}: no trial has been written.\n"
    parts = [render_runs(doc["runs"], fmt)]
    if doc.get("studies"):
        parts.append(render_studies(doc["studies"], fmt))
    if doc.get("replicates"):
        parts.append(render_replicates(doc["replicates"], fmt))
    if doc.get("replicates_across_runs"):
        parts.append(render_pooled(doc["replicates_across_runs"], fmt))
    if doc.get("searches_across_runs"):
        parts.append(render_searches_across(doc["searches_across_runs"], fmt))
    return "\n".join(parts)


def replicate_reports(
    runs: Sequence[RunInfo], *, seed: int = 0
) -> tuple[list[dict[str, Any]], list[dict[str, Any]], list[dict[str, Any]]]:
    """The held-out stage across replicates (views/replicates.py) of every GA run under the
    root that is a study or has a `heldout` stage, and has an evaluate run beside it; the
    same summaries over the replicates of a protocol that are in several runs (pooled); and
    the AMR search vs affine search contrasts whose two searches are in different runs."""
    from amr_ray.views.replicates import (
        evaluations_of,
        load_source,
        replicates_across_runs,
        report_of,
        searches_across_runs,
    )

    out = []
    sources = []  # read once: each run's report and the contrasts across runs use them
    for info in runs:
        config = info.config
        if info.evaluation or not (info.is_study or config.get("heldout")):
            continue
        evals = evaluations_of(info, runs)
        if not evals:
            continue
        names = info.plan.population_names() if info.is_study and info.plan else [info.name]
        found = {n: (evals[n].uri if n in evals else None) for n in names}
        src = load_source(info.uri, found)
        out.append(report_of(src, seed=seed))
        sources.append(src)
    if len(sources) < 2:
        return out, [], []
    pooled = replicates_across_runs(sources, seed=seed)
    return out, pooled, searches_across_runs(sources, seed=seed)


def _section(title: str, body: Sequence[str], fmt: Fmt) -> list[str]:
    """A titled section of lines: in markdown a heading over a list (the text's indentation
    dropped)."""
    if fmt == "text":
        return [_heading(title, fmt), *body]
    return [_heading(_cap(title), fmt), "", *(f"- {x.strip()}" for x in body)]


def render_pooled(groups: Sequence[dict[str, Any]], fmt: Fmt) -> str:
    from amr_ray.views.replicates import GAIN_NOTE, group_lines

    title = "held out across GA replicates, pooled across runs (replicates as run/population)"
    return "\n".join(_section(title, [*group_lines(groups), GAIN_NOTE], fmt)) + "\n"


def render_searches_across(searches: Sequence[dict[str, Any]], fmt: Fmt) -> str:
    from amr_ray.views.replicates import search_lines

    title = "AMR search vs affine search across runs"
    return "\n".join(_section(title, search_lines(searches), fmt)) + "\n"


def render_replicates(reps: Sequence[dict[str, Any]], fmt: Fmt) -> str:
    from amr_ray.views.replicates import replicate_lines

    lines: list[str] = []
    for rep in reps:
        title, *body = replicate_lines(rep)
        lines += _section(title, body, fmt) + _end(fmt)
        lines += [*figure_lines(rep.get("figures") or [], fmt), ""]
    return "\n".join(lines).rstrip() + "\n"


# -- studies ---------------------------------------------------------------------------------
def _run_title(r: dict[str, Any], fmt: Fmt) -> str:
    if r.get("population"):
        return f"population {_code(r['population'], fmt)} of study {_code(r['name'], fmt)}"
    return f"run {_code(r['name'], fmt)}"


def _records(df: Any) -> list[dict[str, Any]]:
    return [{k: _clean(v) for k, v in row.items()} for row in df.to_dict("records")]


def build_study_report(res: Results) -> dict[str, Any]:
    """The across-populations part of a study's report (aggregate.study_summary), JSON-ready."""
    s = study_summary(res)
    return {
        "name": res.info.name,
        "results": res.info.uri,
        "run_id": res.info.run_id,
        "populations": _records(s["populations"]),
        "across": _records(s["across"]),
        "curves": _records(s["curves"]),
        "figures": [],
    }


def _study_reports(
    res: Results, fig_dir: str | None, n_boot: int, seed: int
) -> tuple[list[dict[str, Any]], dict[str, Any]]:
    """One report per population (figures under DIR/<run>/<population>/) and the study's."""
    reports = []
    for name in res.population_names():
        view = res.for_population(name)
        try:
            if view.empty:
                continue
            rep = build_run_report(view, n_boot=n_boot, seed=seed)
            rep["population"] = name
            if fig_dir is not None:
                rep["figures"] = write_figures(view, os.path.join(fig_dir, name))
            reports.append(rep)
        finally:
            view.close()
    study = build_study_report(res)
    if fig_dir is not None:
        study["figures"] = write_study_figures(study, fig_dir)
    return reports, study


_STUDY_LABELS = {
    "amr_mean": "AMR mean fitness",
    "baseline_mean": "baseline mean (pooled)",
    "pct_vs_pooled": "AMR vs pooled baseline",
    "amr_best": "AMR best fitness",
    "paired_mean_diff": "paired diff (AMR j - baseline j)",
}


def _ci_text(row: dict[str, Any], metric: str) -> str:
    m, lo, hi = row[metric], row[f"{metric}_ci_low"], row[f"{metric}_ci_high"]
    if m is None:
        return "n/a"
    fmt = _pct if metric == "pct_vs_pooled" else (lambda x: f"{x:+.2f}")
    ci = "" if lo is None else f" [95% CI {fmt(lo)}, {fmt(hi)}]"
    return f"{fmt(m)}{ci}"


def _study_lines(st: dict[str, Any]) -> list[str]:
    lines = []
    for row in st["across"]:
        n, g = row["replicates"], row["generation"]
        at = (
            "no generation complete in every replicate"
            if g is None
            else f"at generation {g}, the last one complete in every replicate"
        )
        proto = row.get("protocol") or row["env_id"]
        lines.append(f"{proto}: {n} GA replicate(s), {at}")
        pops = [p for p in st["populations"] if (p.get("protocol") or p["env_id"]) == proto]
        for p in pops:
            lines.append(
                f"  {p['population']:<20} seed {p['seed']!s:>6}  generations"
                f" {p['generations_complete']}/{p['generations'] or '?'}  AMR mean"
                f" {_f(p['amr_mean'])}  baseline {_f(p['baseline_mean'])}"
                f"  {_pct(p['pct_vs_pooled'])}"
            )
        for metric in STUDY_METRICS:
            lines.append(
                f"  mean over replicates, {_STUDY_LABELS[metric]}: {_ci_text(row, metric)}"
            )
    return lines


def study_section(st: dict[str, Any], fmt: Fmt) -> list[str]:
    """A study's summary across its populations. Text: per protocol its populations, then
    every metric's mean over the replicates; markdown: one table row per protocol."""
    if fmt == "text":
        title = f"study {st['name']}: across populations (mean and 95% CI over GA seeds)"
        body = _study_lines(st)
    else:
        title = f"Study `{st['name']}`: across populations"
        body = [
            "| env | replicates | generation | "
            + " | ".join(_STUDY_LABELS[m] for m in STUDY_METRICS)
            + " |",
            "|---|---:|---:|" + "---:|" * len(STUDY_METRICS),
            *(
                f"| {row.get('protocol') or row['env_id']} | {row['replicates']} |"
                f" {row['generation']} | {' | '.join(_ci_text(row, m) for m in STUDY_METRICS)} |"
                for row in st["across"]
            ),
            "",
        ]
    return [_heading(title, fmt), "", *body, *figure_lines(st["figures"], fmt), ""]


def render_studies(studies: Sequence[dict[str, Any]], fmt: Fmt) -> str:
    lines = [x for st in studies for x in study_section(st, fmt)]
    return "\n".join(lines).rstrip() + "\n"


def write_study_figures(study: dict[str, Any], out_dir: str) -> list[str]:
    """study_fitness.png: per environment, the mean over replicates of the AMR and baseline
    means per generation with their 95% CI bands."""
    from matplotlib import ticker
    from matplotlib.figure import Figure

    curves = study["curves"]
    envs = list(dict.fromkeys(c.get("protocol") or c["env_id"] for c in curves))
    if not envs:
        return []
    os.makedirs(out_dir, exist_ok=True)
    fig = Figure(figsize=(6 * len(envs), 4.2), dpi=110, layout="constrained")
    axes = fig.subplots(1, len(envs), squeeze=False)[0]
    for ax, env in zip(axes, envs, strict=True):
        rows = [c for c in curves if (c.get("protocol") or c["env_id"]) == env]
        for prefix, label, color in (
            ("baseline_mean", "baseline DDPG", "tab:gray"),
            ("amr_mean", "AMR", "tab:blue"),
        ):
            pts = [r for r in rows if r[prefix] is not None]
            g = [r["generation"] for r in pts]
            ax.plot(g, [r[prefix] for r in pts], color=color, marker="o", markersize=3,
                    label=f"{label}, mean over replicates")  # fmt: skip
            band = [r for r in pts if r[f"{prefix}_ci_low"] is not None]
            if band:
                ax.fill_between(
                    [r["generation"] for r in band],
                    [r[f"{prefix}_ci_low"] for r in band],
                    [r[f"{prefix}_ci_high"] for r in band],
                    color=color,
                    alpha=0.2,
                    linewidth=0,
                )
        n = next(
            (r["replicates"] for r in study["across"] if (r.get("protocol") or r["env_id"]) == env),
            "?",
        )
        ax.set_title(f"{env}: {n} GA replicate(s), 95% CI")
        ax.set_xlabel("generation")
        ax.xaxis.set_major_locator(ticker.MaxNLocator(integer=True))
        ax.grid(alpha=0.3)
        ax.legend(loc="best", fontsize="small")
    axes[0].set_ylabel("fitness (sum of returns)")
    return [_save(fig, out_dir, "study_fitness.png")]


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "results",
        metavar="RESULTS",
        help="results dir (<storage>/<name>/results) or a storage root",
    )
    parser.add_argument("--out", metavar="DIR", default=None, help="write PNG figures under DIR")
    parser.add_argument("--format", choices=FORMATS, default="text", help="output format")
    parser.add_argument("--seed", type=int, default=0, help="seed of the bootstrap (default 0)")


def run(args: argparse.Namespace) -> int:
    return run_report(args.results, args.out, args.format, seed=args.seed)


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="amr-ray report", description=__doc__.splitlines()[0])
    add_arguments(parser)
    return run(parser.parse_args(argv))


if __name__ == "__main__":
    raise SystemExit(main())
