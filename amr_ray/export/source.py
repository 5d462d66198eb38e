"""Where `amr-ray export` and `amr-ray render` find a trial's final agent: the results store.

`--trial best` is the best ok AMR trial (`Results.best_trial`, the dashboard's "best agent"),
any other value a trial id (`g003-amr-07`). The agent record is the trial's `agents/` row
(docs/contracts.md); the run's settings (env, seed, episode cap, gamma) come from its
plan (`RunPlan`, results/plan.py).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

from amr_ray.results.plan import PopulationPlan, RunPlan
from amr_ray.results.query import Results


class SourceError(ValueError):
    """One line for the user: no such store, trial or stored actor."""


@dataclass(frozen=True)
class RunSettings:
    name: str
    run_id: str | None
    env_id: str | None
    seed: int
    max_episode_steps: int | None
    gamma: float
    config: dict[str, Any] = field(default_factory=dict, repr=False)
    plan: RunPlan | None = field(default=None, compare=False, repr=False)

    def population(self, row: Mapping[str, Any]) -> PopulationPlan | None:
        """The population the trial `row` belongs to (a plain run's one), from the plan."""
        return self.plan.population(row.get("population")) if self.plan is not None else None


def run_settings(res: Results) -> RunSettings:
    plan = res.info.plan
    cfg = dict(plan.config) if plan is not None else {}
    agent = cfg.get("agent") or {}
    return RunSettings(
        name=res.info.name,
        run_id=res.info.run_id,
        env_id=res.info.env_id or cfg.get("env"),
        seed=int(cfg.get("seed") or 0),
        max_episode_steps=agent.get("max_episode_steps"),
        gamma=float(agent.get("gamma", 0.9)),
        config=cfg,
        plan=plan,
    )


def trial_precision(settings: RunSettings, row: Mapping[str, Any]) -> str:
    """agent.precision the trial learned at: its population's (its effective config in the
    plan, whose record `config.recorded_config` reads as float64 for a run recorded before
    the field existed)."""
    pop = settings.population(row)
    if pop is None:  # a study's row of a population it does not list: the run's
        return str((settings.config.get("agent") or {}).get("precision") or "float64")
    return str(pop.setting("agent", "precision", "float64"))


def open_results(uri: str) -> Results:
    res = Results.open(uri)
    if not res.store.exists() or res.empty:
        res.close()
        raise SourceError(f"no trial results at {uri}")
    return res


def resolve_trial(res: Results, trial: str) -> dict[str, Any]:
    """The trials/ row of `trial` ('best' or an id) as a dict."""
    if trial == "best":
        row = res.best_trial()
        if row is None:
            raise SourceError("no successful AMR trial in this run (--trial best)")
        return row.to_dict()
    df = res.trials()
    hit = df[df.trial_id == trial]
    if hit.empty:
        some = ", ".join(df.trial_id.head(3))
        raise SourceError(f"--trial: no trial {trial!r} in this run (e.g. {some})")
    return hit.iloc[0].to_dict()


def load_agent(res: Results, trial_id: str) -> dict[str, Any] | None:
    """The agent record (agents/ row) of a trial, or None if it has no stored final actor
    (no agents/ row, or a row without `actor`: a trial that failed before its last report)."""
    rec = res.agent(trial_id)
    if rec is None or rec.get("actor") is None:
        return None
    return dict(rec)


def trial_agent(uri: str, trial: str) -> tuple[dict[str, Any], dict[str, Any], RunSettings]:
    """(trials/ row, agent record, run settings) of `trial` in the store at `uri`."""
    res = open_results(uri)
    try:
        row = resolve_trial(res, trial)
        tid = str(row["trial_id"])
        rec = load_agent(res, tid)
        settings = run_settings(res)
    finally:
        res.close()
    if rec is None:
        raise SourceError(
            f"trial {tid} has no stored final actor (agents/ is written by runs of this "
            "version; older runs and failed trials have none)"
        )
    rec = dict(rec)
    rec.setdefault("trial_id", tid)
    rec.setdefault("precision", trial_precision(settings, row))
    for k in ("run_id", "generation", "member", "arm", "env_id"):
        if rec.get(k) is None:
            rec[k] = row.get(k)
    return row, rec, settings
