"""The room check (SPEC §3b): can a run show an effect of the size it is compared with?

Two checks, both printed before any comparison:

- **Noise ceiling.** Where the reward is a term that is never positive minus a control cost
  w * |a|^2 (Reacher: -distance - |a|^2; Pendulum: -(angle terms) - 0.001 u^2), no agent can
  score more than a zero-mean-action agent sitting on its target: its reward is then minus
  the control cost of the exploration noise alone, E[|clip(N(0, sigma^2), low, high)|^2] per
  step. Summed over the run's realised sigma schedule this is the best learning score the
  noise allows, and (ceiling - baseline) / |baseline| the largest improvement in % any AMR
  could show. Envs whose reward is unbounded above (HalfCheetah, Swimmer, Ant: forward
  progress) have no such ceiling.
- **Learning check.** The baseline's final noise-free return against a zero-action policy
  and a uniformly random policy on the run's evaluation seeds: an AMR cannot help a learner
  that does not learn.

Pure: the env rollouts that give the reference returns live in `learner/references.py`.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np
from scipy.special import ndtr

from amr_ray.analysis.stats import t_mean_ci
from amr_ray.config import AgentConfig
from amr_ray.learner.noise import noise_sigma

# The paper's reported improvement of AMR over the baseline after 75 generations (§5), by
# env family; HalfCheetah and Swimmer "improved" with no number given.
PAPER_IMPROVEMENT_PCT: dict[str, float] = {"Reacher": 35.4, "Ant": 18.9}

CANNOT_SHOW = "this run cannot show an effect of that size"


def env_family(env_id: str | None) -> str:
    return (env_id or "").split("-")[0]


def clipped_square_mean(sigma: float, low: float, high: float) -> float:
    """E[clip(X, low, high)^2] for X ~ N(0, sigma^2), low <= 0 <= high (closed form).

    Inside the bounds: sigma^2 * [(Phi(b) - Phi(a)) - (b phi(b) - a phi(a))] with a = low /
    sigma, b = high / sigma (the truncated second moment); outside, the clipped values'
    squares times their probabilities.
    """
    if sigma <= 0.0:
        return 0.0  # the action mean, 0, lies in the bounds
    a, b = low / sigma, high / sigma
    pdf = lambda z: math.exp(-0.5 * z * z) / math.sqrt(2.0 * math.pi)  # noqa: E731
    cdf_a, cdf_b = float(ndtr(a)), float(ndtr(b))
    inside = sigma**2 * ((cdf_b - cdf_a) - (b * pdf(b) - a * pdf(a)))
    return inside + low**2 * cdf_a + high**2 * (1.0 - cdf_b)


def step_sigmas(cfg: AgentConfig, steps_per_episode: Sequence[int]) -> np.ndarray:
    """The sigma of every environment step of a run, as `learner/ddpg.py` draws it.

    linear_episode: sigma of the episode at each of its steps. exponential_update: the
    updates made before step t (global, 0-based) are max(0, t - learning_starts + 1), since
    an update follows every step once replay holds learning_starts transitions.
    """
    steps = np.asarray(steps_per_episode, dtype=np.int64)
    if cfg.noise_schedule == "exponential_update":
        # Through noise_sigma itself, one step at a time: numpy's vectorised power and
        # Python's float power differ in the last bit on some CPUs (seen on an AMD EPYC
        # host), and the ceiling must replay the learner's sigmas exactly.
        start = cfg.learning_starts_n
        return np.fromiter(
            (noise_sigma(cfg, 0, max(0, t - start + 1)) for t in range(int(steps.sum()))),
            dtype=np.float64,
        )
    per_episode = [noise_sigma(cfg, e) for e in range(len(steps))]
    return np.repeat(np.asarray(per_episode, dtype=np.float64), steps)


def noise_control_cost(
    sigmas: np.ndarray, low: Sequence[float], high: Sequence[float], weight: float
) -> float:
    """Expected control cost w * sum_t sum_i E[clip(N(0, sigma_t^2))_i^2] of a zero-mean
    agent over the steps whose sigmas are given (each distinct sigma computed once)."""
    values, counts = np.unique(np.asarray(sigmas, dtype=np.float64), return_counts=True)
    total = 0.0
    for s, n in zip(values, counts, strict=True):
        bounds = zip(low, high, strict=True)
        per_step = sum(clipped_square_mean(float(s), lo, hi) for lo, hi in bounds)
        total += int(n) * per_step
    return weight * total


@dataclass(frozen=True)
class RoomCheck:
    env_id: str
    episodes: int
    episode_steps: int  # the time limit of a learning episode
    baseline_n: int
    baseline_score: float | None  # mean learning score (raw) of the baseline agents
    ceiling_score: float | None  # best learning score the noise allows (None: no bound)
    ceiling_pct: float | None  # (ceiling - baseline) / |baseline| in %
    baseline_final: float | None  # mean final noise-free return of the baselines
    baseline_final_ci: tuple[float, float] | None  # 95% t-interval of that mean
    zero_action: float | None
    random_policy: float | None
    paper_pct: float | None  # the paper's figure for this env family
    warnings: list[str] = field(default_factory=list)
    # How many baselines' final noise-free return beats the zero-action policy's (None: no
    # reference); a mean can beat it while a tail of diverged agents drags the CI below it.
    baseline_beats_zero: int | None = None

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["baseline_final_ci"] = (
            None if self.baseline_final_ci is None else list(self.baseline_final_ci)
        )
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> RoomCheck:
        ci = d.get("baseline_final_ci")
        return cls(**{**d, "baseline_final_ci": None if ci is None else tuple(ci)})

    @property
    def title(self) -> str:
        return f"{self.env_id}, {self.episodes} x {self.episode_steps}-step episodes"

    def lines(self) -> list[str]:
        """The check as printed: a title, one line per measure, then the warnings."""
        return [
            f"room check ({self.title}):",
            *[f"  {x}" for x in self.measure_lines()],
            *[f"  WARNING: {w}" for w in self.warnings],
        ]

    def measure_lines(self) -> list[str]:
        """One line per measure: the noise ceiling, the learning check."""
        out: list[str] = []
        if self.ceiling_score is None:
            out.append("  noise ceiling: none (the reward has no known upper bound)")
        elif self.ceiling_pct is None:
            out.append(
                "  noise ceiling: the best learning score the noise allows is"
                f" {self.ceiling_score:.1f}"
            )
        else:
            out.append(
                f"  noise ceiling: the best learning score the noise allows is"
                f" {self.ceiling_score:.1f}, against the baseline's {self.baseline_score:.1f}"
                f" (n={self.baseline_n}): a gain of at most {self.ceiling_pct:+.1f}%"
            )
        if self.baseline_final is None:
            out.append("  learning check: no noise-free evaluation of the baselines")
        else:
            ci = self.baseline_final_ci
            ci_text = "" if ci is None else f" [95% CI {ci[0]:.2f}, {ci[1]:.2f}]"
            refs = []
            if self.zero_action is not None:
                refs.append(f"zero-action {self.zero_action:.2f}")
            if self.random_policy is not None:
                refs.append(f"random {self.random_policy:.2f}")
            beats = (
                ""
                if self.baseline_beats_zero is None
                else f"; {self.baseline_beats_zero} of {self.baseline_n} beat zero-action"
            )
            out.append(
                f"  learning check: baseline final noise-free return {self.baseline_final:.2f}"
                f"{ci_text} vs {', '.join(refs) or 'no reference'} (per episode){beats}"
            )
        return [x.removeprefix("  ") for x in out]


def _ci(values: Sequence[float]) -> tuple[float, float] | None:
    """The 95% Student-t interval of the mean (`stats.t_mean_ci`); None below 2 values."""
    _, lo, hi, _ = t_mean_ci(list(values))
    return None if lo is None or hi is None else (lo, hi)


def room_check(
    env_id: str,
    cfg: AgentConfig,
    *,
    episode_steps: int,
    baseline_scores: Sequence[float],
    baseline_finals: Sequence[float],
    control: tuple[float, Sequence[float], Sequence[float]] | None,
    zero_action: float | None,
    random_policy: float | None,
) -> RoomCheck:
    """The room check of one run (or population).

    `control`: (weight, low, high) where the reward is (a term <= 0) - weight * |a|^2, else
    None. `zero_action`, `random_policy`: those policies' mean noise-free returns on the
    run's evaluation seeds (`learner/references.py`). `episode_steps`: every learning
    episode's length (the envs with a ceiling never
    terminate early, so all have the time limit's length).
    """
    scores = [float(x) for x in baseline_scores if math.isfinite(x)]
    finals = [float(x) for x in baseline_finals if math.isfinite(x)]
    base = float(np.mean(scores)) if scores else None
    ceiling = pct = None
    if control is not None:
        weight, low, high = control
        sigmas = step_sigmas(cfg, [episode_steps] * cfg.episodes)
        ceiling = -noise_control_cost(sigmas, low, high, weight)
        if base is not None and base != 0.0:
            pct = 100.0 * (ceiling - base) / abs(base)
    paper = PAPER_IMPROVEMENT_PCT.get(env_family(env_id))
    final = float(np.mean(finals)) if finals else None
    zero, rand = zero_action, random_policy
    warnings = []
    if paper is not None and pct is not None and pct < paper:
        warnings.append(
            f"{CANNOT_SHOW}: the noise caps any gain over the baseline's learning score at"
            f" {pct:+.1f}%, the paper reports +{paper}% on {env_family(env_id)}"
        )
    final_ci = _ci(finals)
    beats = None if zero is None else sum(x > zero for x in finals)
    # The pass rule of docs/results.md §6.0: the lower end of the 95% CI of the baselines'
    # mean final return lies above the zero-action policy's return (the mean alone, when
    # there are too few baselines for an interval).
    if final is not None and zero is not None and final <= zero:
        warnings.append(
            f"{CANNOT_SHOW}: the baseline does not learn (its final noise-free return"
            f" {final:.2f} does not beat the zero-action policy's {zero:.2f})"
        )
    elif final is not None and zero is not None and final_ci is not None and final_ci[0] <= zero:
        warnings.append(
            f"{CANNOT_SHOW}: the baseline is not shown to learn (the 95% CI of its final"
            f" noise-free return reaches {final_ci[0]:.2f}, not above the zero-action"
            f" policy's {zero:.2f}; {beats} of {len(finals)} beat it)"
        )
    return RoomCheck(
        env_id=env_id,
        episodes=cfg.episodes,
        episode_steps=episode_steps,
        baseline_n=len(scores),
        baseline_score=base,
        ceiling_score=ceiling,
        ceiling_pct=pct,
        baseline_final=final,
        baseline_final_ci=final_ci,
        zero_action=zero,
        random_policy=rand,
        paper_pct=paper,
        warnings=warnings,
        baseline_beats_zero=beats,
    )
