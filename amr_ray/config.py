"""Typed experiment config. The defaults are the paper's protocol (SPEC §1-§3).

This is the one place that knows the defaults. A config is validated in full before
anything starts; `ConfigError` carries one line that names the offending field.
"""

from __future__ import annotations

import functools
import math
import re
from collections.abc import Mapping
from pathlib import Path
from typing import Any, Literal, get_args

import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator


class ConfigError(ValueError):
    """A bad config: the message is one line that names the field."""


class _Section(BaseModel):
    # strict: "10" is not an int, 1 is not a bool; extra="forbid": typos are errors.
    model_config = ConfigDict(extra="forbid", strict=True, frozen=True)

    @field_validator("*", mode="after")
    @classmethod
    def _finite(cls, v: Any) -> Any:
        if isinstance(v, float) and not math.isfinite(v):
            raise ValueError("must be a finite number")
        return v


class GAConfig(_Section):
    generations: int = Field(75, gt=0, description="Generations the GA runs (SPEC §3).")
    population: int = Field(
        10,
        ge=0,
        description="AMR agents per generation; 0 = a baseline-only population (a cell of a"
        " grid of readings: plain DDPG agents, `baseline_per_generation` of them, no GA).",
    )
    parents: int = Field(
        5,
        gt=0,
        description="The best AMR members by fitness that parent the next generation"
        " (crossover weighted by fitness, SPEC §3).",
    )
    elites: int = Field(
        0,
        ge=0,
        description="The best parents copied unchanged into the next generation (members"
        " 0..elites-1). Needs `baseline_per_generation: 0`: baseline j is the paired control"
        " of AMR member j, so the pairing would compare only the selected best genomes.",
    )
    mutation_rate: float = Field(
        0.25, ge=0.0, le=1.0, description="Probability that each gene of a child is mutated."
    )
    mutation_scale: float = Field(
        0.1,
        ge=0.0,
        description="A mutated gene moves by U(-mutation_scale, mutation_scale).",
    )
    baseline_per_generation: int = Field(
        2,
        ge=0,
        description="Plain DDPG agents per generation, seeded like AMR members 0..B-1 (their"
        " paired controls).",
    )
    init_range: float = Field(
        1.0, gt=0.0, description="Generation-0 genes ~ U(-init_range, init_range)."
    )
    fitness: Literal["score", "eval_final", "eval_auc", "augmented"] = Field(
        "score",
        description="What the GA selects on: `score` = the paper's cumulative raw learning"
        " return (SPEC §3); `eval_final` = the mean return of the trial's last noise-free"
        " evaluation; `eval_auc` = the mean over all its evaluation points (area under the"
        " evaluation curve); the evaluation measures need `agent.eval_every > 0`. `augmented`"
        " = the sum of the stored rewards r' = r*reward_scale + beta*A over the learning"
        " episodes: the accounting reading of Algorithm 1, which overwrites r_t <- r_t + A_t"
        " before the score is summed (SPEC §3b). Reports still show the raw score beside it.",
    )

    @model_validator(mode="after")
    def _counts(self) -> GAConfig:
        if self.population == 0:
            if self.baseline_per_generation < 1:
                raise ValueError("population: 0 (baseline only) needs baseline_per_generation >= 1")
            if self.elites:
                raise ValueError("elites: must be 0 in a baseline-only population")
            return self
        if self.parents > self.population:
            raise ValueError("parents: must be <= population")
        if self.parents < 2 and self.population > self.elites:
            raise ValueError("parents: crossover needs at least 2 parents")
        if self.elites > self.population:
            raise ValueError("elites: must be <= population")
        if self.elites > self.parents:
            raise ValueError("elites: must be <= parents (elites are the best parents)")
        if self.baseline_per_generation > self.population:
            raise ValueError("baseline_per_generation: must be <= population (paired seeds)")
        if self.elites and self.baseline_per_generation:
            # baseline j is the paired control of AMR member j, and members 0..elites-1 are
            # the elites: the pairing would compare the selected best genomes only
            raise ValueError(
                "elites: must be 0 when baseline_per_generation > 0 (baselines pair with "
                "members 0..B-1, which would be the elites)"
            )
        return self


# agent.precision's values: the learner's dtypes (the compile cache warms each separately)
Precision = Literal["float32", "float64"]
PRECISIONS: tuple[str, ...] = get_args(Precision)


class AgentConfig(_Section):
    algorithm: Literal["ddpg", "td3"] = Field(
        "ddpg",
        description="The learner: `ddpg` (the paper's, Lillicrap et al. 2015) or `td3`"
        " (Fujimoto et al. 2018: twin critics and the min of their targets, the actor and the"
        " targets updated every `policy_delay` critic updates, target policy smoothing with"
        " N(0, target_noise^2) clipped to +-target_noise_clip, both in units of half the"
        " action range). Recorded in every trials/ row (`algorithm`). The AMR is the same for"
        " both; its TD-error feature uses critic 1 and its target. Presets:"
        " `tune_configs/learners/`.",
    )
    policy_delay: int = Field(
        2, ge=1, description="TD3 only: critic updates per actor and target update."
    )
    target_noise: float = Field(
        0.2,
        ge=0.0,
        description="TD3 only: the target policy smoothing noise's sigma (half action ranges).",
    )
    target_noise_clip: float = Field(
        0.5,
        ge=0.0,
        description="TD3 only: the smoothing noise is clipped to +-this (half action ranges).",
    )
    episodes: int = Field(200, gt=0, description="Learning episodes per trial (SPEC §3).")
    max_episode_steps: int = Field(
        2000, gt=0, description="The cap on every episode's steps (see `time_limit`)."
    )
    time_limit: Literal["env"] | int = Field(
        "env",
        description="Episode length (SPEC §3b). `env`: the env's own time limit, capped at"
        " `max_episode_steps` (the paper's text reading: Reacher runs 50-step episodes). A"
        " number N replaces the env's limit (gymnasium's max_episode_steps override): every"
        " episode runs N steps unless it terminates, as in the tutorial the paper descends"
        ' from ("learning steps per episode were limited to a maximum of 2000"). Truncation'
        " by the limit is never terminal.",
    )
    actor_hidden: int = Field(30, gt=0, description="Units of the actor's hidden layer.")
    critic_hidden: int = Field(50, gt=0, description="Units of the critic's hidden layer.")
    actor_lr: float = Field(0.001, gt=0.0, description="The actor's Adam learning rate.")
    critic_lr: float = Field(0.002, gt=0.0, description="The critic's Adam learning rate.")
    gamma: float = Field(0.9, ge=0.0, le=1.0, description="The discount factor.")
    tau: float = Field(
        0.01, gt=0.0, le=1.0, description="Soft target update: target <- tau*net + (1-tau)*target."
    )
    batch_size: int = Field(32, gt=0, description="Transitions per gradient update.")
    buffer_size: int = Field(10_000, gt=0, description="Replay memory capacity (transitions).")
    learning_starts: int | Literal["buffer_full"] = Field(
        1000,
        description="Transitions in replay before the first update; `buffer_full` ="
        " `buffer_size` (the tutorial's reading: it learns only once its memory is full).",
    )
    noise_start: float = Field(
        3.0, ge=0.0, description="Gaussian exploration noise sigma at the start."
    )
    noise_end: float = Field(
        0.0, ge=0.0, description="Gaussian exploration noise sigma at the end."
    )
    noise_schedule: Literal["linear_episode", "exponential_update"] = Field(
        "linear_episode",
        description="Exploration noise schedule (SPEC §3b). `linear_episode`: sigma falls"
        " linearly from noise_start (first episode) to noise_end (last), per episode (the"
        " paper's text reading). `exponential_update`: sigma = max(noise_end, noise_start *"
        " noise_decay**u) with u the gradient updates made so far, so it decays from"
        " learning_starts on (the tutorial's `var *= .9995` after each learning step).",
    )
    noise_decay: float = Field(
        0.9995, gt=0.0, le=1.0, description="The `exponential_update` schedule's factor."
    )
    reward_scale: float = Field(
        1.0,
        gt=0.0,
        description="Factor applied to the raw reward before the AMR sees it and before"
        " storage (SPEC §3b): the tutorial stores r / 10 (reward_scale 0.1). Scores stay raw r.",
    )
    eval_every: int = Field(
        20,
        ge=0,
        description="Noise-free evaluation of the current actor (sigma 0, no replay writes, no"
        " updates) on env seeds shared by every member and arm of the run: after every"
        " `eval_every` learning episodes and after the last one; 0 = no evaluation.",
    )
    eval_episodes: int = Field(
        5,
        ge=1,
        description="Episodes per evaluation point (the same env seeds at every point).",
    )
    precision: Precision = Field(
        "float32",
        description="The learner's floating-point type (networks, Adam moments, replay rows,"
        " arithmetic): `float32` (as torch and the paper's TensorFlow; about twice the"
        " vector width, so the faster learner) or `float64` (bit for bit the learner of every"
        " run before this field existed). A run keeps the precision it started with: a"
        " recorded config (run.json) that lacks this field ran at float64, and a resume of it"
        " runs at float64.",
    )

    @field_validator("learning_starts")
    @classmethod
    def _positive_start(cls, v: int | str) -> int | str:
        if isinstance(v, int) and v < 1:
            raise ValueError("must be >= 1 or 'buffer_full'")
        return v

    @field_validator("time_limit")
    @classmethod
    def _positive_limit(cls, v: int | str) -> int | str:
        if isinstance(v, int) and v < 1:
            raise ValueError("must be >= 1 or 'env'")
        return v

    @property
    def learning_starts_n(self) -> int:
        """learning_starts as a number of transitions ('buffer_full' -> buffer_size)."""
        return self.buffer_size if self.learning_starts == "buffer_full" else self.learning_starts

    @model_validator(mode="after")
    def _replay_fits(self) -> AgentConfig:
        if isinstance(self.time_limit, int) and self.time_limit > self.max_episode_steps:
            raise ValueError("time_limit: must be <= max_episode_steps (the cap on every episode)")
        # replay never holds more than buffer_size: learning would never start
        if self.learning_starts_n > self.buffer_size:
            raise ValueError("learning_starts: must be <= buffer_size (replay would never fill)")
        if self.batch_size > self.buffer_size:
            raise ValueError("batch_size: must be <= buffer_size")
        return self


class AMRConfig(_Section):
    kind: Literal["network", "affine"] = Field(
        "network",
        description="What the GA evolves (issue 16's compute-matched search baseline):"
        " `network`, the paper's AMR, the 25 weights of the 4-4-1 network, r' = r + beta * A"
        " (SPEC §2); `affine`, 2 genes (c, k) of r' = (1 + k) r + c, plain DDPG with no network"
        " and no beta: the same GA (population, generations, seeds, selection, init range and"
        " mutation) spending its budget on a constant shift and a scale. Held out like the AMR"
        " (`amr-ray evaluate`, `heldout`); `amr.freeze` and `controls.freeze` are refused"
        " with it (no inputs).",
    )
    beta: float = Field(1.0, description="The AMR's weight: r' = r + beta * A (SPEC §2).")
    entropy: Literal["softmax"] = Field(
        "softmax",
        description="Which entropy feature: softmax entropy of the raw observation (SPEC §2).",
    )
    freeze: list[int | str] = Field(
        default_factory=list,
        description="Features (names `delta`, `r`, `hs`, `hs2` = |delta|, r, H(s), H(s'), or"
        " indices 0-3) that the AMR network gets as their running mean over the trial's"
        " transitions so far, the current one included, instead of their value: how much of"
        " the effect each input carries. Read as indices, sorted. Empty (the paper): none.",
    )

    @field_validator("freeze")
    @classmethod
    def _features(cls, v: list[int | str]) -> list[int | str]:
        from amr_ray.learner.features import feature_index

        return sorted({feature_index(f) for f in v})

    @model_validator(mode="after")
    def _inputs_of_a_network(self) -> AMRConfig:
        if self.kind == "affine" and self.freeze:
            raise ValueError("freeze: kind 'affine' has no AMR inputs to freeze")
        return self


class ControlsConfig(_Section):
    """Optional controls of `amr-ray evaluate` (analysis/evaluation.py); its command line
    options of the same names override these. A GA run only carries them to its evaluation."""

    shifts: list[float] = Field(
        default_factory=list,
        description="A sweep of constant reward shifts, chosen on `selection_seeds` fresh seeds"
        " and confirmed on the evaluation's own seeds (empty: no sweep). `--shifts` overrides.",
    )
    selection_seeds: int = Field(
        10,
        ge=1,
        description="Fresh seeds the shift sweep chooses on. `--selection-seeds` overrides.",
    )
    freeze: list[int | str] = Field(
        default_factory=list,
        description="One arm per feature listed (names or indices, as `amr.freeze`): each"
        " genome with that feature frozen at its running mean. `--freeze r,hs` or `all`"
        " overrides.",
    )
    affine: bool = Field(
        False,
        description="A control fitted to each genome's logged (source) trial: r' = (1 + k) r + c"
        " by least squares of beta*A on r (not run for an `amr.kind: affine` source: the fit is"
        " the genome itself). `--affine` overrides.",
    )
    realised: bool = Field(
        False,
        description="A control: each genome's logged (source) trial's per-episode mean beta*A"
        " replayed as a shift. `--realised` overrides.",
    )

    @field_validator("shifts")
    @classmethod
    def _distinct_finite(cls, v: list[float]) -> list[float]:
        if not all(math.isfinite(c) for c in v):
            raise ValueError("must be finite numbers")
        if len(set(v)) != len(v):
            raise ValueError("values must be distinct")
        return v

    @field_validator("freeze")
    @classmethod
    def _features(cls, v: list[int | str]) -> list[int | str]:
        from amr_ray.learner.features import feature_index

        return sorted({feature_index(f) for f in v})


class RayConfig(_Section):
    num_cpus: int | None = Field(
        None,
        gt=0,
        description="CPUs to use; null: what the cluster (or the embedded Ray) offers.",
    )
    cpus_per_trial: float = Field(1.0, gt=0.0, description="CPUs Tune reserves per trial.")
    max_failures: int = Field(
        2, ge=0, description="Retries of a failed trial (Tune's FailureConfig)."
    )
    checkpoint_s: float = Field(
        30.0,
        ge=0.0,
        description="Seconds of a trial's work at risk: a trial checkpoints (its own file, see"
        " service/checkpoints.py) once this much time has passed since its last checkpoint;"
        " 0 = after every episode (tests).",
    )
    report_s: float = Field(
        3.0,
        ge=0.0,
        description="Seconds between a running trial's progress reports (the console's and"
        " dashboard's live view); every report is a round trip to the driver, so not every"
        " episode. The last report of a trial is always sent. 0 = every episode.",
    )
    reuse_actors: bool = Field(True, description="Tune's reuse_actors (one worker, many trials).")


class FaultRule(_Section):
    """Fault injection, for tests: crash one member's trial when it reaches an episode."""

    generation: int = Field(0, ge=0, description="The generation of the trial to crash.")
    member: int = Field(0, ge=0, description="The member index (within its arm) to crash.")
    arm: Literal["amr", "baseline"] = Field("amr", description="The member's arm.")
    at_episode: int = Field(1, ge=0, description="The episode at which the trial crashes.")
    times: int = Field(
        1,
        ge=1,
        description="Crash on the first `times` attempts (retries included); a large number:"
        " every attempt.",
    )
    hold_until: str | None = Field(
        None,
        description="A deterministic hold instead of a crash: at `at_episode` the trial writes"
        " the file `<hold_until>.reached` (the worker pid) and waits until the file"
        " `hold_until` exists (tests that kill at an exact point). Every attempt holds;"
        " `times` is ignored.",
    )
    population: str | None = Field(
        None,
        description="In a study: only this population's member (null: that member of every"
        " population).",
    )


class HeldoutConfig(_Section):
    """The held-out stage a run attaches to itself (issue 16): once the GA is over, each
    population's top genomes are re-run on fresh seeds exactly as `amr-ray evaluate RESULTS
    --population P --top K --seeds N` would (with the run's `controls`), one evaluate run per
    population, `<name>-<population>-eval` (`<name>-eval` for a plain run) beside the run.
    So one `amr-ray run` of a study of GA seeds is the whole experiment, its replicates the
    unit of inference; `--resume` continues whichever stage the store says is unfinished."""

    top: int = Field(
        3,
        ge=1,
        description="Genomes per population: the top K of its last complete generation by"
        " `measure` (`amr-ray evaluate --top`); must be <= every population's `ga.population`.",
    )
    seeds: int = Field(
        20,
        ge=1,
        description="Fresh trial seeds per genome and per control arm, none of them used by"
        " the GA (`amr-ray evaluate --seeds`).",
    )
    measure: Literal["score", "eval_final", "eval_auc", "augmented"] | None = Field(
        None,
        description="What `top` ranks by; null: the run's `ga.fitness` (`amr-ray evaluate"
        " --measure`).",
    )
    faults: list[FaultRule] = Field(
        default_factory=list,
        description="Fault injection for tests in the held-out runs (as `faults`, which an"
        " evaluate run never inherits); a rule's `population` names the replicate. May change"
        " on `--resume`.",
    )


# A population's name prefixes its member keys (`reacher-s1.g003-amr-07`) and so its result
# files: letters, digits, '-' and '_', starting with a letter or digit, no '.' (the separator).
POPULATION_NAME = r"^[A-Za-z0-9][A-Za-z0-9_-]{0,63}$"
# The sections a population may override, field by field; the rest is the run's.
POPULATION_SECTIONS = ("ga", "agent", "amr")


class PopulationConfig(_Section):
    """One population of a study: a name, and what differs from the experiment's settings.

    `env` and `seed` default to the experiment's; `ga`, `agent` and `amr` are partial
    overrides (only the fields given), merged over the experiment's sections.
    """

    name: str = Field(
        description="The population's name; it prefixes its member keys and result files"
        " (1-64 letters, digits, `-` or `_`, starting with a letter or digit; no `.`)."
    )
    env: str | None = Field(None, description="Its gymnasium env id (null: the run's `env`).")
    seed: int | None = Field(
        None, ge=0, description="Its GA seed (null: the run's `seed`); a replicate needs its own."
    )
    ga: dict[str, Any] = Field(
        default_factory=dict,
        description="Fields of `ga` that differ from the run's (a partial override).",
    )
    agent: dict[str, Any] = Field(
        default_factory=dict,
        description="Fields of `agent` that differ from the run's (a partial override).",
    )
    amr: dict[str, Any] = Field(
        default_factory=dict,
        description="Fields of `amr` that differ from the run's (a partial override).",
    )

    @field_validator("name")
    @classmethod
    def _safe_name(cls, v: str) -> str:
        if not re.match(POPULATION_NAME, v):
            raise ValueError(
                "must be 1-64 letters, digits, '-' or '_', starting with a letter or digit"
                " (no '.': it separates the population from the member key)"
            )
        return v

    @field_validator("env")
    @classmethod
    def _known_env(cls, v: str | None) -> str | None:
        return None if v is None else _check_env(v)


MAX_NAME = 100  # an experiment's name: see ExperimentConfig._plain_name


class ExperimentConfig(_Section):
    name: str = Field(
        "amr",
        min_length=1,
        pattern=r"^[A-Za-z0-9_.-]+$",
        description="The run's name: results go to `<storage>/<name>/results` (a plain"
        " directory name: at most 100 characters, not starting with `.` or `_`).",
    )
    env: str = Field(
        "Reacher-v5",
        description="The gymnasium env id: a bounded Box action space and a Box observation space.",
    )
    seed: int = Field(
        0,
        ge=0,
        description="The run's seed: the GA's draws and every trial's seeds follow from it.",
    )
    storage: str = Field(
        "./results", description="Where runs are stored: a path or a URI (`s3://bucket/prefix`)."
    )
    ga: GAConfig = Field(default_factory=GAConfig, description="The genetic algorithm.")
    agent: AgentConfig = Field(
        default_factory=AgentConfig, description="The learner each trial trains."
    )
    amr: AMRConfig = Field(
        default_factory=AMRConfig, description="The augmented replay memory (the evolved net)."
    )
    ray: RayConfig = Field(default_factory=RayConfig, description="Ray Tune's resources.")
    controls: ControlsConfig = Field(
        default_factory=ControlsConfig, description="The controls of `amr-ray evaluate`."
    )
    faults: list[FaultRule] = Field(
        default_factory=list,
        description="Fault injection for tests: each rule crashes (or holds) one trial.",
    )
    populations: list[PopulationConfig] = Field(
        default_factory=list,
        description="A study: several independent populations in one run (empty: one, named"
        " after the run); see Studies below.",
    )
    heldout: HeldoutConfig | None = Field(
        None,
        description="The held-out stage the run attaches to itself (issue 16; see GA replicates"
        " below): after the GA, every population's top genomes re-run on fresh seeds with the"
        " run's `controls`, as `amr-ray evaluate` would, then the summary across replicates."
        " null: none.",
    )

    @field_validator("env")
    @classmethod
    def _known_env(cls, v: str) -> str:
        return _check_env(v)

    @field_validator("storage")
    @classmethod
    def _some_storage(cls, v: str) -> str:
        if not v.strip():
            raise ValueError("must be a path or URI, not empty")
        return v

    @field_validator("name")
    @classmethod
    def _plain_name(cls, v: str) -> str:
        # a directory below storage: never '.', '..' or hidden (readers skip '.x' and '_x')
        if v.startswith((".", "_")):
            raise ValueError("must not start with '.' or '_' (a plain directory name)")
        # The pattern keeps to characters every filesystem and object store takes; the length
        # keeps <name> (and evaluate's `<name>-<population>-eval`) under a directory name's
        # 255 bytes and every store key under S3's and GCS's 1024.
        if len(v) > MAX_NAME:
            raise ValueError(f"at most {MAX_NAME} characters")
        return v

    # before _populations: a population too small for heldout.top is named as such, not as
    # the population's own config's "the run has ..."
    @model_validator(mode="after")
    def _heldout_fits(self) -> ExperimentConfig:
        _check_heldout(self)
        return self

    @model_validator(mode="after")
    def _populations(self) -> ExperimentConfig:
        _check_populations(self)
        return self

    @model_validator(mode="after")
    def _freeze_needs_a_network(self) -> ExperimentConfig:
        if self.amr.kind == "affine" and self.controls.freeze:
            raise ValueError("controls.freeze: amr.kind 'affine' has no AMR inputs to freeze")
        return self

    @model_validator(mode="after")
    def _fitness_needs_evaluation(self) -> ExperimentConfig:
        if self.ga.fitness in ("eval_final", "eval_auc") and self.agent.eval_every == 0:
            raise ValueError(
                f"ga.fitness: {self.ga.fitness!r} needs noise-free evaluations"
                " (agent.eval_every > 0)"
            )
        return self

    @property
    def trials_per_generation(self) -> int:
        return self.ga.population + self.ga.baseline_per_generation

    # -- studies ---------------------------------------------------------------------------
    @property
    def is_study(self) -> bool:
        """True with a `populations` list: member keys then carry the population's name."""
        return bool(self.populations)

    def population_configs(self) -> dict[str, ExperimentConfig]:
        """Each population's own experiment, by name, in config order: the run's settings
        with the population's env, seed and overrides, no `populations`, and only the fault
        rules that apply to it. Without `populations`: {name: this config}."""
        if not self.populations:
            return {self.name: self}
        return {p.name: _population_config(self, p) for p in self.populations}

    @property
    def study_trials_per_generation(self) -> int:
        """Trials of one generation summed over the populations (what can run at once)."""
        return sum(c.trials_per_generation for c in self.population_configs().values())


def _check_env(v: str) -> str:
    import gymnasium as gym

    if v not in gym.registry:
        raise ValueError(f"unknown gymnasium env id {v!r}")
    problem = _env_problem(v)
    if problem:
        raise ValueError(problem)
    return v


def _population_config(cfg: ExperimentConfig, pop: PopulationConfig) -> ExperimentConfig:
    """`pop`'s effective experiment (validated: raises ValidationError on a bad override)."""
    return ExperimentConfig.model_validate(
        population_data(cfg.model_dump(mode="json"), pop.model_dump(mode="json"))
    )


def population_data(data: Mapping[str, Any], pop: Mapping[str, Any]) -> dict[str, Any]:
    """The effective experiment dict of the population `pop` (a `populations` entry as a
    dict) of the experiment dict `data`, not validated: the run's settings with the
    population's env, seed and section overrides, no `populations`, and only the fault rules
    that apply to it. The one merge of a population over its run: `population_configs`
    validates its result, and `results/plan.py` reads a recorded run's populations with it
    (a record of an older schema, or of an env not installed here, is still read)."""
    out = dict(data)
    name = pop.get("name")
    out["populations"] = []
    out["env"] = data.get("env") if pop.get("env") is None else pop["env"]
    out["seed"] = data.get("seed") if pop.get("seed") is None else pop["seed"]
    for section in POPULATION_SECTIONS:
        out[section] = {**(data.get(section) or {}), **(pop.get(section) or {})}
    out["faults"] = [
        {**f, "population": None}
        for f in data.get("faults") or []
        if f.get("population") in (None, name)
    ]
    if data.get("heldout"):  # its held-out rules likewise
        out["heldout"] = {
            **data["heldout"],
            "faults": [
                {**f, "population": None}
                for f in data["heldout"].get("faults") or []
                if f.get("population") in (None, name)
            ],
        }
    return out


def _check_populations(cfg: ExperimentConfig) -> None:
    """Unique names, valid overrides, no two identical populations; faults name one."""
    seen: dict[str, int] = {}
    settings: dict[str, int] = {}
    for i, pop in enumerate(cfg.populations):
        where = f"populations[{i}]"
        if pop.name in seen:
            raise ValueError(f"{where}.name: {pop.name!r} is also populations[{seen[pop.name]}]")
        seen[pop.name] = i
        try:
            eff = _population_config(cfg, pop)
        except ValidationError as e:
            # e.g. "config error: agent.episodes: ..." -> "populations[1].agent.episodes: ..."
            raise ValueError(f"{where}.{_one_line(e).removeprefix('config error: ')}") from None
        if eff.ga.fitness != cfg.ga.fitness:
            raise ValueError(
                f"{where}.ga.fitness: a study has one fitness measure, the run's ga.fitness"
                f" ({cfg.ga.fitness!r})"
            )
        same = repr(eff.model_dump(include={"env", "seed", *POPULATION_SECTIONS}))
        if same in settings:
            raise ValueError(
                f"{where}: same env, seed and settings as populations[{settings[same]}]"
                " (a GA replicate needs its own seed)"
            )
        settings[same] = i
    names = set(seen) or {cfg.name}
    for i, rule in enumerate(cfg.faults):
        if rule.population is not None and rule.population not in names:
            raise ValueError(f"faults[{i}].population: no population named {rule.population!r}")
    if not cfg.populations:  # a study's rules are checked in each population's config
        _check_fault_members(cfg)


def _check_heldout(cfg: ExperimentConfig) -> None:
    """A held-out stage every population can give: K distinct genomes need K AMR members
    (the stage fails only after the GA otherwise), and its fault rules name a replicate."""
    h = cfg.heldout
    if h is None:
        return
    # sizes from the overrides as given (the populations' own configs are validated later)
    sizes = {p.name: p.ga.get("population", cfg.ga.population) for p in cfg.populations}
    pops = sizes or {cfg.name: cfg.ga.population}
    for name, size in pops.items():
        if isinstance(size, int) and h.top > size:
            where = f"population {name!r}" if cfg.populations else "the run"
            raise ValueError(
                f"heldout.top: {h.top} genomes, but {where} has {size} AMR members per generation"
            )
    for i, rule in enumerate(h.faults):
        if rule.population is not None and rule.population not in pops:
            raise ValueError(
                f"heldout.faults[{i}].population: no population named {rule.population!r}"
            )


def _check_fault_members(cfg: ExperimentConfig) -> None:
    """Every fault rule names a trial the run has: a rule for no trial would never fire, and
    the test relying on it would pass for the wrong reason."""
    for i, rule in enumerate(cfg.faults):
        size = cfg.ga.population if rule.arm == "amr" else cfg.ga.baseline_per_generation
        if rule.member >= size:
            raise ValueError(
                f"faults[{i}].member: no {rule.arm} member {rule.member} (a generation has {size})"
            )
        if rule.generation >= cfg.ga.generations:
            raise ValueError(
                f"faults[{i}].generation: no generation {rule.generation} (the run has"
                f" {cfg.ga.generations})"
            )


def _loc(parts: tuple[Any, ...]) -> str:
    """('populations', 1, 'env') -> 'populations[1].env'"""
    out = ""
    for p in parts:
        out += f"[{p}]" if isinstance(p, int) else (f".{p}" if out else str(p))
    return out


@functools.lru_cache(maxsize=32)
def _env_problem(env_id: str) -> str | None:
    """Why DDPG cannot run on `env_id` (None if it can): made once per process, cheaply."""
    import gymnasium as gym
    import numpy as np

    try:
        env = gym.make(env_id, disable_env_checker=True)
    except Exception as e:  # missing extras (box2d, mujoco), bad kwargs, ...
        first = (str(e).strip().splitlines() or [""])[0]
        return f"cannot be created ({type(e).__name__}: {first})"[:300]
    try:
        act, obs = env.action_space, env.observation_space
    finally:
        env.close()
    if not isinstance(act, gym.spaces.Box):
        return f"has a {type(act).__name__} action space; DDPG needs a Box"
    if not (np.isfinite(act.low).all() and np.isfinite(act.high).all()):
        return "has an unbounded action space; DDPG needs finite bounds"
    if not isinstance(obs, gym.spaces.Box):
        return f"has a {type(obs).__name__} observation space; AMR needs a Box"
    return None


def _one_line(err: ValidationError) -> str:
    first = err.errors()[0]
    loc = _loc(first["loc"])
    msg = first["msg"]
    # model validators put the field name at the start of the message.
    if first["type"] == "value_error":
        msg = msg.removeprefix("Value error, ")
        head, sep, rest = msg.partition(": ")
        if sep and " " not in head:
            loc = f"{loc}.{head}" if loc else head
            msg = rest
    if first["type"] == "extra_forbidden":
        msg = "unknown key"
    got = first.get("input")
    shown = (
        ""
        if first["type"] in ("extra_forbidden", "missing") or isinstance(got, dict)
        else f" (got {got!r})"
    )
    return f"config error: {loc or '<root>'}: {msg}{shown}"


class _DuplicateKey(yaml.YAMLError):
    pass


class _UniqueKeyLoader(yaml.SafeLoader):
    """safe_load that refuses a key given twice in one mapping (YAML would keep the last)."""

    def construct_mapping(self, node: yaml.Node, deep: bool = False) -> dict[Any, Any]:
        if isinstance(node, yaml.MappingNode):
            seen: dict[Any, int] = {}
            for key_node, _ in node.value:
                key = self.construct_object(key_node, deep=True)
                line = key_node.start_mark.line + 1
                if key in seen:
                    raise _DuplicateKey(
                        f"duplicate key {key!r} at line {line} (first at line {seen[key]})"
                    )
                seen[key] = line
        return super().construct_mapping(node, deep=deep)


def parse_value(text: str) -> Any:
    """A `--set` value: YAML scalar syntax, so `10` is an int and `1e-3` a float."""
    try:
        v = yaml.safe_load(text)
    except yaml.YAMLError:
        return text
    if isinstance(v, str):
        # YAML 1.1 leaves '1e-3' a string; accept it as a float like a person would.
        try:
            return float(v)
        except ValueError:
            return v
    return v


def apply_overrides(data: dict[str, Any], overrides: list[str]) -> dict[str, Any]:
    out = dict(data)
    for item in overrides:
        path, sep, raw = item.partition("=")
        if not sep or not path:
            raise ConfigError(f"config error: --set {item!r}: expected key.path=value")
        node = out
        parts = path.split(".")
        for p in parts[:-1]:
            child = node.get(p)
            if child is None:
                child = {}
            elif not isinstance(child, dict):
                raise ConfigError(f"config error: {path}: {p} is not a section")
            node[p] = dict(child)
            node = node[p]
        node[parts[-1]] = parse_value(raw)
    return out


def from_dict(data: dict[str, Any]) -> ExperimentConfig:
    try:
        return ExperimentConfig.model_validate(data)
    except ValidationError as e:
        raise ConfigError(_one_line(e)) from None


def load_config(path: str | Path | None, overrides: list[str] | None = None) -> ExperimentConfig:
    data: Any = {}
    if path is not None:
        p = Path(path)
        try:
            text = p.read_text()
        except FileNotFoundError:
            raise ConfigError(f"config error: {p}: no such file") from None
        except OSError as e:
            raise ConfigError(f"config error: {p}: cannot read ({e.strerror})") from None
        try:
            data = yaml.load(text, Loader=_UniqueKeyLoader)  # a SafeLoader
        except _DuplicateKey as e:
            raise ConfigError(f"config error: {p}: {e}") from None
        except yaml.YAMLError as e:
            mark = getattr(e, "problem_mark", None)
            where = f" at line {mark.line + 1}" if mark is not None else ""
            raise ConfigError(f"config error: {p}: not valid YAML{where}") from None
        if data is None:
            # not the defaults (the paper's 900-trial Reacher run) by accident
            raise ConfigError(
                f"config error: {p}: the file is empty; write the settings to change "
                "(e.g. `name: reacher`), or `{}` for all the defaults"
            )
        if not isinstance(data, dict):
            raise ConfigError(f"config error: {p}: top level must be a mapping")
    return from_dict(apply_overrides(data, overrides or []))


def load_run_config(
    path: str | Path | None,
    overrides: list[str] | None = None,
    *,
    name: str | None = None,
    storage: str | None = None,
) -> ExperimentConfig:
    """`load_config` plus `--name` / `--storage`, taken literally (never parsed as YAML:
    `--name 2024` is the string '2024', `--storage '/x/a #b'` keeps its '#')."""
    cfg = load_config(path, overrides)
    literal = {k: v for k, v in (("name", name), ("storage", storage)) if v is not None}
    return from_dict({**to_dict(cfg), **literal}) if literal else cfg


def to_dict(cfg: ExperimentConfig) -> dict[str, Any]:
    return cfg.model_dump(mode="json")


# Fields whose default is not what runs recorded before the field existed ran with: a
# recorded config (run.json's `config`) that lacks one is read with the value here, so that
# a resume, an evaluation or a report of an older run uses what it actually ran with.
RECORDED_BEFORE: dict[str, dict[str, Any]] = {"agent": {"precision": "float64"}}


def recorded_config(data: Any) -> Any:
    """A run's recorded config (run.json's `config`) with `RECORDED_BEFORE`'s values where
    it lacks the field (a config written before the field existed); anything that is not a
    mapping is returned as it is."""
    if not isinstance(data, dict):
        return data
    out = dict(data)
    for section, fields in RECORDED_BEFORE.items():
        sec = out.get(section)
        if sec is None or isinstance(sec, dict):
            out[section] = {**fields, **(sec or {})}
    return out


def resume_config(cfg: ExperimentConfig, recorded: Any) -> ExperimentConfig:
    """`cfg` for a resume of the run whose recorded config is `recorded` (as stored, before
    `recorded_config`): a run recorded without a `RECORDED_BEFORE` field continues with the
    value it ran with, whatever the default or `cfg` says now (float32 trials mixed into a
    float64 run would make its generations incomparable). Otherwise `cfg` unchanged: a
    field set differently from the record is then refused as any other change."""
    if not isinstance(recorded, dict):
        return cfg
    data = to_dict(cfg)
    changed = False
    for section, fields in RECORDED_BEFORE.items():
        sec = recorded.get(section)
        for name, value in fields.items():
            if (sec is None or (isinstance(sec, dict) and name not in sec)) and data[section][
                name
            ] != value:
                data[section] = {**data[section], name: value}
                changed = True
    return from_dict(data) if changed else cfg
