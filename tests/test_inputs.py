"""Bad inputs to `amr-ray run` are refused before Ray starts: exit 2, one line naming the
field or path, nothing written (issue 10). None of these tests starts Ray."""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import shutil
import socket
import subprocess
import sys
from pathlib import Path

import pytest

from amr_ray.cli import main
from amr_ray.config import ConfigError, load_config, load_run_config
from amr_ray.service import preflight

ROOT = Path(__file__).resolve().parents[1]
SMOKE = str(ROOT / "tune_configs" / "smoke.yaml")


def _tree(path: Path) -> list[str]:
    """Everything below `path` (hidden files included), to show that nothing was written."""
    if not path.exists():
        return []
    return sorted(str(p.relative_to(path)) for p in path.rglob("*"))


def refused(capsys, argv: list[str], *, storage: Path) -> str:
    """Run `amr-ray run ...` in process; assert exit 2, one line, no Ray, nothing written."""
    import ray

    before = _tree(storage)
    code = main(["run", *argv, "--storage", str(storage)])
    err = capsys.readouterr().err.strip()
    assert code == 2, err
    assert len(err.splitlines()) == 1, err
    assert err.startswith("config error: "), err
    assert "Traceback" not in err
    assert not ray.is_initialized()
    assert _tree(storage) == before
    return err


@pytest.mark.parametrize(
    ("overrides", "message"),
    [
        (["agent.learning_starts=20000"], "agent.learning_starts: must be <= buffer_size"),
        (["agent.buffer_size=100", "agent.learning_starts=50", "agent.batch_size=101"],
         "agent.batch_size: must be <= buffer_size"),
        (["env=CartPole-v1"], "env: has a Discrete action space; DDPG needs a Box"),
        (["env=FrozenLake-v1"], "env: has a Discrete action space"),
        (["ga.elites=1"], "ga.elites: must be 0 when baseline_per_generation > 0"),
        (["name=.."], "name: must not start with '.'"),
        (["name=_x"], "name: must not start with '.' or '_'"),
        (["name=../up"], "name: String should match pattern"),
    ],
)  # fmt: skip
def test_inconsistent_values_name_the_field(tmp_path, capsys, overrides, message):
    args = [SMOKE]
    for o in overrides:
        args += ["--set", o]
    err = refused(capsys, args, storage=tmp_path / "store")
    assert message in err


def test_empty_storage_is_refused():
    with pytest.raises(ConfigError, match="config error: storage: must be a path or URI"):
        load_run_config(SMOKE, storage="")


def test_elites_without_baselines_are_fine():
    c = load_config(None, ["ga.elites=2", "ga.baseline_per_generation=0"])
    assert c.ga.elites == 2 and c.ga.baseline_per_generation == 0


def test_a_box_env_passes_and_the_check_is_cached():
    from amr_ray.config import _env_problem

    assert load_config(None, ["env=Pendulum-v1"]).env == "Pendulum-v1"
    assert _env_problem("Pendulum-v1") is None
    assert _env_problem.cache_info().hits >= 0


def test_empty_config_file_is_refused_not_the_paper_run(tmp_path, capsys):
    for i, text in enumerate(["", "\n", "# nothing here\n"]):
        f = tmp_path / f"empty{i}.yaml"
        f.write_text(text)
        err = refused(capsys, [str(f)], storage=tmp_path / "store")
        assert f"{f}: the file is empty" in err
    # `{}` says "all the defaults" on purpose
    f = tmp_path / "defaults.yaml"
    f.write_text("{}\n")
    assert load_config(f).ga.generations == 75


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("name: a\nseed: 1\nname: b\n", "duplicate key 'name' at line 3 (first at line 1)"),
        ("ga:\n  population: 4\n  parents: 2\n  population: 6\n",
         "duplicate key 'population' at line 4 (first at line 2)"),
        ("ga: {population: 4, population: 5}\n",
         "duplicate key 'population' at line 1 (first at line 1)"),
    ],
)  # fmt: skip
def test_duplicate_yaml_keys_are_refused_with_key_and_line(tmp_path, capsys, text, message):
    f = tmp_path / "dup.yaml"
    f.write_text(text)
    err = refused(capsys, [str(f)], storage=tmp_path / "store")
    assert err == f"config error: {f}: {message}"


def test_same_key_in_different_sections_is_not_a_duplicate(tmp_path):
    f = tmp_path / "ok.yaml"
    f.write_text("ga:\n  generations: 2\nagent:\n  episodes: 3\nray:\n  max_failures: 1\n")
    c = load_config(f)
    assert (c.ga.generations, c.agent.episodes) == (2, 3)


# -- --name and --storage, literally ----------------------------------------------------------
def _resolve(*argv: str):
    from amr_ray.service.experiment import add_arguments, resolve_config

    p = argparse.ArgumentParser()
    add_arguments(p)
    return resolve_config(p.parse_args([SMOKE, *argv]))


@pytest.mark.parametrize("name", ["2024", "yes", "1e3", "null", "0x10", "no"])
def test_name_is_taken_literally(name):
    assert _resolve("--name", name).name == name


def test_storage_is_taken_literally(tmp_path):
    odd = tmp_path / "with #hash" / "and: colon"
    assert _resolve("--storage", str(odd)).storage == str(odd)
    assert _resolve("--storage", "s3://bucket/a#b?x=1").storage == "s3://bucket/a#b?x=1"


@pytest.mark.parametrize("name", ["..", ".", "../escape", "a/b", "/abs", ".hidden"])
def test_name_cannot_leave_the_storage_dir(tmp_path, capsys, name):
    storage = tmp_path / "inner" / "store"
    storage.mkdir(parents=True)
    err = refused(capsys, [SMOKE, "--name", name], storage=storage)
    assert err.startswith("config error: name: ")
    assert _tree(tmp_path) == ["inner", "inner/store"]


# -- storage ----------------------------------------------------------------------------------
def test_storage_that_is_a_file(tmp_path, capsys):
    f = tmp_path / "afile"
    f.write_text("x")
    err = refused(capsys, [SMOKE], storage=f)
    assert err == f"config error: storage: {f} is a file, not a directory"
    # below a file
    err = refused(capsys, [SMOKE], storage=f / "sub" / "dir")
    assert err == f"config error: storage: {f} is a file, not a directory"
    # the experiment dir (<storage>/<name>) a file
    (tmp_path / "s").mkdir()
    (tmp_path / "s" / "smoke").write_text("x")
    err = refused(capsys, [SMOKE], storage=tmp_path / "s")
    assert err == f"config error: storage: {tmp_path / 's' / 'smoke'} is a file, not a directory"


@contextlib.contextmanager
def _unwritable(path: Path):
    """`path` made unwritable: immutable (chattr +i) as root, else mode 0o555."""
    if os.geteuid() == 0:
        if shutil.which("chattr") is None:
            pytest.skip("root without chattr: cannot make a directory unwritable")
        p = subprocess.run(["chattr", "+i", str(path)], capture_output=True)
        if p.returncode != 0:
            pytest.skip(f"chattr +i unsupported here: {p.stderr.decode().strip()}")
        try:
            yield
        finally:
            subprocess.run(["chattr", "-i", str(path)], check=True)
    else:
        path.chmod(0o555)
        try:
            yield
        finally:
            path.chmod(0o755)


def test_storage_not_writable(tmp_path, capsys):
    locked = tmp_path / "locked"
    locked.mkdir()
    with _unwritable(locked):
        err = refused(capsys, [SMOKE], storage=locked)
        assert err.startswith(f"config error: storage: cannot write to {locked} (")
        # a storage root still to be created below it
        err = refused(capsys, [SMOKE], storage=locked / "new" / "root")
        assert err.startswith(f"config error: storage: cannot write to {locked} (")


def test_storage_on_resume_checks_the_experiment_dir(tmp_path):
    cfg = load_run_config(SMOKE, storage=str(tmp_path))
    exp = tmp_path / "smoke"
    exp.mkdir()
    preflight.check_storage(cfg)  # writable: passes, leaves nothing
    assert _tree(tmp_path) == ["smoke"]
    with _unwritable(exp), pytest.raises(ConfigError, match=f"cannot write to {exp}"):
        preflight.check_storage(cfg)


def _closed_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_unreachable_s3_endpoint_is_one_line_before_ray(tmp_path):
    """A real process against a closed port on loopback: exit 2, one line, fast."""
    env = {k: v for k, v in os.environ.items() if k not in ("RAY_ADDRESS", "AWS_PROFILE")}
    env.update(
        AWS_ENDPOINT_URL=f"http://127.0.0.1:{_closed_port()}",
        AWS_ACCESS_KEY_ID="testing",
        AWS_SECRET_ACCESS_KEY="testing",
        AWS_DEFAULT_REGION="us-east-1",
        AWS_EC2_METADATA_DISABLED="true",
        RAY_TMPDIR=str(tmp_path / "ray"),
    )
    p = subprocess.run(
        [sys.executable, "-m", "amr_ray", "run", SMOKE, "--storage", "s3://nobucket/prefix"],
        env=env,
        capture_output=True,
        text=True,
        timeout=120,
    )
    lines = p.stderr.strip().splitlines()
    assert p.returncode == 2, p.stderr
    assert len(lines) == 1, p.stderr
    assert lines[0].startswith("config error: storage: s3://nobucket/prefix: "), lines[0]
    assert not (tmp_path / "ray").exists()  # Ray never started


def test_s3_timeout_is_bounded(monkeypatch):
    """A black-holed endpoint: the check gives up after STORAGE_TIMEOUT_S (here made 0.2 s
    with a probe that never answers)."""
    import threading

    from amr_ray.results import store

    never = threading.Event()
    monkeypatch.setattr(preflight, "STORAGE_TIMEOUT_S", 0.2)
    monkeypatch.setattr(store.Store, "open", classmethod(lambda cls, uri: never.wait()))
    cfg = load_run_config(SMOKE, storage="s3://bucket/p")
    try:
        with pytest.raises(ConfigError, match=r"storage: s3://bucket/p: no answer within 0 s"):
            preflight.check_storage(cfg)
    finally:
        never.set()


# -- cluster ----------------------------------------------------------------------------------
def test_cpus_per_trial_above_the_largest_node():
    cfg = load_config(None, ["ray.cpus_per_trial=3"])
    with pytest.raises(ConfigError) as e:
        preflight.check_cluster(cfg, cpus=[2.0, 2.0])
    assert str(e.value) == (
        "config error: ray.cpus_per_trial: 3 CPUs per trial, but the largest node has 2 (nodes: 2)"
    )
    preflight.check_cluster(cfg, cpus=[2.0, 4.0])
    preflight.check_cluster(load_config(None, ["ray.cpus_per_trial=0.5"]), cpus=[1.0])


def test_cluster_hook_exits_2_with_one_line(capsys):
    cfg = load_config(None, ["ray.cpus_per_trial=64"])
    orig = preflight.node_cpus
    preflight.node_cpus = lambda: [2.0]
    try:
        with pytest.raises(SystemExit) as e:
            preflight.exit_if_cluster_refuses(cfg)
    finally:
        preflight.node_cpus = orig
    assert e.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [
        "config error: ray.cpus_per_trial: 64 CPUs per trial, but the largest node has 2 (nodes: 1)"
    ]


# -- bench --json -----------------------------------------------------------------------------
def test_bench_json_is_strict_when_learning_never_starts():
    """--steps <= learning_starts: no steady state and no warm-up end: null, not NaN."""
    p = subprocess.run(
        [sys.executable, "-m", "amr_ray", "bench", "--env", "Pendulum-v1", "--steps", "200",
         "--json"],
        capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert p.returncode == 0, p.stderr
    out = json.loads(p.stdout, parse_constant=lambda c: pytest.fail(f"not JSON: {c}"))
    assert out["steps_per_s"] is None and out["warmup_s"] is None
    assert out["updates"] == 0 and out["steps"] == 200


def test_strict_json_maps_every_non_finite():
    from amr_ray.bench import strict_json

    got = strict_json({"a": float("nan"), "b": float("inf"), "c": -float("inf"), "d": 1.5, "e": 3})
    assert got == {"a": None, "b": None, "c": None, "d": 1.5, "e": 3}
    json.dumps(got, allow_nan=False)


@pytest.mark.e2e
def test_cpus_per_trial_above_the_cluster_is_refused_after_connecting(tmp_path):
    """The one check that needs Ray: right after it starts, before any trial or write."""
    from tests._service import ray_tmpdir, run_amr

    storage = tmp_path / "s"
    with ray_tmpdir() as tmp:
        p = run_amr("run", SMOKE, "--local", "--storage", str(storage),
                    "--set", "ray.cpus_per_trial=3", tmp=tmp, timeout=300)  # fmt: skip
    assert p.returncode == 2, p.stdout + p.stderr
    assert p.stderr.strip().splitlines() == [
        "config error: ray.cpus_per_trial: 3 CPUs per trial, but the largest node has 2 (nodes: 1)"
    ]
    assert not storage.exists()


# -- every edge in one line (issue 20) --------------------------------------------------------
def test_a_name_too_long_for_a_directory_is_refused_before_ray(tmp_path, capsys):
    err = refused(capsys, [SMOKE, "--name", "n" * 101], storage=tmp_path / "store")
    assert err.startswith("config error: name: at most 100 characters")
    assert load_run_config(SMOKE, name="n" * 100).name == "n" * 100


@pytest.mark.parametrize(
    ("rule", "message"),
    [
        ("{member: 4}", "faults[0].member: no amr member 4 (a generation has 4)"),
        ("{arm: baseline, member: 2}", "faults[0].member: no baseline member 2 (a generation has 2)"),
        ("{generation: 3}", "faults[0].generation: no generation 3 (the run has 3)"),
    ],
)  # fmt: skip
def test_a_fault_rule_for_no_trial_is_refused(tmp_path, capsys, rule, message):
    err = refused(capsys, [SMOKE, "--set", f"faults=[{rule}]"], storage=tmp_path / "store")
    assert message in err
    # the last member and generation the smoke run has are fine
    load_config(SMOKE, ["faults=[{generation: 2, member: 3}, {arm: baseline, member: 1}]"])


def test_local_ray_honours_num_cpus():
    """--local is 2 CPUs unless the config asks for another number (never silently dropped)."""
    from amr_ray.service.experiment import local_cpus

    assert local_cpus(load_config(SMOKE)) == 2
    assert local_cpus(load_config(SMOKE, ["ray.num_cpus=3"])) == 3


def test_local_ray_is_started_with_num_cpus(monkeypatch):
    """What `--local` hands ray.init (recorded, no Ray started): the config's ray.num_cpus,
    and the console's 'on local Ray (num_cpus=N)' says so."""
    import ray

    from amr_ray.service import experiment

    calls = []
    monkeypatch.setattr(ray, "init", lambda **kw: calls.append(kw))
    where = experiment._init_ray(load_config(SMOKE, ["ray.num_cpus=3"]), local=True)
    assert where == "local Ray (num_cpus=3)"
    assert calls[0]["num_cpus"] == 3 and calls[0]["address"] == "local"
    assert experiment._init_ray(load_config(SMOKE), local=True) == "local Ray (num_cpus=2)"
    assert calls[1]["num_cpus"] == 2


def test_bench_shares_runs_env_check(capsys):
    assert main(["bench", "--env", "CartPole-v1", "--steps", "10"]) == 2
    err = capsys.readouterr().err.strip()
    assert err == "bench: --env: has a Discrete action space; DDPG needs a Box (got 'CartPole-v1')"


@pytest.fixture()
def small_store(tmp_path: Path) -> Path:
    """A written run (3 generations of 4 AMR + 2 baseline trials, no actors) under tmp_path."""
    from tests._results_data import write_run

    write_run(str(tmp_path / "runs"), generations=3, population=4, baseline=2, episodes=3)
    return tmp_path / "runs" / "reacher-test" / "results"


def test_evaluate_top_above_the_population_is_refused(small_store, tmp_path, capsys):
    before = _tree(tmp_path)
    assert main(["evaluate", str(small_store), "--top", "5", "--seeds", "2"]) == 2
    err = capsys.readouterr().err.strip()
    assert err == (
        "config error: --top: 5 genomes asked for, but generation 2 has 4"
        " (distinct genomes of ok AMR trials with a score value)"
    )
    assert _tree(tmp_path) == before


@pytest.mark.parametrize(
    ("command", "out", "blocker", "what"),
    [
        ("export", "afile", "afile", "a file, not a directory"),
        ("export", "afile/sub", "afile", "a file, not a directory"),
        ("report", "afile", "afile", "a file, not a directory"),
        ("report", "afile/sub/deeper", "afile", "a file, not a directory"),
        ("render", "afile/v.mp4", "afile", "a file, not a directory"),
        ("render", "adir.mp4", "adir.mp4", "a directory, not a file"),
    ],
)  # fmt: skip
def test_out_at_or_below_a_file_is_refused(small_store, tmp_path, capsys, command, out, blocker,
                                           what):  # fmt: skip
    (tmp_path / "afile").write_text("x")
    (tmp_path / "adir.mp4").mkdir()
    before = _tree(tmp_path)
    assert main([command, str(small_store), "--out", str(tmp_path / out)]) == 2
    err = capsys.readouterr().err.strip()
    assert err == f"amr-ray {command}: --out: {tmp_path / blocker} is {what}"
    assert _tree(tmp_path) == before


def test_render_without_an_extra_is_one_line(tmp_path):
    """`render` of a Pendulum-v1 run without pygame (classic control's extra): exit 2, one
    line, no video. pygame is made missing in the process (sys.modules), so the test runs
    whether or not it is installed here."""
    from tests._agents import actor_of, trained_run
    from tests._results_data import write_run

    w = write_run(str(tmp_path / "runs"), env="Pendulum-v1", generations=1, population=2,
                  baseline=1, episodes=3,
                  actor_of=actor_of(trained_run("Pendulum-v1")))  # fmt: skip
    out = tmp_path / "v.mp4"
    code = (
        "import sys; sys.modules['pygame'] = None; from amr_ray.cli import main;"
        f" raise SystemExit(main(['render', {w.results!r}, '--out', {str(out)!r}]))"
    )
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                       timeout=300)  # fmt: skip
    assert p.returncode == 2, p.stderr
    assert p.stderr.strip().splitlines() == [
        "amr-ray render: cannot render Pendulum-v1 here (DependencyNotInstalled: pygame is not"
        ' installed, run `pip install "gymnasium[classic_control]"`)'
    ]
    assert not out.exists() and not list(tmp_path.glob(".v*"))


@pytest.mark.parametrize(
    ("gl", "message"),
    [
        ("nonsense", "RuntimeError: invalid value for environment variable MUJOCO_GL: nonsense)"),
        # glfw without a display: MuJoCo finds no GL context (glfw itself only warns)
        ("glfw", "FatalError: an OpenGL platform library has not been loaded into this"),
    ],
)
def test_render_without_usable_gl_is_one_line(tmp_path, gl, message):
    """A real process with an unusable MUJOCO_GL over a store with a stored actor: exit 2,
    one line, no video (in a subprocess: this process may have MuJoCo loaded already)."""
    from tests._agents import actor_of, trained_run
    from tests._results_data import write_run

    w = write_run(str(tmp_path / "runs"), generations=1, population=2, baseline=1, episodes=3,
                  actor_of=actor_of(trained_run()))  # fmt: skip
    out = tmp_path / "v.mp4"
    env = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY")}
    env["MUJOCO_GL"] = gl
    p = subprocess.run(
        [sys.executable, "-m", "amr_ray", "render", w.results, "--out", str(out)],
        env=env, capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert p.returncode == 2, p.stderr
    (line,) = p.stderr.strip().splitlines()
    assert line.startswith(f"amr-ray render: cannot render Reacher-v5 here ({message}"), line
    assert not out.exists() and not list(tmp_path.glob(".v*"))


@pytest.mark.parametrize("name", ["a b", "a:b", "a?b", "a#b", "a*b", "na\u00efve", "a\\b"])
def test_a_name_with_characters_a_store_may_not_take_is_refused(tmp_path, capsys, name):
    """Only letters, digits, '_', '.' and '-': what every filesystem and object store key
    takes (':' and '\\' are not on Windows/SMB shares, '?' and '#' end a URI's path)."""
    err = refused(capsys, [SMOKE, "--name", name], storage=tmp_path / "store")
    assert err.startswith("config error: name: "), err
