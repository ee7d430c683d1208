"""The kpam2 trial format's schema: versions, message types, topics, the typestore that serialises them,
and the metadata encoding (``kpam2_data.mcap_format`` documents the format; the writer and the readers are
``kpam2_data.mcap_writer`` and ``kpam2_data.mcap_reader``)."""

from __future__ import annotations

import json
import math
import os
from pathlib import Path
from typing import Any

import numpy as np
from rosbags.typesys import Stores, get_types_from_msg, get_typestore


SCHEMA_VERSION = "2"
KNOWN_SCHEMA_VERSIONS = ("1", "2")
LIBRARY = "kpam2_data.mcap_format (mcap-python writer), schema 2"
PROFILE = "ros2"
CHUNK_SIZE = 256 * 1024
TRIAL_METADATA = "kpam2.trial"
OUTCOME_METADATA = "kpam2.outcome"
#: the outcome reason (with ``success`` None) of a whole trial whose outcome nobody knows: an imported log
#: without a label. Its status is "unlabeled": the report lists it apart, the export leaves it out.
UNLABELED = "unlabeled"
_MAGIC = b"\x89MCAP0\r\n"

JOINT_STATE = "sensor_msgs/msg/JointState"
WRENCH_STAMPED = "geometry_msgs/msg/WrenchStamped"
TWIST_STAMPED = "geometry_msgs/msg/TwistStamped"
TF_MESSAGE = "tf2_msgs/msg/TFMessage"
POINT_CLOUD = "sensor_msgs/msg/PointCloud2"
KEYPOINT_STATE = "kpam2_msgs/msg/KeypointState"
PHASE = "kpam2_msgs/msg/Phase"
TRIAL_OUTCOME = "kpam2_msgs/msg/TrialOutcome"

#: .msg text of the custom types, registered in ``typestore()``.
CUSTOM_MSGDEFS: dict[str, str] = {
    KEYPOINT_STATE: (
        "# The keypoint-frame state vector the agent saw at header.stamp.\n"
        "# names[i] names values[i] (units in the name's convention: m, rad, m/s, rad/s, N, N m).\n"
        "std_msgs/Header header\n"
        "string[] names\n"
        "float64[] values\n"
    ),
    PHASE: (
        "# The agent's phase, written only when it changes.\n"
        "std_msgs/Header header\n"
        "string phase\n"
        "string detail\n"
    ),
    TRIAL_OUTCOME: (
        "# How the trial ended; header.stamp = duration.\n"
        "std_msgs/Header header\n"
        "bool success\n"
        "string reason\n"
        "string progress_name\n"
        "float64 progress\n"
        "float64 duration\n"
        "string detail\n"
    ),
}

#: topic -> (msgtype, default header frame_id, description with units).
TOPICS: dict[str, tuple[str, str, str]] = {
    "/joint_states": (
        JOINT_STATE,
        "",
        "measured arm joint state, names panda_joint1..panda_joint7: position (rad), velocity (rad/s), "
        "effort = measured joint torque (N m)",
    ),
    "/joint_torque_external": (
        JOINT_STATE,
        "",
        "measured external joint torques (N m) in effort, names panda_joint1..panda_joint7; "
        "position and velocity empty",
    ),
    "/wrist_wrench": (
        WRENCH_STAMPED,
        "ft_sensor",
        "raw wrist F/T sensor reading in frame ft_sensor: force (N), torque (N m)",
    ),
    "/keypoint_wrench": (
        WRENCH_STAMPED,
        "nominal",
        "virtual-sensor wrench at the task's agent keypoint (p_peg_end, p_center), expressed in frame nominal: "
        "force (N), torque (N m) about that keypoint",
    ),
    "/wrench_estimate": (
        WRENCH_STAMPED,
        "world",
        "eq.(1) wrench estimate from the external joint torques, expressed in frame world: force (N), "
        "torque (N m)",
    ),
    "/action/keypoint_twist": (
        TWIST_STAMPED,
        "nominal",
        "commanded twist of the agent keypoint, expressed in frame nominal: linear (m/s), angular (rad/s)",
    ),
    "/tf": (
        TF_MESSAGE,
        "",
        "moving frames, poses T_parent_child (translation m, rotation quaternion x,y,z,w), "
        "header.frame_id = parent: world -> panda_hand",
    ),
    "/tf_static": (
        TF_MESSAGE,
        "",
        "frames that never move, written once at the start as ROS's tf2 does: world -> nominal, and per "
        "task keypoint world -> target and world -> target_perceived (p_hole_top, p_board_edge), "
        "panda_hand -> tool keypoint (the true grasp: p_peg_end; p_center, p_front) and panda_hand -> "
        "tool keypoint_perceived (the perceived grasp, tracked through kinematics)",
    ),
    "/agent/state": (
        KEYPOINT_STATE,
        "",
        "the keypoint-frame state vector the agent saw: names[i] labels values[i] (SI units)",
    ),
    "/agent/phase": (
        PHASE,
        "",
        "agent phase name and free-text detail, written only when the phase changes",
    ),
    "/trial/outcome": (
        TRIAL_OUTCOME,
        "",
        "trial outcome at t = duration: success, reason, progress_name and progress (the task's metric: "
        "insertion_depth m, erased_fraction), duration (s), detail",
    ),
}

#: topics only some tasks write (``TrialWriter(extra_topics=...)``), same layout as ``TOPICS``.
TASK_TOPICS: dict[str, tuple[str, str, str]] = {
    "/action/keypoint_wrench": (
        WRENCH_STAMPED,
        "nominal",
        "commanded wrench at the agent keypoint (wrench-action tasks), expressed in frame nominal: force (N) "
        "the tool is to apply, torque (N m) about the keypoint; zero where the agent commands none (a pure "
        "impedance on the twist)",
    ),
    "/task/truth": (
        KEYPOINT_STATE,
        "",
        "the ground truth the task's judge used at each agent tick (names[i] labels values[i], SI units)",
    ),
    "/gripper/joint_states": (
        JOINT_STATE,
        "",
        "measured finger joint positions (m per finger), names panda_finger_joint1, panda_finger_joint2, in "
        "trials whose fingers are servoed on the object all along (place: held by friction, then released); "
        "velocity and effort empty",
    ),
    "/pick/joint_states": (
        JOINT_STATE,
        "",
        "pick trials, before t = 0: the arm's and the fingers' measured joint positions (rad, m) through the "
        "pick and the carry, names panda_joint1..7, panda_finger_joint1, panda_finger_joint2; velocity and "
        "effort empty",
    ),
    "/pick/tf": (
        TF_MESSAGE,
        "",
        "pick trials, before t = 0, beside /pick/joint_states: world -> panda_hand and world -> "
        "<tool keypoint>_pick (the true object, standing on the table, then in the fingers)",
    ),
    "/action/executed_twist": (
        TWIST_STAMPED,
        "nominal",
        "trials with perturbed execution (recorders.corrective): the twist the controller executed, the agent's "
        "command on /action/keypoint_twist plus the perturbation, frame nominal: linear (m/s), angular (rad/s)",
    ),
    "/shadow/keypoint_twist": (
        TWIST_STAMPED,
        "nominal",
        "trials with a shadow agent (recorders.corrective): the twist it would have commanded on the same "
        "observation, never executed (the expert's label), frame nominal: linear (m/s), angular (rad/s)",
    ),
    "/shadow/keypoint_wrench": (
        WRENCH_STAMPED,
        "nominal",
        "wrench-action tasks with a shadow agent: the wrench it would have commanded, frame nominal",
    ),
    "/shadow/phase": (
        PHASE,
        "",
        "trials with a shadow agent: its phase, written when it changes",
    ),
    "/camera/points": (
        POINT_CLOUD,
        "world",
        "the depth camera's capture, logged at t = 0 (trials of agents that fit templates to it): an unordered "
        "cloud, fields x, y, z as float32 (m) in frame world",
    ),
}

if __doc__:  # None under python -OO
    __doc__ = __doc__.format(  # noqa: A001
        topics="\n".join(f"- ``{k}`` ({v[0]}, frame ``{v[1] or '-'}``): {v[2]}."
                         for k, v in {**TOPICS, **TASK_TOPICS}.items()),
        msgdefs="\n".join(
            f"``{k}``::\n\n" + "".join(f"    {line}\n" for line in text.splitlines())
            for k, text in CUSTOM_MSGDEFS.items()
        ),
    )


class TrialFileError(Exception):
    """A trial file that cannot be read; ``str()`` is a one-line human message (a multi-line cause, such as
    a schema parser's, is folded onto it)."""

    def __init__(self, message: object):
        super().__init__(" ".join(str(message).split()))


# --------------------------------------------------------------------------------------------------
# typestore


_TYPESTORE = None
_MSGDEF_TEXT: dict[str, str] = {}


def typestore():
    """The shared rosbags ROS 2 Humble typestore with the ``kpam2_msgs`` types registered."""
    global _TYPESTORE
    if _TYPESTORE is None:
        ts = get_typestore(Stores.ROS2_HUMBLE)
        types: dict = {}
        for name, text in CUSTOM_MSGDEFS.items():
            types.update(get_types_from_msg(text, name))
        ts.register(types)
        _TYPESTORE = ts
    return _TYPESTORE


def _msgdef_text(msgtype: str) -> str:
    """Full ros2msg schema text (with dependencies) of a type in ``typestore()``."""
    if msgtype not in _MSGDEF_TEXT:
        _MSGDEF_TEXT[msgtype] = typestore().generate_msgdef(msgtype, ros_version=2)[0]
    return _MSGDEF_TEXT[msgtype]


def _serializer(msgtype: str):
    """A fast little-endian CDR serialise function for one type (what ``serialize_cdr`` does, minus
    the per-call lookups)."""
    ts = typestore()
    msgdef = ts.get_msgdef(msgtype)
    getsize = msgdef.getsize_cdr
    func = msgdef.serialize_cdr_le

    def serialize(message: object) -> bytes:
        size = 4 + getsize(0, message, ts)
        raw = bytearray(size)
        raw[1] = 1  # CDR_LE encapsulation: 00 01 00 00
        func(memoryview(raw)[4:], 0, message, ts)
        return raw

    return serialize


# --------------------------------------------------------------------------------------------------
# writer


def _json_default(value: Any) -> Any:
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, Path):
        return str(value)
    if isinstance(value, (set, frozenset)):
        return sorted(value)
    raise TypeError(f"value of type {type(value).__name__} is not JSON serialisable")


def _encode_metadata(data: dict) -> dict[str, str]:
    out: dict[str, str] = {}
    for key in sorted(data, key=str):
        out[str(key)] = json.dumps(data[key], sort_keys=True, default=_json_default, allow_nan=True)
    return out


def _decode_metadata(data: dict[str, str], where: str) -> dict:
    """Every value was written as JSON (``_encode_metadata``): one that does not parse is damage."""
    out: dict = {}
    for key, value in data.items():
        try:
            out[key] = json.loads(value)
        except ValueError:
            raise TrialFileError(f"{where}: metadata field {key!r} is not valid JSON (damaged file)") from None
    return out


_NUMBER = (int, float)
#: the outcome fields ``TrialWriter.finish`` writes, with their types (a bool is no number here); the
#: progress metric, under its task's key, is a number too.
_OUTCOME_FIELD_TYPES = {"success": bool, "reason": str, "duration": _NUMBER}


def _check_fields(record: dict, types: dict, where: str, name: str) -> None:
    for key, kind in types.items():
        if key not in record:
            continue
        value = record[key]
        if not isinstance(value, kind) or (kind is not bool and isinstance(value, bool)):
            raise TrialFileError(f"{where}: {name} field {key!r} is a {type(value).__name__} (damaged file)")


def part_path(path: str | os.PathLike) -> Path:
    """Where a trial file is written until it is whole: ``<path>.part`` (renamed to ``<path>`` when done)."""
    return Path(str(path) + ".part")


def _ns(t: float, t_min: float = 0.0) -> int:
    """ns of time ``t`` (s, finite, at or after ``t_min``)."""
    t = float(t)
    if not (math.isfinite(t) and t >= t_min):
        raise ValueError(f"time must be finite and >= {t_min:g} s, got {t!r}")
    return int(round(t * 1e9))


def _f64(values) -> np.ndarray:
    if values is None:
        return np.empty(0, dtype=np.float64)
    return np.ascontiguousarray(values, dtype=np.float64).reshape(-1)
