"""Running `amr-ray run` for real in a subprocess, with its own Ray temp dir, and reading
what it wrote."""

from __future__ import annotations

import contextlib
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import duckdb
import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq

ROOT = Path(__file__).resolve().parents[1]
SMOKE = ROOT / "tune_configs" / "smoke.yaml"

# A smaller-than-smoke experiment for the failure tests: 2 generations x (3 AMR + 1 baseline).
TINY = [
    "ga.generations=2",
    "ga.population=3",
    "ga.parents=2",
    "ga.baseline_per_generation=1",
    "agent.episodes=6",
    "agent.learning_starts=100",
    "ray.checkpoint_s=0",
]


def small_experiment(generations: int, population: int, baseline: int, episodes: int) -> list[str]:
    """`--set` overrides for a small experiment (2 parents, learning after 200 steps)."""
    return [
        f"ga.generations={generations}",
        f"ga.population={population}",
        "ga.parents=2",
        f"ga.baseline_per_generation={baseline}",
        f"agent.episodes={episodes}",
        "agent.learning_starts=200",
    ]


def smoke_run(storage: Path, name: str, overrides: list[str] = ()) -> list[str]:
    """The arguments of `amr-ray run` of the smoke config on an embedded Ray (`--local`), as
    run `name` under `storage`, with `--set` overrides (e.g. TINY)."""
    return ["run", str(SMOKE), "--local", "--storage", str(storage), "--name", name,
            *sets(list(overrides))]  # fmt: skip


@contextmanager
def ray_tmpdir() -> Iterator[str]:
    """A short private RAY_TMPDIR (Ray's unix sockets must fit in 107 bytes)."""
    d = tempfile.mkdtemp(prefix="amr-ray-", dir="/tmp")
    try:
        yield d
    finally:
        shutil.rmtree(d, ignore_errors=True)


def amr_env(tmp: str) -> dict[str, str]:
    env = dict(os.environ)
    env.pop("RAY_ADDRESS", None)
    env["RAY_TMPDIR"] = tmp
    env["PYTHONUNBUFFERED"] = "1"
    return env


def amr_cmd(*args: str) -> list[str]:
    return [sys.executable, "-m", "amr_ray", *args]


def run_amr(*args: str, tmp: str, timeout: float = 600) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        amr_cmd(*args), env=amr_env(tmp), capture_output=True, text=True, timeout=timeout
    )


def start_amr(*args: str, tmp: str, log: Path) -> subprocess.Popen[bytes]:
    """A driver in its own session, so that what it spawns can be killed with it."""
    out = log.open("wb")
    return subprocess.Popen(
        amr_cmd(*args),
        env=amr_env(tmp),
        stdout=out,
        stderr=subprocess.STDOUT,
        start_new_session=True,
    )


def sets(overrides: list[str]) -> list[str]:
    """["a=1", "b=2"] -> ["--set", "a=1", "--set", "b=2"]"""
    return [arg for o in overrides for arg in ("--set", o)]


def reap_session(pgid: int, grace_s: float = 20.0) -> None:
    """Wait for the processes of a killed driver's session to exit; kill what remains."""
    deadline = time.monotonic() + grace_s
    while time.monotonic() < deadline:
        try:
            os.killpg(pgid, 0)
        except ProcessLookupError:
            return
        time.sleep(0.5)
    with contextlib.suppress(ProcessLookupError):
        os.killpg(pgid, signal.SIGKILL)


def table(results: Path, name: str) -> pd.DataFrame:
    files = list((results / name).glob("generation=*/*.parquet"))
    if not files:
        return pd.DataFrame()
    glob = str(results / name / "*" / "*.parquet")
    return duckdb.sql(
        "SELECT * FROM read_parquet($glob, hive_partitioning = true, union_by_name = true)",
        params={"glob": glob},
    ).df()


def count_files(results: Path, name: str) -> int:
    return len(list((results / name).glob("generation=*/*.parquet")))


KEYS = ["generation", "member", "arm"]


def check_complete(results, generations: int, population: int, baseline: int) -> tuple:
    """Every trial of a plain run exactly once, its episodes once, fitness the sum of the raw
    returns, lineage within the run and baselines seeded like their AMR members."""
    trials, episodes = table(results, "trials"), table(results, "episodes")
    assert len(trials) == generations * (population + baseline)
    assert not trials.duplicated(KEYS).any() and trials["trial_id"].is_unique
    for g in range(generations):
        sub = trials[trials.generation == g]
        assert sorted(sub[sub.arm == "amr"].member) == list(range(population))
        assert sorted(sub[sub.arm == "baseline"].member) == list(range(baseline))
    # each trial's episodes are there once, and its fitness is the sum of their raw returns
    assert not episodes.duplicated(["trial_id", "episode"]).any()
    ok = trials[trials.status == "ok"]
    sums = episodes.groupby("trial_id")["return"].sum()
    np.testing.assert_allclose(ok.set_index("trial_id").fitness, sums[ok.trial_id], rtol=1e-9)
    # lineage: every parent of generation g+1 is an AMR trial of generation g
    by_id = trials.set_index("trial_id")
    for _, row in trials[(trials.generation > 0) & (trials.arm == "amr")].iterrows():
        parents = list(row.parent_ids)
        assert parents, row.trial_id
        for p in parents:
            assert by_id.loc[p, "generation"] == row.generation - 1
            assert by_id.loc[p, "arm"] == "amr"
    # baseline j shares its seed with AMR member j: a paired control
    for g in range(generations):
        sub = trials[trials.generation == g].set_index(["arm", "member"])
        for j in range(baseline):
            assert sub.loc[("baseline", j), "seed"] == sub.loc[("amr", j), "seed"]
    return trials, episodes


def wait_for(cond, driver, log: Path, what: str, timeout_s: float = 300) -> None:
    """Wait for a state of the run (not for a time): `cond()` true, the driver alive."""
    deadline = time.monotonic() + timeout_s
    while not cond():
        assert driver.poll() is None, log.read_text()
        assert time.monotonic() < deadline, f"never reached: {what}\n{log.read_text()}"
        time.sleep(0.1)


def hold_rule(release: Path, where: str, at_episode: int) -> str:
    """A fault rule (one item of a `faults=[...]` override) that holds the trial `where`
    (fault-rule fields, e.g. "generation: 0, member: 1") at `at_episode` until `release`
    exists. The trial's hold hook writes `<release>.reached` once it waits there."""
    return f"{{{where}, at_episode: {at_episode}, hold_until: '{release}'}}"


def faults(*rules: str) -> str:
    """The `--set` override of the fault rules `rules` (see `hold_rule`, `rendezvous`)."""
    return f"faults=[{', '.join(rules)}]"


def wait_held(release: Path, driver, log: Path, what: str, written=None,
              timeout_s: float = 300) -> None:  # fmt: skip
    """Wait (for a state, not a time) until what is held on `release` (a trial's `hold_rule`,
    a held write) waits at its hold and `written()` (if given) is true, the driver alive
    throughout."""
    reached = Path(f"{release}.reached")
    wait_for(lambda: reached.exists() and (written is None or written()), driver, log, what,
             timeout_s)  # fmt: skip


def sigkill(driver: subprocess.Popen) -> None:
    """SIGKILL the driver alone, as a crash would; then wait for the rest of its session (what
    it spawned) to exit, killing what remains."""
    driver.kill()
    driver.wait(timeout=30)
    reap_session(driver.pid)


def free_port() -> int:
    """A loopback port nothing listens on now (the OS picks it)."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def visible_files(results: Path, table: str) -> list[Path]:
    # visible files only: hidden temp names (.x.tmp-...) are never part of the store
    return sorted(
        p
        for p in (results / table).glob("generation=*/*.parquet")
        if not p.name.startswith((".", "_"))
    )


def arrow_table(results: Path, table: str) -> pa.Table:
    files = visible_files(results, table)
    assert files, f"no {table} files under {results}"
    return pa.concat_tables([pq.read_table(f) for f in files], promote_options="default")


def until(cond, what: str, procs=(), timeout_s: float = 300) -> None:
    """Wait for a state (not a time): `cond()` true; fail early if a driver died."""
    deadline = time.monotonic() + timeout_s
    while not cond():
        assert time.monotonic() < deadline, f"never reached: {what}"
        for p in procs:
            assert p.poll() is None, f"a driver exited (rc {p.returncode}) before: {what}"
        time.sleep(0.1)


def rendezvous(where: Path, a: str, b: str, at_episode: int = 1) -> list[str]:
    """Two fault rules (for a `faults=[...]` override) that make trials `a` and `b`
    (fault-rule fields, e.g. "generation: 1, member: 0") meet: each holds at `at_episode`
    until the other has reached its hold, so the two run at the same moment whatever the
    machine's speed.

    The trial's hold hook writes `<path>.reached` and waits for `<path>`; here each trial's
    `<path>` is a symlink to the other's `.reached` file, so it exists once the other
    arrives. Trials that could not run side by side would wait for good and the run's
    timeout would fail the test: that is what the tests using this assert.
    """
    where.mkdir(parents=True, exist_ok=True)
    pa, pb = where / "meet-a", where / "meet-b"
    pa.symlink_to(where / "meet-b.reached")
    pb.symlink_to(where / "meet-a.reached")
    return [
        f"{{{a}, at_episode: {at_episode}, hold_until: '{pa}'}}",
        f"{{{b}, at_episode: {at_episode}, hold_until: '{pb}'}}",
    ]
