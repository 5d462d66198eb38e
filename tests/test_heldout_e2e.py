"""GA replicates with their held-out stage as one command (issue 16), end to end on a real
embedded Ray (`--local`: 2 CPUs): a study of 2 GA seeds with `heldout:` runs the GA, then
each replicate's `amr-ray evaluate`, then the across-replicates summary; every arm of every
replicate is recorded exactly once, also after a SIGKILL of the driver in the middle of the
second replicate's held-out run and a `--resume`."""

from __future__ import annotations

import hashlib
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import yaml

from tests._service import (
    count_files,
    ray_tmpdir,
    run_amr,
    sigkill,
    start_amr,
    table,
    wait_held,
)

pytestmark = pytest.mark.e2e

G, P, B = 2, 3, 1  # per replicate: 2 generations x (3 AMR + 1 baseline)
K, N, SHIFTS, M = 2, 2, (-1.0, 1.0), 1  # held out: top 2 x 2 seeds; a sweep of 2 on 1 seed
POPS = ("s1", "s2")
# per replicate: K*N amr + N baseline + N random + K*N shift + V*M sweep + N best shift
ARMS = {"amr": K * N, "baseline": N, "random": N, "shift": K * N, "sweep": len(SHIFTS) * M,
        "bestshift": N}  # fmt: skip
EVAL_TRIALS = sum(ARMS.values())
CONFIG = {
    "name": "hs",
    "env": "Pendulum-v1",
    "ga": {"generations": G, "population": P, "parents": 2, "baseline_per_generation": B},
    "agent": {"episodes": 6, "learning_starts": 100, "eval_episodes": 1},
    "ray": {"checkpoint_s": 0},
    "controls": {"shifts": list(SHIFTS), "selection_seeds": M},
    "heldout": {"top": K, "seeds": N},
    "populations": [{"name": "s1", "seed": 1}, {"name": "s2", "seed": 2}],
}


def _config(tmp_path: Path, **extra) -> Path:
    path = tmp_path / "hs.yaml"
    data = {**CONFIG, **extra}
    path.write_text(yaml.safe_dump(data))
    return path


def check_recorded_once(storage: Path) -> dict[str, pd.DataFrame]:
    """The GA's trials once each, and per replicate its evaluate run with every arm's trials
    exactly once, of that replicate's genomes, on fresh seeds; the evaluate runs' trials."""
    ga = table(storage / "hs" / "results", "trials")
    assert ga.trial_id.is_unique and len(ga) == len(POPS) * G * (P + B)
    assert (ga.status == "ok").all()
    out = {}
    for pop in POPS:
        ev = table(storage / f"hs-{pop}-eval" / "results", "trials")
        assert ev.trial_id.is_unique and len(ev) == EVAL_TRIALS, ev.trial_id.tolist()
        assert ev.arm.value_counts().to_dict() == ARMS
        assert (ev.status == "ok").all()
        own = ga[ga.population == pop]
        # the genomes are this replicate's (its last generation's), the seeds not its own
        sources = set(ev.source_trial_id.dropna())
        assert len(sources) == K and sources <= set(own[own.generation == G - 1].trial_id)
        assert not set(ev.seed) & set(own.seed)
        episodes = table(storage / f"hs-{pop}-eval" / "results", "episodes")
        assert not episodes.duplicated(["trial_id", "episode"]).any()
        assert set(episodes.groupby("trial_id").size()) == {6}
        out[pop] = ev.set_index("trial_id").sort_index()
    return out


@pytest.fixture(scope="module")
def clean(tmp_path_factory) -> tuple[Path, str]:
    """The study with its held-out stage, uninterrupted: its storage root and console."""
    storage = tmp_path_factory.mktemp("heldout")
    with ray_tmpdir() as tmp:
        p = run_amr("run", str(_config(storage)), "--local", "--storage", str(storage), tmp=tmp)
    assert p.returncode == 0, p.stdout + p.stderr
    return storage, p.stdout


def test_one_run_does_the_ga_and_every_replicates_heldout_stage(clean) -> None:
    storage, stdout = clean
    assert "then held out: top 2 genomes x 2 fresh seeds per population" in stdout
    assert "held-out stage of s1: hs-s1-eval (new)" in stdout
    assert "held-out stage of s2: hs-s2-eval (new)" in stdout
    check_recorded_once(storage)
    # the driver ends with the across-replicates summary, against both controls
    assert "held out across GA replicates: run hs" in stdout
    assert "learning score, AMR - baseline: per replicate (genomes x seeds) s1" in stdout
    assert "AMR - best shift" in stdout and "IQM over 2" in stdout
    # the report of the storage root prints the same summary
    rep = run_amr("report", str(storage), tmp=str(storage))
    assert rep.returncode == 0, rep.stderr
    assert "== held out across GA replicates: run hs" in rep.stdout
    assert "s1: hs-s1-eval (complete)" in rep.stdout and "s2: hs-s2-eval (complete)" in rep.stdout
    # ... and each replicate's own held-out table in its population's block (a study's
    # populations share its run id: the evaluate run's source names the population)
    at = [
        rep.stdout.index(x)
        for x in (
            "population s1 of study hs",
            "this run: run hs-s1-eval",
            "population s2 of study hs",
            "this run: run hs-s2-eval",
        )
    ]
    assert at == sorted(at) and rep.stdout.count("held-out evaluation of this run") == 2
    # a resume of the finished run runs nothing
    with ray_tmpdir() as tmp:
        again = run_amr("run", str(_config(storage)), "--local", "--storage", str(storage),
                        "--resume", tmp=tmp)  # fmt: skip
    assert again.returncode == 0, again.stdout + again.stderr
    assert "the GA of 'hs' is complete in the store (16 trials)" in again.stdout
    assert "hs-s2-eval is complete in the store" in again.stdout
    check_recorded_once(storage)


def _digests(storage: Path) -> dict[str, str]:
    return {
        p.relative_to(storage).as_posix(): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in storage.glob("*/results/*/generation=*/*.parquet")
    }


def test_sigkill_in_the_heldout_stage_then_resume_records_every_arm_once(tmp_path, clean):
    """s2's held-out AMR member 1 is held at episode 3 (a deterministic hold: it waits for a
    file). Once every other trial of that evaluate run is written (s1's is complete by then:
    the replicates' held-out runs go in config order), the driver is SIGKILLed; the resume
    skips the GA and s1's held-out run and runs s2's held member alone."""
    release = tmp_path / "release"
    rule = {"population": "s2", "generation": 0, "member": 1, "at_episode": 3,
            "hold_until": str(release)}  # fmt: skip
    config = _config(tmp_path, heldout={"top": K, "seeds": N, "faults": [rule]})
    args = ["run", str(config), "--local", "--storage", str(tmp_path)]
    s2 = tmp_path / "hs-s2-eval" / "results"
    log = tmp_path / "first.log"
    with ray_tmpdir() as tmp:
        driver = start_amr(*args, tmp=tmp, log=log)
        wait_held(release, driver, log, "s2's held-out amr member 1 held, the rest written",
                  written=lambda: count_files(s2, "trials") == EVAL_TRIALS - 1,
                  timeout_s=600)  # fmt: skip
        assert count_files(tmp_path / "hs-s1-eval" / "results", "trials") == EVAL_TRIALS
        before = _digests(tmp_path)
        sigkill(driver)
        # the hold is a test's fault rule: free to drop on resume, like `faults`
        p = run_amr(*args, "--resume", "--set", "heldout.faults=[]", tmp=tmp)
    assert p.returncode == 0, p.stdout + p.stderr
    assert "the GA of 'hs' is complete in the store" in p.stdout
    assert "hs-s1-eval is complete in the store" in p.stdout
    assert "held-out stage of s2: hs-s2-eval (partial)" in p.stdout
    assert f"{EVAL_TRIALS - 1} already in the store" in p.stdout
    got = check_recorded_once(tmp_path)
    after = _digests(tmp_path)
    assert {k: after.get(k) for k in before} == before, "files rewritten by the resume"
    assert got["s2"].loc["g000-amr-01", "resumed_from_episode"] == 3
    # the same agents learned the same as in the uninterrupted run
    ref = check_recorded_once(clean[0])
    for pop in POPS:
        assert list(got[pop].index) == list(ref[pop].index)
        assert got[pop].seed.tolist() == ref[pop].seed.tolist()
        np.testing.assert_allclose(got[pop].fitness, ref[pop].fitness, rtol=1e-12)
    assert "held out across GA replicates: run hs" in p.stdout


def test_the_affine_search_runs_and_is_held_out_like_the_amr(tmp_path):
    """`amr.kind: affine` (the compute-matched search baseline) through Tune: the GA evolves
    2 genes, its held-out stage re-runs them with the same controls, the report reads both."""
    config = _config(tmp_path, name="aff", amr={"kind": "affine"}, populations=[],
                     controls={})  # fmt: skip
    with ray_tmpdir() as tmp:
        p = run_amr("run", str(config), "--local", "--storage", str(tmp_path), tmp=tmp)
    assert p.returncode == 0, p.stdout + p.stderr
    ga = table(tmp_path / "aff" / "results", "trials")
    assert len(ga) == G * (P + B) and (ga.status == "ok").all()
    assert {len(g) for g in ga[ga.arm == "amr"].genome} == {2}
    ev = table(tmp_path / "aff-eval" / "results", "trials")
    arms = {"amr": K * N, "baseline": N, "random": N, "shift": K * N}
    assert ev.trial_id.is_unique and ev.arm.value_counts().to_dict() == arms
    assert (ev.status == "ok").all()
    assert {len(g) for g in ev[ev.arm.isin(["amr", "random"])].genome} == {2}
    # the held-out AMR arm ran the source genomes' (c, k): r' = (1 + k) r + c, on its steps
    src = ga.set_index("trial_id").genome
    for row in ev[ev.arm == "amr"].itertuples():
        c, k = src[row.source_trial_id]
        assert row.augmented_fitness == pytest.approx((1 + k) * row.fitness + c * row.env_steps)
    assert "held out across GA replicates: run aff" in p.stdout
    rep = run_amr("report", str(tmp_path), tmp=str(tmp_path))
    assert rep.returncode == 0, rep.stderr
    assert "aff: aff-eval (complete)" in rep.stdout
