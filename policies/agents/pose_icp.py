"""The 6-DoF-pose baseline of paper Sec. V-C (Table II) for peg-hole: "first initialize the alignment with
detected keypoints, then perform ICP fitting between the observed point cloud and geometric template to get
the 6-DOF pose", then a trajectory planned for the template, executed open-loop.

At t = 0 the agent gets the depth camera's one cloud (``KeypointObservation.cloud``, nominal frame) and
fits its category's template (``pose_templates.yaml``, one instance per category) twice
(``policies.pose_fit``): the peg, from the detected ``p_peg_end``, to the points more than
``segment_height`` above the detected hole top, and the hole fixture, from the detected ``p_hole_top``, to
the points below that (the detections segment the cloud: the arm and the peg start above the hole, the
fixture and the table are below). The fitted
template's peg end (``T_end``) is held in the hand where the fit put it, relative to the tracked keypoint.

The plan, for the template: ``T_end`` turns and moves to ``approach_height`` above the fitted hole top,
aligned with it (a square template's end by a quarter turn, a rectangle's by a half turn, a round one's
axis only), then goes straight down to ``insert_fraction`` of the template's hole depth. It is followed by
the kinematics alone (the plan's velocity plus a pose gain on the tracked ``T_end``), never by the
wrench: whatever the plan runs into is for the runner's force guard. When the plan is over the agent says
done, and a peg that is not in by then is the task's ``kinematic_failure``.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import yaml

from kpam2_data import se3
from kpam2_data.fixture import peg_hole_geometry
from kpam2_data.state import AgentOutput, KeypointObservation
from policies.agents.base import AgentBase, AgentError, register_agent
from policies.planning import aligned_rotation
from policies.pose_fit import PoseFitConfig, fit_pose, fixture_template_points, template_points

TEMPLATES = Path(__file__).with_name("pose_templates.yaml")
SIDES = {"square": ("side",), "rect": ("x", "y"), "round": ("diameter",)}
SYMMETRY = {"square": 4, "rect": 2, "round": 0}  # turns about the axis that map the peg onto itself (0: any)


@dataclass(frozen=True)
class PoseIcpConfig:
    rate_hz: float = 100.0
    template: str = ""  # an entry of the templates file; "": the trial's category
    templates: str = ""  # a YAML file of templates; "": the built-in pose_templates.yaml
    approach_height: float = 0.01  # m: the fitted peg end is aligned this far above the fitted hole top
    approach_speed: float = 0.02  # m/s
    insert_speed: float = 0.01  # m/s, the open-loop baseline's descent
    turn_rate: float = 0.3  # rad/s
    insert_fraction: float = 0.9  # of the template's hole depth: where the plan puts the template's peg end
    gain: float = 5.0  # 1/s, on the tracked peg end's pose error to the plan
    hold_time: float = 0.5  # s at the plan's end before the agent is done
    hole_reach: float = 0.03  # m: the hole template reaches this far from the hole's axis
    # m above the detected hole top: the peg's points are above, the fixture's below. Twice the detection
    # error, and under the start height (the peg's tip starts 30 mm above the detected top).
    segment_height: float = 0.01
    spacing: float = 0.001  # m between template points
    fit: PoseFitConfig = field(default_factory=PoseFitConfig)

    def __post_init__(self):
        positive = ("rate_hz", "approach_speed", "insert_speed", "turn_rate", "insert_fraction", "gain",
                    "hole_reach", "spacing")
        bad = [n for n in positive if not np.isfinite(getattr(self, n)) or getattr(self, n) <= 0]
        bad += [n for n in ("approach_height", "hold_time", "segment_height") if not getattr(self, n) >= 0]
        if bad:
            raise AgentError(f"pose_icp: {', '.join(bad)} must be positive numbers (heights and hold_time >= 0)")


@dataclass(frozen=True)
class Template:
    name: str
    geometry: dict  # the derived peg-hole geometry (kpam2_data.fixture.peg_hole_geometry)
    fit_peg: bool
    peg_points: np.ndarray  # template surfaces, p_peg_end frame
    hole_points: np.ndarray  # p_hole_top frame


def entry_number(where: str, entry: dict, key: str, strict: bool = True) -> float:
    """A positive (``strict``) or non-negative (absent: 0) length of a template entry."""
    value = entry.get(key, None if strict else 0.0)
    ok = isinstance(value, (int, float)) and not isinstance(value, bool) and np.isfinite(value)
    if not ok or not (value > 0 if strict else value >= 0):
        raise AgentError(f"{where}: '{key}' must be a {'positive' if strict else 'non-negative'} number in metres, got {value!r}")
    return float(value)


def read_templates(path: str = "") -> tuple[Path, dict]:
    """The templates file at ``path`` (the built-in one if empty) and its entries by name."""
    source = Path(path) if path else TEMPLATES
    try:
        entries = yaml.safe_load(source.read_text())
    except (OSError, yaml.YAMLError) as err:
        raise AgentError(f"pose_icp: cannot read templates {source}: {err}") from None
    if not isinstance(entries, dict) or not all(isinstance(v, dict) for v in entries.values()):
        raise AgentError(f"pose_icp: {source} must map template names to entries")
    return source, entries


def load_template(name: str, path: str = "", config: PoseIcpConfig | None = None) -> Template:
    """Template ``name`` of the YAML file at ``path`` (the built-in one if empty), with its surface points."""
    c = config or PoseIcpConfig()
    source, entries = read_templates(path)
    if name not in entries:
        raise AgentError(f"pose_icp: no template '{name}' in {source} (known: {', '.join(sorted(entries))}; "
                         "pick one with --agent-option template=NAME)")
    entry, where = entries[name], f"{source}: {name}"
    shape = entry.get("shape")
    if shape not in SIDES:
        raise AgentError(f"{where}: 'shape' must be one of {', '.join(SIDES)}, got {shape!r}")
    sides = [entry_number(where, entry, k) for k in SIDES[shape]]
    x, y = (sides * 2)[:2]
    geometry = peg_hole_geometry(shape, x, y, entry_number(where, entry, "length"), entry_number(where, entry, "depth"),
                                 entry_number(where, entry, "clearance", strict=False),
                                 entry_number(where, entry, "chamfer", strict=False))
    peg_points = template_points({k: entry[k] for k in ("shape", "length", *SIDES[shape])}, c.spacing)
    hole_points = fixture_template_points(geometry, c.spacing, max(x, y) / 2 + geometry["chamfer"] + c.hole_reach)
    return Template(name, geometry, bool(entry.get("fit_peg", True)), peg_points, hole_points)


class Plan:
    """Poses of the template's peg end, joined by straight segments at given speeds (m/s) and one turn rate."""

    def __init__(self, poses: list[np.ndarray], speeds: list[float], turn_rate: float, min_time: float):
        self.poses, self.starts, self.durations = poses, [0.0], []
        for T_a, T_b, speed in zip(poses, poses[1:], speeds):
            turn = np.linalg.norm(se3.so3_log(T_b[:3, :3] @ T_a[:3, :3].T))
            self.durations.append(max(np.linalg.norm(T_b[:3, 3] - T_a[:3, 3]) / speed, turn / turn_rate, min_time))
            self.starts.append(self.starts[-1] + self.durations[-1])

    @property
    def duration(self) -> float:
        return self.starts[-1]

    def at(self, t: float) -> tuple[np.ndarray, np.ndarray, int]:
        """The planned pose at ``t``, its twist (at the end, nominal axes) and the segment (len: over)."""
        k = int(np.searchsorted(self.starts, t, side="right")) - 1
        if k >= len(self.durations):
            return self.poses[-1], np.zeros(6), k
        T_a, T_b, s = self.poses[k], self.poses[k + 1], (t - self.starts[k]) / self.durations[k]
        w = se3.so3_log(T_b[:3, :3] @ T_a[:3, :3].T)
        T = se3.make_T(se3.so3_exp(s * w) @ T_a[:3, :3], T_a[:3, 3] + s * (T_b[:3, 3] - T_a[:3, 3]))
        return T, np.concatenate([T_b[:3, 3] - T_a[:3, 3], w]) / self.durations[k], k


PHASES = ("approach", "insert", "hold")


class PoseIcpAgent(AgentBase):
    name = "pose_icp"
    needs_cloud = True  # the episode passes the depth camera's capture with the first observation

    def __init__(self, config: PoseIcpConfig):
        super().__init__(config)
        self.template: Template | None = None
        self.plan: Plan | None = None

    def for_category(self, category: str) -> None:
        """Pick the template: the config's, or the one named after the trial's category."""
        self.template = load_template(self.config.template or category, self.config.templates, self.config)

    def _fit(self, cloud: np.ndarray, template: np.ndarray, T_init: np.ndarray) -> np.ndarray:
        return fit_pose(cloud, template, T_init, self.config.fit).T

    def reset(self, obs: KeypointObservation) -> None:
        c, tpl = self.config, self.template
        if tpl is None:
            raise AgentError("pose_icp: no template chosen (for_category was not called)")
        if obs.cloud is None:
            raise AgentError("pose_icp: the first observation has no point cloud")
        T_kp, T_hole_seen = obs["p_peg_end"].T, obs["p_hole_top"].T
        height = (obs.cloud - T_hole_seen[:3, 3]) @ T_hole_seen[:3, 2]
        self.fit_error = ""
        try:
            T_end = self._fit(obs.cloud[height > c.segment_height], tpl.peg_points, T_kp) if tpl.fit_peg else T_kp
            T_hole = self._fit(obs.cloud[height < c.segment_height], tpl.hole_points, T_hole_seen)
        except ValueError as err:
            self.plan, self.fit_error = None, str(err)
            return
        self.T_fitted = {"p_peg_end": T_end, "p_hole_top": T_hole}
        self.T_kp_end = se3.T_inv(T_kp) @ T_end  # rigid in the hand
        R_goal = aligned_rotation(T_end[:3, :3], T_hole[:3, :3], SYMMETRY[tpl.geometry["shape"]])
        above = se3.make_T(R_goal, se3.transform_point(T_hole, [0.0, 0.0, c.approach_height]))
        goal = se3.make_T(R_goal, se3.transform_point(T_hole, [0.0, 0.0, -c.insert_fraction * tpl.geometry["depth"]]))
        self.plan = Plan([T_end, above, goal], [c.approach_speed, c.insert_speed], c.turn_rate, 1.0 / c.rate_hz)

    def act(self, obs: KeypointObservation) -> AgentOutput:
        c = self.config
        if self.plan is None:
            return AgentOutput(np.zeros(6), "fit_failed", done=True)
        T_kp = obs["p_peg_end"].T
        T_end = T_kp @ self.T_kp_end
        T_plan, twist_plan, k = self.plan.at(obs.t)
        error = np.concatenate([T_plan[:3, 3] - T_end[:3, 3], se3.so3_log(T_plan[:3, :3] @ T_end[:3, :3].T)])
        v_end, w = np.split(twist_plan + c.gain * error, 2)
        v_kp = v_end + se3.cross(w, T_kp[:3, 3] - T_end[:3, 3])  # the same rigid motion at the agent keypoint
        done = obs.t >= self.plan.duration + c.hold_time
        return AgentOutput(np.concatenate([v_kp, w]), PHASES[min(k, 2)], done=done)

    def fitted_frames(self) -> dict[str, np.ndarray]:
        """The template's keypoints where the fits put them at t = 0 (nominal frame); none if a fit failed."""
        return dict(self.T_fitted) if self.plan is not None else {}

    def config_dict(self) -> dict:
        tpl = self.template
        return {**asdict(self.config), "template": tpl.name if tpl else self.config.template,
                "template_geometry": dict(tpl.geometry) if tpl else None}


@register_agent("pose_icp", PoseIcpConfig, tasks=("peg_hole",))
def _make(config: PoseIcpConfig, spec: str) -> PoseIcpAgent:
    return PoseIcpAgent(config)
