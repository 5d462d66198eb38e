"""What a person sees on the console while a GA runs: one line per finished trial and one
summary line per finished generation, instead of Tune's tables."""

from __future__ import annotations

import math
import sys
import time
from collections import defaultdict
from collections.abc import Callable
from typing import Any, TextIO

from ray.tune import Callback

from amr_ray.results.schema import TRIALS


def summary_line(what: str, amr: list[float], base: list[float], failed: int) -> str:
    """One generation's console summary: AMR best and mean, baseline mean, AMR vs baseline."""
    if not amr and base and not failed:  # a baseline-only population (a grid cell)
        return f"== {what}: baseline mean {_mean(base):.1f} (n={len(base)})"
    line = (
        f"== {what}: AMR best {max(amr, default=math.nan):.1f} mean {_mean(amr):.1f} (n={len(amr)})"
    )
    if base:
        b = _mean(base)
        gain = (_mean(amr) - b) / abs(b) * 100 if b else math.nan
        line += f" | baseline mean {b:.1f} (n={len(base)}) | AMR vs baseline {gain:+.1f}%"
    if failed:
        line += f" | {failed} failed"
    return line


def stored_trials(results: str | None) -> list[Any]:
    """The trials already in the store (a resumed run counts them as done), as row tuples:
    the usable trials/ rows that `Results.trials()` gives, in its order. From the driver's
    resume scan when it left one, else from trials/ alone (one listing, one read per file):
    the counts need no episode row."""
    if not results:
        return []
    from amr_ray.results import integrity
    from amr_ray.results.catalogue import _run_name
    from amr_ray.results.query import _with_population

    scan = integrity.take(results, "progress") or integrity.StoreScan.read(results, [TRIALS])
    # Results: a row names its population (else the run's), a key read twice counts once
    rows = _with_population(scan.trials, _run_name(scan.store, scan.plan))
    df = rows.drop_columns(["filename"]).to_pandas().drop_duplicates("trial_id", keep="first")
    df = df.sort_values(
        ["generation", "arm", "member", "population", "trial_id"], kind="stable", na_position="last"
    )
    return list(df.itertuples(index=False))


def _fmt_s(s: float) -> str:
    if not math.isfinite(s):
        return "?"
    s = int(s)
    return f"{s // 3600}h{s // 60 % 60:02d}m" if s >= 3600 else f"{s // 60}m{s % 60:02d}s"


def _mean(xs: list[float]) -> float:
    return sum(xs) / len(xs) if xs else math.nan


def unstored_line(key: Any) -> str:
    """A trial that ended after the results storage filled up: the results callback (before
    the console in Tune's callback list) could not write it, so it is not counted done; the
    run is stopping (service/experiment.py prints why) and a resume runs it again."""
    return f"{key}: not stored, the results storage is full (--resume runs it again)"


class ConsoleProgress(Callback):
    """Counts trials by generation and arm from Tune's trial events."""

    def __init__(
        self,
        generations: int,
        per_generation: int,
        out: TextIO | None = None,
        results: str | None = None,
        halted: Callable[[], bool] | None = None,
    ) -> None:
        self.generations = generations
        self.per_generation = per_generation
        self.results = results  # on --resume, counts start from what is already written
        self._out = out
        self.halted = halted  # True once the results storage is full: see unstored_line
        self._reset()

    def _reset(self) -> None:
        self.t0 = time.monotonic()
        self.done: dict[int, dict[str, list[float]]] = defaultdict(lambda: defaultdict(list))
        self.failed: dict[int, int] = defaultdict(int)
        self.running = 0
        self.finished_here = 0  # trials finished by this driver process (for the ETA)

    def __getstate__(self) -> dict[str, Any]:
        # pickled with the Tuner for --resume: counters restart with the new driver
        keep = ("generations", "per_generation", "results")
        return {k: self.__dict__.get(k) for k in keep}

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.__dict__.update(state)
        self.results = state.get("results")
        self.halted = None
        self._out = None
        self._reset()

    def setup(self, **info: Any) -> None:
        for t in stored_trials(self.results):
            if t.status == "ok":
                self.done[int(t.generation)][t.arm].append(float(t.fitness))
            else:
                self.failed[int(t.generation)] += 1

    def _print(self, line: str) -> None:
        print(line, file=self._out or sys.stdout, flush=True)

    @staticmethod
    def _member(trial: Any) -> dict[str, Any]:
        return (trial.config or {}).get("member", {})

    def on_trial_complete(self, iteration: int, trials: list, trial: Any, **info: Any) -> None:
        res = trial.last_result or {}
        ok = res.get("status") == "ok" and math.isfinite(res.get("fitness", math.nan))
        self._finish(trials, trial, res.get("fitness") if ok else None, res.get("status", "error"))

    def on_trial_error(self, iteration: int, trials: list, trial: Any, **info: Any) -> None:
        self._finish(trials, trial, None, "error")

    def _finish(self, trials: list, trial: Any, fitness: float | None, status: str) -> None:
        # (on_trial_start is not called for trials that reuse an actor: count from the list)
        self.running = sum(1 for t in trials if t.status == "RUNNING" and t is not trial)
        m = self._member(trial)
        if self.halted is not None and self.halted():
            self._print(unstored_line(m.get("key", trial.trial_id)))
            return
        g, arm = int(m.get("generation", -1)), m.get("arm", "?")
        if fitness is None:
            self.failed[g] += 1
        else:
            self.done[g][arm].append(float(fitness))
        self.finished_here += 1
        n_done = sum(len(v) for v in self.done[g].values()) + self.failed[g]
        shown = f"{fitness:.1f}" if fitness is not None else status
        self._print(
            f"gen {g + 1}/{self.generations}  {m.get('key', trial.trial_id)} {shown:>9}  "
            f"[{n_done}/{self.per_generation} done, {self.running} running, "
            f"{self.failed[g]} failed]  elapsed {_fmt_s(time.monotonic() - self.t0)}"
            f"  ETA {self._eta(g, n_done)}"
        )
        if n_done == self.per_generation:
            self._print(self.generation_line(g))

    def _eta(self, g: int, n_done: int) -> str:
        # every trial written so far (also by earlier drivers, and the next generation's
        # baselines that ran ahead), at this driver's own pace
        written = sum(len(v) for d in self.done.values() for v in d.values())
        written += sum(self.failed.values())
        remaining = max(0, self.generations * self.per_generation - written)
        per_trial = (time.monotonic() - self.t0) / max(self.finished_here, 1)
        return _fmt_s(remaining * per_trial)

    def generation_line(self, g: int) -> str:
        done = self.done[g]
        return summary_line(f"generation {g + 1}/{self.generations}", done["amr"],
                            done["baseline"], self.failed[g])  # fmt: skip
