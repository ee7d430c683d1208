"""A trial file decoded into numpy arrays, one pass over its messages.

The reports, the replay and the LeRobot export all read trials through ``load_trial``; nothing else
decodes messages. Times are sim seconds from t = 0 (the start of the closed-loop phase). Topics
recorded at the agent rate share one clock (``t``); a file cut short by a killed writer gives the
messages of its closed chunks, trimmed to the ticks where every per-tick topic arrived.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from kpam2_data import se3
from kpam2_data.mcap_format import (KEYPOINT_STATE, TASK_TOPICS, TOPICS, TWIST_STAMPED, TrialFileError, TrialInfo,
                                     read_messages, read_raw_messages, read_trial_info, typestore)
from kpam2_data.robot import HAND_FRAME

#: topics written once per agent tick (``recorders.mcap_recorder``).
TICK_TOPICS = ("/joint_states", "/joint_torque_external", "/wrist_wrench", "/keypoint_wrench",
               "/wrench_estimate", "/action/keypoint_twist", "/agent/state", "/tf")
#: the per-tick topics every trial has; the others are the sensors a robot may lack (an imported trial
#: without a wrist F/T or joint torque sensors, ``recorders.bag_import``): their arrays are NaN there.
REQUIRED_TICK_TOPICS = ("/joint_states", "/keypoint_wrench", "/action/keypoint_twist", "/agent/state", "/tf")
#: where an optional sensor topic is absent, the width of its NaN rows (joints: the arm's count).
_SENSOR_WIDTH = {"/joint_torque_external": None, "/wrist_wrench": 6, "/wrench_estimate": 6}
#: per-tick topics of some tasks only (``kpam2_data.mcap_format.TASK_TOPICS``): on the same clock where present.
TASK_TICK_TOPICS = ("/action/keypoint_wrench", "/task/truth", "/gripper/joint_states", "/action/executed_twist",
                    "/shadow/keypoint_twist", "/shadow/keypoint_wrench")


@dataclass
class PickArrays:
    """Before t = 0 in a trial that picked its object up (/pick/joint_states, /pick/tf): the pick and the carry."""

    t: np.ndarray  # (M,) s, negative
    q: np.ndarray  # (M, 7) rad, the arm
    fingers: np.ndarray  # (M, 2) m per finger
    T_world_hand: np.ndarray  # (M, 4, 4)
    T_world_object: np.ndarray  # (M, 4, 4) the true object's frame (its first tool keypoint)
    object_frame: str  # ``<tool keypoint>_pick``


class NoTicksError(TrialFileError):
    """The file holds no complete agent tick: a trial that ended before its closed loop (a failed pick), or
    one killed before its first tick."""


@dataclass
class TrialArrays:
    info: TrialInfo
    t: np.ndarray  # (N,) s
    joint_names: list[str]
    q: np.ndarray  # (N, 7) rad
    qd: np.ndarray  # (N, 7) rad/s
    tau: np.ndarray  # (N, 7) N m, measured joint torques
    tau_ext: np.ndarray  # (N, 7) N m
    wrench_wrist: np.ndarray  # (N, 6) ft_sensor frame, raw
    wrench_keypoint: np.ndarray  # (N, 6) virtual sensor at p_peg_end, nominal axes
    wrench_estimate: np.ndarray  # (N, 6) eq. (1), world axes
    twist: np.ndarray  # (N, 6) commanded keypoint twist, nominal axes
    state_names: list[str]
    state: np.ndarray  # (N, len(state_names)) what the agent saw
    T_world_hand: np.ndarray  # (N, 4, 4) the hand (``hand_frame``: the link the tool is fixed to)
    wrench_cmd: np.ndarray | None = None  # (N, 6) commanded keypoint wrench, nominal axes (wrench-action tasks)
    truth_names: list[str] = field(default_factory=list)
    truth: np.ndarray | None = None  # (N, len(truth_names)) the judge's ground truth (tasks that record it)
    static_frames: dict[tuple[str, str], np.ndarray] = field(default_factory=dict)  # (parent, child) -> T
    phases: list[tuple[float, str, str]] = field(default_factory=list)  # (t, phase, detail) at each change
    cloud: np.ndarray | None = None  # (M, 3) m, world: the depth camera's capture (/camera/points), if any
    fingers: np.ndarray | None = None  # (N, 2) m per finger (/gripper/joint_states), in trials that servo them
    pick: PickArrays | None = None  # before t = 0, in trials that picked their object up
    hand_frame: str = HAND_FRAME  # the moving frame of /tf (the trial metadata's ``hand_frame``, else the Panda's)

    def __len__(self) -> int:
        return len(self.t)

    def static(self, parent: str, child: str) -> np.ndarray:
        try:
            return self.static_frames[(parent, child)]
        except KeyError:
            raise TrialFileError(f"{self.info.path}: no /tf_static transform {parent} -> {child}") from None

    def tool_in_world(self, keypoint: str) -> np.ndarray:
        """(N, 4, 4) a true tool keypoint in world: the hand pose times its true grasp (``/tf_static``)."""
        return self.T_world_hand @ self.static(self.hand_frame, keypoint)

    def truth_of(self, name: str) -> np.ndarray:
        """(N,) one ground-truth series of ``/task/truth``."""
        if self.truth is None or name not in self.truth_names:
            raise TrialFileError(f"{self.info.path}: no /task/truth series {name!r}")
        return self.truth[:, self.truth_names.index(name)]

    def peg_end_in_world(self) -> np.ndarray:
        """(N, 4, 4) true ``p_peg_end`` in world: the hand pose times the true grasp."""
        return self.tool_in_world("p_peg_end")

    def tip_in_hole(self) -> np.ndarray:
        """(N, 3) m: the true peg tip (``p_peg_end``) in the true ``p_hole_top`` frame: x, y across
        the opening from the hole axis, z up out of the hole (negative: below the top surface)."""
        T_hole_world = se3.T_inv(self.static("world", "p_hole_top"))
        tips = self.peg_end_in_world()[:, :, 3]
        return (tips @ T_hole_world.T)[:, :3]

    def insertion_depth(self) -> np.ndarray:
        """(N,) m: how far the true peg tip is below the true ``p_hole_top``, along the hole axis."""
        return -self.tip_in_hole()[:, 2]


def _vec3(v) -> list[float]:
    return [v.x, v.y, v.z]


def _transform(tf) -> np.ndarray:
    r, p = tf.transform.rotation, tf.transform.translation
    return se3.T_from_pos_quat(np.array(_vec3(p)), np.array([r.x, r.y, r.z, r.w]))


def load_trial(path: str | os.PathLike, *, pick_only: bool = False) -> TrialArrays:
    """Decode every message of a trial file. Raises ``TrialFileError`` (one-line message) for a file
    that is missing, not MCAP, not a kpam2 trial, or whose messages cannot be decoded, and ``NoTicksError``
    for one without an agent tick, unless ``pick_only`` and it recorded a pick (a pick that failed): then
    its arrays have no tick and hold the pick, the static frames and the phases."""
    path = Path(path)
    info = read_trial_info(path)
    hand = hand_frame_of(info.trial)
    d = _decode(path, hand)
    present = REQUIRED_TICK_TOPICS + tuple(k for k in TICK_TOPICS + TASK_TICK_TOPICS
                                           if k not in REQUIRED_TICK_TOPICS and d.rows[k])
    n = min(len(d.rows[k]) for k in present)
    if n == 0:
        return _without_ticks(path, info, d, pick_only)
    t = np.asarray(d.times["/joint_states"][:n])
    for topic in present:
        if not np.array_equal(np.asarray(d.times[topic][:n]), t):
            raise TrialFileError(f"{path}: topic {topic} is not on the agent clock of /joint_states")
    try:
        js = np.stack(d.rows["/joint_states"][:n])
        arrays = {k: np.stack(d.rows[k][:n]) for k in present if k != "/joint_states"}
    except ValueError as err:  # ragged rows: a malformed file
        raise TrialFileError(f"{path}: inconsistent message sizes: {err}") from None
    nj = js.shape[1] // 3
    for topic, width in _SENSOR_WIDTH.items():
        arrays.setdefault(topic, np.full((n, nj if width is None else width), np.nan))
    return TrialArrays(
        info=info, t=t, joint_names=d.names.get("joint", []), q=js[:, :nj], qd=js[:, nj:2 * nj], tau=js[:, 2 * nj:],
        tau_ext=arrays["/joint_torque_external"], wrench_wrist=arrays["/wrist_wrench"],
        wrench_keypoint=arrays["/keypoint_wrench"], wrench_estimate=arrays["/wrench_estimate"],
        twist=arrays["/action/keypoint_twist"], state_names=d.names.get("state", []), state=arrays["/agent/state"],
        T_world_hand=arrays["/tf"], static_frames=d.static, phases=d.phases,
        wrench_cmd=arrays.get("/action/keypoint_wrench"), truth_names=d.names.get("truth", []),
        truth=arrays.get("/task/truth"), cloud=d.cloud, fingers=arrays.get("/gripper/joint_states"),
        pick=_pick_arrays(path, d.pick_rows, hand), hand_frame=hand,
    )


def hand_frame_of(trial_meta: dict) -> str:
    """The trial's hand frame: the metadata's ``hand_frame`` (an imported robot's tool link), else ``panda_hand``."""
    return str(trial_meta.get("hand_frame") or HAND_FRAME)


@dataclass
class _Decoded:
    """A trial file's messages, sorted out by ``_decode``: a row per tick topic (with its times), the
    static frames, the phases, the cloud, the pick's messages, and the names the messages carry."""

    rows: dict[str, list] = field(default_factory=lambda: {k: [] for k in TICK_TOPICS + TASK_TICK_TOPICS})
    times: dict[str, list[float]] = field(default_factory=lambda: {k: [] for k in TICK_TOPICS + TASK_TICK_TOPICS})
    static: dict[tuple[str, str], np.ndarray] = field(default_factory=dict)
    phases: list[tuple[float, str, str]] = field(default_factory=list)
    cloud: np.ndarray | None = None
    pick_rows: dict[str, list] = field(default_factory=lambda: {"/pick/joint_states": [], "/pick/tf": []})
    names: dict[str, list[str]] = field(default_factory=dict)  # "joint", "state", "truth": the first non-empty


def _decode(path: Path, hand: str = HAND_FRAME) -> _Decoded:
    d = _Decoded()
    for topic, t, msg in read_messages(path):
        if topic in d.pick_rows:
            d.pick_rows[topic].append((t, msg))
        elif topic == "/tf_static":
            for tf in msg.transforms:
                d.static[(tf.header.frame_id, tf.child_frame_id)] = _transform(tf)
        elif topic == "/agent/phase":
            d.phases.append((t, msg.phase, msg.detail))
        elif topic == "/camera/points":
            d.cloud = point_cloud_xyz(msg)
        elif topic in d.rows:
            value = _tick_row(topic, msg, d.names, hand)
            if value is not None:
                d.rows[topic].append(value)
                d.times[topic].append(t)
    return d


def _tick_row(topic: str, msg, names: dict[str, list[str]], hand: str = HAND_FRAME) -> np.ndarray | None:
    """One tick topic's message as its row (None: a /tf without the hand); the names it carries go to
    ``names`` (the first non-empty list of each kind)."""
    if topic == "/gripper/joint_states":
        return np.asarray(msg.position, dtype=float)
    if topic == "/joint_states":
        names["joint"] = names.get("joint") or list(msg.name)
        return np.concatenate([msg.position, msg.velocity, msg.effort])
    if topic == "/joint_torque_external":
        return np.asarray(msg.effort, dtype=float)
    if topic.endswith("wrench") or topic == "/wrench_estimate":
        return np.array(_vec3(msg.wrench.force) + _vec3(msg.wrench.torque))
    if topic.endswith("_twist"):  # the command, the executed one, the shadow's
        return np.array(_vec3(msg.twist.linear) + _vec3(msg.twist.angular))
    if topic in ("/agent/state", "/task/truth"):
        kind = "state" if topic == "/agent/state" else "truth"
        names[kind] = names.get(kind) or list(msg.names)
        return np.asarray(msg.values, dtype=float)
    moving = [tf for tf in msg.transforms if tf.child_frame_id == hand]  # /tf: the hand, the only moving frame
    return _transform(moving[0]) if moving else None


def _without_ticks(path: Path, info, d: _Decoded, pick_only: bool) -> TrialArrays:
    """The arrays of a file without an agent tick: a failed pick's (``pick_only``), else ``NoTicksError``."""
    pick = _pick_arrays(path, d.pick_rows, hand_frame_of(info.trial)) if pick_only else None
    if pick is None:
        raise NoTicksError(f"{path}: no complete agent tick recorded")
    return TrialArrays(
        info=info, t=np.zeros(0), joint_names=[], q=np.zeros((0, 7)), qd=np.zeros((0, 7)), tau=np.zeros((0, 7)),
        tau_ext=np.zeros((0, 7)), wrench_wrist=np.zeros((0, 6)), wrench_keypoint=np.zeros((0, 6)),
        wrench_estimate=np.zeros((0, 6)), twist=np.zeros((0, 6)), state_names=[], state=np.zeros((0, 0)),
        T_world_hand=np.zeros((0, 4, 4)), static_frames=d.static, phases=d.phases, cloud=d.cloud, pick=pick)


def _pick_arrays(path: Path, rows: dict[str, list], hand: str = HAND_FRAME) -> PickArrays | None:
    joints, tfs = rows["/pick/joint_states"], rows["/pick/tf"]
    n = min(len(joints), len(tfs))
    if n == 0:
        return None
    t = np.array([t for t, _ in joints[:n]])
    if not np.array_equal(t, np.array([t for t, _ in tfs[:n]])):
        raise TrialFileError(f"{path}: /pick/tf is not on the clock of /pick/joint_states")
    try:
        q = np.stack([np.asarray(m.position, dtype=float) for _, m in joints[:n]])
        frames = [{tf.child_frame_id: _transform(tf) for tf in m.transforms} for _, m in tfs[:n]]
        obj = next(name for name in frames[0] if name != hand)
        hand_T = np.stack([f[hand] for f in frames])
        T_obj = np.stack([f[obj] for f in frames])
    except (ValueError, KeyError, StopIteration) as err:
        raise TrialFileError(f"{path}: malformed pick messages: {err!r}") from None
    if q.shape[1] != 9:
        raise TrialFileError(f"{path}: /pick/joint_states has {q.shape[1]} joints, not the arm's 7 and 2 fingers")
    return PickArrays(t=t, q=q[:, :7], fingers=q[:, 7:], T_world_hand=hand_T, T_world_object=T_obj, object_frame=obj)


def point_cloud_xyz(msg) -> np.ndarray:
    """(M, 3) float64 points of a PointCloud2 as ``TrialWriter.point_cloud`` writes it (x, y, z float32)."""
    names = [f.name for f in msg.fields]
    if names[:3] != ["x", "y", "z"] or msg.point_step != 12 or msg.is_bigendian:
        raise TrialFileError(f"/camera/points: expected little-endian float32 x, y, z fields, got {names}")
    data = np.asarray(msg.data, dtype=np.uint8)
    if len(data) != 12 * msg.width * msg.height:
        raise TrialFileError(f"/camera/points: {len(data)} bytes for {msg.width * msg.height} points")
    return data.view("<f4").reshape(-1, 3).astype(float)


#: fixed-layout topics whose values are the payload's trailing float64s: 6 for a twist or wrench, the
#: state's length for a KeypointState (``kpam2_data.mcap_format.CUSTOM_MSGDEFS``: its values come last).
_VECTOR_TOPICS = {"/action/keypoint_twist": 6, "/action/keypoint_wrench": 6, "/keypoint_wrench": 6,
                  "/action/executed_twist": 6, "/shadow/keypoint_twist": 6, "/shadow/keypoint_wrench": 6}


def load_vectors(path: str | os.PathLike, topics: tuple[str, ...]) -> tuple[TrialInfo, np.ndarray, dict[str, np.ndarray], list[str]]:
    """A few per-tick topics of a complete file, decoded in bulk: ``(info, t, {topic: (N, k) values},
    state names)``. A twist, a wrench or ``/agent/state`` ends in its float64 values, so they are read
    off the payload's tail with numpy; the first and the last message of each topic are decoded the full
    way (rosbags) and must agree. Falls back to ``load_trial`` for a file without a summary."""
    info = read_trial_info(path)
    _check_whole(path, info)
    raw = read_raw_messages(path, topics)
    if raw is None:
        a = load_trial(path)
        by_topic = {"/agent/state": a.state, "/action/keypoint_twist": a.twist, "/keypoint_wrench": a.wrench_keypoint,
                    "/action/keypoint_wrench": a.wrench_cmd}
        return info, a.t, {k: by_topic[k] for k in topics}, a.state_names
    payloads: dict[str, list[bytes]] = {k: [] for k in topics}
    times: dict[str, list[int]] = {k: [] for k in topics}
    for topic, ns, data in raw:
        payloads[topic].append(data)
        times[topic].append(ns)
    state_names: list[str] = []
    values = {}
    for topic in topics:
        msgs = payloads[topic]
        if not msgs:
            raise TrialFileError(f"{path}: no {topic} messages")
        if topic == "/agent/state":
            first = typestore().deserialize_cdr(msgs[0], KEYPOINT_STATE)
            state_names = list(first.names)
            k = len(state_names)
        else:
            k = _VECTOR_TOPICS[topic]
        try:
            values[topic] = np.frombuffer(b"".join(m[-8 * k:] for m in msgs), dtype="<f8").reshape(len(msgs), k)
        except ValueError as err:
            raise TrialFileError(f"{path}: {topic} payloads of unexpected size: {err}") from None
        _check_tail_decode(path, topic, msgs, values[topic])
    n = min(len(v) for v in times.values())
    t = np.asarray(times[topics[0]][:n], dtype=np.int64)
    for topic in topics:
        if not np.array_equal(np.asarray(times[topic][:n], dtype=np.int64), t):
            raise TrialFileError(f"{path}: topic {topic} is not on the agent clock of {topics[0]}")
    return info, t / 1e9, {k: v[:n] for k, v in values.items()}, state_names


def _check_whole(path, info: TrialInfo) -> None:
    """What ``load_trial`` would refuse of a file read only in part: a channel whose topic is not the
    format's (a damaged record), or per-tick topics whose counts differ (ticks missing somewhere)."""
    strange = sorted(t for t, n in info.message_counts.items() if n and t not in TOPICS and t not in TASK_TOPICS)
    if strange:
        raise TrialFileError(f"{path}: messages on unknown topic(s) {strange} (damaged file)")
    counts = {info.message_counts.get(t, 0) for t in REQUIRED_TICK_TOPICS} | \
        {info.message_counts[t] for t in TICK_TOPICS + TASK_TICK_TOPICS if info.message_counts.get(t)}
    if len(counts) != 1:
        raise TrialFileError(f"{path}: per-tick topics hold different numbers of messages {sorted(counts)} (damaged file)")


def _check_tail_decode(path, topic: str, msgs: list[bytes], values: np.ndarray) -> None:
    """The bulk decoding against rosbags' own on the first and the last message."""
    msgtype = {**TOPICS, **TASK_TOPICS}[topic][0]
    for i in (0, len(msgs) - 1):
        msg = typestore().deserialize_cdr(msgs[i], msgtype)
        if msgtype == KEYPOINT_STATE:
            full = np.asarray(msg.values, dtype=float)
        else:
            a, b = (msg.twist.linear, msg.twist.angular) if msgtype == TWIST_STAMPED else (msg.wrench.force, msg.wrench.torque)
            full = np.array(_vec3(a) + _vec3(b))
        if not np.array_equal(full, values[i]):
            raise TrialFileError(f"{path}: {topic}: the bulk decoding disagrees with the message's own")
