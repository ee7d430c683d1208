"""The robot as the replay draws it: the URDF's collision primitives per link and the links' world
poses from recorded joint positions, through Pinocchio forward kinematics. The simulated Panda
(``load_panda``) is the URDF the simulator and the controller load; the fingers stay at the grasp opening,
as in the simulator, and for a trial that picked its object (``dressed``) the hand and the fingers are the
boxes the simulator gave them there (``kpam2_data.robot.HAND_BOXES``, ``FINGER_BOXES``). An imported
robot (``load_urdf_robot``) is its own URDF: primitives, and collision meshes drawn from their files."""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path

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
    arm_q_index: np.ndarray  # where the arm joints (ARM_JOINTS, or an imported robot's) sit in the full configuration
    # link -> (mesh file, T_link_mesh, scale (3,)): collision meshes Rerun can draw (an imported robot's URDF)
    meshes: dict[str, list[tuple[Path, np.ndarray, np.ndarray]]] = field(default_factory=dict)


RobotModel = PandaModel  # an imported robot's model is the same kind of thing
#: mesh files the replay draws (Rerun's Asset3D)
MESH_SUFFIXES = (".stl", ".obj", ".glb", ".gltf")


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


def _geometry(model: pin.Model, urdf: str, package_dirs: list[str]):
    """(primitives, meshes) per link of a URDF's collision geometry."""
    geom = pin.buildGeomFromUrdf(model, urdf, pin.COLLISION, package_dirs=package_dirs)
    primitives: dict[str, list[Primitive]] = {}
    meshes: dict[str, list[tuple[Path, np.ndarray, np.ndarray]]] = {}
    for obj in geom.geometryObjects:
        frame = model.frames[obj.parentFrame]
        # GeometryObject.placement is relative to the parent joint; draw it in its link's frame.
        T_link_shape = (frame.placement.inverse() * obj.placement).homogeneous
        found = _primitive(obj.geometry)
        if found is not None:
            primitives.setdefault(frame.name, []).append(Primitive(found[0], found[1], T_link_shape))
        elif obj.meshPath and Path(obj.meshPath).suffix.lower() in MESH_SUFFIXES and Path(obj.meshPath).is_file():
            meshes.setdefault(frame.name, []).append((Path(obj.meshPath), T_link_shape, np.array(obj.meshScale)))
    return primitives, meshes


@lru_cache(maxsize=2)
def load_panda(dressed: bool = False) -> PandaModel:
    urdf = str(panda_urdf_path())
    model = pin.buildModelFromUrdf(urdf)
    primitives, _ = _geometry(model, urdf, [str(example_robot_data_share())])
    if dressed:
        primitives.update({"panda_hand": _boxes(HAND_BOXES, 1.0), "panda_leftfinger": _boxes(FINGER_BOXES, 1.0),
                           "panda_rightfinger": _boxes(FINGER_BOXES, -1.0)})
    links = tuple(sorted(primitives, key=lambda name: model.getFrameId(name)))
    q = pin.neutral(model)
    for name in FINGER_JOINTS:
        q[model.joints[model.getJointId(name)].idx_q] = FINGER_OPENING
    arm_q_index = np.array([model.joints[model.getJointId(name)].idx_q for name in ARM_JOINTS])
    return PandaModel(model, links, primitives, q, arm_q_index)


@lru_cache(maxsize=4)
def load_urdf_robot(urdf: Path, joints: tuple[str, ...], hand: str) -> RobotModel:
    """An imported robot from its URDF (the trial metadata's ``robot``): its links with collision geometry and
    its hand link, the arm ``joints`` (the order of ``/joint_states``), the other joints at neutral."""
    model = pin.buildModelFromUrdf(str(urdf))
    primitives, meshes = _geometry(model, str(urdf), [str(urdf.parent), str(example_robot_data_share())])
    drawn = set(primitives) | set(meshes) | {hand}
    links = tuple(sorted(drawn, key=lambda name: model.getFrameId(name)))
    arm_q_index = np.array([model.joints[model.getJointId(name)].idx_q for name in joints])
    return RobotModel(model, links, primitives, pin.neutral(model), arm_q_index, meshes)


def frame_poses(panda: PandaModel, q_arm: np.ndarray, frames: tuple[str, ...],
                finger_positions=None) -> dict[str, np.ndarray]:
    """World poses ``(N, 4, 4)`` of the named frames (in the robot's base frame) for each row of ``q_arm``
    ``(N, 7)``, in ARM_JOINTS order (the order of ``/joint_states``); the fingers at the grasp opening, or at ``finger_positions``
    (m, one per finger in FINGER_JOINTS order: ``(2,)`` where a pick's fingers closed, or ``(N, 2)`` per row)."""
    model = panda.model
    data = model.createData()
    ids = [model.getFrameId(name) for name in frames]
    out = {name: np.empty((len(q_arm), 4, 4)) for name in frames}
    q = panda.q_neutral.copy()
    q_arm = np.asarray(q_arm, dtype=float)
    fingers = None if finger_positions is None else np.broadcast_to(np.asarray(finger_positions, dtype=float),
                                                                     (len(q_arm), len(FINGER_JOINTS)))
    finger_index = [] if fingers is None else [model.joints[model.getJointId(name)].idx_q for name in FINGER_JOINTS]
    for i, row in enumerate(q_arm):
        q[panda.arm_q_index] = row
        if fingers is not None:
            q[finger_index] = fingers[i]
        pin.framesForwardKinematics(model, data, q)
        for name, fid in zip(frames, ids):
            out[name][i] = data.oMf[fid].homogeneous
    return out
