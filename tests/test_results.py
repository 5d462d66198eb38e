"""Writer + query on rows written by the real writer: exactly once, atomic names, extra
columns, empty and partial stores, the Tune callback adapter, and an S3 (moto) store."""

from __future__ import annotations

import json
import os
import pickle
import sys
from pathlib import Path
from types import SimpleNamespace

import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

sys.path.insert(0, str(Path(__file__).parent))

from _results_data import RUN_ID, reports, trial_config, write_run

from amr_ray.evolution.genetics import member_key
from amr_ray.results import store as store_mod
from amr_ray.results.query import FileCache, Results, list_runs
from amr_ray.results.run_writer import ResultsWriter
from amr_ray.results.schema import (
    EPISODE_COLUMNS,
    TRIAL_COLUMNS,
    results_uri,
    trial_file,
)
from amr_ray.results.writer import write_trial
from amr_ray.service.results_callback import ResultsCallback
from tests._service import free_port


def _files(root: str) -> list[str]:
    return sorted(str(p.relative_to(root)) for p in Path(root).rglob("*") if p.is_file())


def test_layout_and_rows(tmp_path: Path) -> None:
    run = write_run(str(tmp_path), generations=2, population=3, baseline=2, episodes=4)
    files = _files(run.results)
    assert "run.json" in files and "status.json" in files
    assert "trials/generation=1/g001-baseline-01.parquet" in files
    assert "episodes/generation=0/g000-amr-02.parquet" in files
    assert "generations/generation=0.json" in files and "generations/generation=1.json" in files
    assert not [f for f in files if ".tmp-" in f]

    res = Results(run.results)
    t = res.trials()
    assert list(t.columns[: len(TRIAL_COLUMNS)]) == list(TRIAL_COLUMNS)
    assert len(t) == 2 * 5 and t.trial_id.is_unique
    row = t[t.trial_id == "g001-amr-02"].iloc[0]
    assert row.run_id == RUN_ID and row.env_id == "Reacher-v5" and row.status == "ok"
    assert len(row.genome) == 25 and list(row.parent_ids) == ["g000-amr-02", "g000-amr-01"]
    assert row.seed == 1002 and row.episodes == 4 and row.env_steps == 200
    assert row.schema_version == 1 and row.tune_trial_id == "tuneg001-amr-02"
    base = t[t.trial_id == "g001-baseline-01"].iloc[0]
    assert pd.isna(base.genome) and base.seed == 1001  # paired with AMR member 1
    history = next(r for r in reports(run.configs["g001-amr-02"], 4) if r["trial_done"])
    assert row.fitness == pytest.approx(sum(h["return"] for h in history["history"]))

    ep = res.episodes(trial_ids=["g001-amr-02"])
    assert list(ep.columns[: len(EPISODE_COLUMNS)]) == list(EPISODE_COLUMNS)
    assert list(ep.episode) == [0, 1, 2, 3]
    assert ep.critic_loss.isna().iloc[0]  # NaN before learning starts -> null
    assert ep.wall_s.tolist() == [0.02] * 4
    res.close()


def test_exactly_once(tmp_path: Path) -> None:
    run = write_run(str(tmp_path), generations=1, population=2, baseline=1, episodes=3)
    key = "g000-amr-01"
    path = Path(run.results) / trial_file(0, key)
    before = path.read_bytes()
    cfg = run.configs[key]
    last = list(reports(cfg, 3))[-1]
    last["history"] = [{**h, "return": 999.0} for h in last["history"]]
    # a retry or a resumed driver reports the trial again: nothing changes
    assert write_trial(run.results, cfg, last) is False
    writer = ResultsWriter(run.results, run_id="another-id", experiment=run.exp)
    writer.setup()
    assert writer.is_written(key)
    assert writer.finish_trial(cfg, last, "tune-new") is False
    assert path.read_bytes() == before
    manifest = json.loads((Path(run.results) / "run.json").read_text())
    assert manifest["run_id"] == RUN_ID  # run.json is not overwritten on resume
    res = Results(run.results)
    t = res.trials()
    assert len(t) == 3 and t.trial_id.is_unique and 999.0 * 3 not in set(t.fitness)
    status = json.loads((Path(run.results) / "status.json").read_text())
    assert status["done"] == 3 and status["generations_complete"] == 1


def test_atomic_naming(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    seen: list[tuple[str, str]] = []
    real_link = os.link

    def spy(src: str, dst: str) -> None:
        # at the moment of publishing: the final name does not exist, the temp is complete
        assert not os.path.exists(dst)
        assert os.path.basename(src).startswith(".") and ".tmp-" in src
        assert not src.endswith(".parquet") and os.path.dirname(src) == os.path.dirname(dst)
        if dst.endswith(".parquet"):
            pq.read_metadata(src)
        seen.append((src, dst))
        real_link(src, dst)

    monkeypatch.setattr(store_mod.os, "link", spy)
    run = write_run(str(tmp_path), generations=1, population=2, baseline=1, episodes=2)
    # 3 trials x (episodes, evaluations, agents, trials) + run.json + marker
    assert len(seen) == 3 * 4 + 2
    assert [os.path.basename(d) for _, d in seen[1:5]] == ["g000-amr-00.parquet"] * 4
    assert "/trials/" in seen[4][1]  # the trials row is the commit: written last
    assert not [f for f in _files(run.results) if ".tmp-" in f]

    # a writer killed mid-write leaves a hidden temp file: readers ignore it
    stray = Path(run.results) / "trials/generation=0/.g000-amr-05.parquet.tmp-dead"
    stray.write_bytes(b"PAR1 half written")
    res = Results(run.results)
    assert len(res.trials()) == 3


def test_extra_and_missing_columns(tmp_path: Path) -> None:
    run = write_run(str(tmp_path), generations=1, population=2, baseline=1, episodes=3)
    # a file from a newer writer: an extra column, one column missing, other int width
    row = Results(run.results).trials(arms=["amr"]).iloc[0].to_dict()
    row.update(trial_id="g000-amr-07", member=7, fitness=-1.0, future_metric=3.5)
    row.pop("node_id")
    table = pa.Table.from_pylist([row]).set_column(2, "generation", pa.array([0], pa.int32()))
    pq.write_table(table, Path(run.results) / "trials/generation=0/g000-amr-07.parquet")
    res = Results(run.results)
    t = res.trials()
    assert len(t) == 4
    new = t[t.trial_id == "g000-amr-07"].iloc[0]
    assert new.future_metric == 3.5 and pd.isna(new.node_id)
    assert t[t.trial_id != "g000-amr-07"].future_metric.isna().all()
    s = res.generation_summary()
    assert s.amr_n.tolist() == [3] and s.amr_best.tolist() == [-1.0]


@pytest.mark.parametrize("kind", ["missing", "empty"])
def test_empty_store(tmp_path: Path, kind: str) -> None:
    root = tmp_path / "nothing"
    if kind == "empty":
        (root / "trials").mkdir(parents=True)
    res = Results(str(root))
    assert res.empty and res.trials().empty and res.episodes().empty
    assert res.generation_summary().empty
    assert res.improvement() == {"last": None, "best": None}
    assert res.pairs().empty and res.lineage().empty
    assert res.gene_diversity().empty and res.genome_matrix().empty
    p = res.progress()
    assert p["ok"] == 0 and p["generation"] is None
    runs = list_runs(str(root))
    assert [r.name for r in runs] == ([] if kind == "missing" else ["nothing"])


def test_partial_generation_and_list_runs(tmp_path: Path) -> None:
    write_run(
        str(tmp_path),
        generations=3,
        population=2,
        baseline=1,
        episodes=3,
        written_generations=1,
        partial_last=2,
        finish=False,
    )
    write_run(str(tmp_path), name="ant-test", env="Ant-v5", generations=1, population=2)
    runs = list_runs(str(tmp_path))
    assert [r.name for r in runs] == ["ant-test", "reacher-test"]
    assert [r.env_id for r in runs] == ["Ant-v5", "Reacher-v5"]
    reacher = runs[1]
    assert list_runs(reacher.uri) == [reacher]  # a results dir itself
    # a run's dir (Tune's experiment dir beside its results/): that run once, not twice
    assert list_runs(str(Path(reacher.uri).parent)) == [reacher]
    res = Results(reacher.uri)
    s = res.generation_summary()
    assert s.generation.tolist() == [0, 1] and s.complete.tolist() == [True, False]
    assert s.baseline_n.tolist() == [1, 0]
    assert not (Path(reacher.uri) / "generations/generation=1.json").exists()
    p = res.progress()
    assert p["generations_complete"] == 1 and p["generations"] == 3 and p["written"] == 5
    assert p["generation"] == 1 and p["total"] == 9


def test_errored_trial(tmp_path: Path) -> None:
    run = write_run(str(tmp_path), generations=1, population=3, baseline=1, fail=("g000-amr-01",))
    res = Results(run.results)
    row = res.trials(statuses=["error"]).iloc[0]
    assert row.trial_id == "g000-amr-01" and row.error == "RuntimeError: injected crash"
    assert pd.isna(row.fitness)
    assert row.episodes == 2 and row.num_failures == 3
    assert len(res.episodes(trial_ids=["g000-amr-01"])) == 2
    s = res.generation_summary()
    assert s.failed.tolist() == [1] and s.amr_n.tolist() == [2] and s.complete.tolist() == [True]
    marker = json.loads((Path(run.results) / "generations/generation=0.json").read_text())
    assert marker["failed"] == 1 and marker["ok"] == 3


def _trial(cfg: dict, tid: str, status: str = "RUNNING", **kw: object) -> SimpleNamespace:
    return SimpleNamespace(
        config=cfg,
        trial_id=tid,
        status=status,
        last_result={},
        num_failures=0,
        error_file=None,
        latest_checkpoint_result=None,
        get_error=lambda: None,
        **kw,
    )


def test_tune_callback_adapter(tmp_path: Path) -> None:
    from _results_data import experiment

    exp = experiment(generations=1, population=2, baseline=1, episodes=4)
    results = results_uri(str(tmp_path), exp["name"])
    cb = ResultsCallback(results, run_id=RUN_ID, experiment=exp, status_interval_s=3600)
    cb = pickle.loads(pickle.dumps(cb))  # Tune may pickle callbacks with the run config
    cb.setup(stop=None, num_samples=3, total_num_samples=3)
    cfgs = [
        trial_config(exp, 0, "amr", 0, genome=[0.1] * 25, parent_ids=[]),
        trial_config(exp, 0, "amr", 1, genome=[0.2] * 25, parent_ids=[]),
        trial_config(exp, 0, "baseline", 0, genome=None, parent_ids=[]),
    ]
    ok, crashing, interrupted = (_trial(c, f"t{i}") for i, c in enumerate(cfgs))
    trials = [ok, crashing, interrupted]

    for rep in reports(cfgs[0], 4):
        ok.last_result = rep
        cb.on_trial_result(iteration=1, trials=trials, trial=ok, result=rep)
    cb.on_trial_complete(iteration=1, trials=trials, trial=ok)

    # crashes after 3 episodes, recovers from the checkpoint of episode 0, crashes at 1
    reps = list(reports(cfgs[1], 4))
    for rep in reps[:3]:
        cb.on_trial_result(iteration=2, trials=trials, trial=crashing, result=rep)
    crashing.latest_checkpoint_result = SimpleNamespace(metrics=reps[0])
    cb.on_trial_recover(iteration=2, trials=trials, trial=crashing)
    cb.on_trial_result(iteration=3, trials=trials, trial=crashing, result=reps[1])
    err = tmp_path / "error.txt"
    err.write_text(
        "Failure # 1 (occurred at x)\nold\n"
        "Failure # 2 (occurred at y)\n\x1b[36mray::f\x1b[39m\nValueError: boom\n"
    )
    crashing.error_file, crashing.num_failures, crashing.last_result = str(err), 3, reps[1]
    cb.on_trial_error(iteration=3, trials=trials, trial=crashing)

    # stopped by an interrupt before its last report: not written (rerun on resume)
    rep = next(reports(cfgs[2], 4))
    interrupted.last_result = rep
    cb.on_trial_result(iteration=4, trials=trials, trial=interrupted, result=rep)
    cb.on_step_end(iteration=4, trials=trials)  # throttled: no status write
    cb.on_trial_complete(iteration=4, trials=trials, trial=interrupted)
    cb.on_experiment_end(trials=trials)

    res = Results(results)
    t = res.trials().set_index("trial_id")
    assert sorted(t.index) == ["g000-amr-00", "g000-amr-01"]
    assert t.loc["g000-amr-00", "status"] == "ok" and t.loc["g000-amr-00", "episodes"] == 4
    bad = t.loc["g000-amr-01"]
    assert bad.status == "error" and bad.error.startswith("2 (occurred at y)")
    assert bad.error.endswith("ray::f\nValueError: boom") and bad.num_failures == 3
    # the retry continues from its checkpoint and reports again from there
    assert res.episodes(trial_ids=["g000-amr-01"]).episode.tolist() == [1]
    status = json.loads((Path(results) / "status.json").read_text())
    assert status["state"] == "stopped" and status["done"] == 1 and status["failed"] == 1
    assert status["running"] == 0 and member_key(0, "amr", 1) == "g000-amr-01"


def test_s3_store_moto(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    moto_server = pytest.importorskip("moto.server")
    boto3 = pytest.importorskip("boto3")
    server = moto_server.ThreadedMotoServer(ip_address="127.0.0.1", port=free_port())
    server.start()
    try:
        host, port = server.get_host_and_port()
        url = f"http://{host}:{port}"
        for k, v in {
            "AWS_ACCESS_KEY_ID": "test",
            "AWS_SECRET_ACCESS_KEY": "test",
            "AWS_DEFAULT_REGION": "us-east-1",
            "AWS_ENDPOINT_URL": url,
        }.items():
            monkeypatch.setenv(k, v)
        boto3.client("s3", endpoint_url=url).create_bucket(Bucket="amr-bucket")
        s3 = write_run("s3://amr-bucket/store", generations=2, population=2, baseline=1)
        local = write_run(str(tmp_path), generations=2, population=2, baseline=1)
        runs = list_runs("s3://amr-bucket/store")
        assert [r.name for r in runs] == ["reacher-test"] and runs[0].run_id == RUN_ID
        a, b = Results(s3.results), Results(local.results)
        cols = ["generation", "amr_n", "amr_mean", "baseline_mean", "complete"]
        assert a.generation_summary()[cols].equals(b.generation_summary()[cols])
        assert len(a.episodes()) == len(b.episodes()) == 6 * 5
        assert a.progress()["generations_complete"] == 2
        # write-once on the object store too
        cfg = s3.configs["g000-amr-00"]
        assert write_trial(s3.results, cfg, list(reports(cfg, 5))[-1]) is False
    finally:
        server.stop()


def test_file_cache_reads_only_new_files(tmp_path: Path) -> None:
    run = write_run(
        str(tmp_path),
        generations=2,
        population=2,
        baseline=1,
        written_generations=1,
        partial_last=1,
        finish=False,
    )
    cache = FileCache()
    first = Results(run.results, cache)
    assert len(first.trials()) == 4 and not first.progress()["stale"]
    cfg = trial_config(run.exp, 1, "amr", 1, genome=[0.5] * 25, parent_ids=[])
    assert write_trial(run.results, cfg, list(reports(cfg, 5))[-1])
    cached, fresh = Results(run.results, cache), Results(run.results)
    assert len(cached.trials()) == 5 and len(cached.episodes()) == 25
    cols = ["generation", "amr_n", "amr_mean", "baseline_mean"]
    assert cached.generation_summary()[cols].equals(fresh.generation_summary()[cols])
