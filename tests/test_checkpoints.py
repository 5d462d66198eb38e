"""Trial checkpoint files (service/checkpoints.py): atomic, versioned, checked on load."""

from __future__ import annotations

import pickle

import numpy as np
import pytest

from amr_ray.config import load_config
from amr_ray.learner.ddpg import AgentRun
from amr_ray.service.checkpoints import MAGIC, Checkpoints, checkpoints_uri

MEMBER = {"key": "g001-amr-03", "seed": 7, "genome": [0.1] * 25, "arm": "amr", "generation": 1}


def test_round_trip_and_uri(tmp_path) -> None:
    assert (
        checkpoints_uri("s3://b/p?endpoint_override=x", "n")
        == "s3://b/p/n/checkpoints?endpoint_override=x"
    )
    c = Checkpoints.open(str(tmp_path))
    assert c.load(MEMBER) is None
    c.save(MEMBER, {"episode": 3, "x": np.arange(3.0)})
    got = c.load(MEMBER)
    assert got["episode"] == 3 and list(got["x"]) == [0.0, 1.0, 2.0]
    assert c.stored_keys() == ["g001-amr-03"]
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]  # no temp left
    assert c.delete("g001-amr-03") and c.load(MEMBER) is None and c.stored_keys() == []


@pytest.mark.parametrize(
    "damage",
    ["truncated", "garbage", "version", "other_member", "other_genome"],
)
def test_damaged_foreign_or_old_checkpoints_are_ignored(tmp_path, damage, caplog) -> None:
    c = Checkpoints.open(str(tmp_path))
    c.save(MEMBER, {"episode": 3})
    path = tmp_path / "g001-amr-03.ckpt"
    data = path.read_bytes()
    payload = pickle.loads(data[len(MAGIC) :])
    if damage == "truncated":
        path.write_bytes(data[: len(data) // 2])
    elif damage == "garbage":
        path.write_bytes(b"not a checkpoint")
    elif damage == "version":
        path.write_bytes(MAGIC + pickle.dumps({**payload, "version": 0}))
    elif damage == "other_member":
        path.write_bytes(MAGIC + pickle.dumps({**payload, "member": {**MEMBER, "seed": 8}}))
    else:
        other = {**MEMBER, "genome": [0.2] * 25}
        path.write_bytes(MAGIC + pickle.dumps({**payload, "member": other}))
    assert c.load(MEMBER) is None
    assert "ignored" in caplog.text


def test_fault_counter_survives_and_is_deleted_with_the_checkpoint(tmp_path) -> None:
    c = Checkpoints.open(str(tmp_path))
    assert c.count_fault("k", 2) and c.count_fault("k", 2) and not c.count_fault("k", 2)
    c.delete("k")
    assert c.count_fault("k", 1)


def test_a_learner_state_round_trips_through_a_checkpoint(tmp_path) -> None:
    cfg = load_config(None, ["env=Pendulum-v1", "agent.episodes=3", "agent.learning_starts=50"])
    member = {**MEMBER, "genome": [0.05] * 25}
    a = AgentRun(cfg.env, cfg.agent, cfg.amr, member["genome"], member["seed"])
    a.run_episode()
    c = Checkpoints.open(str(tmp_path))
    c.save(member, a.state_dict())
    b = AgentRun(cfg.env, cfg.agent, cfg.amr, member["genome"], member["seed"])
    b.load_state_dict(c.load(member))
    ra, rb = a.run_episode(), b.run_episode()
    assert ra.ret == rb.ret and b.episode == 2
    a.close()
    b.close()
