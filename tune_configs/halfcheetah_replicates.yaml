# Issue 16, runs 1-2 as one command: HalfCheetah-v5 at the reduced budget of docs/results.md
# §3 (12 generations x (10 AMR + 2 baseline) x 60 episodes), as GA replicates: three GA
# seeds of the AMR and, at the same budget (same population, generations, seeds and
# selection), three of the compute-matched search that evolves only (c, k) of
# r' = (1 + k) r + c (amr.kind: affine). After the GA, every population's top 3 genomes are
# held out on 20 fresh seeds with the controls below (`heldout:`), and the run ends with the
# across-replicates summary (also in `amr-ray report <storage>`), one line per protocol:
# "HalfCheetah-v5" (the AMR) and "HalfCheetah-v5 (amr.kind=affine)".
#
#   amr-ray run tune_configs/halfcheetah_replicates.yaml --local --storage /work/runs
#   (Ctrl-C stops it; the same command with --resume continues whichever stage is unfinished)
#
# Cost on 2 cores (measured rates of issue 16): each GA ~8.6M agent-steps (~12-20 min on a
# quiet machine); each held-out stage 3 x 20 x (AMR, shift, affine, realised) + 20 baseline
# + 20 random + 5 x 10 sweep + 20 best shift = 350 trials of 60k steps. Cut `heldout.seeds`
# or the populations for a first look.
name: halfcheetah-replicates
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
  - {name: affine-s1, seed: 1, amr: {kind: affine}}
  - {name: affine-s2, seed: 2, amr: {kind: affine}}
  - {name: affine-s3, seed: 3, amr: {kind: affine}}
