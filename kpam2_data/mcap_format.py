"""The on-disk format of one kpam2 trial: a ROS 2 MCAP file.

Encoding
--------
- Container: MCAP, profile ``ros2``, zstd-compressed chunks of 256 KiB (uncompressed size), message,
  chunk, metadata and attachment indexes, summary with statistics. Written with the plain ``mcap``
  Writer; readable by ``rosbags.highlevel.AnyReader`` (a bare ``.mcap``, no ``metadata.yaml``),
  ``mcap.reader.make_reader``, Foxglove and ``rerun mcap convert``.
- Messages: ROS 2 CDR (little endian), message encoding ``cdr``. Schemas: encoding ``ros2msg``, the
  text is the full .msg definition with its dependencies (``====`` / ``MSG: pkg/Type`` sections),
  generated from the rosbags ROS 2 Humble typestore (``typestore()`` here, which also holds the custom
  ``kpam2_msgs`` types below).
- Time: every time is simulation time in seconds from the start of the trial's closed loop (t = 0). A
  message at time ``t`` has ``header.stamp = t`` and MCAP ``log_time = publish_time = round(t * 1e9) +
  origin`` ns. ``origin`` is 0, except in a file that records what came before t = 0 (a pick trial's pick
  and carry, at negative ``t``): there it is ``-round(t_start * 1e9)`` for the earliest time ``t_start``, so
  that log times start at 0, and the trial metadata holds it as ``log_time_origin_ns``. Readers here give
  ``t`` back. The MCAP ``sequence`` is a per-topic counter from 0.
- Determinism: no wall-clock time is written anywhere (the header's ``library`` field is the fixed
  string ``LIBRARY``), so the same calls give a byte-identical file.
- Conventions (see ``kpam2_data.se3``): quaternions ``[x, y, z, w]``, poses ``T_a_b`` (frame b in a),
  twists ``[vx, vy, vz, wx, wy, wz]`` and wrenches ``[fx, fy, fz, tx, ty, tz]``, SI units (m, rad, s,
  N, N m).

Topics (``TOPICS``: topic -> (msgtype, default header frame_id, description))
---------------------------------------------------------------------------------
{topics}

Frames: ``world`` (simulation world), ``panda_hand`` (Franka hand), ``ft_sensor`` (wrist
force/torque sensor), ``nominal`` (the nominal frame of ``kpam2_data.nominal``: aligned with the
initial perceived ``p_hole_top``; agents see inputs and give outputs in it), and one frame
per oriented keypoint, true (``p_peg_end``, ``p_hole_top``, ...) and as perceived by the agent
(``..._perceived``). On ``/tf`` each transform's ``header.frame_id`` is the parent and
``child_frame_id`` the child; the transform is ``T_parent_child``.

Custom message types (package ``kpam2_msgs``)
---------------------------------------------
{msgdefs}

Metadata records (MCAP Metadata, every value a string)
------------------------------------------------------
- ``kpam2.trial``, written first thing (so it survives a killed writer): one key per top-level key of
  the caller's ``trial_metadata`` dict, value ``json.dumps(value, sort_keys=True)``; plus
  ``schema_version`` = ``"2"`` (``SCHEMA_VERSION``). Keys are written sorted.
- ``kpam2.outcome``, written by ``TrialWriter.finish`` at the end: the outcome dict, same encoding:
  ``success`` (bool), ``reason`` (str), the task's progress metric under its own key
  (``kpam2_data.tasks``: ``insertion_depth`` (m) for peg_hole, ``erased_fraction`` for wiping), ``duration``
  (float, s of sim time), ``detail`` (str), plus any extra keys the caller passed.

Schema versions: ``"2"`` gives ``/trial/outcome`` a ``progress_name`` and ``progress`` (the task's
metric) where ``"1"`` had ``insertion_depth``; readers take both (``KNOWN_SCHEMA_VERSIONS``).
Task topics (``TASK_TOPICS``) exist only in the files of the tasks that write them (the writer's
``extra_topics``).

File life cycle
---------------
``TrialWriter`` writes ``<path>.part``; only ``finish()`` renames it to ``<path>`` (``os.replace``).
``close()`` without ``finish()`` writes a valid MCAP footer but leaves ``<path>.part`` with no
outcome; a killed writer leaves a ``.part`` without footer, whose closed chunks are still readable
(only the open chunk is lost). ``read_trial_info`` reports status ``"success"`` / ``"failed"`` from
the ``kpam2.outcome`` record and ``"incomplete"`` when there is none (a missing outcome never means
"failed").
"""

from __future__ import annotations

import json
import math
import os
import struct
from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import zstandard

from kpam2_data import se3
from mcap.exceptions import McapError
from mcap.reader import make_reader
from mcap.records import Channel, Header, Message, Metadata, Schema
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, Writer
from rosbags.typesys import Stores, get_types_from_msg, get_typestore


__all__ = [
    "TOPICS",
    "SCHEMA_VERSION",
    "TASK_TOPICS",
    "KNOWN_SCHEMA_VERSIONS",
    "progress_key",
    "TrialWriter",
    "TrialFileError",
    "TrialInfo",
    "TRIAL_SUFFIXES",
    "trial_stem",
    "find_trial_files",
    "read_trial_info",
    "read_messages",
    "typestore",
]

SCHEMA_VERSION = "2"
KNOWN_SCHEMA_VERSIONS = ("1", "2")
LIBRARY = "kpam2_data.mcap_format (mcap-python writer), schema 2"
PROFILE = "ros2"
CHUNK_SIZE = 256 * 1024
TRIAL_METADATA = "kpam2.trial"
OUTCOME_METADATA = "kpam2.outcome"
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


class TrialWriter:
    """Writes one trial file. See the module docstring for the format.

    ``TrialWriter(path, trial_metadata)`` creates ``<path>.part`` and writes the ``kpam2.trial``
    metadata record at once; ``finish(outcome)`` completes the file and renames it to ``path``;
    ``close()`` (or leaving a ``with`` block without ``finish``) leaves ``<path>.part``.
    All ``t`` arguments are seconds of simulation time (>= ``t_start``: 0, or earlier in a file that records
    what came before the closed loop).
    """

    def __init__(self, path: str | os.PathLike, trial_metadata: dict, extra_topics: Sequence[str] = (),
                 progress: str = "insertion_depth", t_start: float = 0.0):
        unknown = [t for t in extra_topics if t not in TASK_TOPICS]
        if unknown:
            raise ValueError(f"unknown task topic(s) {unknown}; known: {sorted(TASK_TOPICS)}")
        self.topics = {**TOPICS, **{t: TASK_TOPICS[t] for t in extra_topics}}
        self.progress = progress
        self.path = Path(path)
        self.part_path = part_path(self.path)
        meta = dict(trial_metadata)
        if "schema_version" in meta and str(meta.pop("schema_version")) != SCHEMA_VERSION:
            raise ValueError(f"trial_metadata['schema_version'] must be {SCHEMA_VERSION!r} if given")
        if "log_time_origin_ns" in meta:
            raise ValueError("trial_metadata['log_time_origin_ns'] is the writer's own (from t_start)")
        self.t_start = float(t_start)
        self._origin = _ns(-self.t_start) if self.t_start < 0 else 0
        if self._origin:
            meta["log_time_origin_ns"] = self._origin
        encoded = _encode_metadata(meta)
        encoded["schema_version"] = SCHEMA_VERSION

        ts = typestore()
        self._types = ts.types
        self._Time = ts.types["builtin_interfaces/msg/Time"]
        self._Header = ts.types["std_msgs/msg/Header"]
        self._Vector3 = ts.types["geometry_msgs/msg/Vector3"]
        self._Quaternion = ts.types["geometry_msgs/msg/Quaternion"]
        self._Wrench = ts.types["geometry_msgs/msg/Wrench"]
        self._Twist = ts.types["geometry_msgs/msg/Twist"]
        self._Transform = ts.types["geometry_msgs/msg/Transform"]
        self._TransformStamped = ts.types["geometry_msgs/msg/TransformStamped"]
        self._JointState = ts.types[JOINT_STATE]
        self._WrenchStamped = ts.types[WRENCH_STAMPED]
        self._TwistStamped = ts.types[TWIST_STAMPED]
        self._TFMessage = ts.types[TF_MESSAGE]
        self._KeypointState = ts.types[KEYPOINT_STATE]
        self._Phase = ts.types[PHASE]
        self._TrialOutcome = ts.types[TRIAL_OUTCOME]
        self._ser = {msgtype: _serializer(msgtype) for msgtype in {v[0] for v in self.topics.values()}}

        self._stream = open(self.part_path, "wb")  # noqa: SIM115 (closed in close/finish)
        self._closed = False
        self._finished = False
        try:
            self._writer = Writer(
                self._stream,
                chunk_size=CHUNK_SIZE,
                compression=CompressionType.ZSTD,
            )
            self._writer.start(profile=PROFILE, library=LIBRARY)
            self._writer.add_metadata(TRIAL_METADATA, encoded)
            schema_ids: dict[str, int] = {}
            self._channels: dict[str, tuple[int, Any]] = {}
            self._seq: dict[str, int] = {}
            for topic, (msgtype, _frame, _desc) in self.topics.items():
                if msgtype not in schema_ids:
                    schema_ids[msgtype] = self._writer.register_schema(
                        name=msgtype, encoding="ros2msg", data=_msgdef_text(msgtype).encode()
                    )
                cid = self._writer.register_channel(
                    topic=topic, message_encoding="cdr", schema_id=schema_ids[msgtype]
                )
                self._channels[topic] = (cid, self._ser[msgtype])
                self._seq[topic] = 0
            # The start metadata must reach the OS now so that it survives a killed process.
            self._stream.flush()
        except BaseException:
            self._stream.close()
            raise
        self._last_phase: dict[str, str] = {}  # topic -> the last phase written on it

    # -- helpers -----------------------------------------------------------------------------------

    def _check_open(self) -> None:
        if self._closed:
            raise ValueError(f"TrialWriter for {self.path} is closed")

    def _header(self, ns: int, frame_id: str):
        return self._Header(stamp=self._Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000), frame_id=frame_id)

    def _write(self, topic: str, ns: int, message: object) -> None:
        self._check_open()
        cid, ser = self._channels[topic]
        seq = self._seq[topic]
        self._seq[topic] = seq + 1
        log_ns = ns + self._origin
        self._writer.add_message(channel_id=cid, log_time=log_ns, data=ser(message), publish_time=log_ns, sequence=seq)

    def _check_topic(self, topic: str, msgtype: str) -> None:
        if topic not in self.topics or self.topics[topic][0] != msgtype:
            ok = sorted(k for k, v in self.topics.items() if v[0] == msgtype)
            raise ValueError(f"topic {topic!r} is not a {msgtype} topic; use one of {ok}")

    def _vec6(self, v6, what: str) -> tuple[object, object]:
        v = np.asarray(v6, dtype=np.float64).reshape(-1).tolist()
        if len(v) != 6:
            raise ValueError(f"{what} must have 6 values, got {len(v)}")
        V = self._Vector3
        return V(x=v[0], y=v[1], z=v[2]), V(x=v[3], y=v[4], z=v[5])

    # -- public ------------------------------------------------------------------------------------

    def joint_state(self, t: float, names: Sequence[str], position, velocity, effort, topic: str = "/joint_states") -> None:
        """``/joint_states``: positions (rad), velocities (rad/s), measured joint torques (N m); or another
        JointState topic (``/gripper/joint_states``)."""
        ns = _ns(t, self.t_start)
        msg = self._JointState(
            header=self._header(ns, ""),
            name=list(names),
            position=_f64(position),
            velocity=_f64(velocity),
            effort=_f64(effort),
        )
        self._write(topic, ns, msg)

    def external_torque(self, t: float, names: Sequence[str], effort) -> None:
        """``/joint_torque_external``: external joint torques (N m) in ``effort``."""
        ns = _ns(t, self.t_start)
        empty = np.empty(0, dtype=np.float64)
        msg = self._JointState(
            header=self._header(ns, ""), name=list(names), position=empty, velocity=empty, effort=_f64(effort)
        )
        self._write("/joint_torque_external", ns, msg)

    def wrench(self, topic: str, t: float, frame_id: str | None, wrench6) -> None:
        """A WrenchStamped topic; ``wrench6 = [fx, fy, fz, tx, ty, tz]`` (N, N m). ``frame_id=None``
        uses the topic's default frame."""
        self._check_topic(topic, WRENCH_STAMPED)
        ns = _ns(t, self.t_start)
        force, torque = self._vec6(wrench6, "wrench6")
        msg = self._WrenchStamped(
            header=self._header(ns, self.topics[topic][1] if frame_id is None else frame_id),
            wrench=self._Wrench(force=force, torque=torque),
        )
        self._write(topic, ns, msg)

    def twist(self, topic: str, t: float, frame_id: str | None, twist6) -> None:
        """A TwistStamped topic; ``twist6 = [vx, vy, vz, wx, wy, wz]`` (m/s, rad/s)."""
        self._check_topic(topic, TWIST_STAMPED)
        ns = _ns(t, self.t_start)
        linear, angular = self._vec6(twist6, "twist6")
        msg = self._TwistStamped(
            header=self._header(ns, self.topics[topic][1] if frame_id is None else frame_id),
            twist=self._Twist(linear=linear, angular=angular),
        )
        self._write(topic, ns, msg)

    def tf(self, t: float, frames: Iterable[tuple[str, str, np.ndarray]], topic: str = "/tf") -> None:
        """``/tf`` (or ``/tf_static``): one TFMessage with a transform per ``(parent_frame, child_frame,
        T_parent_child)``; the rotation is stored as the unit quaternion [x, y, z, w] with w >= 0."""
        self._check_topic(topic, TF_MESSAGE)
        ns = _ns(t, self.t_start)
        V, Q, Tr, TS = self._Vector3, self._Quaternion, self._Transform, self._TransformStamped
        transforms = []
        for parent, child, T in frames:
            if np.shape(T) != (4, 4):
                raise ValueError(f"transform {parent}->{child} must be 4x4, got shape {np.shape(T)}")
            m = np.asarray(T, dtype=np.float64).tolist()
            x, y, z, w = se3.rot_to_quat_tuple(m)
            transforms.append(
                TS(
                    header=self._header(ns, parent),
                    child_frame_id=child,
                    transform=Tr(translation=V(x=m[0][3], y=m[1][3], z=m[2][3]), rotation=Q(x=x, y=y, z=z, w=w)),
                )
            )
        self._write(topic, ns, self._TFMessage(transforms=transforms))

    def keypoint_state(self, t: float, names: Sequence[str], values, topic: str = "/agent/state") -> None:
        """``/agent/state`` (or ``/task/truth``): named values, ``names[i]`` labels ``values[i]``."""
        self._check_topic(topic, KEYPOINT_STATE)
        ns = _ns(t, self.t_start)
        vals = _f64(values)
        names = list(names)
        if len(names) != len(vals):
            raise ValueError(f"{len(names)} names for {len(vals)} values")
        msg = self._KeypointState(header=self._header(ns, ""), names=names, values=vals)
        self._write(topic, ns, msg)

    def point_cloud(self, t: float, points, topic: str = "/camera/points") -> None:
        """A PointCloud2 topic: ``points`` (N, 3) in metres, in the topic's frame, as float32 x, y, z."""
        self._check_topic(topic, POINT_CLOUD)
        xyz = np.ascontiguousarray(np.asarray(points, dtype="<f4").reshape(-1, 3))
        ns = _ns(t, self.t_start)
        PointField = self._types["sensor_msgs/msg/PointField"]
        fields = [PointField(name=n, offset=4 * k, datatype=PointField.FLOAT32, count=1) for k, n in enumerate("xyz")]
        msg = self._types[POINT_CLOUD](
            header=self._header(ns, self.topics[topic][1]), height=1, width=len(xyz), fields=fields,
            is_bigendian=False, point_step=12, row_step=12 * len(xyz), data=xyz.view(np.uint8).reshape(-1),
            is_dense=True)
        self._write(topic, ns, msg)

    def phase(self, t: float, phase: str, detail: str = "", topic: str = "/agent/phase") -> None:
        """``/agent/phase`` (or ``/shadow/phase``): written only when ``phase`` differs from the last phase
        written on that topic (so it can be called every step; ``detail`` goes with the change)."""
        self._check_open()
        self._check_topic(topic, PHASE)
        phase = str(phase)
        if phase == self._last_phase.get(topic):
            return
        ns = _ns(t, self.t_start)
        self._write(topic, ns, self._Phase(header=self._header(ns, ""), phase=phase, detail=str(detail)))
        self._last_phase[topic] = phase

    def finish(self, outcome: dict) -> Path:
        """Write ``/trial/outcome`` at ``t = outcome['duration']`` and the ``kpam2.outcome`` metadata,
        close the file and rename it to ``path``. Returns ``path``."""
        self._check_open()
        missing = [k for k in ("success", "reason", self.progress, "duration") if k not in outcome]
        if missing:
            raise ValueError(f"outcome lacks {missing}")
        out = dict(outcome)
        out.setdefault("detail", "")
        out["success"] = bool(out["success"])
        out["reason"] = str(out["reason"])
        out[self.progress] = float(out[self.progress])
        out["duration"] = float(out["duration"])
        out["detail"] = str(out["detail"])
        ns = _ns(out["duration"], self.t_start)
        msg = self._TrialOutcome(
            header=self._header(ns, ""),
            success=out["success"],
            reason=out["reason"],
            progress_name=self.progress,
            progress=out[self.progress],
            duration=out["duration"],
            detail=out["detail"],
        )
        self._write("/trial/outcome", ns, msg)
        self._writer.add_metadata(OUTCOME_METADATA, _encode_metadata(out))
        self._finished = True
        self._close_file()
        os.replace(self.part_path, self.path)
        return self.path

    def _close_file(self) -> None:
        if self._closed:
            return
        self._closed = True
        try:
            self._writer.finish()
        finally:
            self._stream.close()

    def close(self) -> None:
        """Close without an outcome: the file stays ``<path>.part`` (status "incomplete"). Idempotent."""
        self._close_file()

    def __enter__(self) -> TrialWriter:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


# --------------------------------------------------------------------------------------------------
# reader


@dataclass
class TrialInfo:
    path: Path
    trial: dict
    outcome: dict | None
    status: str  # "success" | "failed" | "incomplete"
    message_counts: dict[str, int]
    duration: float | None  # outcome duration, else time of the last message, else None (s)
    schema_version: str | None = None
    complete_file: bool = True  # False: no MCAP summary (killed writer), read by streaming
    warnings: list[str] = field(default_factory=list)


#: a finished trial file, and one still being written (or left by a killed writer).
TRIAL_SUFFIXES = (".mcap", ".mcap.part")


def trial_stem(name: str) -> str:
    """A trial file's name without ``.mcap.part`` or ``.mcap`` (other names unchanged)."""
    for suffix in (".mcap.part", ".mcap"):
        if name.endswith(suffix):
            return name[: -len(suffix)]
    return name


def find_trial_files(roots: Iterable[str | os.PathLike], suffixes: tuple[str, ...] = TRIAL_SUFFIXES) -> list[Path]:
    """Trial files under the given folders, searched recursively (a file given directly counts too):
    root by root in the order given, sorted within each, every file once."""
    found: dict[Path, None] = {}
    for root in map(Path, roots):
        if root.is_file():
            found.setdefault(root)
            continue
        below = [Path(d) / f for d, _dirs, files in os.walk(root) for f in files if f.endswith(suffixes)]
        for path in sorted(below):
            found.setdefault(path)
    return list(found)


def _open_checked(path: str | os.PathLike) -> tuple[Path, Any, int]:
    """Open a file that starts with the MCAP magic, or raise TrialFileError."""
    p = Path(path)
    try:
        f = open(p, "rb")  # noqa: SIM115
    except FileNotFoundError:
        raise TrialFileError(f"{p}: no such file") from None
    except OSError as err:
        raise TrialFileError(f"{p}: cannot open: {err.strerror or err}") from None
    try:
        size = os.fstat(f.fileno()).st_size
        if size == 0:
            raise TrialFileError(f"{p}: empty file (0 bytes), not an MCAP file")
        head = f.read(len(_MAGIC))
        if head != _MAGIC:
            raise TrialFileError(f"{p}: not an MCAP file (bad magic bytes)")
        f.seek(0)
    except BaseException:
        f.close()
        raise
    return p, f, size


#: what the mcap reader raises on damaged bytes: its own errors, a failed chunk CRC (a ValueError), a torn
#: record, a length field flipped past any index (OverflowError), a chunk zstd cannot decompress.
CORRUPT_DATA_ERRORS = (McapError, struct.error, ValueError, OSError, EOFError, OverflowError, IndexError, KeyError,
                       zstandard.ZstdError)


def _summary_or_none(f, size: int):
    """The summary of a complete MCAP file, or None where the file has no (readable) footer."""
    if size < 2 * len(_MAGIC) + 30:
        return None
    f.seek(size - len(_MAGIC))
    if f.read(len(_MAGIC)) != _MAGIC:
        return None
    f.seek(0)
    try:
        reader = make_reader(f, validate_crcs=True)
        summary = reader.get_summary()
    except CORRUPT_DATA_ERRORS:
        return None
    if summary is None:
        return None
    return reader, summary


def _stream_records(f, size: int) -> Iterator[object]:
    """Records of the file in order, stopping quietly at the first unreadable byte (truncation)."""
    f.seek(0)
    records = StreamReader(f, validate_crcs=True, record_size_limit=max(size, 1)).records
    while True:
        try:
            record = next(records)
        except StopIteration:
            return
        except Exception:  # noqa: BLE001 - truncated or torn record: the end of what can be recovered
            return
        yield record


def progress_key(trial: dict) -> str:
    """The outcome key of the progress metric of a trial's task (``insertion_depth`` for files without a
    known task: the files of before the task layer)."""
    from kpam2_data.tasks import TaskError, task_spec

    try:
        return task_spec(str(trial.get("task", "peg_hole"))).progress
    except TaskError:
        return "insertion_depth"


def read_trial_info(path: str | os.PathLike) -> TrialInfo:
    """Trial metadata, outcome, status and message counts of a trial file, without decoding messages.

    A complete file is read through its summary (seeking). A file without footer (killed writer,
    truncated copy) is streamed: the start metadata and the messages of its closed chunks are
    counted and its status is "incomplete" unless the ``kpam2.outcome`` record made it to disk.
    Raises ``TrialFileError`` for missing, empty, non-MCAP or non-kpam2 files.
    """
    p, f, size = _open_checked(path)
    with f:
        counts: dict[str, int] = dict.fromkeys(TOPICS, 0)
        metadata: dict[str, dict[str, str]] = {}
        last_ns: int | None = None
        complete = True
        found = _summary_or_none(f, size)
        stats = found[1].statistics if found else None
        if found and stats is not None:
            reader, summary = found
            for cid, n in stats.channel_message_counts.items():
                ch = summary.channels.get(cid)
                if ch is not None:
                    counts[ch.topic] = counts.get(ch.topic, 0) + n
            if stats.message_count:
                last_ns = stats.message_end_time
            try:
                for rec in reader.iter_metadata():
                    metadata.setdefault(rec.name, dict(rec.metadata))
            except CORRUPT_DATA_ERRORS as err:
                raise TrialFileError(f"{p}: corrupt MCAP metadata: {err}") from None
        else:
            complete = found is not None  # a footer without statistics: still a complete file
            channels: dict[int, str] = {}
            seen_header = False
            for rec in _stream_records(f, size):
                if isinstance(rec, Header):
                    seen_header = True
                elif isinstance(rec, Channel):
                    channels[rec.id] = rec.topic
                elif isinstance(rec, Message):
                    topic = channels.get(rec.channel_id, f"<channel {rec.channel_id}>")
                    counts[topic] = counts.get(topic, 0) + 1
                    last_ns = rec.log_time if last_ns is None else max(last_ns, rec.log_time)
                elif isinstance(rec, Metadata):
                    metadata.setdefault(rec.name, dict(rec.metadata))
            if not seen_header:
                raise TrialFileError(f"{p}: not a readable MCAP file (no header record)")

    if TRIAL_METADATA not in metadata and not complete:
        raise TrialFileError(f"{p}: truncated MCAP file without the {TRIAL_METADATA!r} metadata record")
    if TRIAL_METADATA not in metadata:
        raise TrialFileError(f"{p}: not a kpam2 trial file (no {TRIAL_METADATA!r} metadata record)")
    trial_raw = dict(metadata[TRIAL_METADATA])
    schema_version = trial_raw.pop("schema_version", None)
    trial = _decode_metadata(trial_raw, str(p))
    outcome = _decode_metadata(metadata[OUTCOME_METADATA], str(p)) if OUTCOME_METADATA in metadata else None
    if outcome is not None:
        _check_fields(outcome, {**_OUTCOME_FIELD_TYPES, progress_key(trial): _NUMBER}, str(p), OUTCOME_METADATA)
    if outcome is None:
        status = "incomplete"
    else:
        status = "success" if outcome.get("success") is True else "failed"
    duration: float | None
    if outcome is not None and isinstance(outcome.get("duration"), (int, float)):
        duration = float(outcome["duration"])
    else:
        duration = None if last_ns is None else (last_ns - _origin_ns(trial)) / 1e9
    warnings = []
    if schema_version not in KNOWN_SCHEMA_VERSIONS:
        warnings.append(f"schema_version {schema_version!r}, this reader knows {', '.join(KNOWN_SCHEMA_VERSIONS)}")
    return TrialInfo(
        path=p,
        trial=trial,
        outcome=outcome,
        status=status,
        message_counts=counts,
        duration=duration,
        schema_version=schema_version,
        complete_file=complete,
        warnings=warnings,
    )


class _Decoders:
    """Per-file decoding: the shared typestore where the file's schema text is ours, else a
    typestore built from the file's own schema."""

    def __init__(self, path: Path):
        self.path = path
        self.by_schema: dict[int, tuple[Any, str]] = {}

    def get(self, schema: Schema | None, channel: Channel) -> tuple[Any, str]:
        if schema is None:
            raise TrialFileError(f"{self.path}: topic {channel.topic} has no schema")
        if schema.id not in self.by_schema:
            if channel.message_encoding != "cdr":
                raise TrialFileError(
                    f"{self.path}: topic {channel.topic} has encoding {channel.message_encoding!r}, not cdr"
                )
            ts = typestore()
            text = schema.data.decode("utf-8", errors="replace")
            if schema.name in ts.fielddefs and text == _msgdef_text(schema.name):
                self.by_schema[schema.id] = (ts, schema.name)
            else:
                try:
                    own = get_typestore(Stores.EMPTY)
                    own.register(get_types_from_msg(text, schema.name))
                except Exception as err:  # noqa: BLE001
                    cause = str(err).splitlines()[0][:120]
                    raise TrialFileError(f"{self.path}: cannot parse schema {schema.name} (damaged?): {cause}") from None
                self.by_schema[schema.id] = (own, schema.name)
        return self.by_schema[schema.id]


def read_messages(
    path: str | os.PathLike, topics: Iterable[str] | str | None = None
) -> Iterator[tuple[str, float, object]]:
    """Yield ``(topic, t_seconds, message)`` for the file's messages, decoded with the rosbags
    typestore (message classes of ``typestore().types``), in log-time order for complete files and in
    file order (the writer's order) for files without footer, of which only the closed chunks are
    read. Raises ``TrialFileError`` for missing, empty or non-MCAP files (at the call)."""
    p, f, size = _open_checked(path)
    with f:
        found = _summary_or_none(f, size)
        has_index = found is not None and len(found[1].chunk_indexes) > 0
        if not has_index and not isinstance(next(_stream_records(f, size), None), Header):
            raise TrialFileError(f"{p}: not a readable MCAP file (no header record)")
    wanted = None if topics is None else ({topics} if isinstance(topics, str) else set(topics))
    return _iter_messages(p, size, has_index, wanted)


def _origin_ns(trial: dict) -> int:
    """The log time (ns) of t = 0 in a file with this trial metadata (see Time above)."""
    origin = trial.get("log_time_origin_ns", 0)
    return origin if isinstance(origin, int) and origin >= 0 else 0


def _record_origin_ns(metadata: dict[str, str]) -> int:
    """``_origin_ns`` of a raw ``kpam2.trial`` metadata record (JSON-encoded values)."""
    try:
        return _origin_ns({"log_time_origin_ns": json.loads(metadata.get("log_time_origin_ns", "0"))})
    except ValueError:
        return 0


def _summary_origin_ns(reader) -> int:
    """``_origin_ns`` of a complete file, from its seeking reader's metadata."""
    return next((_record_origin_ns(rec.metadata) for rec in reader.iter_metadata() if rec.name == TRIAL_METADATA), 0)


def _iter_messages(p: Path, size: int, has_index: bool, wanted: set[str] | None) -> Iterator[tuple[str, float, object]]:
    decoders = _Decoders(p)
    origin = 0

    def decode(schema, channel, message):
        ts, msgtype = decoders.get(schema, channel)
        try:
            return ts.deserialize_cdr(message.data, msgtype)
        except Exception as err:  # noqa: BLE001
            raise TrialFileError(
                f"{p}: cannot decode {msgtype} on {channel.topic} at t={(message.log_time - origin) / 1e9:.9f}: {err}"
            ) from None

    with open(p, "rb") as f:
        if has_index:
            reader = make_reader(f, validate_crcs=True)
            try:
                origin = _summary_origin_ns(reader)
                for schema, channel, message in reader.iter_messages(topics=wanted, log_time_order=True):
                    yield channel.topic, (message.log_time - origin) / 1e9, decode(schema, channel, message)
            except CORRUPT_DATA_ERRORS as err:
                raise TrialFileError(f"{p}: corrupt MCAP data: {err}") from None
            return
        schemas: dict[int, Schema] = {}
        channels: dict[int, Channel] = {}
        for rec in _stream_records(f, size):
            if isinstance(rec, Metadata) and rec.name == TRIAL_METADATA:
                origin = _record_origin_ns(rec.metadata)  # written before any message
            elif isinstance(rec, Schema):
                schemas[rec.id] = rec
            elif isinstance(rec, Channel):
                channels[rec.id] = rec
            elif isinstance(rec, Message):
                channel = channels.get(rec.channel_id)
                if channel is None:
                    continue
                if wanted is not None and channel.topic not in wanted:
                    continue
                yield channel.topic, (rec.log_time - origin) / 1e9, decode(schemas.get(channel.schema_id), channel, rec)



def read_raw_messages(path: str | os.PathLike, topics: Iterable[str]) -> Iterator[tuple[str, int, bytes]] | None:
    """``(topic, t_ns, CDR payload)`` (``t_ns``: trial time, the log time less the file's origin) of a
    complete file's messages on ``topics``, in log-time
    order, undecoded (for bulk decoding of fixed layouts); None for a file without a readable summary,
    whose messages only ``read_messages`` can stream. CRCs are checked."""
    p, f, size = _open_checked(path)
    found = _summary_or_none(f, size)
    if found is None or not found[1].chunk_indexes:
        f.close()
        return None
    decoders = _Decoders(p)
    for channel in found[1].channels.values():  # every schema must be one a full decoding accepts
        try:
            decoders.get(found[1].schemas.get(channel.schema_id), channel)
        except TrialFileError:
            f.close()
            raise

    def messages():
        with f:
            try:
                origin = _summary_origin_ns(found[0])
                for _schema, channel, message in found[0].iter_messages(topics=list(topics), log_time_order=True):
                    yield channel.topic, message.log_time - origin, message.data
            except CORRUPT_DATA_ERRORS as err:
                raise TrialFileError(f"{p}: corrupt MCAP data: {err}") from None

    return messages()
