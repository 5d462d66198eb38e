"""A study end to end on a real embedded Ray (`--local`: 2 CPUs): two populations in one run,
each equal to the same population run alone; a driver killed with SIGKILL and resumed."""

from __future__ import annotations

import hashlib
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from tests._service import (
    TINY,
    count_files,
    faults,
    hold_rule,
    ray_tmpdir,
    rendezvous,
    run_amr,
    sigkill,
    smoke_run,
    start_amr,
    table,
    wait_held,
)

pytestmark = pytest.mark.e2e

# TINY: 2 generations x (3 AMR + 1 baseline) x 6 episodes; two populations, two envs
POPULATIONS = {"r1": ("Reacher-v5", 1), "p2": ("Pendulum-v1", 2)}
STUDY = "populations=[{name: r1, env: Reacher-v5, seed: 1}, {name: p2, env: Pendulum-v1, seed: 2}]"
G, P, B = 2, 3, 1
SAME = ["seed", "genome", "parent_ids", "mutated_genes", "env_id", "arm", "member", "generation"]


def strip(key: str) -> str:
    return key.split(".", 1)[1]


def check_study(trials: pd.DataFrame, episodes: pd.DataFrame) -> None:
    """Every trial of every population exactly once, with its episodes once."""
    assert trials.trial_id.is_unique and len(trials) == len(POPULATIONS) * G * (P + B)
    for pop in POPULATIONS:
        sub = trials[trials.population == pop]
        assert len(sub) == G * (P + B) and sub.trial_id.str.startswith(f"{pop}.").all()
        assert set(sub.env_id) == {POPULATIONS[pop][0]}
    assert (trials.status == "ok").all()
    assert not episodes.duplicated(["trial_id", "episode"]).any()
    assert set(episodes.groupby("trial_id").size()) == {6}
    sums = episodes.groupby("trial_id")["return"].sum()
    np.testing.assert_allclose(trials.set_index("trial_id").fitness, sums[trials.trial_id],
                               rtol=1e-9)  # fmt: skip


def as_alone(trials: pd.DataFrame, pop: str) -> pd.DataFrame:
    """One population's rows named as the population alone would name them."""
    sub = trials[trials.population == pop].copy()
    sub["trial_id"] = sub.trial_id.map(strip)
    sub["parent_ids"] = sub.parent_ids.map(lambda ps: [strip(p) for p in ps])
    return sub.set_index("trial_id").sort_index()


def assert_same_population(got: pd.DataFrame, alone: pd.DataFrame) -> None:
    assert list(got.index) == list(alone.index)
    for col in SAME:
        a = got[col].map(lambda v: None if v is None else list(v) if hasattr(v, "__len__")
                         and not isinstance(v, str) else v)  # fmt: skip
        b = alone[col].map(lambda v: None if v is None else list(v) if hasattr(v, "__len__")
                           and not isinstance(v, str) else v)  # fmt: skip
        assert a.tolist() == b.tolist(), col
    # the same agents learned the same: identical fitness (deterministic learner and envs)
    np.testing.assert_allclose(got.fitness, alone.fitness, rtol=1e-12)


@pytest.fixture(scope="module")
def alone(tmp_path_factory) -> dict[str, pd.DataFrame]:
    """Each population run alone, as a plain single-population run with its env and seed."""
    out = {}
    for pop, (env, seed) in POPULATIONS.items():
        storage = tmp_path_factory.mktemp(f"alone-{pop}")
        with ray_tmpdir() as tmp:
            p = run_amr(*smoke_run(storage, pop, [*TINY, f"env={env}", f"seed={seed}"]), tmp=tmp)
        assert p.returncode == 0, p.stdout + p.stderr
        out[pop] = table(storage / pop / "results", "trials").set_index("trial_id").sort_index()
        assert len(out[pop]) == G * (P + B)
    return out


@pytest.fixture(scope="module")
def clean_study(tmp_path_factory) -> tuple[Path, str]:
    """The study run uninterrupted: its results dir and console output."""
    storage = tmp_path_factory.mktemp("study")
    # the populations must run side by side: a rendezvous holds a trial of each until the
    # other is running too, so the overlap the test checks does not race the clock
    meet = rendezvous(
        tmp_path_factory.mktemp("meet"),
        "population: r1, generation: 0, member: 0",
        "population: p2, generation: 0, member: 0",
    )
    with ray_tmpdir() as tmp:
        p = run_amr(*smoke_run(storage, "study", [*TINY, STUDY, faults(*meet)]), tmp=tmp)
    assert p.returncode == 0, p.stdout + p.stderr
    return storage / "study" / "results", p.stdout


def test_study_of_two_populations_equals_them_run_alone(clean_study, alone) -> None:
    results, stdout = clean_study
    assert "starting study 'study': 2 populations, 16 trials" in stdout
    assert "== r1 generation 2/2" in stdout and "== p2 generation 2/2" in stdout
    trials, episodes = table(results, "trials"), table(results, "episodes")
    check_study(trials, episodes)
    for pop in POPULATIONS:
        assert_same_population(as_alone(trials, pop), alone[pop])
        markers = sorted(p.name for p in (results / "generations" / f"population={pop}").iterdir())
        assert markers == ["generation=0.json", "generation=1.json"]
    # the populations ran side by side: some trial of one overlaps some trial of the other
    r1, p2 = trials[trials.population == "r1"], trials[trials.population == "p2"]
    overlap = max(
        min(a.ended_at, b.ended_at) - max(a.started_at, b.started_at)
        for a in r1.itertuples()
        for b in p2.itertuples()
    )
    assert overlap > 0
    # the report reads it per population and across
    rep = run_amr("report", str(results), tmp=str(results))
    assert rep.returncode == 0, rep.stderr
    assert "population r1 of study study" in rep.stdout and "across populations" in rep.stdout


def _digests(results: Path) -> dict[str, str]:
    return {
        p.relative_to(results).as_posix(): hashlib.sha256(p.read_bytes()).hexdigest()
        for t in ("trials", "episodes")
        for p in (results / t).glob("generation=*/*.parquet")
    }


def test_study_driver_sigkill_then_resume_loses_and_duplicates_nothing(tmp_path, clean_study):
    """p2.g000-amr-02 is held at episode 3 (a deterministic hold: the trial waits for a file):
    p2 waits at its generation-0 barrier while r1 runs to its end on the other CPU, and p2's
    next baseline runs ahead. Once that state is reached (12 trials written, one held), the
    driver is killed with SIGKILL and the run resumed."""
    release = tmp_path / "release"
    hold = faults(hold_rule(release, "population: p2, generation: 0, member: 2", at_episode=3))
    args = smoke_run(tmp_path, "killed", [*TINY, STUDY])
    results = tmp_path / "killed" / "results"
    log = tmp_path / "first.log"
    with ray_tmpdir() as tmp:
        driver = start_amr(*args, "--set", hold, tmp=tmp, log=log)
        wait_held(release, driver, log, "p2.g000-amr-02 held, 12 trials written",
                  written=lambda: count_files(results, "trials") == 12)  # fmt: skip
        written = table(results, "trials")
        assert sorted(written.trial_id) == sorted(
            [f"r1.g00{g}-{a}" for g in (0, 1) for a in ("amr-00", "amr-01", "amr-02",
             "baseline-00")]
            + ["p2.g000-amr-00", "p2.g000-amr-01", "p2.g000-baseline-00", "p2.g001-baseline-00"]
        )  # fmt: skip
        before = _digests(results)
        sigkill(driver)
        release.write_text("go")
        p = run_amr(*args, "--set", hold, "--resume", tmp=tmp)
    assert p.returncode == 0, p.stdout + p.stderr
    assert "resuming study 'killed'" in p.stdout and "12 already in the store" in p.stdout
    assert "== p2 generation 2/2" in p.stdout and "[5/4" not in p.stdout
    trials, episodes = table(results, "trials"), table(results, "episodes")
    check_study(trials, episodes)
    after = _digests(results)
    assert {k: after.get(k) for k in before} == before, "files rewritten by the resume"
    got = trials.set_index("trial_id").sort_index()
    assert got.loc["p2.g000-amr-02", "resumed_from_episode"] == 3
    ref = table(clean_study[0], "trials").set_index("trial_id").sort_index()
    assert list(got.index) == list(ref.index)
    np.testing.assert_allclose(got.fitness, ref.fitness, rtol=1e-12)
    assert got.parent_ids.map(list).tolist() == ref.parent_ids.map(list).tolist()
    assert got.seed.tolist() == ref.seed.tolist()
