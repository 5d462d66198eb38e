# One change: the GA selects on the augmented score (the sum of r' = r + beta*A), the
# accounting reading of Algorithm 1, which writes r_t <- r_t + A_t before the score is summed.
# Reports still compare raw scores.
# A reading of the paper (SPEC §3b, issue 15) on Reacher-v5 at the paper's GA budget
# (75 generations x 10 AMR agents + 2 baselines x 200 episodes). Everything not named here is
# the paper's text reading (SPEC §1-§3). Scores in every report stay raw.
name: reading-fitness-augmented
env: Reacher-v5
seed: 0
storage: ./results
ga: {fitness: augmented}
