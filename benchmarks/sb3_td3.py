"""TD3 side by side: ``amr-ray bench`` (agent.algorithm=td3) vs Stable-Baselines3's TD3.

    python benchmarks/sb3_td3.py           # HalfCheetah-v5, 5000 timed steps, 3 repeats
    python benchmarks/sb3_td3.py --envs Reacher-v5,HalfCheetah-v5 --steps 3000 --repeats 1

Both learners get the settings of ``tune_configs/learners/halfcheetah_td3.yaml`` (one hidden
layer of 64 for actor and critics, lr 3e-4, batch 64, gamma 0.99, tau 0.005, policy delay 2,
target smoothing N(0, 0.2^2) clipped to 0.5, exploration N(0, 0.1^2)), one gradient update per
env step, learning from step ``--learning-starts`` on, on the same core (``taskset -c CPU``),
one thread each. Three columns per env, each a separate child process run one after the
other (never two at once):

- ``ours``: ``amr-ray bench --json`` with those settings; the AMR is on (beta = 1), as in
  every amr-ray trial, so it also pays the AMR's per-step features;
- ``sb3``: SB3 TD3 with its own replay buffer (no AMR);
- ``sb3+amr``: SB3 TD3 with ``amr_ray.integrations.sb3.AMRReplayBuffer`` and a random genome
  (what a researcher taking an evolved genome into SB3 pays for it).

Each prints env steps per second over the steady state (the steps after learning starts and
after a first timed chunk, so torch's and numba's first-call costs are excluded); the table
is the median over ``--repeats``. The figures depend on the host and its load: compare
columns within one run only, and note ``uptime``'s load average beside them.
"""

from __future__ import annotations

import argparse
import json
import os
import shlex
import shutil
import statistics
import sys
import tempfile
import time
from pathlib import Path

# compare.py's child runner: one thread, the repo on PYTHONPATH, the child's JSON report
from compare import run_child

HERE = Path(__file__).resolve().parent

# The preset's learner (tune_configs/learners/halfcheetah_td3.yaml), as --set overrides.
OURS_SET = {
    "algorithm": "td3",
    "policy_delay": 2,
    "target_noise": 0.2,
    "target_noise_clip": 0.5,
    "actor_hidden": 64,
    "critic_hidden": 64,
    "actor_lr": 0.0003,
    "critic_lr": 0.0003,
    "gamma": 0.99,
    "tau": 0.005,
    "batch_size": 64,
    "buffer_size": 100000,
    "noise_start": 0.1,
    "noise_end": 0.1,
}


def sb3_child(env_id: str, steps: int, learning_starts: int, amr: bool, seed: int) -> dict:
    """Runs in the child: SB3 TD3 for learning_starts + steps env steps; JSON on stdout."""
    import gymnasium as gym
    import numpy as np
    import torch
    from stable_baselines3 import TD3
    from stable_baselines3.common.noise import NormalActionNoise

    torch.set_num_threads(1)
    env = gym.make(env_id)
    n_act = env.action_space.shape[0]
    kwargs: dict = {}
    callback = None
    if amr:
        from amr_ray.integrations.sb3 import AMRCallback, AMRReplayBuffer

        callback = AMRCallback()  # binds the buffer to the model's networks (docs/sb3.md)

        genome = np.random.default_rng(seed).uniform(-1.0, 1.0, 25).tolist()
        kwargs = {
            "replay_buffer_class": AMRReplayBuffer,
            "replay_buffer_kwargs": {"genome": genome},
        }
    model = TD3(
        "MlpPolicy",
        env,
        learning_rate=3e-4,
        buffer_size=100_000,
        learning_starts=learning_starts,
        batch_size=64,
        tau=0.005,
        gamma=0.99,
        train_freq=1,
        gradient_steps=1,
        action_noise=NormalActionNoise(np.zeros(n_act), 0.1 * np.ones(n_act)),
        policy_delay=2,
        target_policy_noise=0.2,
        target_noise_clip=0.5,
        policy_kwargs={"net_arch": [64]},
        device="cpu",
        seed=seed,
        verbose=0,
        **kwargs,
    )
    # Fill to learning_starts plus a first learning chunk (first-call costs), then time.
    warm = learning_starts + max(steps // 5, 200)
    t0 = time.perf_counter()
    model.learn(total_timesteps=warm, callback=callback)
    warm_s = time.perf_counter() - t0
    t1 = time.perf_counter()
    model.learn(total_timesteps=steps, reset_num_timesteps=False, callback=callback)
    run_s = time.perf_counter() - t1
    return {"steps": steps, "steps_per_s": steps / run_s, "warmup_s": warm_s}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--envs", default="HalfCheetah-v5")
    ap.add_argument("--steps", type=int, default=5000, help="timed env steps per measurement")
    ap.add_argument("--learning-starts", type=int, default=1000)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--cpu", default="0", help="core for taskset -c; '' disables")
    ap.add_argument("--timeout", type=float, default=1800.0)
    ap.add_argument("--child", choices=["sb3", "sb3+amr"], help=argparse.SUPPRESS)
    ap.add_argument("--env", help=argparse.SUPPRESS)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)

    if args.child:
        amr = args.child == "sb3+amr"
        print(json.dumps(sb3_child(args.env, args.steps, args.learning_starts, amr, args.seed)))
        return 0

    pin = ["taskset", "-c", args.cpu] if args.cpu and shutil.which("taskset") else []
    exe = shutil.which("amr-ray")
    ours_base = [exe] if exe else [sys.executable, "-m", "amr_ray"]
    agent = {**OURS_SET, "learning_starts": args.learning_starts}
    sets = [x for k, v in agent.items() for x in ("--set", f"agent.{k}={v}")]
    print("load average before: {:.2f} {:.2f} {:.2f}".format(*os.getloadavg()))
    rows = []
    for env_id in args.envs.split(","):
        cols: dict[str, list[float]] = {"ours": [], "sb3": [], "sb3+amr": []}
        for rep in range(args.repeats):
            # bench's --steps counts the learning_starts steps too: time as many after them.
            n = str(args.learning_starts + args.steps)
            cmds = {
                "ours": [
                    *pin,
                    *ours_base,
                    "bench",
                    "--env",
                    env_id,
                    "--json",
                    "--seed",
                    str(rep),
                    "--steps",
                    n,
                    *sets,
                ]
            }
            for c in ("sb3", "sb3+amr"):
                cmds[c] = [
                    *pin,
                    sys.executable,
                    str(HERE / "sb3_td3.py"),  # absolute: the child runs in a scratch dir
                    "--child",
                    c,
                    "--env",
                    env_id,
                    "--steps",
                    str(args.steps),
                    "--learning-starts",
                    str(args.learning_starts),
                    "--seed",
                    str(rep),
                ]
            for col, cmd in cmds.items():
                with tempfile.TemporaryDirectory() as scratch:
                    res = run_child(cmd, args.timeout, Path(scratch))
                if "error" in res:
                    print(f"{env_id} {col} repeat {rep}: {res['error']} ({shlex.join(cmd)})")
                    continue
                cols[col].append(float(res["report"]["steps_per_s"]))
        med = {c: statistics.median(v) if v else float("nan") for c, v in cols.items()}
        rows.append((env_id, med, {c: len(v) for c, v in cols.items()}))
    print("load average after: {:.2f} {:.2f} {:.2f}".format(*os.getloadavg()))
    print()
    print("| env | ours: amr-ray TD3 + AMR | SB3 TD3 | SB3 TD3 + AMRReplayBuffer | ours / SB3 |")
    print("| --- | --- | --- | --- | --- |")
    for env_id, med, n in rows:
        ratio = med["ours"] / med["sb3"] if med["sb3"] > 0 else float("nan")
        print(
            f"| {env_id} | {med['ours']:,.0f} steps/s (n {n['ours']})"
            f" | {med['sb3']:,.0f} (n {n['sb3']}) | {med['sb3+amr']:,.0f} (n {n['sb3+amr']})"
            f" | {ratio:.1f}x |"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
