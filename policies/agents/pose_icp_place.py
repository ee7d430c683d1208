"""The 6-DoF-pose baseline (paper Sec. V-C, Table II) on kPAM's mug place: the mug's and the coaster's
poses from keypoint-initialised ICP of a template against the depth camera's cloud, the grasp and the place
planned for the template, executed open-loop.

Before the pick (the mug and the coaster on the table, the arm at home) the agent gets the camera's cloud
and the keypoint detections (``perceive_table``) and fits, each with small_gicp's GICP
(``policies.pose_fit``) from its detection:
- the mug template (``pose_templates.yaml``'s entry for the category: one training instance), from the
  detected ``p_bottom``, to the points more than ``segment_height`` above the detected bottom (the table
  is cut off);
- the coaster lying on the table (its box and the table around it), from the detected ``p_target``.

The template's keypoints where the fit put them (``p_top``, ``p_bottom``, ``p_handle``; the fitted
``p_target``) stand in for the detections: the grasp is planned from the template's ``p_top``, the
template's ``p_bottom`` is the one carried in the hand, and the carry puts it above the fitted coaster.
At t = 0 the plan takes the template's bottom straight down onto the fitted coaster's top (slower over its
last ``slow_above``, as kpam2's place agent); it is followed
by the kinematics alone (the plan's velocity plus a pose gain), never by the wrench, and when it is over the
agent is done and the runner releases the mug wherever it is. A mug taller than the template meets the
coaster early and is pushed into it (the runner's force guard); a shorter one is let go above it.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field

import numpy as np

from kpam2_data import se3
from kpam2_data.mug import mug_geometry, mug_keypoints
from kpam2_data.state import AgentOutput, KeypointObservation
from policies.agents.base import AgentBase, AgentError, register_agent
from policies.agents.pose_icp import Plan, entry_number, read_templates
from policies.pose_fit import PoseFitConfig, coaster_template_points, fit_pose, mug_template_points

HANDLE_KEYS = ("reach", "span", "thickness", "width")


@dataclass(frozen=True)
class PoseIcpPlaceConfig:
    rate_hz: float = 100.0
    template: str = ""  # an entry of the templates file; "": the trial's category
    templates: str = ""  # a YAML file of templates; "": the built-in pose_templates.yaml
    place_speed: float = 0.02  # m/s, the template's bottom down onto the fitted coaster top...
    # ...and slower within slow_above of it: the descent kpam2's place agent makes (policies.agents.kpam2_place),
    # so that the two differ in what they follow (the plan here, the wrench there), not in how fast they land
    slow_speed: float = 0.005  # m/s
    slow_above: float = 0.02  # m
    gain: float = 5.0  # 1/s, on the tracked bottom's pose error to the plan
    hold_time: float = 0.3  # s at the plan's end before the agent is done
    # m above the detected bottom: the mug's points are above (twice the detection error), the table's below
    segment_height: float = 0.01
    table_reach: float = 0.02  # m: the coaster template takes in the table this far around the coaster
    spacing: float = 0.001  # m between template points
    fit: PoseFitConfig = field(default_factory=PoseFitConfig)

    def __post_init__(self):
        bad = [n for n in ("rate_hz", "place_speed", "slow_speed", "gain", "table_reach", "spacing")
               if not np.isfinite(getattr(self, n)) or getattr(self, n) <= 0]
        bad += [n for n in ("hold_time", "segment_height", "slow_above") if not getattr(self, n) >= 0]
        if bad:
            raise AgentError(f"pose_icp: {', '.join(bad)} must be positive numbers (hold_time, segment_height and "
                             "slow_above >= 0)")


@dataclass(frozen=True)
class MugTemplate:
    name: str
    geometry: dict  # kpam2_data.mug.mug_geometry
    coaster_size: np.ndarray  # m
    mug_points: np.ndarray  # p_bottom frame
    coaster_points: np.ndarray  # p_target frame


def load_mug_template(name: str, path: str = "", config: PoseIcpPlaceConfig | None = None) -> MugTemplate:
    """Mug template ``name`` of the YAML file at ``path`` (the built-in one if empty), with its surface points."""
    c = config or PoseIcpPlaceConfig()
    source, entries = read_templates(path)
    entry, where = entries.get(name), f"{source}: {name}"
    if entry is None or entry.get("kind") != "mug":
        known = sorted(k for k, v in entries.items() if v.get("kind") == "mug")
        raise AgentError(f"pose_icp: no mug template '{name}' in {source} (known: {', '.join(known) or 'none'}; "
                         "pick one with --agent-option template=NAME)")
    handle, coaster = entry.get("handle"), entry.get("coaster")
    if not isinstance(handle, dict):
        raise AgentError(f"{where}: 'handle' must be a mapping of {', '.join(HANDLE_KEYS)}")
    if not (isinstance(coaster, list) and len(coaster) == 3):
        raise AgentError(f"{where}: 'coaster' must be the coaster's size [x, y, z] in metres")
    try:
        geometry = mug_geometry(entry_number(where, entry, "radius"), entry_number(where, entry, "height"),
                                *(entry_number(f"{where}: handle", handle, k) for k in HANDLE_KEYS))
    except ValueError as err:
        raise AgentError(f"{where}: {err}") from None
    size = np.array([entry_number(f"{where}: coaster", dict(enumerate(coaster)), i) for i in range(3)])
    return MugTemplate(name, geometry, size, mug_template_points(geometry, c.spacing),
                       coaster_template_points(size, c.spacing, c.table_reach))


class PoseIcpPlaceAgent(AgentBase):
    name = "pose_icp"
    needs_table_cloud = True  # the episode passes the camera's capture of the table before the pick

    def __init__(self, config: PoseIcpPlaceConfig):
        super().__init__(config)
        self.template: MugTemplate | None = None
        self.fitted: dict[str, np.ndarray] = {}
        self.plan: Plan | None = None

    def for_category(self, category: str) -> None:
        self.template = load_mug_template(self.config.template or category, self.config.templates, self.config)

    def perceive_table(self, cloud: np.ndarray, detections: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        """World poses of the template's keypoints where the fits put them, in place of ``detections``
        (``p_bottom`` and ``p_target`` used, world poses); {} if a fit failed (the detections stand)."""
        c, tpl = self.config, self.template
        if tpl is None:
            raise AgentError("pose_icp: no template chosen (for_category was not called)")
        T_bottom_seen, T_target_seen = detections["p_bottom"], detections["p_target"]
        height = (cloud - T_bottom_seen[:3, 3]) @ T_bottom_seen[:3, 2]
        try:
            T_mug = fit_pose(cloud[height > c.segment_height], tpl.mug_points, T_bottom_seen, c.fit).T
            T_target = fit_pose(cloud, tpl.coaster_points, T_target_seen, c.fit).T
        except ValueError as err:
            self.fit_error = str(err)
            return {}
        self.fitted = {name: T_mug @ T for name, T in mug_keypoints(tpl.geometry).items()}
        self.fitted["p_target"] = T_target
        return dict(self.fitted)

    def reset(self, obs: KeypointObservation) -> None:
        c, T_start, T_end = self.config, obs["p_bottom"].T, obs["p_target"].T
        above = min(c.slow_above, max(0.0, T_start[2, 3] - T_end[2, 3]))
        T_slow = se3.make_T(T_end[:3, :3], T_end[:3, 3] + [0.0, 0.0, above])
        self.plan = Plan([T_start, T_slow, T_end], [c.place_speed, c.slow_speed], 1.0, 1.0 / c.rate_hz)

    def act(self, obs: KeypointObservation) -> AgentOutput:
        c = self.config
        T_bottom = obs["p_bottom"].T
        T_plan, twist_plan, _ = self.plan.at(obs.t)
        error = np.concatenate([T_plan[:3, 3] - T_bottom[:3, 3], se3.so3_log(T_plan[:3, :3] @ T_bottom[:3, :3].T)])
        done = obs.t >= self.plan.duration + c.hold_time
        return AgentOutput(twist_plan + c.gain * error, "hold" if obs.t >= self.plan.duration else "place", done=done)

    def config_dict(self) -> dict:
        tpl = self.template
        return {**asdict(self.config), "template": tpl.name if tpl else self.config.template,
                "template_geometry": dict(tpl.geometry) if tpl else None,
                "template_coaster_size": tpl.coaster_size.tolist() if tpl else None,
                "fit_error": self.fit_error}


@register_agent("pose_icp", PoseIcpPlaceConfig, tasks=("place",))
def _make(config: PoseIcpPlaceConfig, spec: str) -> PoseIcpPlaceAgent:
    return PoseIcpPlaceAgent(config)
