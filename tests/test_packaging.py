"""The package as a user installs it: the sdist and the wheel build, and the wheel installed
into a fresh venv without torch (at requirements.lock's versions) runs `amr-ray --help`, a
tiny `amr-ray run --local`, and `amr-ray export` says in one line that it needs torch.

Also the static side: requires-python, torch only in the extras, the lock pins every
dependency pyproject names.
"""

from __future__ import annotations

import os
import re
import resource
import shutil
import subprocess
import sys
import tarfile
import time
import tomllib
import zipfile
from pathlib import Path

import pytest
from _service import ray_tmpdir, table

ROOT = Path(__file__).resolve().parents[1]
LOCK = ROOT / "requirements.lock"


def _project() -> dict:
    return tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]


def _name(req: str) -> str:
    return re.split(r"[\[<>=!~;\s]", req, maxsplit=1)[0].lower().replace("_", "-")


def _locked() -> dict[str, str]:
    pins = {}
    for line in LOCK.read_text().splitlines():
        m = re.match(r"([A-Za-z0-9_.\-]+)==(\S+)", line)
        if m:
            pins[m.group(1).lower().replace("_", "-")] = m.group(2)
    return pins


def test_torch_is_an_extra_and_the_lock_pins_everything() -> None:
    project = _project()
    assert project["requires-python"] == ">=3.11"
    deps = [_name(d) for d in project["dependencies"]]
    assert "torch" not in deps
    extras = project["optional-dependencies"]
    assert "torch" in [_name(d) for d in extras["export"]]
    assert {"stable-baselines3", "torch"} <= {_name(d) for d in extras["sb3"]}
    pins = _locked()
    wanted = deps + [_name(d) for group in extras.values() for d in group]
    assert set(wanted) <= set(pins), sorted(set(wanted) - set(pins))
    # the CPU build, exactly the one scripts/setup.sh pins: CI never pulls a CUDA torch
    assert pins["torch"] == "2.13.0+cpu"
    assert "torch==2.13.0" in (ROOT / "scripts" / "setup.sh").read_text()
    assert not any(p.startswith("nvidia-") for p in pins)
    # every lower bound in pyproject admits the locked (tested) version
    from packaging.requirements import Requirement

    for req in project["dependencies"] + [d for group in extras.values() for d in group]:
        r = Requirement(req)
        assert r.specifier.contains(pins[_name(req)], prereleases=True), (req, pins[_name(req)])


def _run(cmd: list[str], **kw) -> subprocess.CompletedProcess[str]:
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=900, **kw)
    assert proc.returncode == 0, f"{cmd}:\n{proc.stdout[-2000:]}\n{proc.stderr[-3000:]}"
    return proc


@pytest.mark.slow
@pytest.mark.e2e
def test_the_wheel_installs_without_torch_and_runs(tmp_path: Path) -> None:
    timings: dict[str, float] = {}
    cpu0 = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.monotonic()
    # build from a copy: setuptools writes build/ and *.egg-info beside the sources
    src = tmp_path / "src"
    src.mkdir()
    for name in ("pyproject.toml", "README.md"):
        shutil.copy(ROOT / name, src / name)
    shutil.copytree(ROOT / "amr_ray", src / "amr_ray", ignore=shutil.ignore_patterns("__pycache__"))
    dist = tmp_path / "dist"
    # `python -m build` makes the sdist, then the wheel from the unpacked sdist: the sdist
    # must carry everything the wheel needs
    _run([sys.executable, "-m", "build", "--outdir", str(dist), str(src)])
    (wheel,) = dist.glob("amr_ray-*.whl")
    (sdist,) = dist.glob("amr_ray-*.tar.gz")
    names = zipfile.ZipFile(wheel).namelist()
    assert "amr_ray/py.typed" in names and "amr_ray/integrations/sb3.py" in names
    assert not any(n.startswith("tests/") for n in names)
    with tarfile.open(sdist) as tar:
        members = {m.split("/", 1)[-1] for m in tar.getnames()}
    assert {"pyproject.toml", "README.md", "amr_ray/integrations/genome.py"} <= members
    timings["build"] = time.monotonic() - t0

    t0 = time.monotonic()
    venv = tmp_path / "venv"
    _run([sys.executable, "-m", "venv", str(venv)])
    py, amr = venv / "bin" / "python", venv / "bin" / "amr-ray"
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "VIRTUAL_ENV")}
    env["PATH"] = f"{venv / 'bin'}{os.pathsep}{env.get('PATH', '')}"
    # with pip's bytecode compilation (as users install). With --no-compile (half the
    # install's CPU) Ray's first start then compiles its agents' modules itself: on this
    # loaded 2-core machine it missed Ray's fixed 30 s node start-up deadline twice in two runs
    _run([str(py), "-m", "pip", "install", "--quiet", "-c", str(LOCK), str(wheel)], env=env)
    timings["install"] = time.monotonic() - t0
    probe = "import importlib.util as u, amr_ray; print(u.find_spec('torch'), amr_ray.__file__)"
    out = _run([str(py), "-c", probe], env=env, cwd=tmp_path).stdout.split()
    assert out[0] == "None", "a plain install must not pull torch"
    assert out[1].startswith(str(venv)), f"amr_ray imported from {out[1]}, not the wheel"

    t0 = time.monotonic()
    assert "run" in _run([str(amr), "--help"], env=env, cwd=tmp_path).stdout
    proc = subprocess.run(
        [str(amr), "export", str(tmp_path / "none")],
        capture_output=True, text=True, env=env, cwd=tmp_path, timeout=120,
    )  # fmt: skip
    assert proc.returncode == 2
    assert proc.stderr.strip().splitlines() == [
        "amr-ray export: needs torch, which is not installed: pip install 'amr-ray[export]'"
    ]
    overrides = [
        "env=Pendulum-v1", f"storage={tmp_path / 'results'}", "ga.generations=1",
        "ga.population=2", "ga.parents=2", "ga.baseline_per_generation=0",
        "agent.episodes=2", "agent.learning_starts=100", "agent.eval_every=2",
    ]  # fmt: skip
    sets = [a for o in overrides for a in ("--set", o)]
    with ray_tmpdir() as ray_tmp:
        env["RAY_TMPDIR"] = ray_tmp
        env.pop("RAY_ADDRESS", None)
        config = ROOT / "tune_configs" / "smoke.yaml"
        _run([str(amr), "run", str(config), "--local", "--name", "wheel", *sets],
             env=env, cwd=tmp_path)  # fmt: skip
    results = tmp_path / "results" / "wheel" / "results"
    trials = table(results, "trials")
    assert len(trials) == 2 and set(trials.status) == {"ok"}
    assert set(trials.episodes) == {2}
    report = _run([str(amr), "report", str(results), "--out", str(tmp_path / "report")],
                  env=env, cwd=tmp_path).stdout  # fmt: skip
    assert "Pendulum-v1" in report
    bench = [str(amr), "bench", "--env", "Pendulum-v1", "--steps", "300", "--json"]
    assert '"steps_per_s"' in _run(bench, env=env, cwd=tmp_path).stdout
    for cmd in ("evaluate", "dashboard", "render"):
        _run([str(amr), cmd, "--help"], env=env, cwd=tmp_path)
    timings["commands"] = time.monotonic() - t0
    cpu1 = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = sum(getattr(cpu1, f) - getattr(cpu0, f) for f in ("ru_utime", "ru_stime"))
    walls = ", ".join(f"{k} {v:.0f}s" for k, v in timings.items())
    print(f"packaging: {walls} wall; {cpu:.0f}s CPU in its subprocesses")
