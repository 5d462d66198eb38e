"""Realistic trial records for the results tests, fed through the real writer.

A trial's config and reports have the exact shape of docs/contracts.md: one report per
episode (plus the keys Tune adds), the last one with `trial_done` and the full `history`.
Returns are a deterministic function of (generation, arm, member, episode), so the tests can
compute the expected numbers by hand.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from amr_ray.config import from_dict, load_config, to_dict
from amr_ray.evolution.genetics import GENOME_SIZES, member_key, study_key
from amr_ray.results.run_writer import ResultsWriter
from amr_ray.results.schema import results_uri

RUN_ID = "run-test-0001"


def experiment(
    name: str = "reacher-test",
    env: str = "Reacher-v5",
    *,
    generations: int = 3,
    population: int = 4,
    baseline: int = 2,
    episodes: int = 5,
    storage: str = "./results",
    amr_kind: str = "network",
) -> dict[str, Any]:
    cfg = load_config(
        None,
        [
            f"amr.kind={amr_kind}",
            f"name={name}",
            f"env={env}",
            f"storage={storage}",
            f"ga.generations={generations}",
            f"ga.population={population}",
            f"ga.parents={min(2, population)}",
            f"ga.baseline_per_generation={baseline}",
            f"agent.episodes={episodes}",
        ],
    )
    return to_dict(cfg)


def episode_return(generation: int, arm: str, member: int, episode: int) -> float:
    """Reacher-like: negative, improving over episodes; AMR improves over generations."""
    learn = -40.0 + 30.0 * (1.0 - math.exp(-episode / 2.0))
    if arm == "amr":
        return learn + 1.5 * generation - 2.0 + 0.25 * member
    return learn + 0.5 * member


def trial_config(
    exp: dict[str, Any],
    generation: int,
    arm: str,
    member: int,
    *,
    genome: list[float] | None,
    parent_ids: list[str],
    run_id: str = RUN_ID,
) -> dict[str, Any]:
    return {
        "experiment": exp,
        "run_id": run_id,
        "member": {
            "key": member_key(generation, arm, member),
            "generation": generation,
            "member": member,
            "arm": arm,
            "genome": genome,
            "seed": 1000 * generation + member,
            "parent_ids": parent_ids,
            "mutated_genes": 0 if genome is None or not parent_ids else 3,
        },
    }


def reports(
    config: dict[str, Any], episodes: int, *, upto: int | None = None, shift: float = 0.0
) -> Iterator[dict]:
    """The trainable's reports; with `upto`, the trial stops (crashes) after that many.
    `shift` is added to every return (to tell the populations of a study apart)."""
    m = config["member"]
    history: list[dict[str, Any]] = []
    fitness = aug_fitness = 0.0
    env_steps = 0
    for e in range(episodes if upto is None else upto):
        r = episode_return(m["generation"], m["arm"], m["member"], e) + shift
        aug = r + (0.1 * 50 if m["arm"] == "amr" else 0.0)
        sigma = 3.0 * (1 - e / (episodes - 1)) if episodes > 1 else 3.0
        rec = {
            "episode": e,
            "return": r,
            "augmented_return": aug,
            "steps": 50,
            "noise_sigma": sigma,
            "mean_abs_aug": 0.1 if m["arm"] == "amr" else 0.0,
            "critic_loss": float("nan") if e == 0 else 1.0 / (e + 1),
            "actor_loss": float("nan") if e == 0 else -0.5 * e,
            "wall_s": 0.02,
        }
        history.append(rec)
        fitness += r
        aug_fitness += aug
        env_steps += 50
        last = e == episodes - 1
        report = {
            "key": m["key"],
            "generation": m["generation"],
            "member": m["member"],
            "arm": m["arm"],
            **{k: v for k, v in rec.items() if k != "wall_s"},
            "episode_wall_s": rec["wall_s"],
            "fitness": fitness,
            "augmented_fitness": aug_fitness,
            "env_steps": env_steps,
            "learner_s": 0.02 * (e + 1),
            "node_id": "node-abc",
            "status": "ok",
            "trial_done": last,
            # keys Tune adds to every result
            "training_iteration": e + 1,
            "time_total_s": 0.03 * (e + 1),
            "trial_id": f"tune{m['key']}",
            "done": False,
        }
        if last:
            report["history"] = list(history)
        yield report


@dataclass
class WrittenRun:
    results: str
    exp: dict[str, Any]
    configs: dict[str, dict[str, Any]] = field(default_factory=dict)
    failed: set[str] = field(default_factory=set)


def write_run(
    storage: str,
    *,
    name: str = "reacher-test",
    env: str = "Reacher-v5",
    generations: int = 3,
    population: int = 4,
    baseline: int = 2,
    episodes: int = 5,
    written_generations: int | None = None,
    partial_last: int | None = None,
    fail: tuple[str, ...] = (),
    finish: bool = True,
    actor_of: Callable[[dict[str, Any]], dict[str, Any] | None] | None = None,
    amr_kind: str = "network",
) -> WrittenRun:
    """Write a run through `ResultsWriter` as the Tune callback would.

    `written_generations` < `generations` and `partial_last` (trials of the next generation)
    leave a run in progress; `fail` keys crash after two episodes. `actor_of(config)` gives
    a trial's final actor for its last report (default: none). `amr_kind` 'affine' writes a
    run of the affine search (amr.kind: genomes (c, k)).
    """
    exp = experiment(
        name,
        env,
        generations=generations,
        population=population,
        baseline=baseline,
        episodes=episodes,
        storage=storage,
        amr_kind=amr_kind,
    )
    out = WrittenRun(results=results_uri(storage, name), exp=exp)
    writer = ResultsWriter(out.results, run_id=RUN_ID, experiment=exp, status_interval_s=0.0)
    writer.setup()
    rng = np.random.default_rng(7)
    size = GENOME_SIZES[amr_kind]
    genomes = {j: list(rng.uniform(-1, 1, size)) for j in range(population)}
    parents: dict[int, list[str]] = {j: [] for j in range(population)}
    n_gen = generations if written_generations is None else written_generations
    for g in range(n_gen + (1 if partial_last else 0)):
        members = [("amr", j) for j in range(population)] + [
            ("baseline", j) for j in range(baseline)
        ]
        if g == n_gen:
            members = members[: partial_last or 0]
        for arm, j in members:
            cfg = trial_config(
                exp,
                g,
                arm,
                j,
                genome=genomes[j] if arm == "amr" else None,
                parent_ids=parents[j] if arm == "amr" else [],
            )
            key = cfg["member"]["key"]
            out.configs[key] = cfg
            crash = key in fail
            last = None
            for rep in reports(cfg, episodes, upto=2 if crash else None):
                if actor_of is not None and rep["trial_done"]:
                    rep["actor"] = actor_of(cfg)  # the final actor, as a trial reports it
                writer.on_result(cfg, rep, rep["trial_id"])
                last = rep
            if crash:
                writer.finish_trial(
                    cfg, last, f"tune{key}", error="RuntimeError: injected crash", num_failures=3
                )
                out.failed.add(key)
        # next generation: children of the two fittest ok members (fitness grows with j)
        ranked = [member_key(g, "amr", j) for j in range(population - 1, -1, -1)]
        best = [k for k in ranked if k not in out.failed][:2]
        genomes = {j: [x + 0.01 * (j + 1) for x in genomes[j]] for j in range(population)}
        parents = {j: list(best) for j in range(population)}
    if finish:
        writer.finish()
    return out


# -- an `amr-ray evaluate` run ----------------------------------------------------------------
EVAL_RUN_ID = "run-eval-0001"
HELDOUT_SEEDS = (11, 22, 33, 44, 55, 66)
HELDOUT_GENOMES = ("g002-amr-03", "g002-amr-02")  # source trial ids, best first
HELDOUT_FAILED = ("g000-shift-10", "g000-shift-11")  # genome 1's shift on seeds 4 and 5
MEASURE_COLUMNS = ("fitness", "eval_final", "eval_auc")


def heldout_value(arm: str, rank: int | None, s: int, column: str) -> float:
    """A trial's measure in the synthetic evaluate run: seed effect + arm effect + wobble."""
    base = {"fitness": -1300.0, "eval_final": -8.0, "eval_auc": -12.0}[column] + 7.0 * s
    scale = 1.0 if column == "fitness" else 0.1
    wobble = scale * ((s * 7 + 3 * (rank or 0) + (2 if arm == "random" else 0)) % 5 - 2)
    effect = {"amr": 12.0 - 4.0 * (rank or 0), "shift": 2.0, "random": -3.0, "baseline": 0.0}
    return base + scale * effect[arm] + (0.0 if arm == "baseline" else wobble)


def heldout_members(seeds: tuple[int, ...] = HELDOUT_SEEDS) -> list[dict[str, Any]]:
    n = len(seeds)
    out = []
    for arm in ("amr", "baseline", "random", "shift"):
        ranks = range(len(HELDOUT_GENOMES)) if arm in ("amr", "shift") else [None]
        for rank in ranks:
            for s, seed in enumerate(seeds):
                j = s if rank is None else rank * n + s
                out.append(
                    {
                        "key": member_key(0, arm, j),
                        "member": j,
                        "arm": arm,
                        "rank": rank,
                        "s": s,
                        "seed": seed,
                        "source_trial_id": None if rank is None else HELDOUT_GENOMES[rank],
                        "reward_shift": 0.05 * (rank + 1) if arm == "shift" else None,
                    }
                )
    return out


def write_heldout_run(
    storage: str,
    *,
    name: str = "reacher-eval",
    env: str = "Reacher-v5",
    source_name: str = "reacher-test",
    source_run_id: str = RUN_ID,
    seeds: tuple[int, ...] = HELDOUT_SEEDS,
    failed: tuple[str, ...] = HELDOUT_FAILED,
    shift: float = 0.0,
    source_population: str | None = None,
) -> str:
    """An evaluate run's store, written by the real writer: every trial's measures are
    `heldout_value` (five episodes; three evaluation points of two episodes whose means
    average to eval_auc and end at eval_final) plus `shift`; `failed` keys crashed."""
    from amr_ray.results.writer import write_manifest, write_trial

    results = results_uri(storage, name)
    members = heldout_members(seeds)
    exp = experiment(name, env, generations=1, population=len(members) - len(seeds),
                     baseline=len(seeds), episodes=5, storage=storage)  # fmt: skip
    evaluate = {
        "source": {"name": source_name, "run_id": source_run_id, "results": "src/results",
                   **({"population": source_population} if source_population else {})},
        "spec": {
            "source_run_id": source_run_id,
            "generation": 2,
            "measure": "score",
            "top": len(HELDOUT_GENOMES),
            "seed": 1,
            "seeds": list(seeds),
            "genomes": [
                {"rank": k, "trial_id": t, "member": 3 - k, "value": -1100.0 - k,
                 "genome": [0.1 * k] * 25, "reward_shift": 0.05 * (k + 1)}
                for k, t in enumerate(HELDOUT_GENOMES)
            ],
        },
    }  # fmt: skip
    write_manifest(results, EVAL_RUN_ID, {**exp, "evaluate": evaluate})
    for m in members:
        config = {
            "experiment": exp,
            "run_id": EVAL_RUN_ID,
            "member": {
                "key": m["key"], "generation": 0, "member": m["member"], "arm": m["arm"],
                "genome": [0.0] * 25 if m["arm"] in ("amr", "random") else None,
                "seed": m["seed"], "parent_ids": [], "mutated_genes": 0, "population": name,
                "source_run_id": source_run_id, "source_trial_id": m["source_trial_id"],
                "reward_shift": m["reward_shift"] or 0.0,
            },
        }  # fmt: skip
        vals = {c: heldout_value(m["arm"], m["rank"], m["s"], c) + shift for c in MEASURE_COLUMNS}
        history = [
            {"episode": e, "return": vals["fitness"] / 5, "augmented_return": vals["fitness"] / 5,
             "steps": 50, "noise_sigma": 0.0, "mean_abs_aug": 0.0, "critic_loss": 1.0,
             "actor_loss": -1.0, "wall_s": 0.01}
            for e in range(5)
        ]  # fmt: skip
        final, auc = vals["eval_final"], vals["eval_auc"]
        points = [auc - (final - auc) / 2, auc - (final - auc) / 2, final]
        evaluations = [
            {"eval_index": i, "after_episode": 2 * i, "eval_episode": e, "env_seed": 2**31 + e,
             "return": p + (0.5 if e else -0.5), "steps": 50}
            for i, p in enumerate(points) for e in range(2)
        ]  # fmt: skip
        last = {"status": "ok", "env_steps": 250, "trial_done": True, "history": history,
                "evaluations": evaluations}  # fmt: skip
        if m["key"] in failed:
            write_trial(results, config, last, episodes=history[:2],
                        error="RuntimeError: injected crash", num_failures=3)  # fmt: skip
        else:
            write_trial(results, config, last)
    return results


# A study's populations: (name, env, GA seed, shift of every return).
STUDY_POPULATIONS: tuple[tuple[str, str, int, float], ...] = (
    ("reacher-s1", "Reacher-v5", 1, 0.0),
    ("reacher-s2", "Reacher-v5", 2, -1.0),
    ("reacher-s3", "Reacher-v5", 3, 1.5),
    ("pend-s1", "Pendulum-v1", 1, -100.0),
)


def write_study(
    storage: str,
    *,
    name: str = "study-test",
    populations: tuple[tuple[str, str, int, float], ...] = STUDY_POPULATIONS,
    generations: int = 3,
    population: int = 4,
    baseline: int = 2,
    episodes: int = 5,
    written_generations: dict[str, int] | None = None,
    finish: bool = True,
    run_id: str = RUN_ID,
    population_settings: dict[str, dict[str, Any]] | None = None,
) -> WrittenRun:
    """A study's store written through `ResultsWriter` like `write_run`: several populations,
    keys `<population>.g000-amr-00`, each population's returns shifted by its `shift`.
    `written_generations` leaves some populations behind (a study in progress)."""
    exp = experiment(
        name,
        populations[0][1],
        generations=generations,
        population=population,
        baseline=baseline,
        episodes=episodes,
        storage=storage,
    )
    exp["populations"] = [
        {"name": p, "env": env, "seed": seed, **(population_settings or {}).get(p, {})}
        for p, env, seed, _ in populations
    ]
    exp = to_dict(from_dict(exp))
    out = WrittenRun(results=results_uri(storage, name), exp=exp)
    writer = ResultsWriter(out.results, run_id=run_id, experiment=exp, status_interval_s=0.0)
    writer.setup()
    for pop, _, seed, shift in populations:
        rng = np.random.default_rng(seed)
        genomes = {j: list(rng.uniform(-1, 1, 25)) for j in range(population)}
        parents: dict[int, list[str]] = {j: [] for j in range(population)}
        n_gen = (written_generations or {}).get(pop, generations)
        for g in range(n_gen):
            members = [("amr", j) for j in range(population)]
            members += [("baseline", j) for j in range(baseline)]
            for arm, j in members:
                cfg = trial_config(
                    exp,
                    g,
                    arm,
                    j,
                    genome=genomes[j] if arm == "amr" else None,
                    parent_ids=parents[j] if arm == "amr" else [],
                    run_id=run_id,
                )
                m = cfg["member"]
                m["key"] = study_key(pop, m["key"])
                m["population"] = pop
                m["seed"] += 100_000 * seed
                out.configs[m["key"]] = cfg
                for rep in reports(cfg, episodes, shift=shift):
                    writer.on_result(cfg, rep, rep["trial_id"])
            ranked = [
                study_key(pop, member_key(g, "amr", j)) for j in range(population - 1, -1, -1)
            ]
            genomes = {j: [x + 0.01 * (j + 1) for x in genomes[j]] for j in range(population)}
            parents = {j: ranked[:2] for j in range(population)}
    if finish:
        writer.finish()
    return out
