# The baseline-only grid of readings on Reacher-v5 (issue 15, SPEC §3b): plain DDPG, no GA,
# 4 seeds per cell, 200 learning episodes, so the reading that can host the paper's claim is
# found before any GA runs. `amr-ray report` prints each cell's room check (noise ceiling,
# baseline vs zero-action and random policy). Every cell has the same seed, so cells pair.
#   amr-ray run tune_configs/readings/grid_reacher.yaml --local
name: grid-reacher
env: Reacher-v5
seed: 0
storage: ./results
ga:
  generations: 1
  population: 0  # baseline only
  baseline_per_generation: 4
agent:
  episodes: 200
populations:
  # the paper's text: the env's 50-step episodes, sigma 3 -> 0 linear by episode
  - name: text
  # the text's "limited to a maximum of 2000" read as 2000-step episodes, noise as in the text
  - name: t2000-linear
    agent: {time_limit: 2000}
  # every tutorial choice: 2000 steps, sigma x0.9995 per update, learning once the buffer is
  # full, r / 10 stored
  - name: tutorial
    agent:
      time_limit: 2000
      noise_schedule: exponential_update
      noise_decay: 0.9995
      learning_starts: buffer_full
      reward_scale: 0.1
  # the tutorial reading with the raw reward scale
  - name: tutorial-r1
    agent:
      time_limit: 2000
      noise_schedule: exponential_update
      noise_decay: 0.9995
      learning_starts: buffer_full
