"""The Tune Callback that feeds the results store (`results/run_writer.py`) from the driver.

It also keeps Tune's experiment state small: a trial's last report carries the payload for
the writer (`history`, `evaluations`, `actor`: trial.PAYLOAD_FIELDS); `on_trial_result` hands
it to the writer and then removes it from the result, which Tune allows callbacks to modify in
place before it stores the result as the trial's `last_result` (tune_controller.py,
`_process_trial_result`). So Tune's state holds a few scalars per trial, however long the run.

Once a trial's row is in the store its checkpoint file is deleted.

A full disk (`results.store.is_full`) stops the run instead of failing it trial by trial: the
first write that meets it is recorded in `full`, `StorageStop` (the run's Tune Stopper) then
ends the experiment, nothing more is written but the last status.json (`stopped`, rewritten
in place), and the driver prints one line (service/experiment.py). What was written stays
whole (every file appears complete or not at all), so `--resume` continues once space is
freed.
"""

from __future__ import annotations

import logging
import os
import re
import time
from collections.abc import Mapping
from typing import TYPE_CHECKING, Any

from ray.tune import Callback
from ray.tune.stopper import Stopper

from amr_ray.results.run_writer import ResultsWriter
from amr_ray.results.store import is_full
from amr_ray.service.checkpoints import Checkpoints
from amr_ray.service.trial import PAYLOAD_FIELDS, TUNE_KEEPS

if TYPE_CHECKING:
    from amr_ray.results.plan import RunPlan

log = logging.getLogger(__name__)

_ERROR_MAX_CHARS = 2000
_ANSI = re.compile(r"\x1b\[[0-9;]*[A-Za-z]")


def _error_text(trial: Any) -> str:
    text: str | None = None
    path = getattr(trial, "error_file", None)
    if path and os.path.exists(path):
        with open(path, errors="replace") as f:
            text = f.read()
    if not text:
        try:
            got = trial.get_error()
            text = str(got) if got else None
        except Exception:
            text = None
    if not text:
        return f"trial failed after {getattr(trial, 'num_failures', 0)} failure(s)"
    last = _ANSI.sub("", text.rsplit("Failure # ", 1)[-1]).strip()
    return last[-_ERROR_MAX_CHARS:]


# How an ENOSPC/EDQUOT raised in a trial's worker reads in its error text: such a trial is
# not a failed trial (a row saying so would be kept on resume), the run is out of space.
_FULL_TEXT = re.compile(r"\[Errno (28|122)\]|No space left on device|Disk quota exceeded")

# Tune's loggers that comment on a run stopped by a full disk (its own experiment-state
# snapshot failing on the same disk, "Trials did not complete"): the driver's one line says it.
_TUNE_LOGGERS = ("ray.tune.tune", "ray.tune.execution.experiment_state", "ray.train._internal")


def _member_of(trial: Any) -> Mapping[str, Any] | None:
    member = (getattr(trial, "config", None) or {}).get("member")
    return member if isinstance(member, Mapping) and "key" in member else None


class ResultsCallback(Callback):
    """`ResultsCallback(results_uri, run_id=..., experiment=to_dict(cfg), checkpoints=uri,
    plan=the run's RunPlan)`.

    The store is opened in `setup`, so the callback pickles without a filesystem handle.
    `plan` (the driver's, built once when the run starts) is handed to the writer, and gives
    a study's populations' experiments; without it they are made from `experiment`.
    """

    def __init__(
        self,
        results: str,
        *,
        run_id: str,
        experiment: Mapping[str, Any],
        checkpoints: str | None = None,
        status_interval_s: float = 2.0,
        plan: RunPlan | None = None,
    ) -> None:
        self.results = results
        self.run_id = run_id
        self.experiment = dict(experiment)
        self.plan = plan
        self.checkpoints = checkpoints
        self.status_interval_s = status_interval_s
        self._writer: ResultsWriter | None = None
        self._ckpts: Checkpoints | None = None
        self._last: dict[str, dict[str, Any]] = {}  # key -> its last report, untrimmed
        # the first write that found no space (an OSError naming the file): the run stops
        self.full: OSError | None = None

    def _note_full(self, e: OSError) -> None:
        if self.full is None:
            self.full = e
            for name in _TUNE_LOGGERS:
                logging.getLogger(name).setLevel(logging.CRITICAL)

    def _guarded(self, fn: Any, *args: Any, **kwargs: Any) -> None:
        """`fn(...)` unless the disk is full; a write that finds it full stops the run."""
        if self.full is not None:
            return
        try:
            fn(*args, **kwargs)
        except OSError as e:
            if not is_full(e):
                raise
            self._note_full(e)

    def __getstate__(self) -> dict[str, Any]:
        state = dict(self.__dict__)
        state["_writer"] = None
        state["_ckpts"] = None
        state["_last"] = {}
        state["full"] = None
        return state

    def _trim(self, key: str, result: dict[str, Any]) -> None:
        """Keep the full report for the writer; leave Tune the few fields it needs."""
        self._last[key] = dict(result)
        ours = set(result) - set(TUNE_KEEPS)
        for k in ours & (set(self._trial_fields) | {"config", "hostname", "date"}):
            result.pop(k, None)

    # the trial's own report fields (trial.py), besides the payload
    _trial_fields = (
        "return", "augmented_return", "steps", "noise_sigma", "mean_abs_aug", "critic_loss",
        "actor_loss", "episode_wall_s", "augmented_fitness", "env_steps", "learner_s",
        "trial_wall_s", "trial_started_at", "learn_started_at", "resumed_from_episode",
        "checkpoints_written", "reported_at", "peak_rss_mb", "worker_pid", "node_id",
        "received_at", "eval_return", "algorithm", *PAYLOAD_FIELDS,
    )  # fmt: skip

    @property
    def writer(self) -> ResultsWriter:
        if self._writer is None:
            self._writer = ResultsWriter(
                self.results,
                run_id=self.run_id,
                experiment=self.experiment,
                status_interval_s=self.status_interval_s,
                plan=self.plan,
            )
            self._writer.setup()
            if self.checkpoints:
                self._ckpts = Checkpoints.open(self.checkpoints)
        return self._writer

    def _config(self, member: Mapping[str, Any]) -> dict[str, Any]:
        """The writer's view of a trial's config (docs/contracts.md); in a study, with the
        member's population's experiment (its env)."""
        experiment = self._population_experiments().get(member.get("population"), self.experiment)
        return {"experiment": experiment, "run_id": self.run_id, "member": dict(member)}

    def _population_experiments(self) -> dict[Any, dict[str, Any]]:
        pops = self.__dict__.get("_pops")
        if pops is None:
            from amr_ray.config import ConfigError, from_dict, to_dict

            pops = {}
            if self.plan is not None and self.plan.is_study:
                # the run's plan: each population's effective config (a record that no longer
                # validates, of an older schema: from the config the driver runs, as before)
                try:
                    names = [p.name for p in self.plan.study_populations]
                    pops = {name: to_dict(self.plan.population_config(name)) for name in names}
                except ConfigError:
                    pops = {}
            if not pops and self.experiment.get("populations"):
                cfgs = from_dict(dict(self.experiment)).population_configs()
                pops = {name: to_dict(c) for name, c in cfgs.items()}
            self.__dict__["_pops"] = pops
        return pops

    def _written(self, key: str) -> None:
        if self._ckpts is not None:
            self._ckpts.delete(key)

    def setup(self, **info: Any) -> None:
        self._guarded(lambda: self.writer)

    def on_trial_result(
        self, iteration: int, trials: list, trial: Any, result: dict, **info: Any
    ) -> None:
        self._guarded(self._on_trial_result, trial, result)

    def _on_trial_result(self, trial: Any, result: dict) -> None:
        member = _member_of(trial)
        if member is None:
            return
        if result.get("trial_done"):
            result["received_at"] = time.time()
            self.writer.finish_trial(
                self._config(member), result, trial.trial_id, num_failures=trial.num_failures
            )
            self._written(str(member["key"]))
            self._last.pop(str(member["key"]), None)
            self._trim("", result)  # the payload never reaches Tune's trial state
            self._last.pop("", None)
        else:
            self.writer.on_result(self._config(member), result, trial.trial_id)
            self._trim(str(member["key"]), result)

    def on_trial_complete(self, iteration: int, trials: list, trial: Any, **info: Any) -> None:
        self._guarded(self._on_trial_complete, trial)

    def _on_trial_complete(self, trial: Any) -> None:
        member = _member_of(trial)
        if member is None:
            return
        last = trial.last_result or {}
        # An interrupted trial (no last report, not diverged) is re-run on resume: not written.
        if last.get("trial_done") or last.get("status") == "nan":
            self.writer.finish_trial(
                self._config(member), last, trial.trial_id, num_failures=trial.num_failures
            )
            self._written(str(member["key"]))

    def on_trial_recover(self, iteration: int, trials: list, trial: Any, **info: Any) -> None:
        member = _member_of(trial)
        if member is not None:  # the retry resumes from its checkpoint: re-reports from there
            self._guarded(self.writer.on_recover, self._config(member), None)

    def on_trial_error(self, iteration: int, trials: list, trial: Any, **info: Any) -> None:
        self._guarded(self._on_trial_error, trial)

    def _on_trial_error(self, trial: Any) -> None:
        member = _member_of(trial)
        if member is None:
            return
        key = str(member["key"])
        error = _error_text(trial)
        if _FULL_TEXT.search(error):  # out of space in the worker: not the trial's failure
            self._note_full(OSError(28, "No space left on device", f"trial {key}'s files"))
            return
        self.writer.finish_trial(
            self._config(member),
            self._last.pop(key, None) or trial.last_result or {},
            trial.trial_id,
            error=error,
            num_failures=trial.num_failures,
        )
        self._written(key)

    def on_step_end(self, iteration: int, trials: list, **info: Any) -> None:
        running = {}
        for t in trials:
            member = _member_of(t)
            if t.status == "RUNNING" and member is not None:
                running[str(member["key"])] = int(member["generation"])
        self._guarded(self.writer.set_running, running)
        self._guarded(self.writer.update_status)

    def on_experiment_end(self, trials: list, **info: Any) -> None:
        if self.full is not None and self._writer is not None:
            self._writer.finish()  # its last status.json, rewritten in place (run_writer)
            return
        self._guarded(self.writer.finish)


class StorageStop(Stopper):
    """The run's Tune Stopper: the whole experiment stops once `callback` found the disk
    full (its trials are stopped, not failed; `--resume` re-runs them)."""

    def __init__(self, callback: ResultsCallback) -> None:
        self.callback = callback

    def __call__(self, trial_id: str, result: dict[str, Any]) -> bool:
        return False

    def stop_all(self) -> bool:
        return self.callback.full is not None
