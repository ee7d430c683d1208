"""Records a trial into one MCAP file (``kpam2_data.mcap_format``) at the agent rate.

Every agent tick writes: joint states, external joint torques, the raw wrist wrench, the keypoint
wrench the agent saw and the eq. (1) estimate, the commanded keypoint twist, the keypoint-frame state
vector, /tf (the hand, the only frame that moves) and the phase when it changes; a wrench-action task
also its commanded wrench, and a task with ground-truth names the judge's truth (``/task/truth``). The
frames fixed to the world or to the hand (targets, nominal, true and perceived grasp) go to /tf_static once;
the depth camera's capture, for an agent that asked for one, to /camera/points once at t = 0, and that
agent's fitted keypoints (``<keypoint>_fitted``) to a second /tf_static message. A trial that picked its
object up first also has the pick and the carry before t = 0 (``recorders.pick.PickLog``): the arm's and
the fingers' joints on /pick/joint_states, the hand and the true object (``<tool keypoint>_pick``) on
/pick/tf; its /tf_static then comes at the first of those times, so the frames are there all along.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from kpam2_data import se3
from kpam2_data.mcap_format import TrialInfo, TrialWriter
from kpam2_data.mcap_writer import tf_pose7
from kpam2_data.robot import ARM_JOINTS, FINGER_JOINTS
from kpam2_data.tasks import task_spec
from kpam2_data.trial_arrays import TrialArrays
from kpam2_data.trial_metrics import METRICS_VERSION, trial_metrics
from recorders.recorder import Recorder


def as_logged(T: np.ndarray) -> np.ndarray:
    """A pose as a reader gets it back from /tf (translation and the [x, y, z, w] quaternion)."""
    return from_pose7(tf_pose7(T))


def from_pose7(pose7: np.ndarray) -> np.ndarray:
    """The pose a reader gets back from a /tf entry (``tf_pose7``)."""
    return se3.T_from_pos_quat(pose7[:3].copy(), pose7[3:])


class _Ticks:
    """What the report's metrics need of the recorded ticks, kept as they are written."""

    def __init__(self, static_frames):
        self.static = {(parent, child): as_logged(T) for parent, child, T in static_frames}
        self.t, self.wrench, self.wrist, self.estimate, self.hand, self.truth, self.phases = [], [], [], [], [], [], []

    def add(self, tick: dict, truth_names, hand7: np.ndarray) -> None:
        t = int(round(float(tick["t"]) * 1e9)) / 1e9  # the clock as logged, in whole nanoseconds
        self.t.append(t)
        self.wrench.append(np.asarray(tick["wrench_keypoint"], dtype=float))
        self.wrist.append(np.asarray(tick["reading"].wrench_wrist, dtype=float))
        self.estimate.append(np.asarray(tick["wrench_estimate"], dtype=float))
        self.hand.append(from_pose7(hand7))
        self.truth.append([float(tick["truth"][n]) for n in truth_names])
        phase = str(tick["action"].phase)
        if not self.phases or self.phases[-1][1] != phase:
            self.phases.append((t, phase, ""))

    def arrays(self, meta: dict, truth_names) -> TrialArrays:
        n = len(self.t)
        empty = np.zeros((n, 0))
        info = TrialInfo(path=Path(), trial=meta, outcome=None, status="incomplete", message_counts={}, duration=None)
        return TrialArrays(info=info, t=np.array(self.t), joint_names=list(ARM_JOINTS), q=empty, qd=empty, tau=empty,
                           tau_ext=empty, wrench_wrist=np.array(self.wrist), wrench_keypoint=np.array(self.wrench),
                           wrench_estimate=np.array(self.estimate), twist=empty, state_names=[], state=empty,
                           T_world_hand=np.array(self.hand), static_frames=self.static, phases=self.phases,
                           truth_names=list(truth_names), truth=np.array(self.truth) if truth_names else None)


class McapRecorder(Recorder):
    def __init__(self, path: Path, extra_metadata: dict | None = None):
        self.path = Path(path)
        self.extra = extra_metadata or {}
        self.writer: TrialWriter | None = None

    def start(self, trial_meta: dict, static_frames, pick=None) -> None:
        self.meta = trial_meta
        self.spec = task_spec(trial_meta["task"])
        wrench_task = self.spec.action == "wrench_twist"
        topics = (*self.spec.extra_topics, *(("/camera/points",) if trial_meta.get("point_cloud") else ()),
                  *(("/action/executed_twist",) if trial_meta.get("perturbed") else ()),
                  *(("/shadow/keypoint_twist", "/shadow/phase") if trial_meta.get("shadow") else ()),
                  *(("/shadow/keypoint_wrench",) if trial_meta.get("shadow") and wrench_task else ()),
                  *(("/gripper/joint_states",) if trial_meta.get("gripper") else ()),
                  *(("/pick/joint_states", "/pick/tf") if pick is not None else ()))
        t_start = float(pick[0][0]) if pick is not None else 0.0
        self.writer = TrialWriter(self.path, {**trial_meta, **self.extra}, topics, self.spec.progress, t_start=t_start)
        self.writer.tf(t_start, static_frames, topic="/tf_static")
        if pick is not None:
            self._pick(*pick)
        self.ticks = _Ticks(static_frames)

    def _pick(self, times: np.ndarray, samples) -> None:
        w, names, obj = self.writer, (*ARM_JOINTS, *FINGER_JOINTS), f"{self.spec.tool_keypoints[0]}_pick"
        for t, s in zip(times.tolist(), samples):
            w.joint_state(t, names, np.concatenate([s.q_arm, s.fingers]), [], [], topic="/pick/joint_states")
            w.tf(t, [("world", "panda_hand", s.T_world_hand), ("world", obj, s.T_world_object)], topic="/pick/tf")

    def agent_tick(self, tick: dict) -> None:
        w, t, r = self.writer, tick["t"], tick["reading"]
        w.joint_state(t, ARM_JOINTS, r.q, r.qd, r.tau)
        w.external_torque(t, ARM_JOINTS, r.tau_ext)
        w.wrench("/wrist_wrench", t, "ft_sensor", r.wrench_wrist)
        w.wrench("/keypoint_wrench", t, "nominal", tick["wrench_keypoint"])
        w.wrench("/wrench_estimate", t, "world", tick["wrench_estimate"])
        w.twist("/action/keypoint_twist", t, "nominal", tick["action"].twist)
        if self.spec.action == "wrench_twist":
            wrench = tick["action"].wrench
            w.wrench("/action/keypoint_wrench", t, "nominal", np.zeros(6) if wrench is None else wrench)
        if tick.get("executed") is not None:
            w.twist("/action/executed_twist", t, "nominal", tick["executed"].twist)
        shadow = tick.get("shadow")
        if shadow is not None:
            w.twist("/shadow/keypoint_twist", t, "nominal", shadow.twist)
            if self.spec.action == "wrench_twist":
                w.wrench("/shadow/keypoint_wrench", t, "nominal", np.zeros(6) if shadow.wrench is None else shadow.wrench)
            w.phase(t, shadow.phase, topic="/shadow/phase")
        w.keypoint_state(t, self.spec.state_names, tick["obs"].state_vector())
        hand7 = tf_pose7(tick["T_world_hand"])
        w.tf_pose7(t, [("world", "panda_hand", hand7)])
        w.phase(t, tick["action"].phase)
        if tick.get("fingers") is not None:
            w.joint_state(t, FINGER_JOINTS, tick["fingers"], [], [], topic="/gripper/joint_states")
        if self.spec.truth_names:
            w.keypoint_state(t, self.spec.truth_names, [tick["truth"][n] for n in self.spec.truth_names], topic="/task/truth")
        self.ticks.add(tick, self.spec.truth_names, hand7)

    def point_cloud(self, t: float, points_world: np.ndarray) -> None:
        self.writer.point_cloud(t, points_world)

    def static_frames(self, t: float, frames) -> None:
        if frames:
            self.writer.tf(t, frames, topic="/tf_static")

    def finish(self, outcome: dict) -> None:
        # The last phase goes into the outcome metadata too: the report's "where failures end" reads it
        # there without decoding /agent/phase.
        # So do the report's metrics, computed here over the ticks as written (kpam2_data.trial_metrics):
        # a report of fresh files decodes no message.
        keys = ("success", "reason", self.spec.progress, "duration", "detail", "phase")
        record = {k: outcome[k] for k in keys if k in outcome}
        if self.ticks.t:
            record["metrics"] = {"version": METRICS_VERSION,
                                 **trial_metrics(self.ticks.arrays(self.meta, self.spec.truth_names))}
        self.writer.finish(record)
        self.writer = None
