# One change: learning starts once replay is full (10,000 transitions), not at 1000.
# A reading of the paper (SPEC §3b, issue 15) on Reacher-v5 at the paper's GA budget
# (75 generations x 10 AMR agents + 2 baselines x 200 episodes). Everything not named here is
# the paper's text reading (SPEC §1-§3). Scores in every report stay raw.
name: reading-learning-starts-full
env: Reacher-v5
seed: 0
storage: ./results
agent: {learning_starts: buffer_full}
