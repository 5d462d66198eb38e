# The paper's four experiments as one study (Ramicic & Bonarini; SPEC §1-§3): Reacher,
# Swimmer, HalfCheetah and Ant, each evolved by 3 independent GA replicates (GA seeds 0, 1, 2),
# 12 populations in one `amr-ray run`. Every population follows the paper's protocol:
# 75 generations x 10 AMR agents x 200 learning episodes, top-5 parents, score-weighted
# crossover, mutation of 25% of genes by U(-0.1, 0.1), plus 2 paired baseline agents.
#
# One Searcher interleaves the populations: up to 12 x 12 = 144 trials run at once, and a
# population waiting at its generation barrier leaves its CPUs to the others. Each population's
# genomes, seeds and lineage are those of the same population run alone (same settings, same
# seed), e.g. `amr-ray run tune_configs/reacher.yaml --set seed=1` is population reacher-s1.
# Member keys carry the population: `reacher-s1.g003-amr-07`. `amr-ray report` prints each
# population and, per environment, the mean and 95% CI over the GA replicates.
#
# Submit it to a cluster (results and Tune's state on shared storage):
#   ray job submit --address http://127.0.0.1:8265 --runtime-env deploy/runtime_env.yaml \
#     --no-wait -- amr-ray run /home/ray/amr-ray/tune_configs/paper.yaml \
#     --storage s3://your-bucket/amr-ray
# Fewer replicates: delete entries below; the paper's single runs are the four `-s0` ones.
name: paper
env: Reacher-v5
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
# Each population: a name (letters, digits, '-', '_'; it prefixes the member keys) and what
# differs from the settings above: env, seed, and optionally ga / agent / amr fields.
populations:
  - {name: reacher-s0, env: Reacher-v5, seed: 0}
  - {name: reacher-s1, env: Reacher-v5, seed: 1}
  - {name: reacher-s2, env: Reacher-v5, seed: 2}
  - {name: swimmer-s0, env: Swimmer-v5, seed: 0}
  - {name: swimmer-s1, env: Swimmer-v5, seed: 1}
  - {name: swimmer-s2, env: Swimmer-v5, seed: 2}
  - {name: halfcheetah-s0, env: HalfCheetah-v5, seed: 0}
  - {name: halfcheetah-s1, env: HalfCheetah-v5, seed: 1}
  - {name: halfcheetah-s2, env: HalfCheetah-v5, seed: 2}
  - {name: ant-s0, env: Ant-v5, seed: 0}
  - {name: ant-s1, env: Ant-v5, seed: 1}
  - {name: ant-s2, env: Ant-v5, seed: 2}
