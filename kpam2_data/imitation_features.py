"""What a learned agent sees: the exported observation features, built the same way offline and at run time.

``observation.state`` is the task's oriented keypoints in the nominal frame (``spec.pose_names``).
``observation.environment_state`` is the virtual-sensor wrench at the agent keypoint, then, per
``FeatureConfig``:

- for each lag of ``history`` (s): the wrench that long ago (``wrench.fx@-0.1s`` ...) and how far the agent
  keypoint has moved since (``dp.x@-0.1s`` ..., m, nominal axes): a short memory of contact and motion;
- with ``fine`` (m): each of those displacements again as ``tanh(dp / fine)`` (``fine.dp.x@-0.1s`` ...):
  the sub-millimetre steps a contact search decides on (a peg dipping 0.1 mm into an opening) are of
  order one there, where divided by the spread of whole motions (centimetres) they vanish;
- with ``elapsed``: the time since the closed loop began (``elapsed``, s), the clock a real runner has;
- with ``contacts``: a memory of touches read off the wrench: whether the tool is in contact now
  (``contact.on``: the force's norm rose past ``CONTACT_ON`` and has not stayed under ``CONTACT_OFF`` for
  ``CONTACT_OFF_TIME``), how many contacts have begun (``contact.count``), how long since contact began or ended
  (``contact.time``, s), how far the agent keypoint has moved since the current or last contact began
  (``contact.dp.x`` ..., m, nominal axes), and where the contacts touched: the lever arm from the agent
  keypoint to the force's line of action (``r = f x tau / |f|^2``, the point of it nearest the keypoint),
  averaged over each of the first ``CONTACTS_KEPT`` contacts (``contact1.r.x`` ...) and over the current or
  last one (``contact.r.x`` ...), m, nominal axes. A search that presses, lifts and presses again is a
  sequence of contacts: their count, where they touched and the slide since the last one began are what
  one tick of poses cannot show (a peg-hole expert reads its tool's lowest point off the first presses);
- with ``phases`` (a vocabulary of the labelling agent's phase names): a learned mode. The action gains
  one dimension per phase (``phase.<name>``: the policy predicts the expert's phase, one-hot), and the
  observation holds the policy's memory of its own predictions: the phase of the previous frame
  (``phase_now.<name>``, one-hot), how often each phase has been entered (``phase_count.<name>``) and how
  long the current one has lasted (``phase_time``, s). In training that memory is built from the expert's
  logged phases, at run time from the policy's own predictions (teacher forcing): a state machine's hidden
  state, learned, from nothing a robot lacks.

Everything comes from the observations a robot has (tracked keypoints, the wrist sensor, its clock),
nothing from the simulator's truth. A lag before the episode's first frame takes the first frame (as
LeRobot pads windows). ``FeatureBuilder`` is the one implementation: ``kpam2-export`` feeds it the frames
of the fps grid, the learned agent its own observations at that same rate, so the two agree bit for bit
(``tests/test_imitation.py`` checks it on a recorded trial). A dataset's config is ``meta/kpam2_features.json``.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from kpam2_data.state import WRENCH_NAMES

FEATURES_FILE = "meta/kpam2_features.json"
CONTACT_ON, CONTACT_OFF = 1.5, 0.6  # N of the virtual sensor's force: a contact begins above, ends below (hysteresis)
CONTACT_OFF_TIME = 0.1  # s under CONTACT_OFF that ends a contact: a touch bouncing off is one contact
CONTACTS_KEPT = 3  # the first contacts whose lever arms stay in the memory
FORCE_FILTER_TIME = 0.03  # s, the low-pass on the force of a force-target action's law (the kpam2 agent's own)
FORCE_TARGET_NAMES = ("force_target.fx", "force_target.fy", "force_target.fz")


@dataclass(frozen=True)
class FeatureConfig:
    history: tuple[float, ...] = ()  # s back: the wrench then and the agent keypoint's displacement since
    elapsed: bool = False  # the time since t = 0 as a feature
    phases: tuple[str, ...] = ()  # the phase vocabulary of a learned mode (empty: none)
    contacts: bool = False  # the memory of touches (contact.on, .count, .time, .dp.*, the lever arms .r.*)
    fine: float = 0.0  # m: the lags' displacements also as tanh(dp / fine) (0: not)
    admittance: float = 0.0  # m/s per N: the translational action a force target on this law (0: the twist)

    def __post_init__(self):
        if any(not np.isfinite(h) or h <= 0 for h in self.history):
            raise ValueError("history lags must be positive seconds")
        if not np.isfinite(self.fine) or self.fine < 0 or (self.fine > 0 and not self.history):
            raise ValueError("the fine scale must be a non-negative length, with history lags to apply it to")
        if not np.isfinite(self.admittance) or self.admittance < 0:
            raise ValueError("the admittance must be a non-negative number of m/s per N")

    def as_dict(self) -> dict:
        return {**asdict(self), "history": list(self.history), "phases": list(self.phases)}

    @classmethod
    def from_dict(cls, d: dict | None) -> FeatureConfig:
        d = d or {}
        return cls(history=tuple(float(h) for h in d.get("history", ())), elapsed=bool(d.get("elapsed", False)),
                   phases=tuple(str(p) for p in d.get("phases", ())), contacts=bool(d.get("contacts", False)),
                   fine=float(d.get("fine", 0.0)), admittance=float(d.get("admittance", 0.0)))


def env_names(config: FeatureConfig) -> tuple[str, ...]:
    names = list(WRENCH_NAMES)
    for h in config.history:
        names += [f"{n}@-{h:g}s" for n in WRENCH_NAMES] + [f"dp.{a}@-{h:g}s" for a in "xyz"]
        if config.fine:
            names += [f"fine.dp.{a}@-{h:g}s" for a in "xyz"]
    if config.elapsed:
        names.append("elapsed")
    if config.contacts:
        names += ["contact.on", "contact.count", "contact.time"] + [f"contact.dp.{a}" for a in "xyz"]
        for k in [""] + [str(i + 1) for i in range(CONTACTS_KEPT)]:
            names += [f"contact{k}.r.{a}" for a in "xyz"]
    if config.phases:
        names += [f"phase_now.{p}" for p in config.phases] + [f"phase_count.{p}" for p in config.phases]
        names.append("phase_time")
    return tuple(names)


def learned_action_names(task_action_names, config: FeatureConfig) -> tuple[str, ...]:
    """A dataset's action: the task's, its linear twist a force target under ``admittance``, then the phases."""
    names = tuple(task_action_names)
    if config.admittance:
        names = FORCE_TARGET_NAMES + names[3:]
    return names + phase_action_names(config)


class ForceFilter:
    """First-order low-pass of the virtual sensor's force at ``fps``, from zero (as the kpam2 agent's)."""

    def __init__(self, fps: float, time_constant: float = FORCE_FILTER_TIME):
        dt = 1.0 / float(fps)
        self.alpha = dt / (time_constant + dt)
        self.force = np.zeros(3)

    def step(self, force) -> np.ndarray:
        self.force = self.force + self.alpha * (np.asarray(force, dtype=float)[:3] - self.force)
        return self.force


def filtered_forces(wrench: np.ndarray, fps: float) -> np.ndarray:
    """(N, 3) the filtered force at each frame of one episode, as the learned agent filters it."""
    f = ForceFilter(fps)
    return np.stack([f.step(w) for w in wrench])  # step makes a new array each frame


def force_targets(v: np.ndarray, force: np.ndarray, admittance: float) -> np.ndarray:
    """The force target whose admittance law ``v = admittance (force - f_target)`` commands the linear twist ``v``."""
    return force - v / admittance


def twist_of_force_targets(f_target: np.ndarray, force: np.ndarray, admittance: float) -> np.ndarray:
    """The linear twist the admittance law commands for a force target (m/s)."""
    return admittance * (force - f_target)


def phase_action_names(config: FeatureConfig) -> tuple[str, ...]:
    """The action's phase dimensions, after the task's own action."""
    return tuple(f"phase.{p}" for p in config.phases)


def phase_one_hot(config: FeatureConfig, phases) -> np.ndarray:
    """(N, len(vocabulary)) one-hot rows of phase names (a name outside the vocabulary: all zero)."""
    index = {p: i for i, p in enumerate(config.phases)}
    out = np.zeros((len(phases), len(config.phases)), dtype=np.float32)
    for k, p in enumerate(phases):
        if p in index:
            out[k, index[p]] = 1.0
    return out


def predicted_phase(config: FeatureConfig, action_phase: np.ndarray) -> str:
    """The phase a policy's phase dimensions predict: the largest."""
    return config.phases[int(np.argmax(action_phase))]


class FeatureBuilder:
    """Streaming: ``step`` once per frame (at ``fps``) with the pose vector and the wrench; returns
    ``(observation.state, observation.environment_state)`` as float32."""

    def __init__(self, config: FeatureConfig, fps: float):
        self.config, self.fps = config, float(fps)
        self.lags = [max(1, int(round(h * fps))) for h in config.history]
        self.reset()

    @property
    def force(self) -> np.ndarray:
        """The filtered force up to the last frame stepped (kept only for a force-target action's law)."""
        return self.force_filter.force

    def reset(self) -> None:
        self.force_filter = ForceFilter(self.fps)
        self.positions: list[np.ndarray] = []
        self.wrenches: list[np.ndarray] = []
        self.phase, self.phase_start, self.last_t = None, 0.0, 0.0
        self.counts = np.zeros(len(self.config.phases), dtype=np.float32)
        self.in_contact, self.contact_count, self.contact_change, self.below_since = False, 0, 0.0, None
        self.contact_p0: np.ndarray | None = None
        self.lever_sums = np.zeros((CONTACTS_KEPT + 1, 4))  # per kept contact, then the last: sum of r, frames

    def _contacts(self, t: float, p: np.ndarray, wrench: np.ndarray) -> np.ndarray:
        """The memory of touches, this frame's wrench included."""
        force = float(np.linalg.norm(wrench[:3]))
        if not self.in_contact and force > CONTACT_ON:
            self.in_contact, self.contact_change, self.contact_p0 = True, t, p
            self.contact_count += 1
            self.lever_sums[-1] = 0.0
        elif self.in_contact:
            self.below_since = (self.below_since if self.below_since is not None else t) if force < CONTACT_OFF else None
            if self.below_since is not None and t - self.below_since >= CONTACT_OFF_TIME - 1e-9:
                self.in_contact, self.contact_change, self.below_since = False, self.below_since, None
        if self.in_contact and force > CONTACT_ON:  # the lever arm of this frame's force
            f, tau = wrench[:3].astype(float), wrench[3:].astype(float)
            row = np.append(np.cross(f, tau) / (force * force), 1.0)
            self.lever_sums[-1] += row
            if self.contact_count <= CONTACTS_KEPT:
                self.lever_sums[self.contact_count - 1] += row
        dp = p - self.contact_p0 if self.contact_p0 is not None else np.zeros(3, dtype=np.float32)
        n = np.maximum(self.lever_sums[:, 3:], 1.0)
        levers = self.lever_sums[:, :3] / n  # zero for a contact not (yet) made
        return np.concatenate([[float(self.in_contact), self.contact_count, t - self.contact_change], dp,
                               levers[-1], levers[:-1].ravel()])

    def _mode(self, t: float, previous: str | None) -> list[np.ndarray]:
        """The memory of the phases up to the previous frame (``previous``: that frame's phase)."""
        if previous is not None and previous != self.phase:
            self.phase, self.phase_start = previous, self.last_t
            if previous in self.config.phases:
                self.counts[self.config.phases.index(previous)] += 1
        self.last_t = t
        now = phase_one_hot(self.config, [self.phase])[0]
        return [now, self.counts.copy(), np.array([t - self.phase_start if self.phase else 0.0], dtype=np.float32)]

    def step(self, t: float, pose: np.ndarray, wrench: np.ndarray,
             previous_phase: str | None = None) -> tuple[np.ndarray, np.ndarray]:
        t = round(t * self.fps) / self.fps  # the frame's grid time: a tick's clock is off it by float noise
        pose = np.asarray(pose, dtype=np.float32)
        wrench = np.asarray(wrench, dtype=np.float32)
        if self.config.admittance:
            self.force_filter.step(wrench)
        p = pose[:3]  # the agent keypoint comes first
        self.positions.append(p)
        self.wrenches.append(wrench)
        keep = max(self.lags, default=0) + 1
        if len(self.positions) > keep:
            del self.positions[0], self.wrenches[0]
        parts = [wrench]
        for lag in self.lags:
            k = max(0, len(self.positions) - 1 - lag)
            parts += [self.wrenches[k], p - self.positions[k]]
            if self.config.fine:
                parts.append(np.tanh((p - self.positions[k]) / self.config.fine))
        if self.config.elapsed:
            parts.append(np.array([t], dtype=np.float32))
        if self.config.contacts:
            parts.append(self._contacts(t, p, wrench))
        if self.config.phases:
            parts += self._mode(t, previous_phase)
        return pose, np.concatenate(parts).astype(np.float32)


def episode_features(t: np.ndarray, pose: np.ndarray, wrench: np.ndarray, config: FeatureConfig,
                     fps: float, phases: list[str] | None = None) -> tuple[np.ndarray, np.ndarray]:
    """The features of every frame of one episode (frames on the fps grid); ``phases``: the label phase of
    each frame, where the config has a mode."""
    builder = FeatureBuilder(config, fps)
    previous = [None] + list(phases[:-1]) if phases is not None else [None] * len(t)
    rows = [builder.step(float(tk), pk, wk, ph) for tk, pk, wk, ph in zip(t, pose, wrench, previous)]
    return np.stack([r[0] for r in rows]), np.stack([r[1] for r in rows])


def write_feature_config(root: Path, config: FeatureConfig) -> None:
    (Path(root) / FEATURES_FILE).write_text(json.dumps(config.as_dict(), indent=2))


def read_feature_config(root: Path) -> FeatureConfig:
    """A dataset's feature config; a dataset from before feature configs holds the plain features."""
    path = Path(root) / FEATURES_FILE
    return FeatureConfig.from_dict(json.loads(path.read_text())) if path.is_file() else FeatureConfig()
