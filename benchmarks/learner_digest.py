"""A digest of what the learner computes, to compare two commits' arithmetic bit for bit.

    python benchmarks/learner_digest.py > new.json
    PYTHONPATH=/path/to/other/checkout python benchmarks/learner_digest.py > old.json
    diff old.json new.json          # no output: the same numbers, bit for bit

Runs short real trials (3 episodes of at most 120 steps, learning from step 40, an
evaluation point every 2 episodes) of every paper env in both precisions, and on Reacher the
arms whose arithmetic differs (baseline, a reward shift, a reward control, the per-update
noise schedule, TD3, amr.freeze). Each line is a sha256 (first 16 hex digits) over the final
parameters, Adam moments, replay rows, episode and evaluation records (wall times zeroed)
and the random generator's state. The code under test is whichever `amr_ray` Python
imports, and the script prints its path on stderr: with this project installed editable
(scripts/setup.sh), that is the installed checkout whatever the working directory, so digest
another checkout by putting it first on PYTHONPATH, as above (this script can digest a
commit older than itself). A change that is meant to be only faster (loop order, fused
calls) must leave every line as it was.
"""

from __future__ import annotations

import hashlib
import json
import sys
from pathlib import Path

from amr_ray.config import load_config
from amr_ray.learner.controls import RewardControl
from amr_ray.learner.ddpg import AgentRun

GENOME = [((7 * i) % 11 - 5) / 5.0 for i in range(25)]  # a fixed, non-trivial AMR genome
CONTROL = RewardControl(0.3, (0.1, 0.2, 0.3))

# (env, precision, genome, settings, reward shift); "control" is the reward control above
CASES = [
    *(
        (env, precision, GENOME, [], 0.0)
        for env in ("Reacher-v5", "HalfCheetah-v5", "Ant-v5", "Swimmer-v5")
        for precision in ("float32", "float64")
    ),
    ("Reacher-v5", "float32", None, [], 0.0),
    ("Reacher-v5", "float32", GENOME, [], 1.5),
    ("Reacher-v5", "float32", GENOME, ["agent.noise_schedule=exponential_update"], 0.0),
    ("Reacher-v5", "float32", GENOME, ["agent.algorithm=td3"], 0.0),
    ("Reacher-v5", "float32", GENOME, ["amr.freeze=[2]"], 0.0),
    ("Reacher-v5", "float32", GENOME, ["control"], 0.0),
    ("HalfCheetah-v5", "float32", None, ["agent.algorithm=td3"], 0.0),
]


def digest(env, precision, genome, settings, shift) -> str:
    cfg = load_config(
        None,
        [
            f"env={env}",
            "agent.episodes=3",
            "agent.max_episode_steps=120",
            "agent.learning_starts=40",
            f"agent.precision={precision}",
            "agent.eval_every=2",
            "agent.eval_episodes=2",
            *(s for s in settings if s != "control"),
        ],
    )
    control = CONTROL if "control" in settings else None
    run = AgentRun(
        env, cfg.agent, cfg.amr, genome, seed=7, eval_seed=3, reward_shift=shift, control=control
    )
    for _ in run:
        pass
    agent, rb = run.agent, run.agent.replay
    h = hashlib.sha256()
    for name in agent._param_names():
        h.update(getattr(agent, name).tobytes())
    for moment in agent.adam.values():
        h.update(moment.tobytes())
    for rows in (rb.obs, rb.actions, rb.rewards, rb.next_obs, rb.terminated):
        h.update(rows[: rb.size].tobytes())
    h.update(json.dumps([r.to_dict() | {"wall_s": 0} for r in run.history]).encode())
    h.update(json.dumps([r.to_dict() for r in run.evaluations]).encode())
    h.update(json.dumps(agent.rng.bit_generator.state, default=str).encode())
    run.close()
    return h.hexdigest()[:16]


def main() -> int:
    import amr_ray

    print(f"learner_digest: digesting {Path(amr_ray.__file__).parent}", file=sys.stderr)
    out = {
        f"{env}|{precision}|{'amr' if genome else 'base'}|{' '.join(settings)}|{shift}": digest(
            env, precision, genome, settings, shift
        )
        for env, precision, genome, settings, shift in CASES
    }
    json.dump(out, sys.stdout, indent=1)
    print()
    return 0


if __name__ == "__main__":
    sys.exit(main())
