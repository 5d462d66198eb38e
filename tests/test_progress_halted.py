"""The console never shows a trial as done that the results storage did not take: once the
results callback (before the console in Tune's callback list) has found the storage full,
a trial that ends is printed as not stored and not counted (it runs again on --resume).
The run's own stop on a full disk, end to end: tests/test_storage_full_e2e.py."""

from __future__ import annotations

import io
import pickle
from types import SimpleNamespace

import pytest

from amr_ray.service.progress import ConsoleProgress, unstored_line
from amr_ray.service.study_progress import StudyProgress


def _trial(key: str, generation: int = 0, arm: str = "amr", population: str = "p") -> object:
    member = {"key": key, "generation": generation, "arm": arm, "population": population}
    return SimpleNamespace(
        config={"member": member},
        last_result={"status": "ok", "fitness": 1.5, "trial_done": True},
        trial_id=f"t-{key}",
        status="TERMINATED",
    )


@pytest.mark.parametrize("kind", ["single", "study"])
def test_a_trial_ending_after_the_storage_filled_is_not_counted_done(kind):
    full = [False]
    out = io.StringIO()
    if kind == "single":
        console = ConsoleProgress(2, 2, out=out, halted=lambda: full[0])
    else:
        console = StudyProgress({"p": (2, 2)}, out=out, halted=lambda: full[0])
    first, second = _trial("g000-amr-00"), _trial("g000-baseline-00", arm="baseline")
    console.on_trial_complete(0, [first, second], first)
    full[0] = True  # the results callback could not write the next one
    console.on_trial_complete(0, [first, second], second)
    lines = out.getvalue().splitlines()
    assert "g000-amr-00" in lines[0] and "1/2 done" in lines[0]
    assert lines[1] == unstored_line("g000-baseline-00")
    assert len(lines) == 2  # no generation line: the generation is not complete
    done = console.done[0] if kind == "single" else console.done[("p", 0)]
    assert dict(done) == {"amr": [1.5]}


def test_a_console_pickled_for_resume_forgets_the_runs_full_storage():
    console = ConsoleProgress(2, 2, halted=lambda: True)
    again = pickle.loads(pickle.dumps(console))  # Tune pickles callbacks with the Tuner
    assert again.halted is None
    study = pickle.loads(pickle.dumps(StudyProgress({"p": (1, 1)}, halted=lambda: True)))
    assert study.halted is None
