# Runtime environment for `ray job submit --runtime-env deploy/runtime_env.yaml`.
#
# env_vars here reach the job supervisor actor (which reads RAY_JOB_STOP_SIGNAL and
# RAY_JOB_STOP_WAIT_TIME_S from its own environment when `ray job stop` arrives), the
# driver (`amr-ray run`) and every trial worker. Exporting them in the shell you submit
# from does nothing: `ray job submit` sends only the entrypoint and this runtime env.
# Values must be strings.
env_vars:
  # `ray job stop` sends SIGINT instead of SIGTERM: Tune catches it, stops the trials,
  # saves the experiment state to storage, and `--resume` continues from there.
  RAY_JOB_STOP_SIGNAL: "SIGINT"
  # Seconds between that signal and SIGKILL (Ray's default is 3, too short for Tune to
  # write its state to S3).
  RAY_JOB_STOP_WAIT_TIME_S: "120"
  TUNE_DISABLE_AUTO_CALLBACK_LOGGERS: "1"

# Only used with --working-dir (code shipped with the job instead of baked into the image):
# what never needs to reach the cluster, on top of the .gitignore'd files Ray leaves out
# anyway. gitignore syntax, relative to the working dir: anchor with a leading "/", or
# "results/" would also drop the amr_ray/results package.
excludes:
  - "/.git"
  - "/tests/"
  - "/benchmarks/"
  - "/docs/"
  - "/deploy/"
  - "/docker/"
  - "/results/"
  - "__pycache__/"
  - "*.egg-info/"
