# Smoke experiment: the whole service end to end in a few minutes on 2 cores.
# A scaled-down paper protocol on Reacher-v5 (50-step episodes).
name: smoke
env: Reacher-v5
seed: 0
storage: ./results
ga:
  generations: 3
  population: 4
  parents: 2
  elites: 0
  mutation_rate: 0.25
  mutation_scale: 0.1
  baseline_per_generation: 2
agent:
  episodes: 20
  learning_starts: 200
ray:
  max_failures: 2
  checkpoint_s: 30.0
