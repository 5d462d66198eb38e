"""`amr-ray evaluate` end to end on a real embedded Ray (`--local`), on the smoke run's
results: every (genome, arm, seed) row exactly once with the pairing intact; a driver
killed with SIGKILL while a trial is held, then `--resume`, gives the same rows; the report
renders the held-out section."""

from __future__ import annotations

import io
import json
from pathlib import Path

import numpy as np
import pytest

from amr_ray.views import report
from tests._service import (
    ROOT,
    SMOKE,
    count_files,
    faults,
    hold_rule,
    ray_tmpdir,
    run_amr,
    sets,
    sigkill,
    start_amr,
    table,
    wait_held,
)

pytestmark = pytest.mark.e2e

TOP, SEEDS = 2, 3
TRIALS = 2 * TOP * SEEDS + 2 * SEEDS  # amr + shift per genome and seed; baseline, random


@pytest.fixture(scope="module")
def evaluated(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The smoke run, then an uninterrupted `amr-ray evaluate` of it (storage root)."""
    storage = tmp_path_factory.mktemp("evaluate")
    with ray_tmpdir() as tmp:
        p = run_amr("run", str(SMOKE), "--local", "--storage", str(storage), tmp=tmp)
        assert p.returncode == 0, p.stdout + p.stderr
        p = run_amr("evaluate", str(storage / "smoke" / "results"), "--top", str(TOP),
                    "--seeds", str(SEEDS), "--local", tmp=tmp)  # fmt: skip
    assert p.returncode == 0, p.stdout + p.stderr
    assert "starting evaluation 'smoke-eval' of run 'smoke'" in p.stdout
    assert f"= {TRIALS} trials of 20 episodes" in p.stdout
    assert "1/1 generations complete" in p.stdout
    return storage


def check_rows(storage: Path, name: str) -> tuple:
    """Every (genome, arm, seed) exactly once; the pairing and the provenance intact."""
    src = table(storage / "smoke" / "results", "trials").set_index("trial_id")
    trials = table(storage / name / "results", "trials")
    manifest = json.loads((storage / name / "results" / "run.json").read_text())
    spec = manifest["config"]["evaluate"]["spec"]
    seeds = list(spec["seeds"])
    genomes = [g["trial_id"] for g in spec["genomes"]]
    assert len(trials) == TRIALS and trials.trial_id.is_unique
    assert (trials.status == "ok").all() and (trials.generation == 0).all()
    # the top-2 ok AMR genomes of the last complete generation (2) by score
    last = src[(src.generation == 2) & (src.arm == "amr")].sort_values("fitness", ascending=False)
    assert genomes == list(last.index[:TOP])
    # fresh seeds, none used by the source run
    assert len(set(seeds)) == SEEDS and not set(seeds) & set(src.seed)
    for arm in ("amr", "shift"):
        sub = trials[trials.arm == arm]
        got = sorted(zip(sub.source_trial_id, sub.seed, strict=True))
        assert got == sorted((g, s) for g in genomes for s in seeds)
    for arm in ("baseline", "random"):
        sub = trials[trials.arm == arm]
        assert sorted(sub.seed) == sorted(seeds) and sub.source_trial_id.isna().all()
    assert (trials.source_run_id == src.run_id.iloc[0]).all()
    assert (trials.population == name).all()
    for _, row in trials[trials.arm == "amr"].iterrows():
        assert list(row.genome) == list(src.loc[row.source_trial_id, "genome"])
    for _, row in trials[trials.arm == "shift"].iterrows():
        s = src.loc[row.source_trial_id]
        expected = (s.augmented_fitness - s.fitness) / s.env_steps
        assert row.reward_shift == pytest.approx(expected)
        assert not isinstance(row.genome, list | np.ndarray)  # plain DDPG + shift
    rand = trials[trials.arm == "random"]
    assert rand.genome.map(tuple).nunique() == SEEDS
    assert all(np.all(np.abs(np.asarray(g)) <= 1.0) for g in rand.genome)
    assert trials[trials.arm != "shift"].reward_shift.isna().all()
    # noise-free evaluations on the same env seeds for every arm (they pair too)
    evals = table(storage / name / "results", "evaluations")
    per_trial = evals.sort_values(["eval_index", "eval_episode"]).groupby("trial_id").env_seed
    assert sorted(per_trial.groups) == sorted(trials.trial_id)
    assert per_trial.apply(tuple).nunique() == 1
    return trials.set_index("trial_id"), manifest


def test_evaluate_writes_every_row_once_and_the_report_renders(evaluated: Path) -> None:
    trials, manifest = check_rows(evaluated, "smoke-eval")
    assert manifest["config"]["seed"] == 1  # the source's seed + 1: fresh evaluation seeds
    buf = io.StringIO()
    assert report.run_report(str(evaluated), None, "json", stdout=buf) == 0
    runs = {r["name"]: r for r in json.loads(buf.getvalue())["runs"]}
    h = runs["smoke-eval"]["heldout"]
    measures = runs["smoke-eval"]["measures"]
    assert measures == ["score", "eval_final", "eval_auc"]
    assert len(h["comparisons"]) == TOP * len(measures) * 4 + len(measures)
    assert all(c["n"] == SEEDS and c["too_small"] for c in h["comparisons"])  # 3 < 5 pairs
    amr_base = [c for c in h["comparisons"] if c["labels"]["contrast"] == "AMR - baseline"]
    c = next(x for x in amr_base if x["measure"] == "score" and x["labels"]["genome_rank"] == 0)
    g0 = h["genomes"][0]
    amr = trials[(trials.arm == "amr") & (trials.source_trial_id == g0)].set_index("seed")
    base = trials[trials.arm == "baseline"].set_index("seed")
    assert c["mean_diff"] == pytest.approx((amr.fitness - base.fitness[amr.index]).mean())
    assert [e["name"] for e in runs["smoke"]["heldout_runs"]] == ["smoke-eval"]

    buf = io.StringIO()
    assert report.run_report(str(evaluated), None, "text", stdout=buf) == 0
    text = buf.getvalue()
    src = text[text.index("\nrun smoke (") :]
    assert src.index("held-out evaluation of this run: run smoke-eval") < src.index(
        "in-run figures (selection-biased)"
    )
    assert "held-out evaluation (fresh seeds, not selection-biased): source run smoke" in text
    assert "AMR - random genome" in text and "shift - baseline" in text


def test_evaluate_survives_sigkill_and_resume(evaluated: Path, tmp_path: Path) -> None:
    clean = table(evaluated / "smoke-eval" / "results", "trials").set_index("trial_id")
    release = tmp_path / "release"
    hold = faults(hold_rule(release, "generation: 0, member: 1, arm: amr", at_episode=3))
    args = ["evaluate", str(evaluated / "smoke" / "results"), "--top", str(TOP), "--seeds",
            str(SEEDS), "--local", "--name", "killed", *sets(["ray.checkpoint_s=0", hold])]  # fmt: skip
    results = evaluated / "killed" / "results"
    log = tmp_path / "first.log"
    with ray_tmpdir() as tmp:
        driver = start_amr(*args, tmp=tmp, log=log)
        # g000-amr-01 held at episode 3; every other trial written
        wait_held(release, driver, log, "g000-amr-01 held, all others written",
                  written=lambda: count_files(results, "trials") == TRIALS - 1)  # fmt: skip
        sigkill(driver)
        assert count_files(results, "trials") == TRIALS - 1
        release.write_text("go")
        p = run_amr(*args, "--resume", tmp=tmp)
    assert p.returncode == 0, p.stdout + p.stderr
    assert "resuming evaluation 'killed'" in p.stdout
    assert f"{TRIALS - 1} already in the store" in p.stdout
    trials, _ = check_rows(evaluated, "killed")
    assert trials.loc["g000-amr-01", "resumed_from_episode"] == 3
    # the same plan and deterministic trials: the rows of the uninterrupted evaluation
    assert list(trials.seed[clean.index]) == list(clean.seed)
    np.testing.assert_allclose(trials.fitness[clean.index], clean.fitness, rtol=1e-12)
    np.testing.assert_allclose(trials.eval_final[clean.index], clean.eval_final, rtol=1e-12)


@pytest.mark.slow
def test_evaluate_as_a_ray_job(evaluated: Path, tmp_path: Path) -> None:
    """`ray job submit -- amr-ray evaluate ...` on a throwaway cluster (a head of 2 CPUs):
    it joins the cluster and writes its rows like a local run."""
    from tests._ray_cluster import RUNTIME_ENV, LocalCluster, running, short_root

    root = short_root(tmp_path / "rc", "rc")
    with running(LocalCluster(root, workers=0, num_cpus=2)) as cluster:
        cluster.submit(
            "amr-eval-job",
            ["amr-ray", "evaluate", str(evaluated / "smoke" / "results"), "--top", "1",
             "--seeds", "2", "--name", "jobeval"],
            working_dir=str(ROOT),
            runtime_env=str(RUNTIME_ENV),
        )  # fmt: skip
        status = cluster.wait_job("amr-eval-job", ("SUCCEEDED",), timeout=900)
        logs = cluster.job_logs("amr-eval-job")
        assert status == "SUCCEEDED", logs[-6000:]
    assert "Ray cluster at" in logs and "1/1 generations complete" in logs
    trials = table(evaluated / "jobeval" / "results", "trials")
    assert len(trials) == 2 * 1 * 2 + 2 * 2 and trials.trial_id.is_unique
    assert (trials.status == "ok").all() and trials.source_run_id.notna().all()
    clean = table(evaluated / "smoke-eval" / "results", "trials").set_index("trial_id")
    # the same evaluate seed: genome #0's AMR and baseline rows equal the local run's
    for key in ("g000-amr-00", "g000-amr-01", "g000-baseline-00", "g000-baseline-01"):
        row = trials.set_index("trial_id").loc[key]
        assert row.fitness == pytest.approx(clean.loc[key, "fitness"], rel=1e-12)


CONTROLS = ["--shifts=-1,1", "--selection-seeds", "2", "--affine", "--realised", "--freeze", "r"]
# top 1 x 2 seeds: amr, shift, affine, realised, freeze_r (2 each), baseline, random (2 each),
# a sweep of 2 shifts x 2 selection seeds and the best shift on the 2 seeds
CONTROL_ARMS = {"amr": 2, "shift": 2, "affine": 2, "realised": 2, "freeze_r": 2,
                "baseline": 2, "random": 2, "sweep": 4, "bestshift": 2}  # fmt: skip


def test_evaluate_with_every_control_survives_sigkill_and_resume(
    evaluated: Path, tmp_path: Path
) -> None:
    """The controls through Tune: the best shift's trials join once the sweep is done; a
    driver killed after they ran (one AMR trial held) resumes without re-running any."""
    release = tmp_path / "release"
    hold = faults(hold_rule(release, "generation: 0, member: 1, arm: amr", at_episode=3))
    total = sum(CONTROL_ARMS.values())
    args = ["evaluate", str(evaluated / "smoke" / "results"), "--top", "1", "--seeds", "2",
            *CONTROLS, "--local", "--name", "controls", *sets(["ray.checkpoint_s=0", hold])]  # fmt: skip
    results = evaluated / "controls" / "results"
    log = tmp_path / "first.log"
    with ray_tmpdir() as tmp:
        driver = start_amr(*args, tmp=tmp, log=log)
        wait_held(release, driver, log, "g000-amr-01 held, all others written",
                  written=lambda: count_files(results, "trials") == total - 1)  # fmt: skip
        sigkill(driver)
        release.write_text("go")
        p = run_amr(*args, "--resume", tmp=tmp)
    assert p.returncode == 0, p.stdout + p.stderr
    assert f"{total - 1} already in the store" in p.stdout
    assert "g000-bestshift" not in p.stdout and "g000-sweep" not in p.stdout  # none re-run
    trials = table(results, "trials")
    assert len(trials) == total and trials.trial_id.is_unique and (trials.status == "ok").all()
    assert trials.arm.value_counts().to_dict() == CONTROL_ARMS
    spec = json.loads((results / "run.json").read_text())["config"]["evaluate"]["spec"]
    g = spec["genomes"][0]
    by = {a: t for a, t in trials.groupby("arm")}
    # the best shift: chosen from the sweep's rows alone, on the evaluation seeds
    sweep = by["sweep"].groupby("reward_shift").fitness.mean()
    assert set(by["bestshift"].reward_shift) == {sweep.idxmax()}
    assert sorted(by["bestshift"].seed) == sorted(spec["seeds"])
    assert not set(by["sweep"].seed) & set(spec["seeds"])
    assert (by["affine"].reward_gain == g["affine_gain"]).all()
    assert (by["affine"].reward_shift == g["affine_shift"]).all()
    assert by["realised"].reward_shift.to_numpy() == pytest.approx(np.mean(g["offsets"]))
    assert (by["freeze_r"].source_trial_id == g["trial_id"]).all()
    assert trials[trials.arm == "amr"].reward_gain.isna().all()
    evals = table(results, "evaluations")
    assert evals.q0.notna().all() and evals.saturation.between(0, 1).all()
    assert set(evals.trial_id) == set(trials.trial_id)
    buf = io.StringIO()
    assert report.run_report(str(results), None, "text", stdout=buf) == 0
    text = buf.getvalue()
    for needle in ("AMR - best shift", "AMR - affine", "AMR - realised offset", "AMR - r frozen",
                   "shift sweep", "learning diagnostics"):  # fmt: skip
        assert needle in text, needle


def test_evaluate_of_a_copied_store_writes_beside_the_copy(tmp_path: Path) -> None:
    """Derived outputs live beside their input (issue 20): a finished store copied elsewhere
    (under another directory name; its run.json still records the original storage) is
    evaluated beside the copy, `--resume` finds that evaluation there, and nothing at all is
    written beside the original. The source is written without Ray (tests/_results_data);
    the evaluation is tiny: 1 genome x 1 seed, 2 episodes, 4 trials."""
    import shutil

    from tests._results_data import write_run

    original = tmp_path / "original"
    w = write_run(str(original), generations=2, population=2, baseline=1, episodes=3)
    before = sorted((str(p), p.stat().st_mtime_ns) for p in original.rglob("*"))
    copy = tmp_path / "elsewhere" / "moved" / "results"
    shutil.copytree(w.results, copy)
    args = ["evaluate", str(copy), "--top", "1", "--seeds", "1", "--local",
            *sets(["agent.episodes=2"])]  # fmt: skip
    with ray_tmpdir() as tmp:
        p = run_amr(*args, tmp=tmp)
        assert p.returncode == 0, p.stdout + p.stderr
        assert "= 4 trials of 2 episodes" in p.stdout and "1/1 generations complete" in p.stdout
        again = run_amr(*args[:-2], "--resume", tmp=tmp)  # --set agent.* is not for --resume
    assert again.returncode == 0, again.stdout + again.stderr
    assert "resuming evaluation 'reacher-test-eval'" in again.stdout
    assert "4 already in the store" in again.stdout
    ev = tmp_path / "elsewhere" / "reacher-test-eval"
    assert f"results -> {ev / 'results'}" in p.stdout
    assert count_files(ev / "results", "trials") == 4
    manifest = json.loads((ev / "results" / "run.json").read_text())
    assert manifest["config"]["storage"] == str(tmp_path / "elsewhere")
    assert manifest["config"]["evaluate"]["source"]["results"] == str(copy)
    assert sorted((str(p), p.stat().st_mtime_ns) for p in original.rglob("*")) == before
