"""Chaos (issue 10): one small experiment is interrupted at seeded points, each exact (a
deterministic hold, never a timing), and `--resume`d after each; at the end every trial is
there exactly once, the lineage is intact and every fitness equals the uninterrupted run's.

Rounds (the trials and episodes are drawn from `CHAOS_SEED`; `AMR_CHAOS_SEED` overrides it):
1. fresh run: trial A is held at an episode and its worker process SIGKILLed (Tune retries
   it from its checkpoint); trial B is held, and the whole driver process tree is SIGKILLed;
   Tune's own state files are then emptied, as a kill while Tune rewrites them leaves them;
2. `--resume`: the driver is SIGKILLed (whole tree) in the middle of writing B's trial file
   (`AMR_RAY_HOLD_WRITE`: after the temp file is written, before it becomes visible);
3. `--resume`: trial C of generation 1 is held and the whole tree SIGKILLed;
4. `--resume` to the end.
Bounded: every wait has a deadline and every process is one this test started.
"""

from __future__ import annotations

import contextlib
import os
import random
from pathlib import Path

import numpy as np
import psutil
import pytest

from tests._service import (
    TINY,
    check_complete,
    count_files,
    faults,
    hold_rule,
    ray_tmpdir,
    reap_session,
    run_amr,
    smoke_run,
    start_amr,
    wait_held,
)

pytestmark = [pytest.mark.e2e, pytest.mark.slow]

CHAOS_SEED = int(os.environ.get("AMR_CHAOS_SEED", "20261214"))
EPISODES = 6  # TINY's agent.episodes


def _key(g: int, arm: str, j: int) -> str:
    return f"g{g:03d}-{arm}-{j:02d}"


def _rule(g: int, arm: str, j: int, episode: int, release: Path) -> str:
    return hold_rule(release, f"generation: {g}, member: {j}, arm: {arm}", episode)


def _kill_tree(driver) -> None:
    """SIGKILL the driver and every process below it at once, then reap its session."""
    try:
        root = psutil.Process(driver.pid)
        procs = [root, *root.children(recursive=True)]
    except psutil.NoSuchProcess:
        procs = []
    for p in procs:
        with contextlib.suppress(psutil.NoSuchProcess):
            p.kill()
    driver.wait(timeout=60)
    psutil.wait_procs(procs, timeout=60)
    reap_session(driver.pid)


def _descends_from(pid: int, ancestor: int) -> bool:
    try:
        return any(p.pid == ancestor for p in psutil.Process(pid).parents())
    except psutil.NoSuchProcess:
        return False


def _empty_tune_state(exp: Path) -> list[str]:
    """What a kill while Tune rewrites its state leaves: its files at 0 bytes."""
    wiped = [p for p in exp.iterdir() if p.is_file() and not p.name.startswith(".")]
    for p in wiped:
        p.write_bytes(b"")
    return sorted(p.name for p in wiped)


def test_chaos_kills_at_seeded_points_then_resume_equals_the_clean_run(tmp_path, tiny_clean):
    rng = random.Random(CHAOS_SEED)
    gen0 = [(0, "amr", j) for j in range(3)] + [(0, "baseline", 0)]
    gen1 = [(1, "amr", j) for j in range(3)] + [(1, "baseline", 0)]
    a, b = rng.sample(gen0, 2)
    c = rng.choice(gen1)
    ea, eb, ec = (rng.randint(1, EPISODES - 1) for _ in range(3))
    plan = (f"seed {CHAOS_SEED}: kill worker of {_key(*a)} at episode {ea}; kill tree with "
            f"{_key(*b)} held at episode {eb}; kill tree mid-write of {_key(*b)}'s trial file; "
            f"kill tree with {_key(*c)} held at episode {ec}")  # fmt: skip
    print(plan)

    name = "chaos"
    args = smoke_run(tmp_path, name, TINY)
    exp = tmp_path / name
    results = exp / "results"
    logs = []

    def log(i: int) -> Path:
        logs.append(tmp_path / f"round{i}.log")
        return logs[-1]

    with ray_tmpdir() as tmp:
        # -- round 1: a worker killed mid-trial, then the whole tree with B held -----------------
        ra, rb = tmp_path / "release-a", tmp_path / "release-b"
        rules = faults(_rule(*a, ea, ra), _rule(*b, eb, rb))
        driver = start_amr(*args, "--set", rules, tmp=tmp, log=log(1))
        try:
            wait_held(ra, driver, logs[-1], f"{_key(*a)} held")
            worker = int(Path(f"{ra}.reached").read_text())
            assert _descends_from(worker, driver.pid), "the held trial is not our worker"
            psutil.Process(worker).kill()
            ra.write_text("go")  # the retry passes the hold
            wait_held(rb, driver, logs[-1], f"{_key(*b)} held")
        finally:
            _kill_tree(driver)
        assert not (results / "trials" / "generation=0" / f"{_key(*b)}.parquet").exists()
        wiped = _empty_tune_state(exp)
        assert any(n.startswith("experiment_state") for n in wiped), wiped

        # -- round 2: killed in the middle of writing B's trial file ----------------------------
        rw = tmp_path / "release-write"
        hold = {
            "AMR_RAY_HOLD_WRITE": f"trials/generation={b[0]}/{_key(*b)}.parquet",
            "AMR_RAY_HOLD_WRITE_RELEASE": str(rw),
        }
        os.environ.update(hold)  # the driver inherits them (start_amr copies the environment)
        try:
            driver = start_amr(*args, "--resume", tmp=tmp, log=log(2))
        finally:
            for k in hold:
                del os.environ[k]
        try:
            wait_held(rw, driver, logs[-1], "B's trial file mid-write")
            assert int(Path(f"{rw}.reached").read_text()) == driver.pid  # the driver writes it
        finally:
            _kill_tree(driver)
        part = results / "trials" / f"generation={b[0]}"
        assert not (part / f"{_key(*b)}.parquet").exists()
        assert [p.name for p in part.glob(f".{_key(*b)}.parquet.tmp-*")], "no temp file left"
        _empty_tune_state(exp)

        # -- round 3: the whole tree killed with C (generation 1) held --------------------------
        rc = tmp_path / "release-c"
        driver = start_amr(*args, "--resume", "--set", faults(_rule(*c, ec, rc)), tmp=tmp,
                           log=log(3))  # fmt: skip
        try:
            wait_held(rc, driver, logs[-1], f"{_key(*c)} held")
        finally:
            _kill_tree(driver)
        written = count_files(results, "trials")
        assert 4 <= written < 8, written

        # -- round 4: to the end -----------------------------------------------------------------
        p = run_amr(*args, "--resume", tmp=tmp)
    history = "\n".join(f"--- {q.name}\n{q.read_text()[-3000:]}" for q in logs)
    assert p.returncode == 0, f"{plan}\n{history}\n--- final\n{p.stdout}{p.stderr}"
    assert f"{written} already in the store" in p.stdout

    trials, _ = check_complete(results, 2, 3, 1)  # each trial once, lineage, paired seeds
    got = trials.set_index("trial_id")
    assert (got.status == "ok").all(), got.status
    np.testing.assert_allclose(got.fitness[tiny_clean.index], tiny_clean.fitness, rtol=1e-12)
    assert (
        got.parent_ids[tiny_clean.index].map(list).tolist()
        == tiny_clean.parent_ids.map(list).tolist()
    ), plan
    # the killed worker's trial was retried (by Tune, in round 1) or re-issued (later)
    assert got.loc[_key(*a), "episodes"] == EPISODES
    print(f"chaos: {plan}; {written} trials in the store before the last resume")
