# The paper's text reading: the protocol as SPEC §1-§3 fix it (the project's default).
# A reading of the paper (SPEC §3b, issue 15) on Reacher-v5 at the paper's GA budget
# (75 generations x 10 AMR agents + 2 baselines x 200 episodes). Everything not named here is
# the paper's text reading (SPEC §1-§3). Scores in every report stay raw.
name: reading-text
env: Reacher-v5
seed: 0
storage: ./results
agent: {}
