"""A full disk under a run's storage (issue 20), without Ray: every write that meets it says
which file, leaves no temp file and nothing half-written; the driver's results callback stops
the run instead of storing failures, and status.json still ends `stopped`. The whole run on
a full disk is tests/test_storage_full_e2e.py."""

from __future__ import annotations

import json
import sys
from pathlib import Path
from types import SimpleNamespace

import pytest

sys.path.insert(0, str(Path(__file__).parent))

from _disk import fill, tmpfs
from _results_data import RUN_ID, experiment, reports, trial_config

from amr_ray.config import from_dict
from amr_ray.results import integrity
from amr_ray.results.lease import _LocalBackend
from amr_ray.results.schema import results_uri
from amr_ray.results.store import StorageFull, Store
from amr_ray.service import experiment as svc
from amr_ray.service.checkpoints import Checkpoints
from amr_ray.service.results_callback import ResultsCallback, StorageStop


@pytest.fixture()
def disk():
    with tmpfs("2m") as d:
        yield d


def _hidden(root: Path) -> list[str]:
    return sorted(str(p.relative_to(root)) for p in root.rglob(".*"))


def test_a_write_on_a_full_disk_names_its_file_and_leaves_no_temp(disk: Path) -> None:
    store = Store.open(str(disk / "store"))
    store.overwrite("status.json", b'{"state": "running"}')
    fill(disk)
    with pytest.raises(StorageFull) as got:
        store.write_once("trials/generation=0/g000-amr-00.parquet", b"x" * 10000)
    assert got.value.filename == f"{disk}/store/trials/generation=0/g000-amr-00.parquet"
    with pytest.raises(StorageFull) as got:
        store.overwrite("status.json", b"y" * 10000)
    assert got.value.filename == f"{disk}/store/status.json"
    assert isinstance(got.value, OSError) and got.value.errno == 28
    assert not store.exists("trials/generation=0/g000-amr-00.parquet")
    assert (disk / "store" / "status.json").read_bytes() == b'{"state": "running"}'
    assert _hidden(disk) == []
    # in place, over its own blocks, status.json can still change
    assert store.rewrite_in_place("status.json", b'{"state": "stopped"}')
    assert json.loads((disk / "store" / "status.json").read_text()) == {"state": "stopped"}


def test_a_checkpoint_on_a_full_disk_does_not_fail_the_trial(disk: Path) -> None:
    from amr_ray.service.trial import _checkpoint

    ckpts = Checkpoints.open(str(disk / "checkpoints"))
    member = {"key": "g000-amr-00", "seed": 1, "genome": None, "arm": "baseline"}
    run = SimpleNamespace(state_dict=lambda: {"w": b"z" * 4000})
    assert _checkpoint(ckpts, member, run)
    fill(disk)
    run = SimpleNamespace(state_dict=lambda: {"w": b"z" * 400_000})
    assert not _checkpoint(ckpts, member, run)
    assert ckpts.load(member) == {"w": b"z" * 4000}  # the previous one, whole
    assert _hidden(disk) == []


def test_a_lease_heartbeat_on_a_full_disk_leaves_no_temp(disk: Path) -> None:
    backend = _LocalBackend(str(disk / "run"), stale_after_s=40.0)
    token = backend.create(b"a" * 100)
    assert token is not None
    fill(disk)
    with pytest.raises(OSError) as got:
        backend.swap(b"b" * 100_000, token)
    assert got.value.errno == 28
    assert _hidden(disk) == []


def _trial(cfg: dict, tid: str, **kw: object) -> SimpleNamespace:
    fields = {"status": "RUNNING", "last_result": {}, "num_failures": 0, "error_file": None,
              "get_error": lambda: None, **kw}  # fmt: skip
    return SimpleNamespace(config=cfg, trial_id=tid, **fields)


def test_the_results_callback_stops_the_run_on_a_full_disk(disk: Path) -> None:
    exp = experiment(generations=1, population=2, baseline=1, episodes=3, storage=str(disk))
    results = results_uri(str(disk), exp["name"])
    cb = ResultsCallback(results, run_id=RUN_ID, experiment=exp, status_interval_s=0.0)
    stop = StorageStop(cb)
    cb.setup()
    cfgs = [trial_config(exp, 0, "amr", j, genome=[0.1 * j] * 25, parent_ids=[])
            for j in range(2)]  # fmt: skip
    done, cut = _trial(cfgs[0], "t0"), _trial(cfgs[1], "t1")
    for rep in reports(cfgs[0], 3):
        cb.on_trial_result(iteration=1, trials=[done, cut], trial=done, result=rep)
    assert not stop.stop_all()
    filler = fill(disk)
    rep = list(reports(cfgs[1], 3))
    for r in rep:  # the last report writes the trial: the disk is full
        cb.on_trial_result(iteration=2, trials=[done, cut], trial=cut, result=r)
    assert stop.stop_all() and not stop("t1", {})
    assert cb.full is not None and cb.full.filename.startswith(f"{results}/")
    # nothing more is written: an error of a trial is not stored as its failure
    cut.error_file = None
    cut.get_error = lambda: "OSError: [Errno 28] No space left on device"
    filler.unlink()
    cb.on_trial_error(iteration=3, trials=[done, cut], trial=cut)
    cb.on_step_end(iteration=3, trials=[done, cut])
    fill(disk)
    cb.on_experiment_end(trials=[done, cut])
    status = json.loads((Path(results) / "status.json").read_text())
    assert status["state"] == "stopped" and status["done"] == 1 and status["failed"] == 0
    assert not list(Path(results).glob("trials/*/g000-amr-01.parquet"))
    assert _hidden(disk) == [] and integrity.scan(results) == []


def test_a_worker_out_of_space_is_no_failed_trial(tmp_path: Path) -> None:
    exp = experiment(generations=1, population=2, baseline=1, episodes=3)
    results = results_uri(str(tmp_path), exp["name"])
    cb = ResultsCallback(results, run_id=RUN_ID, experiment=exp)
    cb.setup()
    cfg = trial_config(exp, 0, "amr", 0, genome=[0.1] * 25, parent_ids=[])
    t = _trial(cfg, "t0", get_error=lambda: "ray::amr_trial()\nOSError: [Errno 28] No space")
    cb.on_trial_error(iteration=1, trials=[t], trial=t)
    assert StorageStop(cb).stop_all()
    assert not list(Path(results).glob("trials/*/*.parquet"))


def test_the_one_line_names_the_file_and_where_to_free(disk: Path) -> None:
    cfg = from_dict({"name": "full", "storage": str(disk)})
    line = svc.storage_full_line(cfg, StorageFull(28, "No space left on device", "/x/y.parquet"))
    assert "\n" not in line
    assert line.startswith(
        "amr-ray: storage full: could not write /x/y.parquet (No space left on device);"
        f" free space on {disk} ("
    )
    assert line.endswith(
        f" free), not in {disk}/full (the run continues from it), then run the same command"
        " with --resume"
    )
    # what Tune wraps (its TuneError, raised while handling the write's error) is found
    full = StorageFull(28, "No space left on device", "/x")
    try:
        try:
            raise full
        except OSError:
            raise RuntimeError("TuneError: ...") from None
    except RuntimeError as e:
        assert svc._full_error(e) is full
    assert svc._full_error(RuntimeError("another failure")) is None


def test_a_run_on_a_full_disk_is_refused_before_ray(disk: Path, capsys) -> None:
    import ray

    from amr_ray.cli import main

    fill(disk)
    smoke = str(Path(__file__).resolve().parents[1] / "tune_configs" / "smoke.yaml")
    assert main(["run", smoke, "--local", "--storage", str(disk / "runs")]) == 74
    (line,) = capsys.readouterr().err.strip().splitlines()
    assert line == (
        f"amr-ray: storage full: could not write {disk} (No space left on device); free space"
        f" on {disk} (0 B free), then run the command again"
    )
    assert not ray.is_initialized()
    assert sorted(p.name for p in disk.iterdir()) == ["filler"]  # nothing written


def test_a_lease_not_taken_for_want_of_space_leaves_nothing(disk: Path) -> None:
    from amr_ray.results import lease

    fill(disk)
    with pytest.raises(OSError) as got:
        lease.acquire(str(disk / "runs" / "x"))
    assert got.value.errno == 28
    assert sorted(str(p.relative_to(disk)) for p in disk.rglob("*")) == ["filler"]
