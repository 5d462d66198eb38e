# One change: sigma x0.9995 per gradient update from learning_starts on (the tutorial's
# schedule), instead of linear by episode.
# A reading of the paper (SPEC §3b, issue 15) on Reacher-v5 at the paper's GA budget
# (75 generations x 10 AMR agents + 2 baselines x 200 episodes). Everything not named here is
# the paper's text reading (SPEC §1-§3). Scores in every report stay raw.
name: reading-noise-exponential
env: Reacher-v5
seed: 0
storage: ./results
agent: {noise_schedule: exponential_update, noise_decay: 0.9995}
