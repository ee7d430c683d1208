"""Records a trial into one MCAP file (``kpam2_data.mcap_format``) at the agent rate.

Every agent tick writes: joint states, external joint torques, the raw wrist wrench, the keypoint
wrench the agent saw and the eq. (1) estimate, the commanded keypoint twist, the keypoint-frame state
vector, /tf (the hand, the only frame that moves) and the phase when it changes; a wrench-action task
also its commanded wrench, and a task with ground-truth names the judge's truth (``/task/truth``). The
frames fixed to the world or to the hand (targets, nominal, true and perceived grasp) go to /tf_static once.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from kpam2_data.mcap_format import TrialWriter
from kpam2_data.robot import ARM_JOINTS
from kpam2_data.tasks import task_spec
from recorders.episode import Recorder


class McapRecorder(Recorder):
    def __init__(self, path: Path, extra_metadata: dict | None = None):
        self.path = Path(path)
        self.extra = extra_metadata or {}
        self.writer: TrialWriter | None = None

    def start(self, trial_meta: dict, static_frames) -> None:
        self.meta = trial_meta
        self.spec = task_spec(trial_meta["task"])
        self.writer = TrialWriter(self.path, {**trial_meta, **self.extra}, self.spec.extra_topics, self.spec.progress)
        self.writer.tf(0.0, static_frames, topic="/tf_static")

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
        w.keypoint_state(t, self.spec.state_names, tick["obs"].state_vector())
        w.tf(t, [("world", "panda_hand", tick["T_world_hand"])])
        w.phase(t, tick["action"].phase)
        if self.spec.truth_names:
            w.keypoint_state(t, self.spec.truth_names, [tick["truth"][n] for n in self.spec.truth_names], topic="/task/truth")

    def finish(self, outcome: dict) -> None:
        # The last phase goes into the outcome metadata too: the report's "where failures end" reads it
        # there without decoding /agent/phase.
        keys = ("success", "reason", self.spec.progress, "duration", "detail", "phase")
        self.writer.finish({k: outcome[k] for k in keys if k in outcome})
        self.writer = None
