"""The Streamlit script of `amr-ray dashboard` (run by streamlit; RESULTS after `--`).

Reads the store through `amr_ray.results.query` only; refreshes itself while a run writes.
Charts are Altair/Vega-Lite (bundled with streamlit, nothing fetched from a CDN).
"""

from __future__ import annotations

import hashlib
import sys
import time
from typing import Any

import altair as alt
import pandas as pd
import streamlit as st

from amr_ray.analysis.room import RoomCheck
from amr_ray.results.aggregate import STUDY_METRICS, study_summary
from amr_ray.results.query import FileCache, Results, RunInfo, fingerprint, list_runs
from amr_ray.results.schema import STATUSES
from amr_ray.views.dashboard_agents import agents_section
from amr_ray.views.dashboard_data import paired_help, run_data

REFRESH_S = 5.0
MAX_CURVE_TRIALS = 120  # learning-curve lines drawn at once
ARM_LABEL = {"amr": "AMR", "baseline": "baseline"}
COLORS = {"AMR": "#1f77b4", "baseline": "#7f7f7f", "AMR best": "#ff7f0e"}

alt.data_transformers.disable_max_rows()


def results_root() -> str:
    return sys.argv[1] if len(sys.argv) > 1 else "./results"


# -- data (the store changes while a run writes) ---------------------------------------------
@st.cache_data(ttl=REFRESH_S, show_spinner=False)
def load_runs(root: str) -> list[RunInfo]:
    return list_runs(root)


@st.cache_resource
def file_cache() -> FileCache:
    """Parquet files already read (they are immutable), shared by all sessions."""
    return FileCache()


def load_run(uri: str, population: str | None = None) -> dict[str, Any]:
    """Everything the views show; recomputed only when the store has changed.
    `population`: one population of a study."""
    return _load_run(uri, fingerprint(uri), population)


@st.cache_data(max_entries=8, show_spinner=False)
def _load_run(uri: str, fp: tuple[Any, ...], population: str | None = None) -> dict[str, Any]:
    res = Results.open(uri, file_cache(), population)  # fp: part of the cache key
    try:
        return run_data(res)
    finally:
        res.close()


# -- helpers ----------------------------------------------------------------------------------
def show_chart(chart: alt.TopLevelMixin) -> None:
    try:
        st.altair_chart(chart, width="stretch")
    except TypeError:  # streamlit before `width=`
        st.altair_chart(chart, use_container_width=True)


def show_table(df: pd.DataFrame, **kw: Any) -> None:
    try:
        st.dataframe(df, width="stretch", hide_index=True, **kw)
    except TypeError:
        st.dataframe(df, use_container_width=True, hide_index=True, **kw)


def pct(x: float | None) -> str:
    return "n/a" if x is None or pd.isna(x) else f"{x:+.1f}%"


def band_frame(summary: pd.DataFrame) -> pd.DataFrame:
    rows = []
    for prefix, label in (("amr", "AMR"), ("baseline", "baseline")):
        for r in summary.itertuples():
            m, s = getattr(r, f"{prefix}_mean"), getattr(r, f"{prefix}_std")
            if pd.isna(m):
                continue
            s = 0.0 if pd.isna(s) else s
            rows.append(
                {
                    "generation": r.generation,
                    "series": label,
                    "mean": m,
                    "lo": m - s,
                    "hi": m + s,
                    "n": getattr(r, f"{prefix}_n"),
                }
            )
    return pd.DataFrame(rows, columns=["generation", "series", "mean", "lo", "hi", "n"])


def gen_x(field: str = "generation:Q") -> alt.X:
    """A generation axis: integer ticks only."""
    return alt.X(field, title="generation", axis=alt.Axis(tickMinStep=1, format="d"))


def color_scale(series: list[str] | None = None) -> alt.Scale:
    names = series or list(COLORS)
    return alt.Scale(domain=names, range=[COLORS[n] for n in names])


# -- sections ---------------------------------------------------------------------------------
def progress_section(info: RunInfo, data: dict[str, Any]) -> None:
    p = data["progress"]
    planned = p["generations"] or "?"
    gen = p["generation"]
    # generations are numbered from 0 (g000); the heading counts from 1
    where = (
        "no generation yet" if gen is None else f"Generation {gen + 1} of {planned} (g{gen:03d})"
    )
    state = "no update for minutes, driver stopped?" if p["stale"] else p["state"]
    st.subheader(f"{where} · {state}")
    c = st.columns(5)
    c[0].metric("generations complete", f"{p['generations_complete']} / {planned}")
    c[1].metric("trials ok", p["ok"])
    c[2].metric("running", p["running"])
    c[3].metric("failed", p["failed"])
    c[4].metric("written", f"{p['written']} / {p['total'] or '?'}")
    if p["total"]:
        st.progress(min(1.0, p["written"] / p["total"]))
    updated = f"status updated {p['updated_at']} · " if p["updated_at"] else ""
    st.caption(f"{updated}loaded {time.strftime('%H:%M:%S')} · results {info.uri}")


def room_section(data: dict[str, Any]) -> None:
    """SPEC §3b: what effect this run can show at all, before any comparison."""
    if data.get("room") is None:
        return
    check = RoomCheck.from_dict(data["room"])
    body = "\n".join(f"- {x}" for x in check.measure_lines())
    st.markdown(f"**Room check** — ({check.title})\n\n{body}")
    for w in check.warnings:
        st.warning(w)


def fitness_section(data: dict[str, Any]) -> None:
    s = data["summary"]
    imp = data["improvement"]
    mean, std, n = data["pooled"]
    c = st.columns(4)
    for col, which in zip(c[:2], ("last", "best"), strict=True):
        i = imp[which]
        label = f"improvement, {which} generation" + (f" ({i['generation']})" if i else "")
        col.metric(label, pct(i["pct_vs_pooled"]) if i else "n/a")
    c[2].metric(
        "baseline (pooled)",
        "n/a" if mean is None else f"{mean:.1f}",
        help=f"mean of {n} ok baseline trials, std {std if std is None else round(std, 2)}",
    )
    pr = data["paired"]
    c[3].metric(
        "paired diff (same seed)",
        "n/a" if pr is None else f"{pr['mean_diff']:+.1f}",
        help=None if pr is None else paired_help(pr),
    )

    bands = band_frame(s)
    base = alt.Chart(bands).encode(
        x=gen_x(),
        color=alt.Color("series:N", scale=color_scale(), title=None),
    )
    band = base.mark_area(opacity=0.18).encode(
        y=alt.Y("lo:Q", title="fitness (sum of returns)", scale=alt.Scale(zero=False)), y2="hi:Q"
    )
    line = base.mark_line(point=True).encode(
        y="mean:Q", tooltip=["series", "generation", alt.Tooltip("mean:Q", format=".2f"), "n"]
    )
    best = (
        alt.Chart(s.dropna(subset=["amr_best"]).assign(series="AMR best"))
        .mark_line(strokeDash=[5, 3], point=True)
        .encode(
            x=gen_x(),
            y="amr_best:Q",
            color=alt.Color("series:N", scale=color_scale(), title=None),
            tooltip=["generation", alt.Tooltip("amr_best:Q", format=".2f")],
        )
    )
    st.markdown("**Fitness per generation** — AMR mean ± std, best, baseline mean ± std")
    show_chart((band + line + best).properties(height=340))

    left, right = st.columns(2)
    with left:
        st.markdown("**Improvement over the pooled baseline (%)**")
        ip = s.dropna(subset=["pct_vs_pooled"])
        show_chart(
            alt.Chart(ip)
            .mark_bar()
            .encode(
                x=alt.X("generation:O", title="generation", axis=alt.Axis(labelAngle=0)),
                y=alt.Y("pct_vs_pooled:Q", title="AMR vs baseline (%)"),
                color=alt.condition(
                    "datum.pct_vs_pooled >= 0", alt.value("#2ca02c"), alt.value("#d62728")
                ),
                tooltip=["generation", alt.Tooltip("pct_vs_pooled:Q", format="+.1f")],
            )
            .properties(height=240)
        )
    with right:
        st.markdown("**Best so far**")
        bsf = s.melt(
            id_vars="generation",
            value_vars=["amr_best_so_far", "baseline_best_so_far"],
            var_name="series",
            value_name="best",
        ).dropna()
        bsf["series"] = bsf.series.map(
            {"amr_best_so_far": "AMR", "baseline_best_so_far": "baseline"}
        )
        show_chart(
            alt.Chart(bsf)
            .mark_line(point=True, interpolate="step-after")
            .encode(
                x=gen_x(),
                y=alt.Y("best:Q", title="best fitness so far", scale=alt.Scale(zero=False)),
                color=alt.Color("series:N", scale=color_scale(["AMR", "baseline"]), title=None),
                tooltip=["series", "generation", alt.Tooltip("best:Q", format=".2f")],
            )
            .properties(height=240)
        )
    with st.expander("Per-generation numbers"):
        show_table(s)


def curves_section(data: dict[str, Any], run_key: str) -> None:
    ep = data["episodes"]
    if ep.empty:
        st.info("No episodes written yet.")
        return
    gens = sorted(int(g) for g in ep.generation.unique())
    lo, hi = gens[0], gens[-1]
    per_gen = max(1, ep.trial_id.nunique() // max(1, len(gens)))
    default_lo = max(lo, hi - max(0, MAX_CURVE_TRIALS // per_gen - 1))
    if lo < hi:
        lo_sel, hi_sel = st.slider(
            "generations shown", lo, hi, (default_lo, hi), key=f"curve_gens-{run_key}"
        )
    else:
        lo_sel, hi_sel = lo, hi
    sub = ep[(ep.generation >= lo_sel) & (ep.generation <= hi_sel)]
    color = alt.Color("generation:Q", scale=alt.Scale(scheme="viridis"), title="generation")
    cols = st.columns(2)
    for col, arm in zip(cols, ("amr", "baseline"), strict=True):
        with col:
            part = sub[sub.arm == arm]
            st.markdown(f"**{ARM_LABEL[arm]} trials** ({part.trial_id.nunique()})")
            if part.empty:
                st.caption("none in this range")
                continue
            show_chart(
                alt.Chart(part[["trial_id", "generation", "episode", "return"]])
                .mark_line(opacity=0.7, strokeWidth=1.2)
                .encode(
                    x=alt.X("episode:Q"),
                    y=alt.Y("return:Q", title="episode return"),
                    detail="trial_id:N",
                    color=color,
                    tooltip=[
                        "trial_id",
                        "generation",
                        "episode",
                        alt.Tooltip("return:Q", format=".2f"),
                    ],
                )
                .properties(height=300)
            )
    st.markdown("**Mean learning curve per generation, AMR (colour) vs baseline (dashed)**")
    mc = data["curves"]
    mc = mc[(mc.generation >= lo_sel) & (mc.generation <= hi_sel)]
    amr = (
        alt.Chart(mc[mc.arm == "amr"])
        .mark_line()
        .encode(
            x="episode:Q",
            y=alt.Y("mean_return:Q", title="mean episode return"),
            detail="generation:N",
            color=color,
        )
    )
    basel = (
        alt.Chart(mc[mc.arm == "baseline"].groupby("episode", as_index=False).mean_return.mean())
        .mark_line(strokeDash=[6, 3], color="black")
        .encode(x="episode:Q", y="mean_return:Q")
    )
    show_chart((amr + basel).properties(height=280))


def trials_section(data: dict[str, Any], run_key: str) -> None:
    t = data["trials"]
    if t.empty:
        st.info("No trials written yet.")
        return
    c = st.columns([1, 2, 2])
    arms = ["amr", "baseline", *sorted(set(t.arm.dropna()) - {"amr", "baseline"})]
    arm = c[0].radio("arm", ["all", *arms], horizontal=True, key="arm_filter")
    statuses = list(STATUSES) + sorted(set(t.status.dropna()) - set(STATUSES))
    chosen = c[1].multiselect("status", statuses, default=statuses, key=f"status-{run_key}")
    glo, ghi = int(t.generation.min()), int(t.generation.max())
    if glo < ghi:
        g_sel = c[2].slider("generation", glo, ghi, (glo, ghi), key=f"gen_filter-{run_key}")
    else:
        c[2].caption(f"generation {glo}")
        g_sel = (glo, ghi)
    view = t[t.status.isin(chosen) & t.generation.between(*g_sel)]
    if arm != "all":
        view = view[view.arm == arm]
    cols = [
        "trial_id",
        "generation",
        "member",
        "arm",
        "status",
        "fitness",
        "augmented_fitness",
        "episodes",
        "env_steps",
        "seed",
        "mutated_genes",
        "parent_ids",
        "wall_s",
        "node_id",
        "error",
        "eval_final",
        "eval_auc",
        "source_trial_id",
        "reward_shift",
        "reward_gain",
    ]
    view = view[[c for c in cols if c in view.columns]].copy()
    view["error"] = view.error.map(
        lambda e: e.strip().splitlines()[-1] if isinstance(e, str) and e.strip() else None
    )
    st.caption(f"Showing {len(view)} of {len(t)} trials (click a column header to sort)")
    show_table(
        view,
        column_config={
            "fitness": st.column_config.NumberColumn(format="%.2f"),
            "augmented_fitness": st.column_config.NumberColumn(format="%.2f"),
            "wall_s": st.column_config.NumberColumn(format="%.1f"),
        },
    )


def genomes_section(data: dict[str, Any]) -> None:
    gm = data["genomes"]
    if gm.empty:
        st.info("No AMR genomes written yet.")
        return
    stat = st.radio(
        "value",
        ["mean", "best"],
        horizontal=True,
        key="genome_stat",
        help="mean across the generation's AMR members, or its best member's genes",
    )
    order = list(dict.fromkeys(gm.sort_values("gene").gene_name))
    st.markdown("**Genomes: genes by generation**")
    show_chart(
        alt.Chart(gm.dropna(subset=[stat]))
        .mark_rect()
        .encode(
            x=alt.X("generation:O", title="generation", axis=alt.Axis(labelAngle=0)),
            y=alt.Y("gene_name:N", sort=order, title="gene"),
            color=alt.Color(
                f"{stat}:Q",
                scale=alt.Scale(scheme="redblue", domainMid=0, reverse=True),
                title=stat,
            ),
            tooltip=[
                "generation",
                "gene_name",
                alt.Tooltip("mean:Q", format=".3f"),
                alt.Tooltip("std:Q", format=".3f"),
                alt.Tooltip("best:Q", format=".3f"),
            ],
        )
        .properties(height=420)
    )
    st.markdown("**Gene diversity per generation**")
    d = (
        data["diversity"]
        .melt(
            id_vars="generation",
            value_vars=["gene_std", "mean_distance"],
            var_name="measure",
            value_name="value",
        )
        .dropna()
    )
    show_chart(
        alt.Chart(d)
        .mark_line(point=True)
        .encode(
            x=gen_x(),
            y="value:Q",
            color=alt.Color("measure:N", title=None),
            tooltip=["measure", "generation", alt.Tooltip("value:Q", format=".3f")],
        )
        .properties(height=240)
    )


def lineage_section(data: dict[str, Any]) -> None:
    lin = data["lineage"]
    if lin.empty:
        st.info("No successful AMR trial yet.")
        return
    best = lin[lin.depth == 0].iloc[0]
    st.markdown(
        f"**Lineage of the best agent** `{best.trial_id}` (fitness {best.fitness:.2f}):"
        f" {len(lin) - 1} ancestors over {lin.generation.nunique()} generations"
    )
    pos = lin.set_index("trial_id")
    edges = [
        {
            "child": c,
            "parent": p,
            "x": pos.generation[p],
            "y": pos.fitness[p],
            "x2": pos.generation[c],
            "y2": pos.fitness[c],
        }
        for c, parents in zip(lin.trial_id, lin.parent_ids, strict=True)
        for p in parents
        if p in pos.index and pd.notna(pos.fitness[p])
    ]
    nodes = lin.dropna(subset=["fitness"])
    rules = (
        alt.Chart(pd.DataFrame(edges, columns=["child", "parent", "x", "y", "x2", "y2"]))
        .mark_rule(color="#999", opacity=0.6)
        .encode(
            x=gen_x("x:Q"),
            y=alt.Y("y:Q", title="fitness"),
            x2="x2:Q",
            y2="y2:Q",
        )
    )
    points = (
        alt.Chart(nodes)
        .mark_circle(size=90)
        .encode(
            x=gen_x(),
            y=alt.Y("fitness:Q", title="fitness", scale=alt.Scale(zero=False)),
            color=alt.Color("depth:O", scale=alt.Scale(scheme="oranges", reverse=True)),
            tooltip=["trial_id", "generation", alt.Tooltip("fitness:Q", format=".2f"), "depth"],
        )
    )
    show_chart((rules + points).properties(height=320))
    show_table(
        lin[["trial_id", "generation", "member", "fitness", "status", "depth", "parent_ids"]]
    )


def _diff_chart(df: pd.DataFrame) -> alt.TopLevelMixin:
    """Mean paired difference (point) and its 95% CI (rule) per contrast, by genome."""
    base = alt.Chart(df).encode(
        y=alt.Y("contrast:N", title=None, sort=None, axis=alt.Axis(labelLimit=400)),
        yOffset=alt.YOffset("genome:N"),
        color=alt.Color("genome:N", title="genome"),
    )
    tooltip = ["genome", "contrast", "n", alt.Tooltip("mean diff:Q", format="+.2f"),
               alt.Tooltip("ci low:Q", format="+.2f"), alt.Tooltip("ci high:Q", format="+.2f"),
               alt.Tooltip("p t-test (Holm):Q", format=".3f"),
               alt.Tooltip("P(X>Y):Q", format=".2f"),
               "note"]  # fmt: skip
    rules = base.mark_rule(strokeWidth=2).encode(
        x=alt.X("ci low:Q", title="paired difference X - Y (95% CI)"), x2="ci high:Q"
    )
    points = base.mark_point(filled=True, size=70).encode(x="mean diff:Q", tooltip=tooltip)
    zero = alt.Chart(pd.DataFrame({"x": [0.0]})).mark_rule(color="black").encode(x="x:Q")
    height = max(160, 34 * df.contrast.nunique() * max(1, df.genome.nunique()) // 2)
    return (zero + rules + points).properties(height=height)


def evaluation_section(info: RunInfo, data: dict[str, Any], runs: list[RunInfo]) -> None:
    from amr_ray.results.heldout import heldout_runs_of

    comps = data["comparisons"]
    if data["heldout"]:
        spec = data["evaluate"].get("spec") or {}
        source = data["evaluate"].get("source") or {}
        st.markdown(
            f"**Held-out evaluation** of run `{source.get('name', '?')}` (run_id "
            f"`{source.get('run_id') or spec.get('source_run_id')}`): generation "
            f"{spec.get('generation')}, top {spec.get('top')} by {spec.get('measure')}, "
            f"{len(spec.get('seeds') or [])} fresh seeds — not selection-biased"
        )
    else:
        st.markdown(
            "**In-run comparisons** — not selection-biased: each pair is an unselected "
            "offspring, run once on a fresh trial seed, against the baseline on that seed. "
            "They measure the GA's population, not the best genome it found: for that, a "
            "held-out re-run, `amr-ray evaluate RESULTS`."
        )
        for other in heldout_runs_of(runs, info.run_id):
            st.info(f"Held-out evaluation of this run: **{other.name}** (pick it in the sidebar)")
    if comps.empty:
        st.info("No paired comparisons yet.")
    else:
        measures = list(dict.fromkeys(comps.measure))
        measure = st.radio("measure", measures, horizontal=True, key=f"eval_measure-{info.uri}")
        sub = comps[comps.measure == measure]
        st.markdown(
            f"**Paired differences with 95% CIs** ({measure}; BCa bootstrap, none below "
            "5 pairs: 'n too small')"
        )
        with_ci = sub.dropna(subset=["ci low", "ci high"])
        if with_ci.empty:
            st.caption("n too small for confidence intervals")
        else:
            show_chart(_diff_chart(with_ci))
        show_table(
            sub,
            column_config={
                c: st.column_config.NumberColumn(format="%.3f")
                for c in ("mean diff", "ci low", "ci high", "per episode", "d_z", "% vs |Y|",
                          "p t-test", "p t-test (Holm)", "p Wilcoxon (robustness)", "P(X>Y)",
                          "IQM X", "IQM Y")
            },
        )  # fmt: skip
        st.caption(
            "X - Y on the same trial seeds; per episode: the difference per learning episode; "
            "d_z: mean difference / SD of the differences. One test per contrast, chosen "
            "before the data: the paired t-test (its p Holm-corrected over all comparisons of "
            "this run); the Wilcoxon signed-rank p is an uncorrected robustness check, not a "
            "second test. P(X>Y): rliable's probability of improvement"
        )
    curves = data["eval_curves"]
    st.markdown("**Evaluation curves** — noise-free evaluation return by learning episode")
    if curves.empty:
        st.info("No evaluations written (agent.eval_every = 0, or no trial finished yet).")
        return
    from amr_ray.analysis.compare import ARM_LABELS

    cv = curves.copy()
    if not data["heldout"]:
        cv = cv[cv.generation == cv.generation.max()]
    cv["series"] = [
        ARM_LABELS.get(a, a) + ("" if g is None or pd.isna(g) else f" {g}")
        for a, g in zip(cv.arm, cv.genome, strict=True)
    ]
    cv["lo"] = cv["mean"] - cv.se.fillna(0.0)
    cv["hi"] = cv["mean"] + cv.se.fillna(0.0)
    base = alt.Chart(cv).encode(
        x=alt.X("after_episode:Q", title="learning episodes before the evaluation"),
        color=alt.Color("series:N", title=None),
    )
    band = base.mark_area(opacity=0.15).encode(
        y=alt.Y("lo:Q", title="mean evaluation return", scale=alt.Scale(zero=False)), y2="hi:Q"
    )
    line = base.mark_line(point=True).encode(
        y="mean:Q",
        tooltip=["series", "after_episode", alt.Tooltip("mean:Q", format=".2f"), "n"],
    )
    show_chart((band + line).properties(height=320))
    if not data["heldout"]:
        st.caption(f"generation {int(cv.generation.max())}, mean ± s.e. over trials")


def run_view(info: RunInfo, population: str | None = None) -> None:
    data = load_run(info.uri, population)
    for line in data.get("damaged", []):
        st.warning(f"Skipped (damaged, foreign or stray): `{line}`")
    progress_section(info, data)
    room_section(data)
    if data["empty"]:
        st.info("This run has no trial results yet.")
        return
    # widgets whose range depends on the run get a key per run (state must not leak)
    run_key = hashlib.sha1(f"{info.uri}#{population}".encode()).hexdigest()[:10]
    tabs = st.tabs(
        ["Fitness", "Learning curves", "Trials", "Genomes", "Lineage", "Evaluation", "Agents"]
    )
    with tabs[0]:
        fitness_section(data)
    with tabs[1]:
        curves_section(data, run_key)
    with tabs[2]:
        trials_section(data, run_key)
    with tabs[3]:
        genomes_section(data)
    with tabs[4]:
        lineage_section(data)
    with tabs[5]:
        evaluation_section(info, data, load_runs(results_root()))
    with tabs[6]:
        agents_section(info, data, run_key)


# -- studies: several populations in one run --------------------------------------------------
ALL_POPULATIONS = "all populations (study summary)"
METRIC_LABELS = {
    "amr_mean": "AMR mean",
    "baseline_mean": "baseline mean",
    "pct_vs_pooled": "AMR vs baseline %",
    "amr_best": "AMR best",
    "paired_mean_diff": "paired diff",
}


def sidebar_state(uri: str, study: dict[str, Any]) -> str:
    """The run's state for the sidebar's auto-refresh toggle. A study's comes with its
    summary (`load_study`): the whole study's run data (every population's episodes and
    bootstraps) is not computed for one word. A plain run's is its own view's data."""
    status = study.get("status")
    if status is None:
        status = load_run(uri)["progress"]
    return str(status["state"])


def load_study(uri: str) -> dict[str, Any]:
    return _load_study(uri, fingerprint(uri))


@st.cache_data(max_entries=8, show_spinner=False)
def _load_study(uri: str, fp: tuple[Any, ...]) -> dict[str, Any]:  # fp: part of the cache key
    res = Results.open(uri, file_cache())
    try:
        if res.empty or not res.is_study:
            return {"is_study": res.is_study and not res.empty, "names": res.population_names()}
        summary = study_summary(res)
        return {
            "is_study": True,
            "names": res.population_names(),
            "status": res.progress(),
            "populations_status": res.population_status(),
            **summary,
        }
    finally:
        res.close()


def _ci(m: Any, lo: Any, hi: Any, metric: str) -> str:
    if m is None or pd.isna(m):
        return "n/a"
    f = (lambda x: f"{x:+.1f}%") if metric == "pct_vs_pooled" else (lambda x: f"{x:.2f}")
    return f(m) if lo is None or pd.isna(lo) else f"{f(m)} [{f(lo)}, {f(hi)}]"


def _population_progress(name: str, s: dict[str, Any], pops: pd.DataFrame) -> dict[str, Any]:
    env = pops.loc[pops.population == name, "env_id"]
    return {
        "population": name,
        "env": env.iloc[0] if len(env) else None,
        "generations complete": f"{s.get('generations_complete', 0)} / {s.get('generations', '?')}",
        "running": s.get("running", 0),
        "written": f"{s.get('written', 0)} / {s.get('total', '?')}",
        "failed": s.get("failed", 0),
    }


def study_view(info: RunInfo, runs: list[RunInfo]) -> None:
    data = load_study(info.uri)
    st.subheader(f"Study {info.name}: {len(data['names'])} populations")
    if "populations" not in data:
        st.info("This study has no trial results yet.")
        return
    pops = data["populations"]
    status = data["populations_status"]
    prog = pd.DataFrame([_population_progress(n, status.get(n, {}), pops) for n in data["names"]])
    st.markdown("**Progress per population**")
    show_table(prog)
    st.markdown("**Across populations** — mean and 95% CI over the GA replicates of each env,"
                " at the last generation every replicate has complete")  # fmt: skip
    across = data["across"]
    rows = []
    for r in across.to_dict("records"):
        row = {
            "protocol": r.get("protocol") or r["env_id"],
            "replicates": r["replicates"],
            "generation": r["generation"],
        }
        for m in STUDY_METRICS:
            row[METRIC_LABELS[m]] = _ci(r[m], r[f"{m}_ci_low"], r[f"{m}_ci_high"], m)
        rows.append(row)
    show_table(pd.DataFrame(rows))
    curves = data["curves"]
    key = "protocol" if "protocol" in curves.columns else "env_id"
    for env in curves[key].drop_duplicates() if not curves.empty else []:
        sub = curves[curves[key] == env]
        parts = []
        for col, label in (("amr_mean", "AMR"), ("baseline_mean", "baseline")):
            part = sub[["generation", col, f"{col}_ci_low", f"{col}_ci_high", f"{col}_n"]].copy()
            part.columns = ["generation", "mean", "lo", "hi", "n"]
            part["series"] = label
            parts.append(part)
        frame = pd.concat(parts).dropna(subset=["mean"])
        base = alt.Chart(frame).encode(
            x=gen_x(),
            color=alt.Color("series:N", scale=color_scale(["AMR", "baseline"]), title=None),
        )
        band = (
            base.transform_filter("isValid(datum.lo)")
            .mark_area(opacity=0.18)
            .encode(
                y=alt.Y(
                    "lo:Q", title="fitness (mean over replicates)", scale=alt.Scale(zero=False)
                ),
                y2="hi:Q",
            )
        )
        line = base.mark_line(point=True).encode(
            y="mean:Q",
            tooltip=["series", "generation", alt.Tooltip("mean:Q", format=".2f"), "n"],
        )
        st.markdown(f"**{env}**: AMR and baseline mean per generation, 95% CI over replicates")
        show_chart((band + line).properties(height=300))
    replicates_section(info, runs)
    with st.expander("Per-population numbers"):
        show_table(pops)


@st.cache_data(max_entries=8, show_spinner=False)
def _load_replicates(
    uri: str, evals: tuple[tuple[str, str | None], ...], fp: tuple[Any, ...]
) -> dict[str, Any]:  # fp: the stores' fingerprints, part of the cache key
    from amr_ray.views.replicates import replicate_report

    return replicate_report(uri, dict(evals))


def replicates_section(info: RunInfo, runs: list[RunInfo]) -> None:
    """The held-out stage across GA replicates (views/replicates.py, as the report prints
    it): AMR - control per genome, per replicate and the IQM over them, as a forest plot."""
    from amr_ray.views.replicates import evaluations_of, forest_rows, replicate_lines

    found = evaluations_of(info, runs)
    if not found:
        return
    names = load_study(info.uri)["names"]
    evals = tuple((n, found[n].uri if n in found else None) for n in names)
    fp = (fingerprint(info.uri), *(fingerprint(u) for _, u in evals if u is not None))
    rep = _load_replicates(info.uri, evals, fp)
    lines = replicate_lines(rep)
    st.markdown(f"**Held out across GA replicates** — {len(found)} of {len(names)} replicates"
                " have a held-out run")  # fmt: skip
    rows = pd.DataFrame(forest_rows(rep))
    if rows.empty:
        st.info("No held-out pairs yet.")
        return
    measure = st.radio("held-out measure", list(dict.fromkeys(rows.measure)), horizontal=True,
                       key=f"replicates-measure-{info.uri}")  # fmt: skip
    for proto in rows.protocol.drop_duplicates():
        sub = rows[(rows.protocol == proto) & (rows.measure == measure)]
        st.markdown(f"**{proto}**: AMR - control per genome, per replicate and across (IQM)")
        show_chart(_forest_chart(sub))
    st.caption(" ".join(x.strip() for x in lines[-1:]))
    with st.expander("Per replicate and across, as the report prints it"):
        st.code("\n".join(lines), language=None)


def _forest_chart(df: pd.DataFrame) -> alt.TopLevelMixin:
    """Point (AMR - control) and 95% CI (rule, where n allows) per row, a colour per control."""
    base = alt.Chart(df).encode(
        y=alt.Y("row:N", title=None, sort=list(dict.fromkeys(df.row)),
                axis=alt.Axis(labelLimit=400)),
        yOffset=alt.YOffset("against:N"),
        color=alt.Color("against:N", title="contrast"),
    )  # fmt: skip
    tooltip = ["row", "against", "level", alt.Tooltip("diff:Q", format="+.2f"),
               alt.Tooltip("ci_low:Q", format="+.2f"),
               alt.Tooltip("ci_high:Q", format="+.2f")]  # fmt: skip
    rules = (
        base.transform_filter("isValid(datum.ci_low)")
        .mark_rule(strokeWidth=2)
        .encode(x=alt.X("ci_low:Q", title="AMR - control (95% CI)"), x2="ci_high:Q")
    )
    points = base.mark_point(filled=True, size=70).encode(
        x="diff:Q",
        shape=alt.Shape("level:N", title=None),
        tooltip=tooltip,
    )
    zero = alt.Chart(pd.DataFrame({"x": [0.0]})).mark_rule(color="black").encode(x="x:Q")
    return (zero + rules + points).properties(height=max(160, 30 * df.row.nunique()))


def main() -> None:
    st.set_page_config(page_title="amr-ray dashboard", layout="wide")
    root = results_root()
    runs = load_runs(root)
    st.title("AMR vs DDPG baseline")
    if not runs:
        st.info(
            f"No results yet under `{root}`: nothing has been written. This page refreshes "
            "and shows the run once it starts writing."
        )

        @st.fragment(run_every=REFRESH_S)
        def wait_for_runs() -> None:
            if load_runs(root):
                st.rerun()

        wait_for_runs()
        return
    labels = [
        f"{r.label} — {r.uri}" if len({x.label for x in runs}) < len(runs) else r.label
        for r in runs
    ]
    with st.sidebar:
        st.header("Run")
        choice = st.selectbox("run / environment", range(len(runs)), format_func=labels.__getitem__)
        info = runs[choice]
        study = load_study(info.uri)
        population = None
        if study["is_study"]:
            names = study["names"]
            pick = st.selectbox(
                "population",
                [None, *names],
                format_func=lambda n: ALL_POPULATIONS if n is None else n,
                key=f"population-{info.uri}",
            )
            population = pick
        else:
            st.caption(f"run_id `{info.run_id}` · env `{info.env_id}`")
        st.caption(f"results `{root}`")
        live = sidebar_state(info.uri, study) == "running"
        auto = st.toggle("auto-refresh", value=live, help=f"reload every {REFRESH_S:.0f} s")
    every = REFRESH_S if auto else None
    if study["is_study"] and population is None:
        st.fragment(run_every=every)(study_view)(info, runs)
    else:
        st.fragment(run_every=every)(run_view)(info, population)


main()
