"""The console of a study: one line per finished trial and one per finished generation of each
population, like `progress.ConsoleProgress` for a single population."""

from __future__ import annotations

import math
import sys
import time
from collections import defaultdict
from collections.abc import Callable, Mapping
from typing import Any, TextIO

from ray.tune import Callback

from amr_ray.service.progress import _fmt_s, stored_trials, summary_line, unstored_line


class StudyProgress(Callback):
    """Counts trials by (population, generation) and arm from Tune's trial events.

    `populations`: name -> (generations, trials per generation), in config order."""

    def __init__(
        self,
        populations: Mapping[str, tuple[int, int]],
        out: TextIO | None = None,
        results: str | None = None,
        halted: Callable[[], bool] | None = None,
    ) -> None:
        self.populations = dict(populations)
        self.results = results  # on --resume, counts start from what is already written
        self._out = out
        self.halted = halted  # True once the results storage is full (progress.unstored_line)
        self._reset()

    def _reset(self) -> None:
        self.t0 = time.monotonic()
        self.done: dict[tuple[str, int], dict[str, list[float]]] = defaultdict(
            lambda: defaultdict(list)
        )
        self.failed: dict[tuple[str, int], int] = defaultdict(int)
        self.finished_here = 0
        self.written = 0
        self.counted: set[str] = set()  # keys counted (a resumed run may rerun a written one)

    def __getstate__(self) -> dict[str, Any]:
        return {"populations": self.populations, "results": self.results}

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.__dict__.update(state)
        self._out = None
        self.halted = None
        self._reset()

    @property
    def total(self) -> int:
        return sum(g * n for g, n in self.populations.values())

    def setup(self, **info: Any) -> None:
        for t in stored_trials(self.results):
            self.counted.add(str(t.trial_id))
            where = (str(t.population), int(t.generation))
            if t.status == "ok":
                self.done[where][t.arm].append(float(t.fitness))
            else:
                self.failed[where] += 1
            self.written += 1

    def _print(self, line: str) -> None:
        print(line, file=self._out or sys.stdout, flush=True)

    def on_trial_complete(self, iteration: int, trials: list, trial: Any, **info: Any) -> None:
        res = trial.last_result or {}
        ok = res.get("status") == "ok" and math.isfinite(res.get("fitness", math.nan))
        if not (res.get("trial_done") or res.get("status") == "nan"):
            return  # interrupted: rerun on resume, not counted
        self._finish(trials, trial, res.get("fitness") if ok else None, res.get("status", "error"))

    def on_trial_error(self, iteration: int, trials: list, trial: Any, **info: Any) -> None:
        self._finish(trials, trial, None, "error")

    def _finish(self, trials: list, trial: Any, fitness: float | None, status: str) -> None:
        m = (trial.config or {}).get("member", {})
        key = str(m.get("key", trial.trial_id))
        if self.halted is not None and self.halted():
            self._print(unstored_line(key))
            return
        if key in self.counted:
            return  # written before (this driver or an earlier one): the store has it once
        self.counted.add(key)
        pop, g, arm = str(m.get("population")), int(m.get("generation", -1)), m.get("arm", "?")
        where = (pop, g)
        if fitness is None:
            self.failed[where] += 1
        else:
            self.done[where][arm].append(float(fitness))
        self.finished_here += 1
        self.written += 1
        generations, per_gen = self.populations.get(pop, (0, 0))
        n_done = sum(len(v) for v in self.done[where].values()) + self.failed[where]
        running = sum(1 for t in trials if t.status == "RUNNING" and t is not trial)
        shown = f"{fitness:.1f}" if fitness is not None else status
        per_trial = (time.monotonic() - self.t0) / max(self.finished_here, 1)
        # remaining work spread over the CPUs that ran at once (ETA of the whole study)
        eta = (self.total - self.written) * per_trial
        self._print(
            f"{pop} gen {g + 1}/{generations}  {m.get('key', trial.trial_id)} {shown:>9}  "
            f"[{n_done}/{per_gen} done; study {self.written}/{self.total} written, {running} "
            f"running]  elapsed {_fmt_s(time.monotonic() - self.t0)}  ETA {_fmt_s(eta)}"
        )
        if n_done == per_gen:
            self._print(self.generation_line(pop, g))

    def generation_line(self, pop: str, g: int) -> str:
        where = (pop, g)
        generations = self.populations.get(pop, (0, 0))[0]
        done = self.done[where]
        return summary_line(f"{pop} generation {g + 1}/{generations}", done["amr"],
                            done["baseline"], self.failed[where])  # fmt: skip
