"""A study's figures per population and across the GA replicates of each environment
(`study_summary`), from `Results` views of its populations."""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import pandas as pd

from amr_ray.analysis.stats import t_mean_ci
from amr_ray.results.catalogue import RunInfo
from amr_ray.results.plan import PopulationPlan
from amr_ray.results.query import _none, _pct

if TYPE_CHECKING:
    from amr_ray.results.query import Results


# Across populations (GA replicates of one environment, differing in seed), each population is
# one observation: its figures are averaged over the replicates with a Student-t 95% CI
# (`stats.t_mean_ci`: n - 1 degrees of freedom; none for a single replicate). The end point
# is the last generation that every replicate of the environment has complete ("common
# generation"), so a study in progress compares like with like.
STUDY_METRICS: tuple[str, ...] = (
    "amr_mean",  # AMR mean fitness at the common generation
    "baseline_mean",  # pooled baseline mean (every ok baseline trial of the population)
    "pct_vs_pooled",  # improvement % of amr_mean over the pooled baseline
    "amr_best",  # best AMR fitness up to the common generation
    "paired_mean_diff",  # mean AMR j - baseline j (same seed) over generations 0..common
)


def _population_row(res: Results, common: int | None) -> dict[str, Any]:
    """One population's figures at generation `common` (default: its last with AMR data)."""
    info = res.info
    s = res.generation_summary()
    with_amr = s[s.amr_n > 0]
    g = (
        common
        if common is not None
        else (int(with_amr.generation.max()) if len(with_amr) else None)
    )
    row: dict[str, Any] = {
        "population": info.population_name,
        "env_id": info.env_id,
        "seed": _population_seed(info),
        "generations": info.generations,
        "generations_complete": int(s.complete.sum()) if len(s) else 0,
        "last_generation": int(with_amr.generation.max()) if len(with_amr) else None,
        "generation": g,
        "ok": int(s.trials.sum() - s.failed.sum()) if len(s) else 0,
        "failed": int(s.failed.sum()) if len(s) else 0,
    }
    at = s[s.generation == g] if g is not None else s.iloc[0:0]
    pooled, _, _ = res.baseline_pooled()
    amr_mean = _none(at.amr_mean.iloc[0]) if len(at) else None
    upto = s[s.generation <= g] if g is not None else s.iloc[0:0]
    best = upto.amr_best.astype(float).max() if len(upto) else None
    pairs = res.pairs((0, g)) if g is not None else None
    row.update(
        amr_mean=amr_mean,
        baseline_mean=pooled,
        pct_vs_pooled=_pct(amr_mean, pooled),
        amr_best=_none(best),
        paired_mean_diff=(
            float((pairs.amr - pairs.baseline).mean()) if pairs is not None and len(pairs) else None
        ),
    )
    return row


def _population_plan(info: RunInfo, name: str | None) -> PopulationPlan | None:
    return info.plan.population(name) if info.plan is not None else None


def _population_seed(info: RunInfo) -> int | None:
    """The population's GA seed as the summary has always shown it: a study entry's own
    (null where the entry leaves it to the run's), a plain run's the run's."""
    if info.plan is None:
        return None
    pop = info.plan.population(info.population_name or "")
    seed = pop.entry.get("seed", pop.seed) if pop is not None else info.plan.config.get("seed")
    return int(seed) if isinstance(seed, int) else None


def _last_complete_with_amr(res: Results) -> int | None:
    s = res.generation_summary()
    s = s[(s.amr_n > 0) & s.complete]
    return int(s.generation.max()) if len(s) else None


def _protocol(info: RunInfo, name: str, env_id: str | None) -> str:
    """A population's protocol label: its env, plus the settings it overrides other than
    the seed ("Reacher-v5 (agent.time_limit=2000)")."""
    pop = _population_plan(info, name) if info.is_study else None
    overrides = pop.overrides if pop is not None else {}
    changed = [
        f"{section}.{k}={v}"
        for section in ("ga", "agent", "amr")
        for k, v in sorted((overrides.get(section) or {}).items())
    ]
    env = env_id or "unknown"
    return f"{env} ({', '.join(changed)})" if changed else env


def study_summary(res: Results, ci: float = 0.95) -> dict[str, pd.DataFrame]:
    """Per population and across the populations of each environment (GA replicates):

    - `populations`: one row per population: env, GA seed, generations complete, the common
      generation of its environment and, at it, the `STUDY_METRICS`;
    - `across`: one row per environment: number of replicates, common generation and, per
      metric, `<metric>`, `<metric>_ci_low`, `<metric>_ci_high` (mean and CI over replicates);
    - `curves`: per (environment, generation): over the replicates with that generation,
      n and the mean and CI of the AMR mean, the baseline mean and pct_vs_pooled.
    """
    views = {name: res.for_population(name) for name in res.population_names()}
    try:
        # GA replicates are populations of one protocol (env and settings) that differ only
        # in their seed; a grid's cells (other settings on one env) are not replicates
        envs: dict[str, list[str]] = {}
        for name, v in views.items():
            envs.setdefault(_protocol(res.info, name, v.info.env_id), []).append(name)
        common: dict[str, int | None] = {}
        for env, names in envs.items():
            lasts = [_last_complete_with_amr(views[n]) for n in names]
            common[env] = None if any(g is None for g in lasts) else min(lasts)  # type: ignore[type-var]
        rows = []
        for env, names in envs.items():
            for n in names:
                g = common[env]
                rows.append(_population_row(views[n], g))
        populations = pd.DataFrame(rows)
        if not populations.empty:
            label = {n: proto for proto, names in envs.items() for n in names}
            populations["protocol"] = [label[n] for n in populations.population]
        across = []
        for env, names in envs.items():
            sub = populations[populations.population.isin(names)]
            out: dict[str, Any] = {
                "env_id": views[names[0]].info.env_id or "unknown",
                "protocol": env,
                "replicates": len(names),
                "generation": common[env],
            }
            for metric in STUDY_METRICS:
                m, lo, hi, n = t_mean_ci(list(sub[metric]), ci)
                out.update(
                    {metric: m, f"{metric}_ci_low": lo, f"{metric}_ci_high": hi, f"{metric}_n": n}
                )
            across.append(out)
        curves = []
        for env, names in envs.items():
            per = {n: views[n].generation_summary() for n in names}
            gens = sorted({int(g) for s in per.values() for g in s.generation})
            for g in gens:
                out = {"env_id": views[names[0]].info.env_id or "unknown", "protocol": env,
                       "generation": g}  # fmt: skip
                for col in ("amr_mean", "baseline_mean", "pct_vs_pooled"):
                    vals = [
                        _none(s.loc[s.generation == g, col].iloc[0])
                        for s in per.values()
                        if (s.generation == g).any()
                    ]
                    m, lo, hi, n = t_mean_ci([v for v in vals if v is not None], ci)
                    out.update({col: m, f"{col}_ci_low": lo, f"{col}_ci_high": hi, f"{col}_n": n})
                curves.append(out)
        return {
            "populations": populations,
            "across": pd.DataFrame(across),
            "curves": pd.DataFrame(curves),
        }
    finally:
        for v in views.values():
            v.close()
