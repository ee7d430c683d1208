"""What ``kpam2-import`` reads from each message of a bag: a stamped sample per stream of
``recorders.bag_streams`` (plain functions over the messages rosbags decodes, whatever their type's origin:
the bag's own definitions, custom types included)."""

from __future__ import annotations

import struct
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from recorders.bag_mapping import Mapping
from recorders.bag_streams import Stream


class BagError(ValueError):
    """A bag that is not the mapping's, or cannot be read; ``str()`` is one line."""


def stamp_ns(msg) -> int | None:
    """``header.stamp`` in ns, or None for a message without a header."""
    header = getattr(msg, "header", None)
    if header is None:
        return None
    return int(header.stamp.sec) * 1_000_000_000 + int(header.stamp.nanosec)


def vec6(msg, outer: str, a: str, b: str) -> np.ndarray:
    """[a.x, a.y, a.z, b.x, b.y, b.z] of a Wrench/Twist, or of the one inside a *Stamped message."""
    if isinstance(msg, FastStamped6):
        return msg.values
    inner = getattr(msg, outer, msg)
    u, w = getattr(inner, a), getattr(inner, b)
    return np.array([u.x, u.y, u.z, w.x, w.y, w.z], dtype=float)


def pose7(p) -> np.ndarray:
    """[x, y, z, qx, qy, qz, qw] of a geometry_msgs Pose or Transform."""
    t = getattr(p, "position", None) or p.translation
    q = p.orientation if hasattr(p, "orientation") else p.rotation
    return np.array([t.x, t.y, t.z, q.x, q.y, q.z, q.w], dtype=float)


def field_of(msg, path: str):
    """The message field at a dotted path."""
    value = msg
    for part in path.split("."):
        if not hasattr(value, part):
            raise BagError(f"message {type(value).__name__} has no field {part!r} (of {path!r})")
        value = getattr(value, part)
    return value


class JointOrder:
    """The mapping's joints picked out of a message's ``name`` list (looked up again if the list changes)."""

    def __init__(self, joints: tuple[str, ...], topic: str):
        self.joints, self.topic = joints, topic
        self._names: list[str] | None = None
        self._idx: np.ndarray | None = None
        self._seen: tuple[str, ...] | None = None
        self._fused_key: tuple | None = None
        self._fused: np.ndarray | None = None

    def index(self, names) -> np.ndarray:
        if names is self._seen:  # the fast path's names: one tuple per distinct list
            return self._idx
        self._seen = names if isinstance(names, tuple) else None
        names = list(names)
        if names != self._names:
            missing = [j for j in self.joints if j not in names]
            if missing:
                raise BagError(f"{self.topic}: no joint {missing[0]!r} in the message's names {names}")
            self._names, self._idx = names, np.array([names.index(j) for j in self.joints])
        return self._idx

    def fused(self, idx: np.ndarray, starts: tuple[int, ...]) -> np.ndarray:
        """The indices of the joints' position, velocity and effort in a packed JointState (``FastJointState``)."""
        if self._fused_key != (id(idx), starts):
            self._fused_key, self._fused = (id(idx), starts), np.concatenate([idx + k for k in starts])
        return self._fused

    def pick(self, values, idx: np.ndarray) -> np.ndarray:
        values = np.asarray(values, dtype=float)
        return values[idx] if len(values) else np.full(len(idx), np.nan)


@dataclass
class Reader:
    """One topic's reader: its message -> [(stream key, sample ns or None for the log time, value)]."""

    topic: str
    read: Callable[[object], list[tuple[str, int | None, np.ndarray]]]


def stream_readers(m: Mapping) -> tuple[dict[str, Stream], dict[str, Reader]]:
    """The streams the mapping resamples and a reader per topic that feeds them."""
    streams: dict[str, Stream] = {}
    readers: dict[str, Reader] = {}
    order = JointOrder(m.joints, m.joint_state_topic)

    def add(topic: str, read) -> None:
        """A topic's reader; a topic with two roles (joint states whose efforts are the external torques) feeds both."""
        if topic in readers:
            first = readers[topic].read
            readers[topic] = Reader(topic, lambda msg: first(msg) + read(msg))
        else:
            readers[topic] = Reader(topic, read)

    def joints(msg):
        idx = order.index(msg.name)
        packed = getattr(msg, "packed", None)
        if packed is not None:  # position, velocity, effort of the mapping's joints in one gather
            return [("joints", stamp_ns(msg), packed[order.fused(idx, msg.starts)])]
        return [("joints", stamp_ns(msg), np.concatenate([order.pick(msg.position, idx), order.pick(msg.velocity, idx),
                                                         order.pick(msg.effort, idx)]))]

    streams["joints"] = Stream(m.joint_state_topic)
    add(m.joint_state_topic, joints)
    if m.wrench_source == "ft":
        streams["wrench"] = Stream(m.wrench_topic)
        add(m.wrench_topic, lambda msg: [("wrench", stamp_ns(msg), vec6(msg, "wrench", "force", "torque"))])
    if m.external_torque is not None:
        streams["ext"] = Stream(m.external_torque.topic)
        add(m.external_torque.topic, _external_torque(m, JointOrder(m.joints, m.external_torque.topic)))
    if m.twist is not None:
        streams["twist_cmd"] = Stream(m.twist.topic, hold=True)
        add(m.twist.topic, lambda msg: [("twist_cmd", stamp_ns(msg), vec6(msg, "twist", "linear", "angular"))])
    if m.wrench_cmd is not None:
        streams["wrench_cmd"] = Stream(m.wrench_cmd.topic, hold=True)
        add(m.wrench_cmd.topic, lambda msg: [("wrench_cmd", stamp_ns(msg), vec6(msg, "wrench", "force", "torque"))])
    frames = {s.name: s for s in (*m.tool.values(), *m.targets.values()) if s.kind == "tf"}
    latched_frames = {s.name for s in m.targets.values() if s.kind == "tf"}
    for name in frames:
        streams[f"tf:{name}"] = Stream(f"/tf frame {name}", pose=True, latched=name in latched_frames)
    if frames:
        for topic in ("/tf", "/tf_static"):
            add(topic, _tf_reader(m, frames, streams, static=topic == "/tf_static"))
    for name, s in m.targets.items():
        if s.kind == "pose_topic":
            streams[f"pose:{s.name}"] = Stream(s.name, pose=True, latched=True)
            add(s.name, _pose_reader(m, s.name))
    return streams, readers


def _external_torque(m: Mapping, order: JointOrder):
    n, path = len(m.joints), m.external_torque.field

    def read(msg):
        values = np.asarray(field_of(msg, path), dtype=float).reshape(-1)
        if hasattr(msg, "name") and len(msg.name):
            values = order.pick(values, order.index(msg.name))
        elif len(values) != n:
            raise BagError(f"{m.external_torque.topic}: field {path!r} holds {len(values)} values for {n} joints")
        return [("ext", stamp_ns(msg), values)]

    return read


def _tf_reader(m: Mapping, frames: dict, streams: dict[str, Stream], static: bool):
    def read(msg):
        out = []
        for tf in msg.transforms:
            child = tf.child_frame_id.lstrip("/")
            if child not in frames:
                continue
            parent = tf.header.frame_id.lstrip("/")
            if parent != m.world_frame:
                raise BagError(f"/tf frame {child!r} has parent {parent!r}, not the mapping's world_frame "
                               f"{m.world_frame!r} (TF chains are not composed: fix the keypoint to a link instead)")
            if static:
                streams[f"tf:{child}"].latched = True
            out.append((f"tf:{child}", stamp_ns(tf), pose7(tf.transform)))
        return out

    return read


def _pose_reader(m: Mapping, topic: str):
    def read(msg):
        frame = getattr(getattr(msg, "header", None), "frame_id", m.world_frame).lstrip("/")
        if frame not in (m.world_frame, ""):
            raise BagError(f"{topic}: pose in frame {frame!r}, not the mapping's world_frame {m.world_frame!r}")
        return [(f"pose:{topic}", stamp_ns(msg), pose7(getattr(msg, "pose", msg)))]

    return read


# -- a fast path for the 1 kHz topic -------------------------------------------------------------------
_U32 = struct.Struct("<I")
_STAMP = struct.Struct("<iI")


@dataclass(frozen=True)
class _Stamp:
    sec: int
    nanosec: int


@dataclass(frozen=True)
class _Header:
    stamp: _Stamp
    frame_id: str


@dataclass(frozen=True)
class FastJointState:
    """A sensor_msgs/JointState read straight off its little-endian CDR (what rosbags gives, as arrays)."""

    header: _Header
    name: tuple[str, ...]
    position: np.ndarray
    velocity: np.ndarray
    effort: np.ndarray
    packed: np.ndarray | None = None  # the three arrays' float64s in one view, where all three are full
    starts: tuple[int, int, int] = (0, 0, 0)  # where each begins in ``packed``


_NAMES: dict[bytes, tuple[str, ...]] = {}  # the encoded name sequences seen -> the names
_LAST: list = [b"", ()]  # the last message's name sequence, encoded, and its names


def joint_state_cdr(raw) -> FastJointState | None:
    """Decode a ROS 2 JointState from CDR; None where it is not little-endian CDR (rosbags decodes it then)."""
    b = memoryview(raw)
    if len(b) < 4 or b[0] != 0 or b[1] != 1:
        return None

    def aligned(o: int, n: int) -> int:
        return 4 + (-(-(o - 4) // n) * n)

    sec, nanosec = _STAMP.unpack_from(b, 4)
    (n,) = _U32.unpack_from(b, 12)
    frame = bytes(b[16:16 + n - 1]).decode()
    o = start = aligned(16 + n, 4)
    last, names = _LAST
    if last and b[start:start + len(last)] == last:  # the names of the message before: no walk through them
        o += len(last)
    else:
        (count,) = _U32.unpack_from(b, o)
        o += 4
        for _ in range(count):
            o = aligned(o, 4)
            (n,) = _U32.unpack_from(b, o)
            o += 4 + n
        block = bytes(b[start:o])
        names = _NAMES.get(block)
        if names is None:
            names = _strings(block)
            if len(_NAMES) < 64:
                _NAMES[block] = names
        _LAST[:] = [block, names]
    blocks = []  # (offset, count) of position, velocity, effort
    for _ in range(3):
        o = aligned(o, 4)
        (count,) = _U32.unpack_from(b, o)
        o = aligned(o + 4, 8) if count else o + 4
        blocks.append((o, count))
        o += 8 * count
    (o1, n1), (o2, n2), (o3, n3) = blocks
    if n1 and n1 == n2 == n3:  # one read of the three (8-aligned alike: 8-byte steps apart)
        packed = np.frombuffer(b, dtype="<f8", count=(o3 + 8 * n3 - o1) // 8, offset=o1)
        starts = (0, (o2 - o1) // 8, (o3 - o1) // 8)
        arrays = [packed[k:k + n1] for k in starts]
        return FastJointState(_Header(_Stamp(sec, nanosec), frame), names, *arrays, packed, starts)
    arrays = [np.frombuffer(b, dtype="<f8", count=count, offset=off) for off, count in blocks]
    return FastJointState(_Header(_Stamp(sec, nanosec), frame), names, *arrays)


def _strings(block: bytes) -> tuple[str, ...]:
    """A CDR string sequence that starts 4-aligned."""
    (count,) = _U32.unpack_from(block, 0)
    o, out = 4, []
    for _ in range(count):
        o = -(-o // 4) * 4
        (n,) = _U32.unpack_from(block, o)
        out.append(block[o + 4:o + 3 + n].decode())
        o += 4 + n
    return tuple(out)


@dataclass(frozen=True)
class FastStamped6:
    """A geometry_msgs WrenchStamped or TwistStamped read off its little-endian CDR: the header's stamp and
    frame, and the six float64 that end the payload."""

    header: _Header
    values: np.ndarray


STAMPED6 = ("geometry_msgs/msg/WrenchStamped", "geometry_msgs/msg/TwistStamped")


def stamped6_cdr(raw) -> FastStamped6 | None:
    """Decode a ROS 2 WrenchStamped/TwistStamped from CDR; None where it is not little-endian CDR."""
    b = memoryview(raw)
    if len(b) < 68 or b[0] != 0 or b[1] != 1:
        return None
    sec, nanosec = _STAMP.unpack_from(b, 4)
    (n,) = _U32.unpack_from(b, 12)
    if len(b) != 4 + (-(-(12 + n) // 8) * 8) + 48:  # header, padding to 8, six float64: nothing else
        return None
    frame = bytes(b[16:16 + n - 1]).decode()
    return FastStamped6(_Header(_Stamp(sec, nanosec), frame), np.frombuffer(b, dtype="<f8", count=6, offset=len(b) - 48))
