"""The dashboard's Agents tab: videos of final policies (see `amr_ray.export.videos`).

The best agent's video, rendered when asked and cached next to the results, and an AMR agent
beside its same-seed baseline (same population, generation, member and trial seed; the same
env seeds).
Imported by dashboard_app.py; MuJoCo, Pillow and imageio load only when a video is rendered.
"""

from __future__ import annotations

from typing import Any

import pandas as pd
import streamlit as st

from amr_ray.export import videos
from amr_ray.results.query import RunInfo


def _returns(meta: dict[str, Any]) -> str:
    eps = meta.get("episodes") or []
    rets = ", ".join(f"{e['return']:.2f}" for e in eps)
    seeds = ", ".join(str(e["seed"]) for e in eps)
    return f"episode return {rets} (noise-free; env seed {seeds}) · {meta.get('frames')} frames"


def _show(path: Any, meta: dict[str, Any], title: str) -> None:
    st.markdown(title)
    st.video(path.read_bytes(), format="video/mp4")
    st.caption(_returns(meta))


def _render(uri: str, trial_id: str, run_id: str | None) -> tuple[Any, dict[str, Any]] | None:
    from amr_ray.export.source import SourceError

    try:
        with st.spinner(f"Rendering {trial_id} (MuJoCo, offscreen on the CPU) ..."):
            return videos.ensure_video(uri, trial_id, run_id)
    except (SourceError, ValueError, RuntimeError, OSError) as e:
        st.error(f"Could not render {trial_id}: {e}")
        return None


def _video(uri: str, row: pd.Series, run_id: str | None, button: str, key: str) -> None:
    """The trial's video if cached, else a button that renders it."""
    tid = str(row.trial_id)
    title = f"**{tid}** ({row.arm}, fitness {row.fitness:.2f}, seed {row.seed})"
    path = videos.video_file(uri, tid, run_id)
    meta = videos.cached(path)
    if meta is None and st.button(button, key=key):
        got = _render(uri, tid, run_id)
        if got:
            path, meta = got
    if meta is not None:
        _show(path, meta, title)
    else:
        st.caption(f"{title}: not rendered yet")


def paired_trials(trials: pd.DataFrame) -> pd.DataFrame:
    """AMR trials with their same-seed baseline (`compare.pair_trials`: same population,
    generation, member and seed): columns amr_*, base_* of both rows; both ok, both with a
    fitness. Best AMR fitness first."""
    from amr_ray.analysis.compare import pair_trials

    p = pair_trials(trials, "amr", "baseline", column="fitness", suffixes=("_amr", "_base"))
    return p.sort_values(["fitness_amr", "generation"], ascending=[False, True])


def agents_section(info: RunInfo, data: dict[str, Any], run_key: str) -> None:
    uri, run_id = info.uri, info.run_id
    t = data["trials"]
    ok = t[(t.arm == "amr") & (t.status == "ok") & t.fitness.notna()]
    if ok.empty:
        st.info("No successful AMR trial yet.")
        return
    best = ok.sort_values(["fitness", "generation", "trial_id"], ascending=[False, True, True])
    best = best.iloc[0]
    stored = videos.stored_agents(uri)
    st.markdown("**Best agent**: its final policy without exploration noise")
    if str(best.trial_id) not in stored:
        st.info(
            f"{best.trial_id} has no stored final actor (`agents/`): this run predates them,"
            " or the trial is still running."
        )
    else:
        with st.columns(2)[0]:
            _video(uri, best, run_id, "Render the best agent's video", f"render_best-{run_key}")
    st.caption(f"videos are cached in `{videos.video_dir(uri)}`, outside the results tables")

    st.markdown("**AMR agent vs its same-seed baseline**")
    pairs = paired_trials(t)
    if len(pairs):
        both = [
            a in stored and b in stored
            for a, b in zip(pairs.trial_id_amr, pairs.trial_id_base, strict=True)
        ]
        pairs = pairs[both]
    if pairs.empty:
        st.caption("no AMR trial with a same-seed baseline and stored actors yet")
        return
    labels = [
        f"{r.trial_id_amr} ({r.fitness_amr:.1f}) vs {r.trial_id_base} ({r.fitness_base:.1f})"
        for r in pairs.itertuples()
    ]
    choice = st.selectbox(
        "pair (same generation, member and seed)",
        range(len(pairs)),
        format_func=labels.__getitem__,
        key=f"video_pair-{run_key}",
    )
    pr = pairs.iloc[choice]
    amr_row = pd.Series({k[:-4]: v for k, v in pr.items() if k.endswith("_amr")} | {
        "seed": pr.seed, "arm": "amr"})  # fmt: skip
    base_row = pd.Series({k[:-5]: v for k, v in pr.items() if k.endswith("_base")} | {
        "seed": pr.seed, "arm": "baseline"})  # fmt: skip
    paths = [videos.video_file(uri, str(r.trial_id), run_id) for r in (amr_row, base_row)]
    missing = [videos.cached(p) is None for p in paths]
    if any(missing) and st.button("Render side by side", key=f"render_pair-{run_key}"):
        done = [_render(uri, str(r.trial_id), run_id) for r in (amr_row, base_row)]
        if all(done):
            st.rerun()  # shows both videos, without the button
    cols = st.columns(2)
    for col, r, path in zip(cols, (amr_row, base_row), paths, strict=True):
        with col:
            meta = videos.cached(path)
            title = f"**{r.trial_id}** ({r.arm}, fitness {r.fitness:.2f}, seed {r.seed})"
            if meta is None:
                st.caption(f"{title}: not rendered yet")
            else:
                _show(path, meta, title)
