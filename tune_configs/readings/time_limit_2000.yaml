# One change: 2000-step episodes (the env's 50-step limit replaced), the text's noise.
# A reading of the paper (SPEC §3b, issue 15) on Reacher-v5 at the paper's GA budget
# (75 generations x 10 AMR agents + 2 baselines x 200 episodes). Everything not named here is
# the paper's text reading (SPEC §1-§3). Scores in every report stay raw.
name: reading-time-limit-2000
env: Reacher-v5
seed: 0
storage: ./results
agent: {time_limit: 2000}
