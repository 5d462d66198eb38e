# One change: the reward scaled by 0.1 before the AMR and storage (the tutorial's r / 10).
# A reading of the paper (SPEC §3b, issue 15) on Reacher-v5 at the paper's GA budget
# (75 generations x 10 AMR agents + 2 baselines x 200 episodes). Everything not named here is
# the paper's text reading (SPEC §1-§3). Scores in every report stay raw.
name: reading-reward-scale
env: Reacher-v5
seed: 0
storage: ./results
agent: {reward_scale: 0.1}
