# The fourth AMR replicate of ../halfcheetah_replicates.yaml's protocol (issue 16's run 1:
# ">= 4 replicates"): GA seed 0, §3's seed, whose store is gone. Everything but the
# population is halfcheetah_amr.yaml's (a test checks it), so its protocol label is the same
# and `amr-ray report <storage>` pools it with amr-s1..s3 ("replicates across runs").
#
#   amr-ray run tune_configs/replicates/halfcheetah_amr_s0.yaml --local --storage /work/runs --start-or-resume
name: halfcheetah-replicates-amr-s0
env: HalfCheetah-v5
ga:
  generations: 12
  population: 10
  parents: 5
  baseline_per_generation: 2
agent:
  episodes: 60
  eval_every: 10
  eval_episodes: 3
controls:
  shifts: [-3.0, -2.0, -1.0, -0.5, 0.5]
  selection_seeds: 10
  affine: true
  realised: true
heldout:
  top: 3
  seeds: 20
populations:
  - {name: amr-s0, seed: 0}
