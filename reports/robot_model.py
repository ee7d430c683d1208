"""The Panda as the replay draws it: the URDF's collision primitives per link and the links' world
poses from recorded joint positions, through Pinocchio forward kinematics (the same URDF the simulator
and the controller load; the fingers stay at the grasp opening, as in the simulator). For a trial that
picked its object (``dressed``) the hand and the fingers are the boxes the simulator gave them there
(``kpam2_data.robot.HAND_BOXES``, ``FINGER_BOXES``)."""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np
import pinocchio as pin

from kpam2_data.robot import (ARM_JOINTS, FINGER_BOXES, FINGER_JOINTS, FINGER_OPENING, HAND_BOXES, example_robot_data_share,
                              link_boxes, panda_urdf_path)


@dataclass(frozen=True)
class Primitive:
    kind: str  # "box" | "sphere" | "cylinder" | "capsule"
    size: tuple[float, ...]  # box: half sizes (x, y, z); sphere: (radius,); cylinder, capsule: (radius, half length)
    T_link_shape: np.ndarray  # 4x4, shape frame in its link frame; cylinder and capsule axes along z


@dataclass(frozen=True)
class PandaModel:
    model: pin.Model
    links: tuple[str, ...]  # links that carry collision geometry, base first
    primitives: dict[str, list[Primitive]]
    q_neutral: np.ndarray  # full configuration with the fingers at the grasp opening
    arm_q_index: np.ndarray  # where ARM_JOINTS sit in the full configuration


_SHAPE_KINDS = {"Box": "box", "Sphere": "sphere", "Cylinder": "cylinder", "Capsule": "capsule"}


def _primitive(geometry) -> tuple[str, tuple[float, ...]] | None:
    kind = _SHAPE_KINDS.get(type(geometry).__name__)
    if kind == "box":
        return kind, tuple(float(v) for v in geometry.halfSide)
    if kind == "sphere":
        return kind, (float(geometry.radius),)
    if kind in ("cylinder", "capsule"):
        return kind, (float(geometry.radius), float(geometry.halfLength))
    return None  # meshes and the like: the collision URDF has none


def _boxes(boxes, y_sign: float) -> list[Primitive]:
    return [Primitive("box", tuple(float(s) for s in size / 2), T) for size, T in link_boxes(boxes, y_sign)]


@lru_cache(maxsize=2)
def load_panda(dressed: bool = False) -> PandaModel:
    urdf = str(panda_urdf_path())
    model = pin.buildModelFromUrdf(urdf)
    geom = pin.buildGeomFromUrdf(model, urdf, pin.COLLISION, package_dirs=[str(example_robot_data_share())])
    primitives: dict[str, list[Primitive]] = {}
    for obj in geom.geometryObjects:
        found = _primitive(obj.geometry)
        if found is None:
            continue
        frame = model.frames[obj.parentFrame]
        # GeometryObject.placement is relative to the parent joint; draw it in its link's frame.
        T_link_shape = (frame.placement.inverse() * obj.placement).homogeneous
        primitives.setdefault(frame.name, []).append(Primitive(found[0], found[1], T_link_shape))
    if dressed:
        primitives.update({"panda_hand": _boxes(HAND_BOXES, 1.0), "panda_leftfinger": _boxes(FINGER_BOXES, 1.0),
                           "panda_rightfinger": _boxes(FINGER_BOXES, -1.0)})
    links = tuple(sorted(primitives, key=lambda name: model.getFrameId(name)))
    q = pin.neutral(model)
    for name in FINGER_JOINTS:
        q[model.joints[model.getJointId(name)].idx_q] = FINGER_OPENING
    arm_q_index = np.array([model.joints[model.getJointId(name)].idx_q for name in ARM_JOINTS])
    return PandaModel(model, links, primitives, q, arm_q_index)


def frame_poses(panda: PandaModel, q_arm: np.ndarray, frames: tuple[str, ...],
                finger_positions=None) -> dict[str, np.ndarray]:
    """World poses ``(N, 4, 4)`` of the named frames for each row of ``q_arm`` ``(N, 7)``, in ARM_JOINTS
    order (the order of ``/joint_states``); the fingers at the grasp opening, or at ``finger_positions``
    (m, one per finger in FINGER_JOINTS order: ``(2,)`` where a pick's fingers closed, or ``(N, 2)`` per row)."""
    model = panda.model
    data = model.createData()
    ids = [model.getFrameId(name) for name in frames]
    out = {name: np.empty((len(q_arm), 4, 4)) for name in frames}
    q = panda.q_neutral.copy()
    q_arm = np.asarray(q_arm, dtype=float)
    fingers = None if finger_positions is None else np.broadcast_to(np.asarray(finger_positions, dtype=float),
                                                                     (len(q_arm), len(FINGER_JOINTS)))
    finger_index = [model.joints[model.getJointId(name)].idx_q for name in FINGER_JOINTS]
    for i, row in enumerate(q_arm):
        q[panda.arm_q_index] = row
        if fingers is not None:
            q[finger_index] = fingers[i]
        pin.framesForwardKinematics(model, data, q)
        for name, fid in zip(frames, ids):
            out[name][i] = data.oMf[fid].homogeneous
    return out
