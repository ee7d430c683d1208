"""An imported robot's kinematics in Pinocchio, from its URDF (``recorders.bag_import``): the poses of its
links and of the keypoints fixed to them, and the keypoint Jacobian of eq. (1). The arm is the mapping's
joints; every other joint of the URDF (fingers, a gripper) is locked at its neutral position."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pinocchio as pin

from recorders.bag_mapping import MappingError


class ArmKinematics:
    def __init__(self, urdf: Path, joints: tuple[str, ...], T_world_base: np.ndarray):
        if not urdf.is_file():
            raise MappingError(f"mapping key 'robot.urdf': no such file {urdf}")
        try:
            full = pin.buildModelFromUrdf(str(urdf))
        except Exception as err:  # noqa: BLE001 - Pinocchio's parser raises several kinds
            raise MappingError(f"mapping key 'robot.urdf': {urdf} does not load: {' '.join(str(err).split())[:200]}") from None
        names = list(full.names[1:])
        unknown = [j for j in joints if j not in names]
        if unknown:
            raise MappingError(f"mapping key 'robot.joints': {unknown[0]!r} is not a joint of {urdf.name} "
                               f"(it has {', '.join(names)})")
        lock = [full.getJointId(n) for n in names if n not in joints]
        self.model = pin.buildReducedModel(full, lock, pin.neutral(full)) if lock else full
        for j in joints:
            jm = self.model.joints[self.model.getJointId(j)]
            if jm.nq != 1:
                raise MappingError(f"mapping key 'robot.joints': {j!r} has {jm.nq} coordinates (only 1-dof joints)")
        # the mapping's joint order -> the model's configuration vector
        self._idx = np.array([self.model.joints[self.model.getJointId(j)].idx_q for j in joints])
        self._vidx = np.array([self.model.joints[self.model.getJointId(j)].idx_v for j in joints])
        self.data = self.model.createData()
        self.T_world_base = np.asarray(T_world_base, dtype=float)
        self.urdf = urdf

    def frame(self, link: str, T_link_point: np.ndarray | None = None, key: str = "robot.hand_link") -> int:
        """A frame id: the link's own, or a new frame at ``T_link_point`` on it (a keypoint)."""
        if not self.model.existFrame(link):
            raise MappingError(f"mapping key '{key}': {link!r} is not a link of {self.urdf.name}")
        fid = self.model.getFrameId(link)
        if T_link_point is None:
            return fid
        f = self.model.frames[fid]
        placement = f.placement * pin.SE3(T_link_point[:3, :3], T_link_point[:3, 3])
        new = self.model.addFrame(pin.Frame(f"{link}+{self.model.nframes}", f.parentJoint, placement, pin.FrameType.OP_FRAME))
        self.data = self.model.createData()
        return new

    def update(self, q: np.ndarray) -> None:
        """Forward kinematics and Jacobians at the arm joints ``q`` (the mapping's order)."""
        qm = pin.neutral(self.model)
        qm[self._idx] = q
        pin.computeJointJacobians(self.model, self.data, qm)
        pin.updateFramePlacements(self.model, self.data)

    def T_world(self, frame: int) -> np.ndarray:
        return self.T_world_base @ self.data.oMf[frame].homogeneous

    def jacobian_world(self, frame: int) -> np.ndarray:
        """(6, n) the frame's twist [v; w] at its origin, world axes, per arm joint (the mapping's order)."""
        J = pin.getFrameJacobian(self.model, self.data, frame, pin.LOCAL_WORLD_ALIGNED)
        R = self.T_world_base[:3, :3]
        return np.vstack([R @ J[:3], R @ J[3:]])[:, self._vidx]
