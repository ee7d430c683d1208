"""Little-endian CDR (the ROS 2 wire format) for the messages a trial writes every agent tick, straight
from plain values: the bytes rosbags' serializer gives for the same message (``tests/test_mcap_format.py``
checks them against it), without building its message objects first.

CDR aligns every primitive to its own size, counted from the end of the 4-byte encapsulation header
(``00 01 00 00``: CDR, little-endian); a string is a uint32 length (with its NUL) and the bytes and a NUL;
a sequence is a uint32 count and its elements. Only the layouts used per tick are here: ``Header``, the
stamped wrench and twist, ``JointState``, ``TFMessage`` and kpam2's ``KeypointState``; every other message
goes through rosbags (``kpam2_data.mcap_schema``).
"""

from __future__ import annotations

import struct
from collections.abc import Sequence

import numpy as np

from kpam2_data.mcap_schema import _f64

ENCAPSULATION = b"\x00\x01\x00\x00"
_U32 = struct.Struct("<I")
_STAMP = struct.Struct("<iI")


class CdrBuffer:
    """A CDR byte string under construction, the encapsulation first; alignment counts from its end.
    ``marks`` (when given) records where each header stamp and each float64 block went (``_Template``)."""

    __slots__ = ("raw", "marks")

    def __init__(self, marks: list | None = None) -> None:
        self.raw = bytearray(ENCAPSULATION)
        self.marks = marks

    def align(self, n: int) -> None:
        pad = -(len(self.raw) - 4) % n
        if pad:
            self.raw += bytes(pad)

    def u32(self, value: int) -> None:
        self.align(4)
        self.raw += _U32.pack(value)

    def string(self, text: str) -> None:
        data = text.encode()
        self.u32(len(data) + 1)
        self.raw += data
        self.raw += b"\x00"

    def strings(self, texts: Sequence[str]) -> None:
        self.u32(len(texts))
        for text in texts:
            self.string(text)

    def header(self, ns: int, frame_id: str) -> None:
        """``std_msgs/Header``: stamp (int32 sec, uint32 nanosec) and frame_id."""
        self.align(4)
        if self.marks is not None:
            self.marks.append((len(self.raw), 0))
        self.raw += _STAMP.pack(ns // 1_000_000_000, ns % 1_000_000_000)
        self.string(frame_id)

    def f64(self, values: np.ndarray) -> None:
        """Float64s in a row (a fixed-size part: vectors, quaternions), ``values`` float64 already."""
        self.align(8)
        if self.marks is not None:
            self.marks.append((len(self.raw), len(values)))
        self.raw += values.astype("<f8", copy=False).tobytes()

    def f64_sequence(self, values: np.ndarray) -> None:
        self.u32(len(values))
        if len(values):
            self.f64(values)


class _Template:
    """A message layout built once (frames, names and lengths fixed): its bytes with every stamp and float64
    block zero, and where they go. ``fill`` writes one message's stamp and values into a copy: the same
    bytes as building it, without the per-field work (the writer does this every tick)."""

    __slots__ = ("raw", "stamps", "blocks")

    def __init__(self, build) -> None:
        marks: list = []
        buf = CdrBuffer(marks)
        build(buf)
        self.raw = bytes(buf.raw)
        self.stamps = [o for o, n in marks if n == 0]
        self.blocks = [(o, n) for o, n in marks if n > 0]

    def fill(self, ns: int, arrays) -> bytes:
        raw = bytearray(self.raw)
        sec, nanosec = ns // 1_000_000_000, ns % 1_000_000_000
        for o in self.stamps:
            _STAMP.pack_into(raw, o, sec, nanosec)
        for (o, n), values in zip(self.blocks, arrays):
            raw[o:o + 8 * n] = values.astype("<f8", copy=False).tobytes()
        return bytes(raw)


_TEMPLATES: dict[tuple, _Template] = {}


def _template(key: tuple, build) -> _Template:
    found = _TEMPLATES.get(key)
    if found is None:
        found = _Template(build)
        if len(_TEMPLATES) < 256:
            _TEMPLATES[key] = found
    return found


def stamped_vec6(ns: int, frame_id: str, v6) -> bytes:
    """``geometry_msgs/WrenchStamped`` (force, torque) or ``TwistStamped`` (linear, angular): the same
    layout, a header and six float64."""
    v = _f64(v6)
    if len(v) != 6:
        raise ValueError(f"a wrench or twist must have 6 values, got {len(v)}")

    def build(buf: CdrBuffer) -> None:
        buf.header(0, frame_id)
        buf.f64(np.zeros(6))

    return _template(("vec6", frame_id), build).fill(ns, (v,))


def joint_state(ns: int, names: Sequence[str], position, velocity, effort) -> bytes:
    """``sensor_msgs/JointState`` with an empty frame_id."""
    arrays = [_f64(v) for v in (position, velocity, effort)]

    def build(buf: CdrBuffer) -> None:
        buf.header(0, "")
        buf.strings(names)
        for values in arrays:
            buf.f64_sequence(np.zeros(len(values)))

    key = ("joint_state", tuple(names), *(len(v) for v in arrays))
    return _template(key, build).fill(ns, [v for v in arrays if len(v)])


def keypoint_state(ns: int, names: Sequence[str], values) -> bytes:
    """kpam2's ``KeypointState``: header, names, values."""
    vals = _f64(values)

    def build(buf: CdrBuffer) -> None:
        buf.header(0, "")
        buf.strings(names)
        buf.f64_sequence(np.zeros(len(vals)))

    return _template(("keypoint_state", tuple(names), len(vals)), build).fill(ns, [vals] if len(vals) else [])


def tf_message(ns: int, transforms: Sequence[tuple[str, str, np.ndarray]]) -> bytes:
    """``tf2_msgs/TFMessage``: for each ``(parent, child, [x, y, z, qx, qy, qz, qw])`` a
    ``TransformStamped`` (header with the parent frame, child_frame_id, translation, rotation)."""
    poses = [_f64(pose7) for _, _, pose7 in transforms]

    def build(buf: CdrBuffer) -> None:
        buf.u32(len(transforms))
        for (parent, child, _), pose in zip(transforms, poses):
            buf.header(0, parent)
            buf.string(child)
            buf.f64(np.zeros(len(pose)))

    key = ("tf", *((parent, child, len(pose)) for (parent, child, _), pose in zip(transforms, poses)))
    return _template(key, build).fill(ns, poses)
