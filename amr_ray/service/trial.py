"""The Tune trainable: one DDPG/AMR agent per trial, on one CPU.

It reports every episode with `ray.tune.report` and checkpoints the whole agent (networks,
optimisers, replay, RNG, episode counter, episode history) every `ray.checkpoint_every`
episodes, so a retried trial resumes where its last checkpoint stood and ends with the same
fitness as an uninterrupted one. The last report carries the episode history, which the
driver-side results writer turns into Parquet: the trial itself writes no results.
"""

from __future__ import annotations

import os
import pickle
import resource
import tempfile
import time
from pathlib import Path
from typing import Any

from ray import tune

from amr_ray.config import ExperimentConfig, FaultRule, from_dict
from amr_ray.learner.ddpg import AgentRun
from amr_ray.threads import single_thread

STATE_FILE = "agent.pkl"


class InjectedFault(RuntimeError):
    """Raised by the fault-injection switch (`faults` in the config), for tests."""


def _should_crash(faults: list[FaultRule], member: dict[str, Any], episode: int) -> bool:
    where = (member["generation"], member["member"], member["arm"], episode)
    for rule in faults:
        if (rule.generation, rule.member, rule.arm, rule.at_episode) != where:
            continue
        # attempts are counted in the trial's own directory, which survives its retries
        marker = Path(tune.get_context().get_trial_dir()) / "injected_faults"
        done = int(marker.read_text()) if marker.exists() else 0
        if done < rule.times:
            marker.write_text(str(done + 1))
            return True
    return False


def _restore(run: AgentRun) -> None:
    ckpt = tune.get_checkpoint()
    if ckpt is None:
        return
    with ckpt.as_directory() as d, open(os.path.join(d, STATE_FILE), "rb") as f:
        run.load_state_dict(pickle.load(f))


def _report(metrics: dict[str, Any], run: AgentRun | None) -> None:
    if run is None:
        tune.report(metrics)
        return
    with tempfile.TemporaryDirectory(prefix="amr-ckpt-") as d:
        with open(os.path.join(d, STATE_FILE), "wb") as f:
            pickle.dump(run.state_dict(), f, protocol=pickle.HIGHEST_PROTOCOL)
        tune.report(metrics, checkpoint=tune.Checkpoint.from_directory(d))


def amr_trial(config: dict[str, Any]) -> None:
    t0 = time.perf_counter()
    started_at = time.time()
    single_thread()
    exp: ExperimentConfig = from_dict(config["experiment"])
    member = config["member"]
    run = AgentRun(
        exp.env, exp.agent, exp.amr, member["genome"], member["seed"],
        eval_seed=exp.seed, reward_shift=float(member.get("reward_shift") or 0.0),
    )  # fmt: skip
    _restore(run)
    import ray

    node_id = ray.get_runtime_context().get_node_id()
    ids = {k: member[k] for k in ("key", "generation", "member", "arm")}
    try:
        while not run.done:
            if exp.faults and _should_crash(exp.faults, member, run.episode):
                raise InjectedFault(f"injected fault in {member['key']} at episode {run.episode}")
            rec = run.run_episode()
            res = run.result()
            episode = rec.to_dict()
            episode["episode_wall_s"] = episode.pop("wall_s")
            metrics: dict[str, Any] = {
                **ids,
                **episode,
                "fitness": res.fitness,
                "augmented_fitness": res.augmented_fitness,
                "env_steps": res.env_steps,
                "learner_s": run.learner_s,
                "trial_wall_s": time.perf_counter() - t0,
                "trial_started_at": started_at,  # of this attempt (retries start anew)
                "reported_at": time.time(),
                "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
                "node_id": node_id,
                "status": res.status,
                "trial_done": run.done,
            }
            if run.last_eval_return is not None:  # an evaluation point just ran
                metrics["eval_return"] = run.last_eval_return
            if run.done:
                metrics["history"] = [r.to_dict() for r in res.history]
                metrics["evaluations"] = [r.to_dict() for r in res.evaluations]
                metrics.update(eval_final=res.eval_final, eval_auc=res.eval_auc, actor=res.actor)
                _report(metrics, None)
            elif run.episode % exp.ray.checkpoint_every == 0:
                _report(metrics, run)
            elif run.episode % exp.ray.report_every == 0:
                _report(metrics, None)
    finally:
        run.close()
