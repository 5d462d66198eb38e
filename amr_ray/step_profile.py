"""Where an env step's time goes: `amr-ray bench --profile`.

A `StepProfile` times the parts of `AgentRun.run_episode`'s step by replacing, on one run's
objects only, the five calls the loop makes with timed copies (instance attributes, which
Python finds before the class's methods):

    simulator     env.step (MuJoCo with gymnasium's wrappers)           AgentRun.env
    act           mu(s) + noise, clipped (the noise draw included)      DDPGAgent.act
    amr_features  A(|delta|, r, H(s), H(s')) of the transition          DDPGAgent.augment
    replay_write  the transition's row in replay                        ReplayBuffer.add
    update        minibatch draw and one update of both networks        DDPGAgent.learn
    other         the episode's wall time minus the five: env.reset, the observation
                  copies, r', the loop's own sums and each timed call's ~0.2 us of timing

So the loop that is profiled is the trial's own (no copy of it to drift), a run without a
profile is untouched (nothing to switch off), and the timed copies return what the calls
return: a profiled run learns exactly what an unprofiled one does (tests/test_bench.py).
A DDPG agent makes the four learner calls as one compiled call (DDPGAgent.observe); the
profile switches that run to the four (`fused = False`), which compute the same numbers
bit for bit (tests/test_learner.py) but pay four dispatches where the fused step pays one.
`other` is what the parts leave of the episodes' wall time (`EpisodeRecord.wall_s`, timed by
run_episode itself). The parts add up to that time only if none runs inside another (which
would count it twice): `nested_calls` counts timed calls made while another was running.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from amr_ray.learner.ddpg import AgentRun

PARTS = ("simulator", "act", "amr_features", "replay_write", "update")


class StepProfile:
    """Accumulated wall time and calls of each of `PARTS` in one `AgentRun`."""

    def __init__(self, run: AgentRun) -> None:
        self.seconds = dict.fromkeys(PARTS, 0.0)
        self.calls = dict.fromkeys(PARTS, 0)
        self.nested_calls = 0
        self._running = 0  # timed calls in progress
        agent = run.agent
        agent.fused = False  # the four calls one by one (DDPGAgent.observe), so each is timed
        targets = {
            "simulator": (run.env, "step"),
            "act": (agent, "act"),
            "amr_features": (agent, "augment"),
            "replay_write": (agent.replay, "add"),
            "update": (agent, "learn"),
        }
        for part, (obj, name) in targets.items():
            setattr(obj, name, self._timed(part, getattr(obj, name)))

    def _timed(self, part: str, fn: Callable[..., Any]) -> Callable[..., Any]:
        seconds, calls, clock = self.seconds, self.calls, time.perf_counter

        def timed(*args: Any, **kwargs: Any) -> Any:
            if self._running:
                self.nested_calls += 1
            self._running += 1
            t0 = clock()
            out = fn(*args, **kwargs)
            seconds[part] += clock() - t0
            calls[part] += 1
            self._running -= 1
            return out

        return timed

    def reset(self) -> None:
        """Forget what was timed so far (bench: the episodes before learning began)."""
        for part in PARTS:
            self.seconds[part] = 0.0
            self.calls[part] = 0
        self.nested_calls = 0

    def summary(self, steps: int, total_s: float) -> dict[str, Any]:
        """Microseconds per env step of each part and of `other` (total_s minus the parts),
        their shares of total_s, and the calls of each part, over `steps` env steps."""
        per_step = {p: 1e6 * self.seconds[p] / steps for p in PARTS}
        per_step["other"] = 1e6 * (total_s - sum(self.seconds.values())) / steps
        total_us = 1e6 * total_s / steps
        return {
            "steps": steps,
            "total_us_per_step": total_us,
            "us_per_step": per_step,
            "share": {p: v / total_us for p, v in per_step.items()},
            "calls": dict(self.calls),
            "nested_calls": self.nested_calls,
        }


def format_profile(profile: dict[str, Any]) -> list[str]:
    """The profile as text lines for `amr-ray bench` without --json."""
    lines = [f"{'profile':>12}: us/step  share  (over {profile['steps']} steady-state steps)"]
    for part, us in profile["us_per_step"].items():
        lines.append(f"{part:>12}: {us:7.1f}  {100 * profile['share'][part]:5.1f}%")
    lines.append(f"{'total':>12}: {profile['total_us_per_step']:7.1f}  100.0%")
    return lines
