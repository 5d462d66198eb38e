# The tutorial reading: every choice of the DDPG tutorial the paper's hyperparameters come
# from, together: 2000-step episodes, sigma x0.9995 per update, learning once replay is full,
# r / 10 stored.
# A reading of the paper (SPEC §3b, issue 15) on Reacher-v5 at the paper's GA budget
# (75 generations x 10 AMR agents + 2 baselines x 200 episodes). Everything not named here is
# the paper's text reading (SPEC §1-§3). Scores in every report stay raw.
name: reading-tutorial
env: Reacher-v5
seed: 0
storage: ./results
agent:
  time_limit: 2000  # "learning steps per episode were limited to a maximum of 2000"
  noise_schedule: exponential_update  # the tutorial's var *= .9995 after each learning step
  noise_decay: 0.9995
  learning_starts: buffer_full  # the tutorial learns once its 10,000-transition memory is full
  reward_scale: 0.1  # the tutorial stores r / 10
