"""The agent with the paper's settings clearly learns a simple task (SPEC §1)."""

import numpy as np
import pytest

from amr_ray.config import AgentConfig, AMRConfig
from amr_ray.learner.ddpg import AgentRun


@pytest.mark.parametrize("genome_seed", [None, 0])
def test_pendulum_learns_well_beyond_random(genome_seed):
    # the paper's settings; only the episode count is cut to fit CI (6,000 steps)
    cfg = AgentConfig(episodes=30, max_episode_steps=200)
    genome = None if genome_seed is None else np.random.default_rng(genome_seed).uniform(-1, 1, 25)
    returns = [r.ret for r in AgentRun("Pendulum-v1", cfg, AMRConfig(), genome, seed=3)]
    first, last = np.mean(returns[:5]), np.mean(returns[-5:])
    # a random policy scores about -1200 on Pendulum; a learned one swings up to > -400
    assert first < -900, returns
    assert last > -450, returns
