"""The robot description shared by the simulator and the controller: the Franka Panda of
``example-robot-data`` with primitive collision shapes. Nothing is fetched at run time."""

from __future__ import annotations

from functools import lru_cache
from pathlib import Path

import numpy as np

from kpam2_data import se3

ARM_JOINTS = tuple(f"panda_joint{i}" for i in range(1, 8))
FINGER_JOINTS = ("panda_finger_joint1", "panda_finger_joint2")
HAND_FRAME = "panda_hand"
# A comfortable configuration above the table in front of the robot (rad).
Q_HOME = (0.0, -0.3, 0.0, -2.2, 0.0, 1.9, 0.785398)
FINGER_OPENING = 0.02  # m per finger, holding the peg
TCP_OFFSET = 0.1034  # m, panda_hand -> fingertip centre (panda_hand_tcp)
# The wrist camera (two-step perception's second look): on the hand's flange beside the fingers, past the
# hand's 63 mm width, looking along the hand's approach axis (z), as a RealSense on a Panda's wrist.
T_HAND_WRIST_CAMERA = ((1.0, 0.0, 0.0, 0.07), (0.0, 1.0, 0.0, 0.0), (0.0, 0.0, 1.0, 0.03), (0.0, 0.0, 0.0, 1.0))
# The collision fingers of panda_collision.urdf end in spheres of radius 15 mm centred at the TCP's
# height, 15 mm outside each finger's joint: they reach this far past the TCP along the hand axis,
# and stand this far off it sideways (centres), at FINGER_OPENING.
FINGER_REACH = 0.015  # m
FINGER_SPHERE_OFFSET = FINGER_OPENING + 0.015  # m
# Where the fingers are servoed (a pick), the simulator replaces those capsules by boxes
# (``sim_dart.gripper.dress_hand``), ((x0, x1), (y0, y1), (z0, z1)) m in the link's frame, around the vertices of
# the collision meshes shipped beside the URDF: the hand (hand.stl: 63 mm wide down to 20 mm below the flange,
# 44 mm to 45 mm, 39 mm to its bottom at 66 mm) and the left finger (finger.stl, from its joint: the base to 19 mm,
# the web to 36 mm, the tip to 54 mm, its inner face y = 0 from 36 mm on; the right finger is its mirror in y).
HAND_BOXES = (((-0.0316, 0.0316), (-0.104, 0.104), (-0.026, 0.020)),
              ((-0.022, 0.022), (-0.1005, 0.1005), (0.020, 0.045)),
              ((-0.0195, 0.0195), (-0.1005, 0.1005), (0.045, 0.066)))
FINGER_BOXES = (((-0.0105, 0.0105), (0.0025, 0.0264), (0.0, 0.019)),
                ((-0.0105, 0.0105), (0.008, 0.025), (0.019, 0.036)),
                ((-0.0087, 0.0087), (0.0005, 0.016), (0.036, 0.054)))


def link_boxes(boxes, y_sign: float = 1.0) -> list[tuple[np.ndarray, np.ndarray]]:
    """(size, T_link_box) of each of ``HAND_BOXES`` or ``FINGER_BOXES``, mirrored in y for ``y_sign`` -1 (the
    right finger)."""
    return [(np.array([x1 - x0, y1 - y0, z1 - z0]), se3.make_T(None, [(x0 + x1) / 2, y_sign * (y0 + y1) / 2, (z0 + z1) / 2]))
            for (x0, x1), (y0, y1), (z0, z1) in boxes]


@lru_cache(maxsize=1)
def example_robot_data_share() -> Path:
    """The ``share`` folder that the example-robot-data wheel installs under ``cmeel.prefix``."""
    import sysconfig

    for key in ("purelib", "platlib"):
        candidate = Path(sysconfig.get_paths()[key]) / "cmeel.prefix" / "share"
        if (candidate / "example-robot-data").is_dir():
            return candidate
    raise FileNotFoundError("example-robot-data is not installed: run the README's setup command")


def panda_urdf_path() -> Path:
    return example_robot_data_share() / "example-robot-data" / "robots" / "panda_description" / "urdf" / "panda_collision.urdf"


#: arms of example-robot-data by the name an import mapping gives (``recorders.bag_mapping``): their URDF under
#: its ``robots`` folder. Any other robot comes in by its URDF's path.
ROBOT_MODELS = {
    "panda": "panda_description/urdf/panda.urdf",
    "ur3": "ur_description/urdf/ur3_robot.urdf",
    "ur5": "ur_description/urdf/ur5_robot.urdf",
    "ur10": "ur_description/urdf/ur10_robot.urdf",
    "kinova": "kinova_description/robots/kinova.urdf",
    "xarm": "xarm_description/urdf/xarm7.urdf",
    "so100": "so_arm_description/urdf/so100.urdf",
    "so101": "so_arm_description/urdf/so101.urdf",
}


def robot_urdf_path(model: str = "", urdf: str | Path = "") -> Path:
    """The URDF of a robot named by an example-robot-data ``model`` (``ROBOT_MODELS``), else ``urdf``."""
    if model:
        return example_robot_data_share() / "example-robot-data" / "robots" / ROBOT_MODELS[model]
    return Path(urdf)
