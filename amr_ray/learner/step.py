"""Algorithm 1's work between two env steps, in one compiled call (`DDPGAgent.observe`).

After `env.step(a)` a DDPG/AMR agent computes A of the transition with its current networks,
stores r' = r_c + beta * A + shift in replay, takes one update once replay is warm, and
chooses the next action with the updated actor. Done as four Python calls (augment, the
replay write, learn, act) that is four dispatches into compiled code plus the Python around
them: on the paper's Reacher about as much time as the arithmetic itself. Here it is one
call, doing the same arithmetic in the same order with the same compiled helpers
(`kernels.py`, `amr.py`), so a run learns bit for bit what the four calls learn
(tests/test_learner.py runs both). The random draws are made here too, from the agent's
own generator (draws.py: its PCG64 state advanced in place, NumPy's algorithms), in the order
the four calls make them: the minibatch's uniforms, then the next action's normals.
"""

from __future__ import annotations

import numpy as np

from amr_ray.learner.amr import _augmentation, _features
from amr_ray.learner.draws import next_double, standard_normal
from amr_ray.learner.jit import entry
from amr_ray.learner.kernels import _explore, _replay_update, _td_error


@entry
def observe(
    genome, beta, shift,
    actor, critic, actor_t, critic_t,
    m_actor, v_actor, m_critic, v_critic,
    obs, actions, rewards, next_obs, terminated,
    ha, hc, low, high, gamma, tau, actor_lr, critic_lr,
    rng_state, step, row, s, a, r, r_control, s2, done, n_u, size, sigma, n_z,
):  # fmt: skip
    """The step after env.step for the transition (s, a, r, s2, done):

        A   = A_genome(|delta|, r, H(s), H(s')), delta with the current networks
              (0 when `genome` is empty: the baseline)                 DDPGAgent.augment
        r'  = r_control + beta * A + shift  -> replay row `row`         DDPGAgent.remember
        one update on the replay rows floor(u * size) of n_u uniforms u DDPGAgent.learn
              (none when n_u is 0; `size` counts this transition)
        a'  = clip(mu(s2) + sigma * z, low, high) of n_z normals z      DDPGAgent.act
              (none when n_z is 0: the episode ended)

    u and z come from the generator whose PCG64 state `rng_state` views (draws.LiveState),
    u first, as Generator.random(n_u) and then .standard_normal(n_z) would draw them.

    `r` is the reward as the agent sees it (the AMR's feature), `r_control` the same after a
    reward control (= r without one). The arguments before `rng_state` are the agent's for its
    whole life (arrays updated in place: DDPGAgent passes them as one tuple); those from it on
    are the step's. Returns (A, r', critic_loss, actor_loss, a'), the losses NaN without an
    update and a' empty without a next action."""
    aug = 0.0
    if genome.shape[0]:
        delta = _td_error(actor_t, critic, critic_t, s, a, r, s2, done, ha, hc, low, high, gamma)
        aug = _augmentation(genome, _features(delta, r, s, s2))
    stored = r_control + beta * aug + shift
    obs[row] = s
    actions[row] = a
    rewards[row, 0] = stored
    next_obs[row] = s2
    terminated[row, 0] = done
    critic_loss = actor_loss = np.nan
    if n_u:
        idx = np.empty(n_u, np.int64)
        for i in range(n_u):  # ReplayBuffer.sample_indices: floor(u * size)
            idx[i] = np.int64(next_double(rng_state) * size)
        critic_loss, actor_loss = _replay_update(
            actor, critic, actor_t, critic_t,
            m_actor, v_actor, m_critic, v_critic, step,
            obs, actions, rewards, next_obs, terminated, idx,
            ha, hc, low, high, gamma, tau, actor_lr, critic_lr,
        )  # fmt: skip
    if n_z:
        noise = np.empty(n_z)
        for k in range(n_z):  # DDPGAgent.act: sigma * N(0, 1)
            noise[k] = sigma * standard_normal(rng_state)
        next_a = _explore(actor, s2, noise, ha, low, high)
    else:
        next_a = np.empty(0, actor.dtype)
    return aug, stored, critic_loss, actor_loss, next_a
