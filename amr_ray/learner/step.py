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
the four calls make them: the minibatch's uniforms, then the next action's normals. The
uniforms of the next step's minibatch are drawn at the end of this one (the next draws in
the stream either way) and its replay rows prefetched, so that they arrive in cache while
the simulator runs instead of stalling the update.
"""

from __future__ import annotations

import numpy as np

from amr_ray.learner.amr import _augmentation, _features
from amr_ray.learner.draws import next_double, standard_normal
from amr_ray.learner.jit import entry, helper, prefetch
from amr_ray.learner.kernels import _explore, _replay_update, _td_error


@helper
def _draw_rows(idx, rng_state, size):
    """ReplayBuffer.sample_indices in place: idx[i] = floor(u_i * size), u ~ U[0, 1)."""
    for i in range(idx.shape[0]):
        idx[i] = np.int64(next_double(rng_state) * size)


@helper
def _prefetch_rows(x, idx):
    """Ask for every cache line of the rows `idx` of x (jit.prefetch: a hint, no values)."""
    line = max(1, 64 // x.itemsize)  # elements per 64-byte cache line
    for i in range(idx.shape[0]):
        for j in range(0, x.shape[1], line):
            prefetch(x, idx[i], j)


@entry
def observe(
    genome, beta, shift,
    actor, critic, actor_t, critic_t,
    m_actor, v_actor, m_critic, v_critic,
    obs, actions, rewards, next_obs, terminated, idx,
    ha, hc, low, high, gamma, tau, actor_lr, critic_lr,
    rng_state, step, row, s, a, r, r_control, s2, done,
    updates, drawn, size, sigma, n_z, size_next,
):  # fmt: skip
    """The step after env.step for the transition (s, a, r, s2, done):

        A   = A_genome(|delta|, r, H(s), H(s')), delta with the current networks
              (0 when `genome` is empty: the baseline)                 DDPGAgent.augment
        r'  = r_control + beta * A + shift  -> replay row `row`         DDPGAgent.remember
        one update (if `updates`) on the replay rows idx = floor(u * size) DDPGAgent.learn
              of len(idx) uniforms u (`size` counts this transition)
        a'  = clip(mu(s2) + sigma * z, low, high) of n_z normals z      DDPGAgent.act
              (none when n_z is 0: the episode ended)
        the next step's rows idx = floor(u * size_next), if size_next > 0, and a prefetch
              of those rows (what DDPGAgent.learn draws first at the next step)

    u and z come from the generator whose PCG64 state `rng_state` views (draws.LiveState),
    in the order the four calls draw them: a step's u (drawn at the step before, at the end,
    when `drawn`), its z, the next step's u. Drawing the next rows a step early moves no
    draw in the stream; it lets their cache lines arrive while the simulator runs. (In a
    compiled loop of updates, random rows cost ~6 of a Reacher update's ~21 us; in the
    learning loop the prefetch measured ~3% of a step: benchmarks/README.md.)
    The caller passes size_next > 0 only when the next step is in this episode (n_z > 0)
    and will update, i.e. its replay size, min(size + 1, capacity), is warm.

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
    if updates:
        if not drawn:
            _draw_rows(idx, rng_state, size)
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
    if size_next:
        _draw_rows(idx, rng_state, size_next)
        for x in (obs, actions, rewards, next_obs, terminated):
            _prefetch_rows(x, idx)
    return aug, stored, critic_loss, actor_loss, next_a
