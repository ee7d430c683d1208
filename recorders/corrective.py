"""Corrective data for imitation: trials that teach a learned agent to recover.

Two ways, both recorded as ordinary trial files (their config in the trial metadata):

- **Perturbed execution** (DART noise injection, Laskey et al. 2017): the twist the agent commands is
  what it is logged as (``/action/keypoint_twist``, the clean label), but the controller executes it plus
  a perturbation (``/action/executed_twist``). The perturbation is piecewise constant: every ``hold``
  seconds a new one is drawn from the trial's generator, zero with probability ``1 - duty``, else normal
  with the per-axis standard deviations below (nominal axes). So the expert visits states just off its own
  path and labels how it gets back. With ``source=shadow`` the perturbed holds execute the shadow agent's
  command instead (DAgger's mixture of expert and learner, Ross et al. 2011, in holds): a learned agent in
  shadow of the expert takes the arm where its own errors lead, and the expert, driving again, labels the
  way back from there.
- **A shadow expert** (dataset aggregation, DAgger): another agent drives (a learned one) while the shadow
  is given every observation the driver gets and its command is logged (``/shadow/keypoint_twist``,
  ``/shadow/phase``) but never executed: the expert's label for a state the learner visited.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from kpam2_data.state import AgentOutput


SOURCES = ("noise", "shadow")


@dataclass(frozen=True)
class PerturbConfig:
    linear_xy: float = 0.004  # m/s, std of each perturbation along nominal x and y
    linear_z: float = 0.001  # m/s along nominal z (into the surface: small, a press is stiff)
    angular: float = 0.03  # rad/s about each nominal axis
    hold: float = 0.25  # s each draw is held
    duty: float = 0.5  # fraction of the holds that are perturbed (the others execute the clean command)
    source: str = "noise"  # what a perturbed hold executes: the command plus noise, or the shadow's command

    def __post_init__(self):
        for name in ("linear_xy", "linear_z", "angular"):
            value = getattr(self, name)
            if not np.isfinite(value) or value < 0:
                raise ValueError(f"perturbation {name} must be a non-negative number")
        if not np.isfinite(self.hold) or self.hold <= 0:
            raise ValueError("perturbation hold must be positive")
        if not 0.0 <= self.duty <= 1.0:
            raise ValueError("perturbation duty must be between 0 and 1")
        if self.source not in SOURCES:
            raise ValueError(f"--perturb source: '{self.source}' is not one of {', '.join(SOURCES)}")

    def as_metadata(self) -> dict:
        d = asdict(self)
        if d["source"] == "noise":  # the default, as in every file before the option: not written
            d.pop("source")
        return d


class TwistPerturbation:
    """The executed twist: the agent's command plus a piecewise-constant draw, or in a perturbed hold of
    ``source=shadow`` the shadow's command (``PerturbConfig``)."""

    def __init__(self, config: PerturbConfig, rng: np.random.Generator):
        self.config, self.rng = config, rng
        self.std = np.array([config.linear_xy, config.linear_xy, config.linear_z] + [config.angular] * 3)
        self.until, self.offset, self.on = -np.inf, np.zeros(6), False

    def __call__(self, t: float, out: AgentOutput, shadow: AgentOutput | None = None) -> AgentOutput:
        c = self.config
        if t >= self.until:
            self.until = t + c.hold - 1e-9
            self.on = self.rng.random() < c.duty
            draw = self.rng.normal(0.0, 1.0, 6)
            self.offset = draw * self.std if self.on else np.zeros(6)
        if c.source == "shadow":
            twist = shadow.twist if self.on else out.twist
            return AgentOutput(np.asarray(twist, dtype=float), out.phase, out.done, out.wrench)
        return AgentOutput(np.asarray(out.twist, dtype=float) + self.offset, out.phase, out.done, out.wrench)


def parse_perturb(text: str) -> PerturbConfig:
    """``--perturb``: ``on`` (the defaults) or ``KEY=VALUE[,KEY=VALUE...]`` over ``PerturbConfig``'s fields
    (``source`` a name, the others numbers)."""
    if text.strip() in ("on", "default", ""):
        return PerturbConfig()
    known = PerturbConfig.__dataclass_fields__
    values = {}
    for item in text.split(","):
        key, sep, value = item.partition("=")
        key = key.strip()
        if not sep or key not in known:
            raise ValueError(f"--perturb '{item}': expected KEY=VALUE with KEY one of {', '.join(known)}")
        if key == "source":
            values[key] = value.strip()
            continue
        try:
            values[key] = float(value)
        except ValueError:
            raise ValueError(f"--perturb {key}: '{value}' is not a number") from None
    return PerturbConfig(**values)
