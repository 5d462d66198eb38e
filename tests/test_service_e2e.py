"""`amr-ray run` end to end on a real embedded Ray (`--local`: ray.init(num_cpus=2)).

The smoke experiment's results; a driver killed with SIGKILL mid-generation and resumed;
injected trial crashes that are retried, and one that keeps crashing recorded as an error.
"""

from __future__ import annotations

import json
import signal
import time
from pathlib import Path

import numpy as np
import pytest

from tests._service import (
    SMOKE,
    TINY,
    check_complete,
    count_files,
    faults,
    hold_rule,
    ray_tmpdir,
    reap_session,
    rendezvous,
    run_amr,
    sets,
    sigkill,
    smoke_run,
    start_amr,
    table,
    wait_held,
)

pytestmark = pytest.mark.e2e


def test_smoke_experiment(tmp_path):
    t0 = time.monotonic()
    # after a generation barrier, two of the generation's trials must run side by side: a
    # rendezvous holds each until the other is running too, so the overlap checked below
    # does not depend on how long a trial takes on this machine
    meet = [
        rule
        for g in (1, 2)
        for rule in rendezvous(
            tmp_path / f"meet-g{g}", f"generation: {g}, member: 0", f"generation: {g}, member: 1"
        )
    ]
    with ray_tmpdir() as tmp:
        p = run_amr("run", str(SMOKE), "--local", "--storage", str(tmp_path),
                    *sets([faults(*meet)]), tmp=tmp)  # fmt: skip
    wall = time.monotonic() - t0
    assert p.returncode == 0, p.stdout + p.stderr
    # a person can follow it: generation lines, AMR vs baseline, no Tune tables
    assert "== generation 3/3" in p.stdout and "AMR vs baseline" in p.stdout
    assert "Trial status" not in p.stdout and "+----" not in p.stdout
    trials, episodes = check_complete(tmp_path / "smoke" / "results", 3, 4, 2)
    assert (trials.status == "ok").all()
    assert set(episodes.groupby("trial_id").size()) == {20}
    assert (trials.env_id == "Reacher-v5").all() and (trials.episodes == 20).all()
    # after a generation barrier, trials still run side by side on the 2 CPUs (the next
    # generation's baselines go out before the barrier, so Tune keeps its actors busy)
    for g in (1, 2):
        sub = trials[trials.generation == g].sort_values("started_at")
        overlaps = [
            min(a.ended_at, b.ended_at) - max(a.started_at, b.started_at)
            for i, a in enumerate(sub.itertuples())
            for b in list(sub.itertuples())[i + 1 :]
        ]
        assert max(overlaps) > 0, f"generation {g} ran one trial at a time"
    # noise-free evaluation (default eval_every 20: one point after the last episode, 5
    # episodes on the run's shared seeds) and the final actor travel to the store
    evals = table(tmp_path / "smoke" / "results", "evaluations")
    assert set(evals.groupby("trial_id").size()[trials.trial_id]) == {5}
    assert (evals.after_episode == 20).all() and evals.groupby("trial_id").env_seed.apply(
        tuple
    ).nunique() == 1
    assert trials.eval_final.notna().all() and (trials.population == "smoke").all()
    agents = table(tmp_path / "smoke" / "results", "agents")
    assert sorted(agents.trial_id) == sorted(trials.trial_id) and agents.actor.notna().all()
    print(f"smoke wall time {wall:.1f}s")


def _held_run(tmp_path: Path, tmp: str, name: str) -> tuple[list[str], Path, Path, object]:
    """Start the tiny run with g001-amr-01 held at episode 3; return once it is held and
    every other trial that can finish before it has been written (4 of generation 0, and
    g001-amr-00, g001-amr-02, g001-baseline-00)."""
    release = tmp_path / "release"
    args = smoke_run(tmp_path, name, TINY)
    results = tmp_path / name / "results"
    log = tmp_path / "first.log"
    hold = faults(hold_rule(release, "generation: 1, member: 1", at_episode=3))
    driver = start_amr(*args, "--set", hold, tmp=tmp, log=log)
    wait_held(release, driver, log, "g001-amr-01 held, 7 trials written",
              written=lambda: count_files(results, "trials") == 7)  # fmt: skip
    return args, results, release, driver


def test_driver_sigkill_then_resume_loses_and_duplicates_nothing(tmp_path, tiny_clean):
    with ray_tmpdir() as tmp:
        args, results, release, driver = _held_run(tmp_path, tmp, "killed")
        sigkill(driver)
        # and Tune's state wedged as by a kill mid-write: every state file emptied
        exp = tmp_path / "killed"
        wiped = [p for p in exp.iterdir() if p.is_file() and not p.name.startswith(".")]
        assert any(p.name.startswith("experiment_state") for p in wiped)
        for p in wiped:
            p.write_bytes(b"")
        release.write_text("go")
        p = run_amr(*args, "--resume", tmp=tmp)
    assert p.returncode == 0, p.stdout + p.stderr
    assert "resuming" in p.stdout and "7 already in the store" in p.stdout
    # the console counts the trials written before the kill: generation 2 completes on screen
    assert "== generation 2/2" in p.stdout and "[4/4 done" in p.stdout
    assert "[5/4" not in p.stdout
    trials, _ = check_complete(results, 2, 3, 1)
    # deterministic GA + the held trial continued from its own checkpoint: the same run as
    # an uninterrupted one
    got = trials.set_index("trial_id")
    assert (got.status == "ok").all()
    assert got.loc["g001-amr-01", "resumed_from_episode"] == 3
    np.testing.assert_allclose(got.fitness[tiny_clean.index], tiny_clean.fitness, rtol=1e-12)
    assert (
        got.parent_ids[tiny_clean.index].map(list).tolist()
        == tiny_clean.parent_ids.map(list).tolist()
    )
    assert not list((tmp_path / "killed" / "checkpoints").glob("*.ckpt"))  # cleaned up


def test_sigterm_stops_cleanly_and_resume_finishes(tmp_path, tiny_clean):
    with ray_tmpdir() as tmp:
        args, results, release, driver = _held_run(tmp_path, tmp, "termed")
        driver.send_signal(signal.SIGTERM)  # while g001-amr-01 is held: it cannot finish
        code = driver.wait(timeout=120)
        reap_session(driver.pid)
        release.write_text("go")
        status = json.loads((results / "status.json").read_text())
        p = run_amr(*args, "--resume", tmp=tmp)
    assert code == 143, (tmp_path / "first.log").read_text()
    assert status["state"] == "stopped"
    assert p.returncode == 0, p.stdout + p.stderr
    trials, _ = check_complete(results, 2, 3, 1)
    got = trials.set_index("trial_id")
    np.testing.assert_allclose(got.fitness[tiny_clean.index], tiny_clean.fitness, rtol=1e-12)


def test_deleted_trial_file_is_detected_and_run_again(tmp_path, tiny_clean):
    args = smoke_run(tmp_path, "holey", TINY)
    results = tmp_path / "holey" / "results"
    with ray_tmpdir() as tmp:
        p = run_amr(*args, tmp=tmp)
        assert p.returncode == 0, p.stdout + p.stderr
        lost = results / "trials" / "generation=0" / "g000-amr-02.parquet"
        lost.unlink()
        again = run_amr(*args, "--resume", tmp=tmp)
        fresh = run_amr(*args, tmp=tmp)  # a new run over a store with results: refused
    assert again.returncode == 0, again.stdout + again.stderr
    assert "7 already in the store" in again.stdout
    assert "g000-amr-02" in again.stdout and "g001" not in again.stdout.split("results ->")[1]
    trials, _ = check_complete(results, 2, 3, 1)
    got = trials.set_index("trial_id")
    np.testing.assert_allclose(got.fitness[tiny_clean.index], tiny_clean.fitness, rtol=1e-12)
    assert fresh.returncode == 2 and "pass --resume" in fresh.stderr
    assert len(fresh.stderr.strip().splitlines()) == 1

    # more generations for the finished run: the evolution goes on from the store
    with ray_tmpdir() as tmp:
        more = run_amr(*args, "--resume", "--set", "ga.generations=3", tmp=tmp)
    assert more.returncode == 0, more.stdout + more.stderr
    assert "== generation 3/3" in more.stdout and "[4/4 done" in more.stdout
    trials3, _ = check_complete(results, 3, 3, 1)
    before = got.loc[tiny_clean.index]
    after = trials3.set_index("trial_id").loc[tiny_clean.index]
    assert (after.tune_trial_id == before.tune_trial_id).all()  # not rewritten
    assert json.loads((results / "run.json").read_text())["generations"] == 3


def test_crashing_trials_are_retried_or_recorded_as_errors(tmp_path, tiny_clean):
    rules = (
        "faults=[{generation: 0, member: 1, at_episode: 3, times: 1},"
        " {generation: 0, member: 2, at_episode: 1, times: 99}]"
    )
    with ray_tmpdir() as tmp:
        p = run_amr(*smoke_run(tmp_path, "faulty", [*TINY, "ray.max_failures=2", rules]),
                    tmp=tmp)  # fmt: skip
    assert p.returncode == 0, p.stdout + p.stderr
    trials, _ = check_complete(tmp_path / "faulty" / "results", 2, 3, 1)
    t = trials.set_index("trial_id")
    # crashed once at episode 3, resumed from its episode-2 checkpoint: same result as clean
    assert t.loc["g000-amr-01", "status"] == "ok"
    assert t.loc["g000-amr-01", "num_failures"] == 1
    assert t.loc["g000-amr-01", "resumed_from_episode"] == 3
    assert t.loc["g000-amr-01", "fitness"] == pytest.approx(
        tiny_clean.loc["g000-amr-01", "fitness"], rel=1e-12
    )
    # crashed on every attempt: an error row, never a parent, and the GA went on
    assert t.loc["g000-amr-02", "status"] == "error"
    assert "injected fault" in t.loc["g000-amr-02", "error"]
    assert np.isnan(t.loc["g000-amr-02", "fitness"])
    gen1 = trials[(trials.generation == 1) & (trials.arm == "amr")]
    assert len(gen1) == 3 and (gen1.status == "ok").all()
    assert not any("g000-amr-02" in list(p) for p in gen1.parent_ids)
    assert "1 failed" in p.stdout
