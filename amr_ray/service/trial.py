"""The Tune trainable: one DDPG/AMR agent per trial, on one CPU.

`tune.with_parameters(amr_trial, experiment=to_dict(cfg))`: the experiment dict travels once
through Ray's object store, not in every trial's config (Tune persists each trial's config in
its experiment state). The trial config is docs/contracts.md's (`member`, `run_id`).

What it costs besides learning, and why it is small:
- checkpoints are our own files (`service/checkpoints.py`), written once `ray.checkpoint_s`
  seconds of work have passed since the last one (not every N episodes), and Tune never sees
  them, so they force no experiment-state sync;
- progress reports go to the driver every `ray.report_s` seconds, not every episode;
- the last report carries the payload for the results writer (`history`: every episode
  record, restored from the checkpoint across retries; plus `evaluations` and `actor` where
  the learner provides them); the driver's results callback takes it out of the result
  before Tune stores it (service/results_callback.py), so it never reaches Tune's state.

A retried trial (Tune's FailureConfig restarts this function) or a re-issued one (after a
driver restart) loads the member's checkpoint and ends with the same fitness as an
uninterrupted one (every episode's env seed derives from the trial seed and the episode).
"""

from __future__ import annotations

import logging
import os
import resource
import time
from pathlib import Path
from typing import Any

from ray import tune

from amr_ray.config import ExperimentConfig, FaultRule, from_dict
from amr_ray.learner import precompile
from amr_ray.learner.controls import RewardControl, affine_genome
from amr_ray.learner.ddpg import AgentRun
from amr_ray.results.store import is_full
from amr_ray.service.checkpoints import Checkpoints, checkpoints_uri
from amr_ray.threads import single_thread

log = logging.getLogger(__name__)

# Fields of the last report that are for the results writer only (docs/contracts.md); the
# results callback removes them from the result before Tune keeps it.
PAYLOAD_FIELDS = ("history", "evaluations", "actor")
# What Tune's copy of a result keeps of the trial's fields (the searcher and the console read
# these from trial.last_result); the rest go to the results writer only, so that Tune's
# per-trial state (it keeps statistics of every numeric field) stays small.
TUNE_KEEPS = (
    "key", "generation", "member", "arm", "episode", "status", "trial_done",
    "fitness", "eval_final", "eval_auc",
)  # fmt: skip


class InjectedFault(RuntimeError):
    """Raised by the fault-injection switch (`faults` in the config), for tests."""


def _rule_applies(rule: FaultRule, member: dict[str, Any], episode: int) -> bool:
    where = (member["generation"], member["member"], member["arm"], episode)
    return (rule.generation, rule.member, rule.arm, rule.at_episode) == where


def _hold(path: str) -> None:
    """Deterministic hold for tests: say we are here, then wait for the release file."""
    Path(f"{path}.reached").write_text(str(os.getpid()))
    while not os.path.exists(path):
        time.sleep(0.05)


def _should_crash(
    faults: list[FaultRule], member: dict[str, Any], episode: int, ckpts: Checkpoints
) -> bool:
    for rule in faults:
        if not _rule_applies(rule, member, episode):
            continue
        if rule.hold_until:
            _hold(rule.hold_until)
            continue
        # attempts are counted beside the member's checkpoint, which survives its retries
        if ckpts.count_fault(str(member["key"]), rule.times):
            return True
    return False


def _experiment(experiment: dict[str, Any] | None, config: dict[str, Any]) -> ExperimentConfig:
    exp = experiment if experiment is not None else config.get("experiment")
    if exp is None:
        raise ValueError("amr_trial: no experiment (use tune.with_parameters(experiment=...))")
    return _population_experiment(from_dict(dict(exp)), config["member"])


def _population_experiment(exp: ExperimentConfig, member: dict[str, Any]) -> ExperimentConfig:
    """In a study, the member's population's own experiment (env, seed, agent settings and
    the fault rules that apply to it; storage and name stay the run's)."""
    if not exp.is_study:
        return exp
    pops = exp.population_configs()
    name = member.get("population")
    if name not in pops:
        raise ValueError(f"amr_trial: {member.get('key')}: no population {name!r} in the study")
    return pops[name]


def _new_run(exp: ExperimentConfig, member: dict[str, Any]) -> AgentRun:
    amr = exp.amr
    if member.get("freeze"):  # an evaluate freeze arm: its own amr.freeze
        amr = amr.model_copy(update={"freeze": [int(i) for i in member["freeze"]]})
    genome, shift = member["genome"], float(member.get("reward_shift") or 0.0)
    control = RewardControl.of_member(member)
    if amr.kind == "affine" and genome is not None:  # (c, k): no network (learner/controls)
        c, control = affine_genome(genome)
        genome, shift = None, shift + c
    return AgentRun(
        exp.env, exp.agent, amr, genome, member["seed"],
        eval_seed=exp.seed, reward_shift=shift, control=control,
    )  # fmt: skip


def _restore(run: AgentRun, ckpts: Checkpoints, member: dict[str, Any], exp: ExperimentConfig):
    """Load the member's checkpoint into `run`; a state the learner refuses is ignored."""
    state = ckpts.load(member)
    if state is None:
        return run, 0
    try:
        run.load_state_dict(state)
    except (ValueError, KeyError, TypeError) as e:
        log.warning("checkpoint of %s refused (%s): starting from scratch", member["key"], e)
        run.close()
        run = _new_run(exp, member)
        return run, 0
    return run, run.episode


def _payload(run: AgentRun) -> dict[str, Any]:
    """The writer's part of the last report (PAYLOAD_FIELDS), plus the evaluation measures."""
    res = run.result()
    return {
        "history": [r.to_dict() for r in res.history],
        "evaluations": [r.to_dict() for r in res.evaluations],
        "actor": res.actor,
        "eval_final": res.eval_final,
        "eval_auc": res.eval_auc,
    }


def _checkpoint(ckpts: Checkpoints, member: dict[str, Any], run: AgentRun) -> bool:
    """Save the member's checkpoint; False if the disk is full. A checkpoint only saves
    work on a retry, so a full disk does not fail the trial (a failed trial would be stored
    as one): it carries on, and the driver, whose next write meets the same full disk, stops
    the run (service/results_callback.py); the previous checkpoint stays as it was."""
    try:
        ckpts.save(member, run.state_dict())
    except OSError as e:
        if not is_full(e):
            raise
        log.warning("checkpoint of %s not written: %s", member["key"], e)
        return False
    return True


def amr_trial(config: dict[str, Any], experiment: dict[str, Any] | None = None) -> None:
    t0 = time.perf_counter()
    started_at = time.time()
    single_thread()
    exp = _experiment(experiment, config)
    member = config["member"]
    ckpts = Checkpoints.open(checkpoints_uri(exp.storage, exp.name))
    run = _new_run(exp, member)
    run, resumed_from = _restore(run, ckpts, member, exp)
    import ray

    node_id = ray.get_runtime_context().get_node_id()
    ids = {k: member[k] for k in ("key", "generation", "member", "arm")}
    learn_started_at = time.time()
    last_ckpt = last_report = time.perf_counter()
    n_ckpt = 0
    kernels_reported = False  # the worker log's line of what this process compiled

    def metrics(rec: Any) -> dict[str, Any]:
        res = run.result()
        episode = rec.to_dict()
        episode["episode_wall_s"] = episode.pop("wall_s")
        return {
            **ids,
            **episode,
            "fitness": res.fitness,
            "augmented_fitness": res.augmented_fitness,
            "algorithm": exp.agent.algorithm,  # the learner, recorded in the trials/ row
            "env_steps": res.env_steps,
            "learner_s": run.learner_s,  # learning episodes + evaluations
            "trial_wall_s": time.perf_counter() - t0,
            "trial_started_at": started_at,  # of this attempt (retries start anew)
            "learn_started_at": learn_started_at,  # env, agent and checkpoint ready
            "resumed_from_episode": resumed_from,
            "checkpoints_written": n_ckpt,
            "reported_at": time.time(),
            "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
            "worker_pid": os.getpid(),
            "node_id": node_id,
            "status": res.status,
            "trial_done": run.done,
            **({"eval_return": run.last_eval_return} if run.last_eval_return is not None else {}),
        }

    try:
        while not run.done:
            if exp.faults and _should_crash(exp.faults, member, run.episode, ckpts):
                raise InjectedFault(f"injected fault in {member['key']} at episode {run.episode}")
            rec = run.run_episode()
            if not kernels_reported and run.agent.updates:
                # every kernel of a learning step has run once: compiled here or loaded
                print(f"amr-ray: {member['key']} on node {node_id}: learner kernels "
                      f"{precompile.cache_report()}", flush=True)  # fmt: skip
                kernels_reported = True
            if run.done:
                tune.report({**metrics(rec), **_payload(run)})
                break
            now = time.perf_counter()
            if now - last_ckpt >= exp.ray.checkpoint_s:
                if _checkpoint(ckpts, member, run):
                    n_ckpt += 1
                last_ckpt = time.perf_counter()
            if now - last_report >= exp.ray.report_s:
                tune.report(metrics(rec))
                last_report = time.perf_counter()
    finally:
        run.close()
