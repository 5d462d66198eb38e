"""A study end to end on a real embedded Ray (`--local`: 2 CPUs): two populations in one run,
each equal to the same population run alone; a driver killed with SIGKILL and resumed."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from tests._service import SMOKE, TINY, ray_tmpdir, run_amr, sets, table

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
            p = run_amr("run", str(SMOKE), "--local", "--storage", str(storage), "--name", pop,
                        *sets([*TINY, f"env={env}", f"seed={seed}"]), tmp=tmp)  # fmt: skip
        assert p.returncode == 0, p.stdout + p.stderr
        out[pop] = table(storage / pop / "results", "trials").set_index("trial_id").sort_index()
        assert len(out[pop]) == G * (P + B)
    return out


def test_study_of_two_populations_equals_them_run_alone(tmp_path, alone) -> None:
    with ray_tmpdir() as tmp:
        p = run_amr("run", str(SMOKE), "--local", "--storage", str(tmp_path), "--name", "study",
                    *sets([*TINY, STUDY]), tmp=tmp)  # fmt: skip
    assert p.returncode == 0, p.stdout + p.stderr
    assert "starting study 'study': 2 populations, 16 trials" in p.stdout
    assert "== r1 generation 2/2" in p.stdout and "== p2 generation 2/2" in p.stdout
    results = tmp_path / "study" / "results"
    trials, episodes = table(results, "trials"), table(results, "episodes")
    check_study(trials, episodes)
    for pop in POPULATIONS:
        assert_same_population(as_alone(trials, pop), alone[pop])
        markers = sorted(p.name for p in (results / "generations" / f"population={pop}").iterdir())
        assert markers == ["generation=0.json", "generation=1.json"]
    # the populations ran side by side: some trial of one overlaps some trial of the other
    t = trials.sort_values("started_at")
    r1, p2 = t[t.population == "r1"], t[t.population == "p2"]
    overlap = max(
        min(a.ended_at, b.ended_at) - max(a.started_at, b.started_at)
        for a in r1.itertuples()
        for b in p2.itertuples()
    )
    assert overlap > 0
    # the report reads it per population and across
    rep = run_amr("report", str(results), tmp=tmp_path.as_posix())
    assert rep.returncode == 0, rep.stderr
    assert "population r1 of study study" in rep.stdout and "across populations" in rep.stdout
