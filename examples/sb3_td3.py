"""Train Stable-Baselines3's TD3 with an evolved AMR genome (docs/sb3.md).

    pip install 'amr-ray[sb3]'
    python examples/sb3_td3.py results/smoke/results --env Pendulum-v1 --steps 20000

The genome comes from a results store (`--trial best` by default, or a trial id) or from an
`amr-ray export` directory; `--baseline` trains the same TD3 without it on the same seed.
Prints one JSON line per model: the mean raw return of its learning episodes (the score
amr-ray reports; rewards in replay are r + beta * A, scores are not) and of a few noise-free
evaluation episodes.
"""

from __future__ import annotations

import argparse
import json

import gymnasium as gym
import numpy as np
import torch
from stable_baselines3 import TD3
from stable_baselines3.common.evaluation import evaluate_policy
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.noise import NormalActionNoise

from amr_ray.integrations.sb3 import AMRCallback, AMRReplayBuffer, load_genome


def train(args: argparse.Namespace, buffer_kwargs: dict | None) -> dict:
    env = Monitor(gym.make(args.env))
    n_act = env.action_space.shape[0]
    amr = {} if buffer_kwargs is None else {
        "replay_buffer_class": AMRReplayBuffer,
        "replay_buffer_kwargs": buffer_kwargs,
    }  # fmt: skip
    model = TD3(
        "MlpPolicy",
        env,
        action_noise=NormalActionNoise(np.zeros(n_act), 0.1 * np.ones(n_act)),
        learning_starts=args.learning_starts,
        seed=args.seed,
        device="cpu",
        **amr,
    )
    model.learn(args.steps, callback=AMRCallback() if amr else None)
    learning = list(env.get_episode_rewards())  # a copy: evaluation episodes add to it
    eval_mean, _ = evaluate_policy(model, env, n_eval_episodes=args.eval_episodes)
    out = {
        "arm": "amr" if amr else "baseline",
        "env": args.env,
        "steps": args.steps,
        "seed": args.seed,
        "episodes": len(learning),
        "learning_return_mean": float(np.mean(learning)) if learning else None,
        "eval_return_mean": float(eval_mean),
    }
    if amr:
        buf = model.replay_buffer
        n = buf.buffer_size if buf.full else buf.pos
        out["mean_abs_beta_A"] = float(np.abs(buf.beta * buf.augmentations[:n]).mean())
    return out


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("source", help="a results store (<storage>/<name>/results) or export dir")
    p.add_argument("--trial", default="best", help="trial id or 'best' (results store only)")
    p.add_argument("--env", help="gymnasium env id (default: the genome's run's env)")
    p.add_argument("--steps", type=int, default=20_000)
    p.add_argument("--learning-starts", type=int, default=1000)
    p.add_argument("--eval-episodes", type=int, default=5)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--baseline", action="store_true", help="also train TD3 without the AMR")
    args = p.parse_args()
    torch.set_num_threads(1)  # small networks: one thread is faster than a contended pool
    stored = load_genome(args.source, args.trial)
    args.env = args.env or stored.env_id
    if args.env is None:
        p.error("--env: the source does not name its environment")
    print(json.dumps({"genome_from": str(args.source), "trial": stored.trial_id,
                      "beta": stored.beta, "evolved_on": stored.env_id}))  # fmt: skip
    print(json.dumps(train(args, stored.buffer_kwargs())))
    if args.baseline:
        print(json.dumps(train(args, None)))


if __name__ == "__main__":
    main()
