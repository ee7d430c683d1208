"""Two-step perception's second look (paper Sec. V-B): "the first coarse step roughly locates the object;
then we move the wrist-mount camera closer to the object and perform the second, more accurate perception".

With ``PerceptionConfig.two_step`` a start (``recorders.starts``) runs this before its move to the start pose:
the arm carries the wrist camera (``kpam2_data.robot.T_HAND_WRIST_CAMERA``) on the joint servo to
``look_distance`` straight above the first detection of the task's target (``SimTask.looks_at``), holds still,
and the target is detected again, its error from the camera's true distance to it
(``PerceptionConfig.error_at``); that detection replaces the first and the start pose follows it
(``SimTask.seen_again``). The motion is the start's: sampled into its ``PickLog`` before t = 0, its time
measured (``Setup.look``, in the trial's metadata).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from kpam2_data import se3
from kpam2_data.robot import T_HAND_WRIST_CAMERA
from policies.planning import carry_legs
from recorders.pick import HandMotion, PickConfig, PickLog
from sim_dart.perception import detect


@dataclass(frozen=True)
class LookConfig:
    still_time: float = 0.3  # s held at the look pose before the image is taken
    pick: PickConfig = PickConfig()  # the motion's speeds and tolerances (the carry's)


def look_pose(T_world_keypoint: np.ndarray, T_hand_keypoint: np.ndarray, p_target: np.ndarray, distance: float) -> np.ndarray:
    """The agent keypoint's pose (world) that puts the wrist camera ``distance`` straight above ``p_target``,
    the keypoint turned as it is now (``T_world_keypoint``: the hand keeps its orientation, so the move is a
    translation; the turn to the start pose is the carry's)."""
    T_keypoint_camera = se3.T_inv(T_hand_keypoint) @ np.array(T_HAND_WRIST_CAMERA)
    p_camera = (T_world_keypoint @ T_keypoint_camera)[:3, 3]
    T = T_world_keypoint.copy()
    T[:3, 3] += np.asarray(p_target) + [0.0, 0.0, distance] - p_camera
    return T


def second_look(task, setup, scene, controller, every: int, rng: np.random.Generator, log: PickLog,
                config: LookConfig = LookConfig()) -> tuple[str, str] | None:
    """Move, look, detect again (``setup`` updated, ``setup.look`` measured); (reason, detail) if the move failed."""
    name, perception = task.looks_at, task.perception
    first = setup.targets_perceived[name]
    steps0 = log.steps
    motion = HandMotion(scene, controller, every, log)
    here = motion.frame()
    T_look = look_pose(here, setup.tool_perceived[task.spec.agent_keypoint], first.position, perception.look_distance)
    for T, speed in carry_legs(here, T_look, config.pick.plan):
        if not motion.move_to(T, speed, config.pick):
            p = motion.frame()[:3, 3]
            return "kinematic_failure", f"the move to the second look stopped at ({p[0]:.3f}, {p[1]:.3f}, {p[2]:.3f}) m"
    motion.hold(config.still_time)
    true = task.true_target(setup, name)
    p_camera = (scene.hand_in_world() @ np.array(T_HAND_WRIST_CAMERA))[:3, 3]  # where the camera really is
    distance = float(np.linalg.norm(p_camera - true.position))
    seen = detect(true, perception, rng, distance)
    setup.look = {"keypoint": name, "distance_m": distance, "duration_s": (log.steps - steps0) * log.dt,
                  "first_error_m": float(np.linalg.norm(first.position - true.position)),
                  "error_m": float(np.linalg.norm(seen.position - true.position)),
                  "first_pose": se3.pose_to_dict(first.T)}
    task.seen_again(setup, seen)
    return None
