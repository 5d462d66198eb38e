# amr-ray on the official Ray CPU image: one image for the head, the workers and the job
# submitter (cluster launcher, KubeRay), so every node runs the same Ray, Python and code.
#
#   docker build -f docker/Dockerfile -t ghcr.io/your-org/amr-ray:0.1.0-ray2.61.0-py311-cpu .
#
# Build from the repository root (the context must contain pyproject.toml and amr_ray/);
# docker/Dockerfile.dockerignore keeps the context small (BuildKit reads it because it sits
# beside this Dockerfile). The Ray version here must equal the ray pin in pyproject.toml
# (tests/test_deploy.py checks it): a driver and a cluster on different Ray versions do not
# talk to each other.
FROM rayproject/ray:2.61.0-py311-cpu

# Single-threaded BLAS per process: one trial per CPU, and Ray starts many processes per node.
# NUMBA_CACHE_DIR: where the build below leaves the compiled learner kernels and every worker
# looks for them (amr_ray/learner/compile_cache.py keys them by the code's content, so a job
# submitted with --working-dir and unchanged kernels uses them too).
ENV OMP_NUM_THREADS=1 \
    MKL_NUM_THREADS=1 \
    OPENBLAS_NUM_THREADS=1 \
    NUMBA_CACHE_DIR=/home/ray/.cache/amr-ray/numba \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1

WORKDIR /home/ray/amr-ray
COPY --chown=ray:users pyproject.toml README.md requirements.lock ./
COPY --chown=ray:users amr_ray ./amr_ray
COPY --chown=ray:users tune_configs ./tune_configs

# A regular (non-editable) install of the project, its dependencies at requirements.lock's
# versions (the lock is a constraint here: only what amr-ray needs is installed). Ray itself is
# already in the image at the pinned version, so pip keeps it. No torch: it is the [export]
# extra, and the nodes run trials, which never import it (about 1 GB less per image);
# `amr-ray export` runs where the results are read, and says so when torch is missing.
# Then: the console script works, the learner kernels are compiled into NUMBA_CACHE_DIR, a
# second process finds all of them there (the build fails if not), and a short trial runs.
RUN pip install -c requirements.lock . \
    && python -c "import ray, sys; assert ray.__version__ == '2.61.0', ray.__version__" \
    && amr-ray --help > /dev/null \
    && python -m amr_ray.learner.precompile \
    && python -m amr_ray.learner.precompile --require-cached \
    && amr-ray bench --env Reacher-v5 --steps 1200 --json

# MuJoCo's offscreen rendering on the CPU for `amr-ray render` and the dashboard's Agents tab
# (the packages scripts/render-deps.sh installs): EGL with Mesa's software driver, and OSMesa.
# hadolint ignore=DL3066
USER root
# hadolint ignore=DL3008
RUN apt-get update \
    && apt-get install -y --no-install-recommends libegl1 libegl-mesa0 libgl1-mesa-dri libosmesa6 \
    && rm -rf /var/lib/apt/lists/*
# hadolint ignore=DL3066
USER ray
ENV MUJOCO_GL=egl

# The Ray image's default (bash) is kept: the cluster launcher and KubeRay run `ray start`.
