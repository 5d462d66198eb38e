"""Config: the paper's defaults, overrides, and one clear line for every bad config."""

import json
import subprocess
import sys

import pyarrow.parquet as pq
import pytest

from amr_ray.cli import main
from amr_ray.config import ConfigError, from_dict, load_config, parse_value

ROOT = __import__("pathlib").Path(__file__).resolve().parents[1]


def test_defaults_are_the_papers_protocol():
    c = from_dict({})
    assert (c.ga.generations, c.ga.population, c.ga.parents, c.ga.elites) == (75, 10, 5, 0)
    assert (c.ga.mutation_rate, c.ga.mutation_scale) == (0.25, 0.1)
    a = c.agent
    assert (a.episodes, a.max_episode_steps, a.actor_hidden, a.critic_hidden) == (200, 2000, 30, 50)
    assert (a.actor_lr, a.critic_lr, a.gamma, a.tau) == (0.001, 0.002, 0.9, 0.01)
    assert (a.batch_size, a.buffer_size, a.noise_start, a.noise_end) == (32, 10_000, 3.0, 0.0)
    assert c.amr.beta == 1.0


@pytest.mark.parametrize("name", ["smoke", "reacher", "swimmer", "halfcheetah", "ant"])
def test_shipped_configs_load(name):
    c = load_config(ROOT / "tune_configs" / f"{name}.yaml")
    if name != "smoke":
        assert (c.ga.generations, c.ga.population, c.agent.episodes) == (75, 10, 200)


def test_overrides_use_dotted_paths_and_yaml_scalars():
    c = load_config(
        None,
        ["ga.population=12", "agent.actor_lr=1e-4", "env=Pendulum-v1", "ray.reuse_actors=false"],
    )
    assert c.ga.population == 12 and c.agent.actor_lr == 1e-4 and c.env == "Pendulum-v1"
    assert c.ray.reuse_actors is False
    assert parse_value("3") == 3 and parse_value("1e-3") == 0.001 and parse_value("abc") == "abc"


BAD = [
    (["nope=1"], "nope: unknown key"),
    (["ga.populaton=3"], "ga.populaton: unknown key"),
    (["ga.population=ten"], "ga.population:"),
    (["ga.population=2.5"], "ga.population:"),
    (["ray.reuse_actors=3"], "ray.reuse_actors:"),
    (["ga.parents=11"], "ga.parents: must be <= population"),
    (["ga.mutation_rate=1.5"], "ga.mutation_rate:"),
    (["ga.mutation_rate=-0.1"], "ga.mutation_rate:"),
    (["agent.gamma=2"], "agent.gamma:"),
    (["agent.episodes=0"], "agent.episodes:"),
    (["ga.generations=-1"], "ga.generations:"),
    (["agent.buffer_size=0"], "agent.buffer_size:"),
    ([".nan=1"], "config error"),
    (["agent.actor_lr=.nan"], "agent.actor_lr:"),
    (["amr.beta=.inf"], "amr.beta:"),
    (["env=NoSuchEnv-v9"], "env: unknown gymnasium env id 'NoSuchEnv-v9'"),
    (["ga.baseline_per_generation=20"], "ga.baseline_per_generation:"),
]


@pytest.mark.parametrize(("overrides", "message"), BAD)
def test_bad_values_name_the_field(overrides, message):
    with pytest.raises(ConfigError) as e:
        load_config(None, overrides)
    line = str(e.value)
    assert "\n" not in line and line.startswith("config error: ")
    assert message in line


def test_bad_files(tmp_path):
    with pytest.raises(ConfigError, match="no such file"):
        load_config(tmp_path / "missing.yaml")
    bad = tmp_path / "bad.yaml"
    bad.write_text("ga: [1, 2\n  population: 3\n")
    with pytest.raises(ConfigError, match="not valid YAML"):
        load_config(bad)
    lst = tmp_path / "list.yaml"
    lst.write_text("- 1\n- 2\n")
    with pytest.raises(ConfigError, match="top level must be a mapping"):
        load_config(lst)
    unreadable = tmp_path / "dir.yaml"
    unreadable.mkdir()
    with pytest.raises(ConfigError, match="cannot read"):
        load_config(unreadable)


@pytest.mark.parametrize(
    "args",
    [
        ["--set", "ga.parents=11"],
        ["--set", "ga.mutation_rate=2"],
        ["--set", "agent.episodes=0"],
        ["--set", "env=Nope-v1"],
        ["--set", "foo.bar=1"],
    ],
)
def test_run_with_a_bad_config_starts_nothing_and_writes_nothing(tmp_path, capsys, args):
    import ray

    storage = tmp_path / "store"
    code = main(
        ["run", str(ROOT / "tune_configs" / "smoke.yaml"), "--storage", str(storage), *args]
    )
    err = capsys.readouterr().err.strip()
    assert code == 2
    assert len(err.splitlines()) == 1 and err.startswith("config error: "), err
    assert not ray.is_initialized()
    assert not storage.exists()


def test_run_missing_file_exits_2_with_one_line(tmp_path):
    p = subprocess.run(
        [
            sys.executable,
            "-m",
            "amr_ray",
            "run",
            str(tmp_path / "nope.yaml"),
            "--storage",
            str(tmp_path / "s"),
        ],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert p.returncode == 2
    assert p.stderr.strip().splitlines() == [
        f"config error: {tmp_path / 'nope.yaml'}: no such file"
    ]
    assert "Traceback" not in p.stderr and not (tmp_path / "s").exists()


def test_existing_experiment_needs_resume(tmp_path, capsys):
    results = tmp_path / "smoke" / "results"
    results.mkdir(parents=True)
    # the store holds a run (the store decides, not Tune's experiment state)
    (results / "run.json").write_text('{"run_id": "abc", "config": {}}')
    code = main(["run", str(ROOT / "tune_configs" / "smoke.yaml"), "--storage", str(tmp_path)])
    assert code == 2
    err = capsys.readouterr().err
    assert "pass --resume" in err and len(err.strip().splitlines()) == 1


def test_resume_of_nothing_is_an_error(tmp_path, capsys):
    smoke = str(ROOT / "tune_configs" / "smoke.yaml")
    code = main(["run", smoke, "--storage", str(tmp_path), "--resume"])
    assert code == 2
    err = capsys.readouterr().err
    assert "no experiment 'smoke'" in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "smoke").exists()


def test_resume_with_a_changed_config_names_the_fields(tmp_path, capsys):
    from amr_ray.config import load_config, to_dict

    smoke = str(ROOT / "tune_configs" / "smoke.yaml")
    results = tmp_path / "smoke" / "results"
    results.mkdir(parents=True)
    cfg = to_dict(load_config(smoke))
    (results / "run.json").write_text(json.dumps({"run_id": "abc", "config": cfg}))
    args = ["run", smoke, "--storage", str(tmp_path), "--resume"]
    code = main([*args, "--set", "agent.gamma=0.5", "--set", "seed=3"])
    assert code == 2
    err = capsys.readouterr().err.strip()
    assert err.endswith(
        "differs from the run's in agent.gamma, seed (only ga.generations may grow)"
    )
    code = main([*args, "--set", "ga.generations=1"])  # fewer generations: a change too
    assert code == 2 and "ga.generations" in capsys.readouterr().err


def test_evaluation_and_fitness_measure_fields():
    c = from_dict({})
    assert (c.agent.eval_every, c.agent.eval_episodes, c.ga.fitness) == (20, 5, "score")
    c = load_config(None, ["ga.fitness=eval_auc", "agent.eval_every=10", "agent.eval_episodes=3"])
    assert (c.agent.eval_every, c.agent.eval_episodes, c.ga.fitness) == (10, 3, "eval_auc")
    assert load_config(None, ["agent.eval_every=0"]).agent.eval_every == 0  # score needs none


@pytest.mark.parametrize(
    ("overrides", "message"),
    [
        (["ga.fitness=eval_final", "agent.eval_every=0"], "ga.fitness: 'eval_final' needs"),
        (["ga.fitness=eval_auc", "agent.eval_every=0"], "ga.fitness: 'eval_auc' needs"),
        (["ga.fitness=best"], "ga.fitness:"),
        (["agent.eval_every=-1"], "agent.eval_every:"),
        (["agent.eval_every=2.5"], "agent.eval_every:"),
        (["agent.eval_episodes=0"], "agent.eval_episodes:"),
    ],
)
def test_bad_evaluation_fields_name_the_field(overrides, message):
    with pytest.raises(ConfigError) as e:
        load_config(None, overrides)
    line = str(e.value)
    assert "\n" not in line and line.startswith("config error: ") and message in line


@pytest.mark.e2e
def test_resume_over_a_damaged_trial_file_names_it_and_reruns_it(tmp_path, capsys):
    from amr_ray.config import load_config, to_dict

    smoke = str(ROOT / "tune_configs" / "smoke.yaml")
    results = tmp_path / "smoke" / "results"
    (results / "trials" / "generation=0").mkdir(parents=True)
    cfg = to_dict(load_config(smoke, [f"storage={tmp_path}", "ga.generations=1"]))
    (results / "run.json").write_text(json.dumps({"run_id": "abc", "config": cfg}))
    bad = results / "trials" / "generation=0" / "g000-amr-00.parquet"
    bad.write_bytes(b"PAR1 not really")
    code = main(["run", smoke, "--storage", str(tmp_path), "--resume", "--set", "ga.generations=1"])
    assert code == 0
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and str(bad) in err and "moved to _damaged/" in err
    assert (results / "_damaged").exists()
    assert pq.read_table(bad).num_rows == 1  # re-run and written afresh


def test_start_or_resume_takes_the_path_the_store_says(tmp_path, capsys):
    from amr_ray.config import load_config, to_dict

    smoke = str(ROOT / "tune_configs" / "smoke.yaml")
    results = tmp_path / "smoke" / "results"
    (results / "trials" / "generation=0").mkdir(parents=True)
    (results / "trials" / "generation=0" / "g000-amr-00.parquet").write_bytes(b"x")
    args = ["run", smoke, "--storage", str(tmp_path), "--start-or-resume"]
    # no run.json: a new run, which a store holding trial files refuses
    assert main(args) == 2 and "pass --resume" in capsys.readouterr().err
    # a run.json: a resume, with --resume's config check
    cfg = to_dict(load_config(smoke))
    (results / "run.json").write_text(json.dumps({"run_id": "abc", "config": cfg}))
    assert main([*args, "--set", "agent.tau=0.5"]) == 2
    assert "differs from the run's in agent.tau" in capsys.readouterr().err


# --- agent.precision: a run keeps the precision it ran with ------------------------------------
def test_precision_defaults_to_float32_and_older_records_read_as_float64():
    from amr_ray.config import recorded_config, resume_config, to_dict

    cfg = from_dict({})
    assert cfg.agent.precision == "float32"
    legacy = to_dict(cfg)
    del legacy["agent"]["precision"]  # a run.json written before the field existed
    assert from_dict(recorded_config(legacy)).agent.precision == "float64"
    assert recorded_config(to_dict(cfg))["agent"]["precision"] == "float32"  # recorded: kept
    assert resume_config(cfg, legacy).agent.precision == "float64"
    assert resume_config(cfg, to_dict(cfg)) is cfg


def test_resume_of_a_run_recorded_before_precision_continues_at_float64(tmp_path, capsys):
    from amr_ray.config import load_config, to_dict
    from amr_ray.service.experiment import check_store, resumed

    smoke = str(ROOT / "tune_configs" / "smoke.yaml")
    results = tmp_path / "smoke" / "results"
    results.mkdir(parents=True)
    cfg = load_config(smoke, ["storage=" + str(tmp_path)])
    legacy = to_dict(cfg)
    del legacy["agent"]["precision"]
    (results / "run.json").write_text(json.dumps({"run_id": "abc", "config": legacy}))
    again = resumed(cfg)  # the same config file as then: precision not set, default float32
    assert again.agent.precision == "float64"
    assert "continues at float64" in capsys.readouterr().err
    assert check_store(again, resume=True) is not None  # no change: it resumes
    args = ["run", smoke, "--storage", str(tmp_path), "--resume", "--set", "agent.gamma=0.5"]
    assert main(args) == 2
    assert (
        capsys.readouterr()
        .err.strip()
        .endswith("differs from the run's in agent.gamma (only ga.generations may grow)")
    )


def test_resume_of_a_float64_run_under_the_float32_default_is_refused(tmp_path, capsys):
    from amr_ray.config import load_config, to_dict

    smoke = str(ROOT / "tune_configs" / "smoke.yaml")
    results = tmp_path / "smoke" / "results"
    results.mkdir(parents=True)
    cfg = to_dict(load_config(smoke, ["agent.precision=float64"]))
    (results / "run.json").write_text(json.dumps({"run_id": "abc", "config": cfg}))
    assert main(["run", smoke, "--storage", str(tmp_path), "--resume"]) == 2
    assert "differs from the run's in agent.precision" in capsys.readouterr().err


@pytest.mark.parametrize(
    "path", sorted(p.relative_to(ROOT).as_posix() for p in (ROOT / "tune_configs").rglob("*.yaml"))
)
def test_every_shipped_config_validates(path):
    load_config(ROOT / path)


def test_replicates_halves_are_the_whole_study_split_by_search():
    """tune_configs/replicates/ holds the two halves of halfcheetah_replicates.yaml for
    machines that run it in sittings: together its populations, all else the same."""
    whole = load_config(ROOT / "tune_configs" / "halfcheetah_replicates.yaml")
    halves = [
        load_config(ROOT / "tune_configs" / "replicates" / f"halfcheetah_{k}.yaml")
        for k in ("amr", "affine")
    ]
    assert [p for h in halves for p in h.populations] == whole.populations
    drop = {"name", "populations"}
    for h in halves:
        assert h.model_dump(exclude=drop) == whole.model_dump(exclude=drop)


def test_replicates_fourth_seed_is_the_amr_half_but_its_population():
    """halfcheetah_amr_s0.yaml is the AMR half's protocol with GA seed 0 (issue 16's fourth
    replicate): the report pools replicates across runs only by an equal protocol."""
    half = load_config(ROOT / "tune_configs" / "replicates" / "halfcheetah_amr.yaml")
    s0 = load_config(ROOT / "tune_configs" / "replicates" / "halfcheetah_amr_s0.yaml")
    drop = {"name", "populations"}
    assert s0.model_dump(exclude=drop) == half.model_dump(exclude=drop)
    assert [(p.name, p.seed, p.amr) for p in s0.populations] == [("amr-s0", 0, {})]
    assert 0 not in {p.seed for p in half.populations}
