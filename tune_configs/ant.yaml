# The paper's protocol on Ant-v5 (Ramicic & Bonarini; SPEC §1-§3):
# 75 generations x 10 AMR agents x 200 learning episodes, top-5 parents, score-weighted
# crossover, mutation of 25% of genes by U(-0.1, 0.1), plus 2 paired baseline agents.
name: ant
env: Ant-v5
seed: 0
storage: ./results
ga:
  generations: 75
  population: 10
  parents: 5
  elites: 0
  mutation_rate: 0.25
  mutation_scale: 0.1
  baseline_per_generation: 2
agent:
  episodes: 200
  max_episode_steps: 2000
  actor_hidden: 30
  critic_hidden: 50
  actor_lr: 0.001
  critic_lr: 0.002
  gamma: 0.9
  tau: 0.01
  batch_size: 32
  buffer_size: 10000
  learning_starts: 1000
  noise_start: 3.0
  noise_end: 0.0
amr:
  beta: 1.0
ray:
  cpus_per_trial: 1
  max_failures: 3
  checkpoint_s: 30.0
