"""Writing one kpam2 trial file (``kpam2_data.mcap_format`` documents the format): ``TrialWriter``."""

from __future__ import annotations

import os
import struct
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from mcap.records import MessageIndex
from mcap.writer import CompressionType, Writer

from kpam2_data import cdr, se3
from kpam2_data.mcap_schema import (CHUNK_SIZE, KEYPOINT_STATE, LIBRARY, OUTCOME_METADATA, PHASE, POINT_CLOUD,
                                    PROFILE, SCHEMA_VERSION, TASK_TOPICS, TF_MESSAGE, TOPICS, TRIAL_METADATA,
                                    TRIAL_OUTCOME, TWIST_STAMPED, UNLABELED, WRENCH_STAMPED, _encode_metadata, _f64, _msgdef_text,
                                    _ns, _serializer, part_path, typestore)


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
        self.t_start = float(t_start)
        self._origin = _ns(-self.t_start) if self.t_start < 0 else 0
        encoded = self._metadata_record(trial_metadata)

        ts = typestore()
        self._types = ts.types
        self._Time = ts.types["builtin_interfaces/msg/Time"]
        self._Header = ts.types["std_msgs/msg/Header"]
        self._Phase = ts.types[PHASE]
        self._TrialOutcome = ts.types[TRIAL_OUTCOME]
        self._ser = {msgtype: _serializer(msgtype) for msgtype in {v[0] for v in self.topics.values()}}

        self._stream = open(self.part_path, "wb")  # noqa: SIM115 (closed in close/finish)
        self._closed = False
        self._finished = False
        try:
            self._writer = Writer(self._stream, chunk_size=CHUNK_SIZE, compression=CompressionType.ZSTD)
            self._writer.start(profile=PROFILE, library=LIBRARY)
            self._writer.add_metadata(TRIAL_METADATA, encoded)
            self._register_channels()
            self._messages = _ChunkedMessages(self._writer, CHUNK_SIZE)
            # The start metadata must reach the OS now so that it survives a killed process.
            self._stream.flush()
        except BaseException:
            self._stream.close()
            raise
        self._last_phase: dict[str, str] = {}  # topic -> the last phase written on it

    def _metadata_record(self, trial_metadata: dict) -> dict[str, str]:
        """The ``kpam2.trial`` record: the metadata, JSON-encoded per key, with the schema version and the
        log-time origin of a file that starts before t = 0."""
        meta = dict(trial_metadata)
        if "schema_version" in meta and str(meta.pop("schema_version")) != SCHEMA_VERSION:
            raise ValueError(f"trial_metadata['schema_version'] must be {SCHEMA_VERSION!r} if given")
        if "log_time_origin_ns" in meta:
            raise ValueError("trial_metadata['log_time_origin_ns'] is the writer's own (from t_start)")
        if self._origin:
            meta["log_time_origin_ns"] = self._origin
        encoded = _encode_metadata(meta)
        encoded["schema_version"] = SCHEMA_VERSION
        return encoded

    def _register_channels(self) -> None:
        """One schema per message type (its full ros2msg text) and one CDR channel per topic."""
        schema_ids: dict[str, int] = {}
        self._channels: dict[str, tuple[int, Any]] = {}
        self._seq: dict[str, int] = {}
        for topic, (msgtype, _frame, _desc) in self.topics.items():
            if msgtype not in schema_ids:
                schema_ids[msgtype] = self._writer.register_schema(
                    name=msgtype, encoding="ros2msg", data=_msgdef_text(msgtype).encode())
            cid = self._writer.register_channel(topic=topic, message_encoding="cdr", schema_id=schema_ids[msgtype])
            self._channels[topic] = (cid, self._ser[msgtype])
            self._seq[topic] = 0

    # -- helpers -----------------------------------------------------------------------------------

    def _check_open(self) -> None:
        if self._closed:
            raise ValueError(f"TrialWriter for {self.path} is closed")

    def _header(self, ns: int, frame_id: str):
        return self._Header(stamp=self._Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000), frame_id=frame_id)

    def _write(self, topic: str, ns: int, message: object) -> None:
        self._write_cdr(topic, ns, self._channels[topic][1](message))

    def _write_cdr(self, topic: str, ns: int, data: bytes) -> None:
        """One message already in CDR (``kpam2_data.cdr``, or rosbags' serializer through ``_write``)."""
        self._check_open()
        cid = self._channels[topic][0]
        seq = self._seq[topic]
        self._seq[topic] = seq + 1
        self._messages.add(cid, seq, ns + self._origin, data)

    def _check_topic(self, topic: str, msgtype: str) -> None:
        if topic not in self.topics or self.topics[topic][0] != msgtype:
            ok = sorted(k for k, v in self.topics.items() if v[0] == msgtype)
            raise ValueError(f"topic {topic!r} is not a {msgtype} topic; use one of {ok}")

    # -- public ------------------------------------------------------------------------------------

    def joint_state(self, t: float, names: Sequence[str], position, velocity, effort, topic: str = "/joint_states") -> None:
        """``/joint_states``: positions (rad), velocities (rad/s), measured joint torques (N m); or another
        JointState topic (``/gripper/joint_states``)."""
        ns = _ns(t, self.t_start)
        self._write_cdr(topic, ns, cdr.joint_state(ns, names, position, velocity, effort))

    def external_torque(self, t: float, names: Sequence[str], effort) -> None:
        """``/joint_torque_external``: external joint torques (N m) in ``effort``."""
        ns = _ns(t, self.t_start)
        self._write_cdr("/joint_torque_external", ns, cdr.joint_state(ns, names, (), (), effort))

    def wrench(self, topic: str, t: float, frame_id: str | None, wrench6) -> None:
        """A WrenchStamped topic; ``wrench6 = [fx, fy, fz, tx, ty, tz]`` (N, N m). ``frame_id=None``
        uses the topic's default frame."""
        self._check_topic(topic, WRENCH_STAMPED)
        ns = _ns(t, self.t_start)
        self._write_cdr(topic, ns, cdr.stamped_vec6(ns, self.topics[topic][1] if frame_id is None else frame_id, wrench6))

    def twist(self, topic: str, t: float, frame_id: str | None, twist6) -> None:
        """A TwistStamped topic; ``twist6 = [vx, vy, vz, wx, wy, wz]`` (m/s, rad/s)."""
        self._check_topic(topic, TWIST_STAMPED)
        ns = _ns(t, self.t_start)
        self._write_cdr(topic, ns, cdr.stamped_vec6(ns, self.topics[topic][1] if frame_id is None else frame_id, twist6))

    def tf(self, t: float, frames: Iterable[tuple[str, str, np.ndarray]], topic: str = "/tf") -> None:
        """``/tf`` (or ``/tf_static``): one TFMessage with a transform per ``(parent_frame, child_frame,
        T_parent_child)``; the rotation is stored as the unit quaternion [x, y, z, w] with w >= 0."""
        transforms = []
        for parent, child, T in frames:
            if np.shape(T) != (4, 4):
                raise ValueError(f"transform {parent}->{child} must be 4x4, got shape {np.shape(T)}")
            transforms.append((parent, child, tf_pose7(T)))
        self.tf_pose7(t, transforms, topic)

    def tf_pose7(self, t: float, transforms: Iterable[tuple[str, str, np.ndarray]], topic: str = "/tf") -> None:
        """``tf`` of poses already as stored (``tf_pose7``): ``(parent_frame, child_frame, [x, y, z, qx, qy, qz, qw])``."""
        self._check_topic(topic, TF_MESSAGE)
        ns = _ns(t, self.t_start)
        self._write_cdr(topic, ns, cdr.tf_message(ns, transforms))

    def keypoint_state(self, t: float, names: Sequence[str], values, topic: str = "/agent/state") -> None:
        """``/agent/state`` (or ``/task/truth``): named values, ``names[i]`` labels ``values[i]``."""
        self._check_topic(topic, KEYPOINT_STATE)
        ns = _ns(t, self.t_start)
        vals = _f64(values)
        if len(names) != len(vals):
            raise ValueError(f"{len(names)} names for {len(vals)} values")
        self._write_cdr(topic, ns, cdr.keypoint_state(ns, names, vals))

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
        close the file and rename it to ``path``. Returns ``path``. ``success`` None with reason
        ``UNLABELED`` (an imported trial nobody labelled) writes the metadata only."""
        self._check_open()
        missing = [k for k in ("success", "reason", self.progress, "duration") if k not in outcome]
        if missing:
            raise ValueError(f"outcome lacks {missing}")
        out = dict(outcome)
        out.setdefault("detail", "")
        if out["success"] is None:  # nobody knows how it ended: the record only, no /trial/outcome message
            if out["reason"] != UNLABELED:
                raise ValueError(f"an outcome without success must have reason {UNLABELED!r}")
            return self._finish_record({**out, self.progress: float(out[self.progress]), "duration": float(out["duration"])})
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
        return self._finish_record(out)

    def _finish_record(self, out: dict) -> Path:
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


def tf_pose7(T: np.ndarray) -> np.ndarray:
    """A 4x4 pose as /tf stores it: translation, then the unit quaternion [x, y, z, w] with w >= 0."""
    m = np.asarray(T, dtype=np.float64).tolist()
    return np.array([m[0][3], m[1][3], m[2][3], *se3.rot_to_quat_tuple(m)])


_MESSAGE_HEAD = struct.Struct("<BQHIQQ")  # opcode, record length, channel id, sequence, log time, publish time
_MESSAGE_OPCODE = 0x05


class _ChunkedMessages:
    """``mcap.Writer.add_message`` of a chunked writer (mcap 1.6, as pinned), without a ``Message`` object and
    its seven writes per message: the same record bytes, the same statistics, chunk times and message index
    (``tests/test_mcap_format.py`` compares the files byte for byte). A trial writes ten messages a tick."""

    def __init__(self, writer: Writer, chunk_size: int):
        self._stats = writer._Writer__statistics
        self._chunk = writer._Writer__chunk_builder
        self._finalize = writer._Writer__maybe_finalize_chunk
        self._chunk_size = chunk_size

    def add(self, cid: int, seq: int, log_ns: int, data: bytes) -> None:
        stats, chunk = self._stats, self._chunk
        _widen(stats, stats.message_count == 0, log_ns)
        stats.channel_message_counts[cid] += 1
        stats.message_count += 1
        _widen(chunk, chunk.num_messages == 0, log_ns)
        buffer = chunk.record_writer._buffer  # a new one after each chunk
        index = chunk.message_indices.get(cid)
        if not index:
            index = chunk.message_indices[cid] = MessageIndex(channel_id=cid, records=[])
        index.records.append((log_ns, buffer.tell()))
        chunk.num_messages += 1
        buffer.write(_MESSAGE_HEAD.pack(_MESSAGE_OPCODE, 22 + len(data), cid, seq, log_ns, log_ns))
        buffer.write(data)
        if buffer.tell() > self._chunk_size:
            self._finalize()


def _widen(times, first: bool, log_ns: int) -> None:
    """The file's or the chunk's message time span, taking in ``log_ns`` (the library's min and max)."""
    if first or log_ns < times.message_start_time:
        times.message_start_time = log_ns
    if log_ns > times.message_end_time:
        times.message_end_time = log_ns
