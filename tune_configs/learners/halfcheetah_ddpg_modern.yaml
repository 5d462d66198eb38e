# DDPG with today's usual settings (the TD3 paper's "OurDDPG" choices) on HalfCheetah-v5 at the reduced GA
# budget of docs/results.md §3 (12 generations x 10 AMR + 2 baselines x 60 episodes), next to
# ../halfcheetah.yaml (the paper's 2015 DDPG). Issue 19: does the AMR's effect survive a
# competent modern learner? The networks stay one hidden layer (the kernels' architecture),
# wider than the paper's; exploration is a constant sigma 0.1 (in action units, the
# bounds are +-1), gamma 0.99, tau 0.005, lr 3e-4 (the TD3 paper's).
name: halfcheetah-ddpg-modern
env: HalfCheetah-v5
seed: 0
storage: ./results
ga:
  generations: 12
  population: 10
  parents: 5
  baseline_per_generation: 2
agent:
  algorithm: ddpg
  episodes: 60
  actor_hidden: 64
  critic_hidden: 64
  actor_lr: 0.0003
  critic_lr: 0.0003
  gamma: 0.99
  tau: 0.005
  batch_size: 64
  buffer_size: 100000
  learning_starts: 5000
  noise_start: 0.1
  noise_end: 0.1
  eval_every: 10
  eval_episodes: 3
