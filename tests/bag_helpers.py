"""Simulated trials written as ROS bags the way a Franka setup publishes them (for the import tests and the
bench): rosbags' own writers (ROS 1, ROS 2 sqlite3, ROS 2 mcap); joint states at 1 kHz, the wrist F/T at
500 Hz, franka_msgs/FrankaState (a custom type, its external torques) at 1 kHz, /tf at 100 Hz, the target
on /tf_static and on a pose topic, the command twist at the agent rate; sensor stamps jittered, log times
late by a random latency, one topic dropping out for 50 ms."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

from kpam2_data import se3
from kpam2_data.trial_arrays import TrialArrays
from kpam2_data.wrench import wrench_at_keypoint

T0_NS = 1_700_000_000 * 1_000_000_000  # the trial's t = 0 in stamp time: a whole multiple of the agent tick
FRANKA_STATE = "franka_msgs/msg/FrankaState"
FRANKA_STATE_MSG = "std_msgs/Header header\nfloat64[7] tau_ext_hat_filtered\nfloat64[16] O_T_EE\n"
RATES = {"/joint_states": 1000, "/ft_sensor/wrench": 500, "/franka_state_controller/franka_states": 1000, "/tf": 100}


@dataclass(frozen=True)
class BagPlan:
    kind: str  # "ros1" | "sqlite3" | "mcap"
    jitter_s: float = 50e-6  # sensor header stamps, uniform +-
    latency_s: tuple[float, float] = (2e-4, 1.5e-3)  # log time after the stamp
    dropout: tuple[str, float, float] | None = ("/ft_sensor/wrench", 1.0, 1.05)  # topic, from t, to t (s)
    duration_s: float | None = None  # cut the trial there (None: all of it)
    backwards: str | None = None  # a topic one of whose stamps, half way, runs 5 ms back (a broken clock)


def typestore_for(kind: str):
    ts = get_typestore(Stores.ROS1_NOETIC if kind == "ros1" else Stores.ROS2_HUMBLE)
    ts.register(get_types_from_msg(FRANKA_STATE_MSG, FRANKA_STATE))
    if "tf2_msgs/msg/TFMessage" not in ts.types:  # rosbags' Noetic store has no tf2_msgs
        ts.register(get_types_from_msg("geometry_msgs/TransformStamped[] transforms\n", "tf2_msgs/msg/TFMessage"))
    return ts


def recovered_tare(a: TrialArrays, k: int = 0) -> np.ndarray:
    """The wrist tare the recorder subtracted, from tick ``k``: the logged raw and keypoint wrenches and the
    grasp (the map from the tared reading to the nominal keypoint wrench is linear)."""
    T_hand_kp = a.static("panda_hand", "p_peg_end_perceived")
    R_nom = se3.T_inv(a.static("world", "nominal"))[:3, :3]
    R_kp = (a.T_world_hand[k] @ T_hand_kp)[:3, :3]
    A = np.column_stack([se3.rotate_6(R_nom @ R_kp, wrench_at_keypoint(T_hand_kp, e)) for e in np.eye(6)])
    return a.wrench_wrist[k] - np.linalg.solve(A, a.wrench_keypoint[k])


def _interp(t_src: np.ndarray, values: np.ndarray, t: np.ndarray) -> np.ndarray:
    return np.stack([np.interp(t, t_src, values[:, j]) for j in range(values.shape[1])], axis=1)


class _Out:
    """One bag being written: connections by topic, rosbags' writer and serializer."""

    def __init__(self, path: Path, kind: str, ts):
        from rosbags.rosbag1 import Writer as Writer1
        from rosbags.rosbag2 import StoragePlugin, Writer as Writer2

        self.kind, self.ts = kind, ts
        if kind == "ros1":
            self.writer = Writer1(path)
        else:
            plugin = StoragePlugin.MCAP if kind == "mcap" else StoragePlugin.SQLITE3
            self.writer = Writer2(path, version=9, storage_plugin=plugin)
        self.writer.open()
        self.conns: dict[str, object] = {}
        self.pending: list[tuple[int, int, str, bytes]] = []  # (log ns, order, topic, data): written sorted

    def add(self, topic: str, msgtype: str, log_ns: int, msg) -> None:
        if topic not in self.conns:
            self.conns[topic] = self.writer.add_connection(topic, msgtype, typestore=self.ts)
        data = self.ts.serialize_ros1(msg, msgtype) if self.kind == "ros1" else self.ts.serialize_cdr(msg, msgtype)
        self.pending.append((log_ns, len(self.pending), topic, bytes(data)))

    def flush(self) -> None:
        for log_ns, _, topic, data in sorted(self.pending):
            self.writer.write(self.conns[topic], log_ns, data)
        self.pending = []

    def close(self) -> None:
        self.flush()
        self.writer.close()


def write_bag(path: Path, a: TrialArrays, plan: BagPlan, seed: int = 0, repeats: int = 1) -> Path:
    """The trial ``a`` as a robot's bag at ``path`` (a ROS 1 file or a ROS 2 folder); ``repeats`` > 1 plays it
    that many times in a row (one long log, written a pass at a time: the bench's big bags)."""
    rng = np.random.default_rng(seed)
    ts = typestore_for(plan.kind)
    T = ts.types
    ros1 = plan.kind == "ros1"
    out = _Out(path, plan.kind, ts)
    t_end = float(a.t[-1] if plan.duration_s is None else min(a.t[-1], plan.duration_s))

    def header(ns: int, frame: str):
        stamp = T["builtin_interfaces/msg/Time"](sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)
        if ros1:
            return T["std_msgs/msg/Header"](seq=0, stamp=stamp, frame_id=frame)
        return T["std_msgs/msg/Header"](stamp=stamp, frame_id=frame)

    origin = [T0_NS]  # the stamp of this pass's t = 0

    def grid(topic: str) -> tuple[np.ndarray, np.ndarray]:
        """(t of each sample, its stamp ns) for a sensor topic: its rate, jittered, less any dropout."""
        rate = RATES[topic]
        t = np.arange(0.0, t_end + 1e-9, 1.0 / rate)
        t = np.clip(t + rng.uniform(-plan.jitter_s, plan.jitter_s, len(t)), 0.0, t_end)
        if plan.dropout and plan.dropout[0] == topic:
            t = t[(t < plan.dropout[1]) | (t >= plan.dropout[2])]
        if plan.backwards == topic:
            t[len(t) // 2] = t[len(t) // 2 - 1] - 0.005
        return t, origin[0] + np.round(t * 1e9).astype(np.int64)

    last_log: dict[int, int] = {}

    def late(ns: int, stream: int = 0) -> int:
        """The log time of a message stamped ``ns``: a random latency later, after the stream's previous one
        (one topic's messages reach the recorder in order)."""
        log = max(ns + int(rng.uniform(*plan.latency_s) * 1e9), last_log.get(stream, 0) + 1)
        last_log[stream] = log
        return log

    t_ticks = a.t[a.t <= t_end + 1e-9]
    period_ns = int(round((t_end + 0.05) * 100)) * 10_000_000  # the next pass 50 ms on, on the 10 ms grid
    for k in range(repeats):
        origin[0] = T0_NS + k * period_ns
        _sensors(out, a, T, header, late, grid)
        _frames_and_commands(out, a, T, header, late, t_ticks, grid, origin[0], first=k == 0)
        out.flush()
    out.close()
    return path


def _sensors(out: _Out, a: TrialArrays, T, header, late, grid) -> None:
    """The joint states, the wrist F/T and the FrankaState of one pass, at their rates."""
    names = list(a.joint_names)
    t, stamps = grid("/joint_states")
    q, qd, tau = (_interp(a.t, x, t) for x in (a.q, a.qd, a.tau))
    for k, ns in enumerate(stamps.tolist()):
        out.add("/joint_states", "sensor_msgs/msg/JointState", late(ns, 1), T["sensor_msgs/msg/JointState"](
            header=header(ns, ""), name=names, position=q[k], velocity=qd[k], effort=tau[k]))
    t, stamps = grid("/ft_sensor/wrench")
    w = _interp(a.t, a.wrench_wrist, t)
    Wrench, Vector3 = T["geometry_msgs/msg/Wrench"], T["geometry_msgs/msg/Vector3"]
    for k, ns in enumerate(stamps.tolist()):
        out.add("/ft_sensor/wrench", "geometry_msgs/msg/WrenchStamped", late(ns, 2), T["geometry_msgs/msg/WrenchStamped"](
            header=header(ns, "panda_hand"), wrench=Wrench(force=Vector3(*w[k, :3]), torque=Vector3(*w[k, 3:]))))
    t, stamps = grid("/franka_state_controller/franka_states")
    ext = _interp(a.t, a.tau_ext, t)
    for k, ns in enumerate(stamps.tolist()):
        out.add("/franka_state_controller/franka_states", FRANKA_STATE, late(ns, 3), T[FRANKA_STATE](
            header=header(ns, ""), tau_ext_hat_filtered=ext[k], O_T_EE=np.zeros(16)))


def _transform(T, header, parent: str, child: str, M: np.ndarray):
    p, q = se3.T_to_pos_quat(M)
    return T["geometry_msgs/msg/TransformStamped"](header=header, child_frame_id=child, transform=T["geometry_msgs/msg/Transform"](
        translation=T["geometry_msgs/msg/Vector3"](*p), rotation=T["geometry_msgs/msg/Quaternion"](*q)))


def _frames_and_commands(out: _Out, a: TrialArrays, T, header, late, t_ticks: np.ndarray, grid, origin: int,
                         first: bool) -> None:
    """/tf_static (the hole as perceived) and the hole on a pose topic (on the first pass), /tf (the hand at
    100 Hz: the hand's pose at the tick nearest each stamp) and the command twist, in world axes at
    p_peg_end, stamped at its tick."""
    hole = a.static("world", "p_hole_top_perceived")
    if first:
        out.add("/tf_static", "tf2_msgs/msg/TFMessage", origin, T["tf2_msgs/msg/TFMessage"](
            transforms=[_transform(T, header(origin, "world"), "world", "hole", hole)]))
        p, q = se3.T_to_pos_quat(hole)
        out.add("/perception/hole_pose", "geometry_msgs/msg/PoseStamped", origin, T["geometry_msgs/msg/PoseStamped"](
            header=header(origin, "world"), pose=T["geometry_msgs/msg/Pose"](
                position=T["geometry_msgs/msg/Point"](*p), orientation=T["geometry_msgs/msg/Quaternion"](*q))))
    t, stamps = grid("/tf")
    for tk, ns in zip(t.tolist(), stamps.tolist()):
        k = int(np.argmin(np.abs(a.t - tk)))
        out.add("/tf", "tf2_msgs/msg/TFMessage", late(ns, 4), T["tf2_msgs/msg/TFMessage"](
            transforms=[_transform(T, header(ns, "world"), "world", "panda_hand", a.T_world_hand[k])]))
    R_world_nom = a.static("world", "nominal")[:3, :3]
    Twist, Vector3 = T["geometry_msgs/msg/Twist"], T["geometry_msgs/msg/Vector3"]
    for k, tk in enumerate(t_ticks.tolist()):
        ns = origin + int(round(tk * 1e9))
        v = se3.rotate_6(R_world_nom, a.twist[k])
        out.add("/cartesian_velocity_command", "geometry_msgs/msg/TwistStamped", late(ns, 5),
                T["geometry_msgs/msg/TwistStamped"](header=header(ns, "world"),
                                                    twist=Twist(linear=Vector3(*v[:3]), angular=Vector3(*v[3:]))))


def franka_mapping(a: TrialArrays, target: str = "tf", **extra) -> dict:
    """The import mapping of these bags (``recorders.bag_mapping``), the grasp and tare from the trial."""
    T_hand_kp = a.static("panda_hand", "p_peg_end_perceived")
    targets = {"tf": {"tf": "hole"}, "pose_topic": {"pose_topic": "/perception/hole_pose"},
               "fixed": se3.pose_to_dict(a.static("world", "p_hole_top_perceived"))}[target]
    mapping = {
        "task": "peg_hole", "category": a.info.trial["category"], "agent": a.info.trial["agent"],
        "robot": {"model": "panda", "joints": list(a.joint_names), "joint_state_topic": "/joint_states",
                  "hand_link": "panda_hand"},
        "tool": {"p_peg_end": {"link": "panda_hand", **se3.pose_to_dict(T_hand_kp)}},
        "targets": {"p_hole_top": targets},
        "wrench": {"source": "ft", "topic": "/ft_sensor/wrench", "tare": recovered_tare(a).tolist()},
        "external_torque": {"topic": "/franka_state_controller/franka_states", "field": "tau_ext_hat_filtered"},
        "action": {"twist": {"topic": "/cartesian_velocity_command", "frame": "world", "point": "p_peg_end"}},
        "time": {"source": "header", "rate_hz": 100, "interpolation": "linear", "max_staleness_s": 0.02},
    }
    mapping.update(extra)
    return mapping


UR5_JOINTS = ("shoulder_pan_joint", "shoulder_lift_joint", "elbow_joint", "wrist_1_joint", "wrist_2_joint", "wrist_3_joint")


def write_ur_bag(path: Path, seconds: float = 3.0, seed: int = 0) -> Path:
    """A UR5 log as ur_robot_driver publishes it (ROS 2 mcap): /joint_states at 500 Hz in the driver's joint
    order (not the URDF's), the tool F/T on /force_torque_sensor_broadcaster/wrench at 500 Hz (frame
    tool0), no command topic; the arm sways about a pose above the table and presses down 5 N halfway."""
    rng = np.random.default_rng(seed)
    ts = typestore_for("mcap")
    T = ts.types
    out = _Out(path, "mcap", ts)
    order = (2, 1, 0, 3, 4, 5)  # the driver lists elbow_joint first
    q0 = np.array([0.0, -1.57, 1.57, -1.57, -1.57, 0.0])
    for k in range(int(seconds * 500) + 1):
        t = k / 500
        ns = T0_NS + int(round(t * 1e9)) + int(rng.integers(-20_000, 20_000))
        q = q0 + 0.1 * np.sin(2 * np.pi * 0.5 * t + np.arange(6))
        qd = 0.1 * np.pi * np.cos(2 * np.pi * 0.5 * t + np.arange(6))
        header = T["std_msgs/msg/Header"](stamp=T["builtin_interfaces/msg/Time"](sec=ns // 10**9, nanosec=ns % 10**9),
                                         frame_id="")
        out.add("/joint_states", "sensor_msgs/msg/JointState", ns + 300_000, T["sensor_msgs/msg/JointState"](
            header=header, name=[UR5_JOINTS[i] for i in order], position=q[list(order)], velocity=qd[list(order)],
            effort=np.zeros(6)))
        fz = 5.0 if t > seconds / 2 else 0.0
        V = T["geometry_msgs/msg/Vector3"]
        out.add("/force_torque_sensor_broadcaster/wrench", "geometry_msgs/msg/WrenchStamped", ns + 400_000,
                T["geometry_msgs/msg/WrenchStamped"](header=T["std_msgs/msg/Header"](stamp=header.stamp, frame_id="tool0"),
                                                   wrench=T["geometry_msgs/msg/Wrench"](force=V(0.0, 0.0, fz), torque=V(0.0, 0.0, 0.0))))
    out.close()
    return path
