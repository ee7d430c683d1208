"""The import mapping: how a robot's ROS bag becomes kpam2 trials (``kpam2-import --config MAPPING.yaml``).

A YAML file, read with ``yaml.safe_load`` and validated here; every error is one line that names the key
(``MappingError``). Keys (SI units; a pose is ``{position: [x, y, z], quaternion_xyzw: [x, y, z, w]}``):

- ``task`` (a registered task: its keypoints, nominal frame and action), ``category``, ``agent`` (who moved
  the arm, the report's agent column; default ``robot``).
- ``robot``: ``model`` (one that ships with example-robot-data: ``ROBOT_MODELS``) or ``urdf`` (a path,
  relative to the mapping file), ``joints`` (the arm joints, in the trial's order), ``joint_state_topic``
  (sensor_msgs/JointState), ``hand_link`` (the link the tool is fixed to; written as the trial's hand frame),
  ``base`` (T_world_base, default identity).
- ``tool``: per tool keypoint of the task, ``{link, position, quaternion_xyzw}`` (fixed to a link: the grasp)
  or ``{tf: FRAME}`` (a /tf frame of ``world_frame``).
- ``targets``: per target keypoint, ``{tf: FRAME}``, ``{pose_topic: TOPIC}`` (geometry_msgs PoseStamped or
  Pose, in ``world_frame``) or a fixed pose; read at the episode's first tick (perceived once, as the paper).
- ``wrench``: ``source: ft`` with ``topic`` (geometry_msgs WrenchStamped) and ``sensor`` (``{link,
  position, quaternion_xyzw}``: the sensor frame; default the hand link), or ``source: joint_torque`` (eq. 1
  on ``external_torque``); ``tare``: a fixed wrench (6, or one per joint for ``joint_torque``) or
  ``{first_s: S}`` (the mean over the episode's first S seconds), default none.
- ``external_torque`` (optional): ``{topic, field}``: the external joint torques, the message's field named
  by a dotted path (``effort`` of a JointState, ``tau_ext_hat_filtered`` of franka_msgs/FrankaState), in the
  order of ``robot.joints`` (or of the message's ``name`` where it has one).
- ``action`` (optional): ``twist: {topic, frame, point}`` (geometry_msgs TwistStamped or Twist; its axes
  ``frame``: ``world``, ``nominal`` or a link; the point it moves: a tool keypoint or a link, default the
  agent keypoint) and, for wrench-action tasks, ``wrench: {topic, frame}``. Without one the twist is derived
  from the keypoint's motion (the metadata says so).
- ``time``: ``source`` (``header`` stamps or ``log`` times), ``rate_hz`` (the agent rate), ``interpolation``
  (``linear`` or ``hold``; commands always hold), ``max_staleness_s`` (a tick whose samples are further
  apart, or older, is a gap, not a guess).
- ``episodes``: ``split: bag`` (one per bag), ``{topic: T}`` (std_msgs Bool: true starts, false ends; String:
  a non-empty text starts an episode of that name, an empty one ends it) or ``{csv: FILE}`` (``bag, start_s,
  end_s[, episode]``, seconds from the bag's start).
- ``phase_topic`` (optional): a std_msgs String topic whose text is the phase from then on (the report's last
  phase; a place dataset's ``release`` label once it reads ``release``), written to /agent/phase.
- ``outcomes``: ``{csv: FILE}`` (``episode, success[, reason, progress]``), ``{topic: T}`` (std_msgs Bool, or
  String ``success`` / ``failure: <reason>``), or ``{success: true|false, reason: R}`` for every episode;
  none: the trials are ``unlabeled``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import yaml

from kpam2_data import se3
from kpam2_data.robot import ROBOT_MODELS
from kpam2_data.tasks import TaskError, task_spec

class MappingError(ValueError):
    """A mapping that cannot be used; ``str()`` is one line naming the key."""


@dataclass(frozen=True)
class FrameSource:
    """Where a keypoint (or the sensor) is: fixed to a link, a /tf frame, a pose topic, or fixed in the world."""

    kind: str  # "link" | "tf" | "pose_topic" | "fixed"
    name: str = ""  # the link, the tf frame or the topic
    T: np.ndarray = field(default_factory=lambda: np.eye(4))  # T_link_x (link) or T_world_x (fixed)


@dataclass(frozen=True)
class TopicField:
    topic: str
    field: str = ""  # dotted path into the message (external torques)
    frame: str = ""  # the axes of a commanded twist or wrench
    point: str = ""  # what a commanded twist moves


@dataclass(frozen=True)
class Mapping:
    task: str
    category: str
    agent: str
    urdf: Path
    robot_model: str  # the example-robot-data name, or "" for a URDF path
    joints: tuple[str, ...]
    joint_state_topic: str
    hand_link: str
    T_world_base: np.ndarray
    tool: dict[str, FrameSource]
    targets: dict[str, FrameSource]
    wrench_source: str  # "ft" | "joint_torque"
    wrench_topic: str
    sensor: FrameSource
    tare: np.ndarray | None
    tare_first_s: float
    external_torque: TopicField | None
    twist: TopicField | None
    wrench_cmd: TopicField | None
    world_frame: str
    time_source: str
    rate_hz: float
    interpolation: str
    max_staleness_s: float
    split: str  # "bag" | "topic" | "csv"
    split_topic: str
    split_csv: Path | None
    outcome_kind: str  # "csv" | "topic" | "flag" | "none"
    outcome_topic: str
    outcome_csv: Path | None
    outcome_flag: tuple[bool, str] | None
    phase_topic: str
    raw: dict  # the mapping as read, for the provenance

    @property
    def dt_ns(self) -> int:
        return int(round(1e9 / self.rate_hz))


def _fail(key: str, message: str):
    raise MappingError(f"mapping key '{key}': {message}")


def _get(d: dict, key: str, where: str, kind=None, default=...):
    if key not in d:
        if default is ...:
            _fail(f"{where}{key}", "missing")
        return default
    value = d[key]
    if kind is not None and (not isinstance(value, kind) or isinstance(value, bool)):
        _fail(f"{where}{key}", f"must be {getattr(kind, '__name__', 'a number')}, got {value!r}")
    return value


def _numbers(value, n: int | None, key: str) -> np.ndarray:
    if not isinstance(value, list) or (n is not None and len(value) != n) or \
            not all(isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) for v in value):
        _fail(key, f"must be a list of {n or 'some'} finite numbers, got {value!r}")
    return np.asarray(value, dtype=float)


def _pose(d: dict, key: str) -> np.ndarray:
    position = _numbers(d.get("position", [0.0, 0.0, 0.0]), 3, f"{key}.position")
    quat = _numbers(d.get("quaternion_xyzw", [0.0, 0.0, 0.0, 1.0]), 4, f"{key}.quaternion_xyzw")
    norm = float(np.linalg.norm(quat))
    if abs(norm - 1.0) > 1e-3:
        _fail(f"{key}.quaternion_xyzw", f"must be a unit quaternion [x, y, z, w], its norm is {norm:.4f}")
    return se3.T_from_pos_quat(position, quat / norm)


def _frame_source(d, key: str, allowed: tuple[str, ...]) -> FrameSource:
    if not isinstance(d, dict):
        _fail(key, f"must be a mapping with one of {', '.join(allowed)}")
    if "link" in d and "link" in allowed:
        return FrameSource("link", str(d["link"]), _pose(d, key))
    if "tf" in d and "tf" in allowed:
        return FrameSource("tf", str(d["tf"]))
    if "pose_topic" in d and "pose_topic" in allowed:
        return FrameSource("pose_topic", str(d["pose_topic"]))
    if "position" in d and "fixed" in allowed:
        return FrameSource("fixed", "", _pose(d, key))
    _fail(key, f"give one of {', '.join(a if a != 'fixed' else 'position/quaternion_xyzw' for a in allowed)}")


def _topic_field(d, key: str, need_field: bool = False) -> TopicField | None:
    if d is None:
        return None
    if not isinstance(d, dict) or not isinstance(d.get("topic"), str):
        _fail(f"{key}.topic", "missing (a topic name)")
    if need_field and not isinstance(d.get("field"), str):
        _fail(f"{key}.field", "missing (the message field, a dotted path)")
    return TopicField(d["topic"], str(d.get("field", "")), str(d.get("frame", "world")), str(d.get("point", "")))


def _relative(base: Path, value, key: str) -> Path:
    if not isinstance(value, str) or not value:
        _fail(key, "must be a path")
    p = Path(value).expanduser()
    return p if p.is_absolute() else base / p


def _robot(raw: dict, base: Path) -> tuple[Path, str, tuple[str, ...], str, str, np.ndarray]:
    robot = _get(raw, "robot", "", dict)
    if "urdf" in robot:
        urdf, model = _relative(base, robot["urdf"], "robot.urdf"), ""
    elif "model" in robot:
        model = str(robot["model"])
        if model not in ROBOT_MODELS:
            _fail("robot.model", f"unknown model {model!r} (example-robot-data: {', '.join(ROBOT_MODELS)}; "
                                 "any other robot by its robot.urdf path)")
        urdf = Path()
    else:
        _fail("robot", "give robot.model (example-robot-data) or robot.urdf (a path)")
    joints = _get(robot, "joints", "robot.", list)
    if not joints or not all(isinstance(j, str) for j in joints):
        _fail("robot.joints", "must be a non-empty list of joint names")
    topic = str(_get(robot, "joint_state_topic", "robot.", str, "/joint_states"))
    hand = str(_get(robot, "hand_link", "robot.", str))
    T_base = _pose(robot["base"], "robot.base") if "base" in robot else np.eye(4)
    return urdf, model, tuple(joints), topic, hand, T_base


def _wrench(raw: dict, hand: str, n_joints: int):
    w = _get(raw, "wrench", "", dict)
    source = str(_get(w, "source", "wrench.", str, "ft"))
    if source not in ("ft", "joint_torque"):
        _fail("wrench.source", f"must be 'ft' or 'joint_torque', got {source!r}")
    topic = str(_get(w, "topic", "wrench.", str)) if source == "ft" else ""
    sensor = _frame_source(w["sensor"], "wrench.sensor", ("link",)) if "sensor" in w else FrameSource("link", hand)
    tare, first_s = None, 0.0
    if isinstance(w.get("tare"), dict):
        first_s = float(_get(w["tare"], "first_s", "wrench.tare.", (int, float)))
        if not first_s > 0:
            _fail("wrench.tare.first_s", "must be > 0 s")
    elif w.get("tare") is not None:
        tare = _numbers(w["tare"], 6 if source == "ft" else n_joints, "wrench.tare")
    return source, topic, sensor, tare, first_s


def _time(raw: dict) -> tuple[str, float, str, float]:
    t = _get(raw, "time", "", dict, {})
    source = str(_get(t, "source", "time.", str, "header"))
    if source not in ("header", "log"):
        _fail("time.source", f"must be 'header' or 'log', got {source!r}")
    rate = float(_get(t, "rate_hz", "time.", (int, float), 100.0))
    if not 1.0 <= rate <= 2000.0:
        _fail("time.rate_hz", f"must be between 1 and 2000 Hz, got {rate}")
    interp = str(_get(t, "interpolation", "time.", str, "linear"))
    if interp not in ("linear", "hold"):
        _fail("time.interpolation", f"must be 'linear' or 'hold', got {interp!r}")
    stale = float(_get(t, "max_staleness_s", "time.", (int, float), 0.02))
    if not stale > 0:
        _fail("time.max_staleness_s", "must be > 0 s")
    return source, rate, interp, stale


def _episodes(raw: dict, base: Path) -> tuple[str, str, Path | None]:
    e = _get(raw, "episodes", "", dict, {})
    split = e.get("split", "bag")
    if split == "bag":
        return "bag", "", None
    if isinstance(split, dict) and isinstance(split.get("topic"), str):
        return "topic", split["topic"], None
    if isinstance(split, dict) and "csv" in split:
        return "csv", "", _relative(base, split["csv"], "episodes.split.csv")
    _fail("episodes.split", f"must be 'bag', {{topic: T}} or {{csv: FILE}}, got {split!r}")


def _outcomes(raw: dict, base: Path):
    o = raw.get("outcomes")
    if o is None:
        return "none", "", None, None
    if not isinstance(o, dict):
        _fail("outcomes", "must be {csv: FILE}, {topic: T} or {success: true|false, reason: R}")
    if "csv" in o:
        return "csv", "", _relative(base, o["csv"], "outcomes.csv"), None
    if isinstance(o.get("topic"), str):
        return "topic", o["topic"], None, None
    if isinstance(o.get("success"), bool):
        return "flag", "", None, (o["success"], str(o.get("reason", "" if o["success"] else "failed")))
    _fail("outcomes", "must be {csv: FILE}, {topic: T} or {success: true|false, reason: R}")


def load_mapping(path: str | Path) -> Mapping:
    """Read and validate a mapping file; ``MappingError`` (one line naming the key) if it cannot be used."""
    path = Path(path)
    try:
        raw = yaml.safe_load(path.read_text())
    except OSError as err:
        raise MappingError(f"mapping {path}: cannot read: {err.strerror or err}") from None
    except yaml.YAMLError as err:
        raise MappingError(f"mapping {path}: not valid YAML: {' '.join(str(err).split())}") from None
    if not isinstance(raw, dict):
        raise MappingError(f"mapping {path}: must be a YAML mapping of keys")
    return parse_mapping(raw, path.parent)


#: the keys a mapping (and each of its sections) may have: anything else is a typo, refused by name.
KNOWN_KEYS = {
    "": ("task", "category", "agent", "world_frame", "robot", "tool", "targets", "wrench", "external_torque", "action",
         "time", "episodes", "outcomes", "phase_topic"),
    "robot": ("model", "urdf", "joints", "joint_state_topic", "hand_link", "base"),
    "wrench": ("source", "topic", "sensor", "tare"),
    "external_torque": ("topic", "field"),
    "action": ("twist", "wrench"),
    "time": ("source", "rate_hz", "interpolation", "max_staleness_s"),
    "episodes": ("split",),
}


def _check_keys(raw: dict) -> None:
    for section, known in KNOWN_KEYS.items():
        part = raw if not section else raw.get(section)
        if not isinstance(part, dict):
            continue
        unknown = sorted(set(map(str, part)) - set(known))
        if unknown:
            where = f"{section}.{unknown[0]}" if section else unknown[0]
            _fail(where, f"unknown (known{' in ' + section if section else ''}: {', '.join(known)})")


def parse_mapping(raw: dict, base: Path) -> Mapping:
    _check_keys(raw)
    try:
        spec = task_spec(str(_get(raw, "task", "", str)))
    except TaskError as err:
        raise MappingError(f"mapping key 'task': {err}") from None
    urdf, model, joints, js_topic, hand, T_base = _robot(raw, base)
    tool_raw = _get(raw, "tool", "", dict)
    targets_raw = _get(raw, "targets", "", dict)
    tool = {}
    for name in spec.tool_keypoints:
        tool[name] = _frame_source(_get(tool_raw, name, "tool.", dict), f"tool.{name}", ("link", "tf"))
    targets = {}
    for name in spec.target_keypoints:
        targets[name] = _frame_source(_get(targets_raw, name, "targets.", dict), f"targets.{name}",
                                      ("tf", "pose_topic", "fixed"))
    for key, given, known in (("tool", tool_raw, spec.tool_keypoints), ("targets", targets_raw, spec.target_keypoints)):
        extra = sorted(set(given) - set(known))
        if extra:
            _fail(f"{key}.{extra[0]}", f"not a keypoint of task {spec.name} ({', '.join(known)})")
    source, wtopic, sensor, tare, first_s = _wrench(raw, hand, len(joints))
    ext = _topic_field(raw.get("external_torque"), "external_torque", need_field=True)
    if source == "joint_torque" and ext is None:
        _fail("external_torque", "missing: wrench.source joint_torque computes eq. (1) from it")
    if source == "joint_torque" and tool[spec.agent_keypoint].kind != "link":
        _fail(f"tool.{spec.agent_keypoint}", "eq. (1) needs the agent keypoint fixed to a link (its Jacobian)")
    action = _get(raw, "action", "", dict, {})
    twist = _topic_field(action.get("twist"), "action.twist")
    wrench_cmd = _topic_field(action.get("wrench"), "action.wrench")
    if wrench_cmd is not None and spec.action != "wrench_twist":
        _fail("action.wrench", f"task {spec.name} commands no wrench")
    time_source, rate, interp, stale = _time(raw)
    split, split_topic, split_csv = _episodes(raw, base)
    okind, otopic, ocsv, oflag = _outcomes(raw, base)
    return Mapping(
        task=spec.name, category=str(_get(raw, "category", "", str)), agent=str(_get(raw, "agent", "", str, "robot")),
        urdf=urdf, robot_model=model, joints=joints, joint_state_topic=js_topic, hand_link=hand, T_world_base=T_base,
        tool=tool, targets=targets, wrench_source=source, wrench_topic=wtopic, sensor=sensor, tare=tare,
        tare_first_s=first_s, external_torque=ext, twist=twist, wrench_cmd=wrench_cmd,
        world_frame=str(_get(raw, "world_frame", "", str, "world")), time_source=time_source, rate_hz=rate,
        interpolation=interp, max_staleness_s=stale, split=split, split_topic=split_topic, split_csv=split_csv,
        outcome_kind=okind, outcome_topic=otopic, outcome_csv=ocsv, outcome_flag=oflag,
        phase_topic=str(_get(raw, "phase_topic", "", str, "")), raw=raw)
