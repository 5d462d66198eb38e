# Half of ../halfcheetah_replicates.yaml, for a 2-core machine that runs it in sittings:
# the AMR populations only, same budget, controls and held-out stage. Its across-replicates
# summary is the AMR line of the whole study's; the AMR - affine contrast needs both
# halves: `amr-ray report <storage>` prints it from both stores ("across runs").
#
#   amr-ray run tune_configs/replicates/halfcheetah_amr.yaml --local --storage /work/runs --start-or-resume
name: halfcheetah-replicates-amr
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
  - {name: amr-s1, seed: 1}
  - {name: amr-s2, seed: 2}
  - {name: amr-s3, seed: 3}
