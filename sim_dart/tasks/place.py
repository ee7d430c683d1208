"""Mug placing in DART (kPAM's task; paper Sec. IV, Fig. 4).

**Task**: pick a mug standing or lying on the table, place it upright on a coaster, handle to the coaster's
heading, release it and retreat. The mug is a free body all trial: the gripper (``sim_dart.gripper``)
holds it, welded in the hand once both pads press it (``weld_grasp``), and lets go of it at the release,
so the world of the pick is the trial's world.

**Randomized**, from the trial's generator in this order: the instance; whether it lies on its side
(``lying_fraction``); the mug's position and heading on the table (standing: the handle's heading; lying:
its axis's, and the side its handle rests on); the coaster's position and heading; one noisy detection
each of ``p_bottom``, ``p_top`` (the grasp's) and ``p_handle`` on the table, and of ``p_target``.

**Success**, judged on the true state every agent tick: after the release (the runner opens the fingers
when the agent is done, retreats and lets the mug settle) the mug stands within ``upright_deg`` of
upright, its bottom within ``position_tolerance`` of the coaster's centre, at rest.

**Failures**: ``grasp_failed`` (the pick); ``kinematic_failure`` (the carry or a pose fit failed); ``dropped`` when the mug moved in the hand (``drop_distance``)
before the release; after it ``toppled`` past ``upright_deg``, ``misplaced`` with the bottom too far from
the coaster's centre or still moving; ``timeout`` when the time limit passed before the release; and the
generic guards.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import dartpy as dart
import numpy as np

from kpam2_data import se3
from kpam2_data.keypoints import OrientedKeypoint
from kpam2_data.mug import handle_boxes, handle_volume, lying_pose, mug_geometry, mug_keypoints, upright_angle
from sim_dart.camera import DepthCameraConfig, capture_towards
from sim_dart.gripper import GripperConfig, dress_hand, finger_forces, judge_held
from sim_dart.objects import Instance, ObjectsError, instance_entries, positive, register_category_parser
from sim_dart.perception import detect
from sim_dart.scene import Scene, add_shape, build_free_object_scene, static_skeleton
from sim_dart.tasks import Evaluation, Setup, SimTask, pick, register_sim_task, start_above

COASTER_COLOR = [0.3, 0.6, 0.3]
MUG_COLOR = [0.9, 0.85, 0.75]


@dataclass(frozen=True)
class PlaceConfig:
    mug_x: tuple = (0.35, 0.45)  # m: where the mug stands, beside the coaster's region
    mug_y: tuple = (-0.40, -0.30)
    mug_yaw_deg: tuple = (-60.0, 60.0)  # the handle's heading (standing)
    # of the trials start with the mug lying on its side, its axis at any heading (drawn unless 0 or 1)
    lying_fraction: float = 0.5
    # Once both pads press the mug with grasp_min_force, a weld holds it where it is in the hand (gone at the
    # release): ODE touches a cylinder at one point per pad, with no torsional friction, so a mug swings about
    # the line between the pads as soon as its centre of mass is off that line: a lying mug held at its rim,
    # and a standing one by its handle's mass (5 of 12 standing train mugs slipped 5.6-9.2 mm on the lift)
    weld_grasp: bool = True
    target_x: tuple = (0.45, 0.58)
    target_y: tuple = (0.0, 0.15)
    target_yaw_deg: tuple = (-30.0, 30.0)
    coaster_size: tuple = (0.10, 0.10, 0.006)  # m
    coaster_friction: float = 0.6
    start_height: float = 0.03  # m: the carry puts the perceived bottom this far above the perceived target
    # the grasp judge after the lift (as peg-hole's)
    grasp_min_force: float = 2.0  # N
    grasp_min_lift: float = 0.05  # m
    grasp_max_slip: float = 0.005  # m
    # the place judge after the release
    upright_deg: float = 10.0
    position_tolerance: float = 0.01  # m, bottom centre to coaster centre, horizontally
    still_speed: float = 0.005  # m/s
    held_force: float = 0.5  # N: a finger pressing the mug with less does not hold it (the truth's "held")
    # dropped: before the release, the mug moved this far in the hand from where the pick left it (a finger's
    # contact alone flickers: one tick without it was seen mid-carry with the mug still in the fingers)
    drop_distance: float = 0.03  # m
    # The 6-DoF-pose baseline's depth camera: before the pick, one capture of the mug and one of the coaster,
    # each from this offset (world axes) to the perceived keypoint, looking at it (as peg-hole's: 1.2 mm per
    # pixel there), from the front and the side: from the front alone the coaster's sides along the view are
    # unseen, and a fit left its detection's error across the view (1.8 mm of 1.8).
    camera_offset: tuple = (0.40, 0.35, 0.50)  # m
    camera_width: int = 320
    camera_height: int = 240
    camera_fov_deg: float = 30.0
    camera_depth_std: float = 0.001  # m

    def __post_init__(self):
        for name in ("mug_x", "mug_y", "target_x", "target_y"):
            lo, hi = getattr(self, name)
            if lo > hi:
                raise ValueError(f"{name}: the range's low end is above its high end")
        if not 0.0 <= self.lying_fraction <= 1.0:
            raise ValueError("lying_fraction must be between 0 and 1")
        if self.start_height <= 0 or self.position_tolerance <= 0:
            raise ValueError("start_height and position_tolerance must be positive")
        self.camera()  # its own checks

    def camera(self) -> DepthCameraConfig:
        return DepthCameraConfig(self.camera_width, self.camera_height, self.camera_fov_deg, self.camera_depth_std)


@dataclass
class PlaceSetup(Setup):
    T_world_mug: np.ndarray = None  # true p_bottom where the mug stands or lies
    lying: bool = False  # the mug starts lying on its side
    T_world_target: np.ndarray = None  # true p_target, on the coaster's top
    detected: dict = None  # keypoint -> its one detection on the table (p_bottom, p_top, p_handle)
    target_perceived: OrientedKeypoint = None
    pick: dict | None = None
    coaster_size: tuple = ()  # m
    released_at: float | None = None  # sim time the runner opened the fingers
    start_height: float = 0.0  # m: the start pose's bottom above the perceived target
    estimated: dict = field(default_factory=dict)  # keypoint -> an agent's own world pose of it (use_estimates)

    @property
    def picks(self) -> bool:
        return True

    @property
    def grasp_symmetry(self) -> int:
        return 2  # the fingers across the body, either way; never along the handle

    def perceived(self, name: str) -> np.ndarray:
        """World pose of a keypoint on the table as the trial perceives it: an agent's estimate, else the detection."""
        return self.estimated[name] if name in self.estimated else self.detected[name].T

    def grasp_keypoint(self) -> OrientedKeypoint:
        return OrientedKeypoint.from_T("p_top", self.perceived("p_top"))

    def carry_poses(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        return self.perceived("p_bottom"), self.T_world_start, self.target_perceived.T

    def detections(self) -> dict[str, np.ndarray]:
        return {**{name: kp.T for name, kp in self.detected.items()}, "p_target": self.target_perceived.T}

    def use_estimates(self, estimates: dict[str, np.ndarray]) -> None:
        """An agent's own poses of the keypoints (``p_top``, ``p_bottom``, ``p_handle``, ``p_target``: world)
        stand in for the detections from here on: the grasp, the carried keypoints and the start pose."""
        self.estimated = {name: np.asarray(T, dtype=float) for name, T in estimates.items()}
        if "p_target" in self.estimated:
            self.target_perceived = OrientedKeypoint.from_T("p_target", self.estimated["p_target"])
            self.targets_perceived = {"p_target": self.target_perceived}
            self.T_world_start = start_above(self.target_perceived.T, self.start_height)

    def grasped(self, T_hand_mug: np.ndarray, T_world_hand_grasp: np.ndarray, finger_positions: np.ndarray) -> None:
        """The perceived keypoints on the table carried into the hand by the kinematics when the fingers closed."""
        T_hand_world = se3.T_inv(T_world_hand_grasp)
        self.T_hand_tool = T_hand_mug
        self.tool_perceived = {name: T_hand_world @ self.perceived(name) for name in ("p_bottom", "p_handle")}
        self.T_hand_payload_com = self.tool_perceived["p_bottom"] @ se3.make_T(None, [0, 0, self.instance.geometry["height"] / 2])
        self.pick = {"finger_positions": [float(f) for f in finger_positions]}

    def metadata(self) -> dict:
        pose = se3.pose_to_dict
        meta = {"instance": self.instance.as_metadata(), "mug_pose_table": pose(self.T_world_mug),
                "target_pose": pose(self.T_world_target), "target_pose_perceived": pose(self.target_perceived.T),
                "coaster_size": list(self.coaster_size), "mug_start": "lying" if self.lying else "standing"}
        meta["target_detection_error_m"] = float(np.linalg.norm(self.target_perceived.position - self.T_world_target[:3, 3]))
        meta["mug_detection_error_m"] = float(np.linalg.norm(self.detected["p_bottom"].position - self.T_world_mug[:3, 3]))
        if self.tool_perceived:
            meta.update(grasp_pose=pose(self.T_hand_tool), grasp_pose_perceived=pose(self.tool_perceived["p_bottom"]))
        meta["pick"] = {**(self.pick or {}), **{f"{k}_perceived": pose(kp.T) for k, kp in self.detected.items()}}
        if self.estimated:  # the agent's fits, and their errors against the truth
            truth = {name: self.T_world_mug @ T for name, T in mug_keypoints(self.instance.geometry).items()}
            truth["p_target"] = self.T_world_target
            meta["estimated"] = {name: pose(T) for name, T in self.estimated.items()}
            meta["estimate_error_m"] = {name: float(np.linalg.norm(T[:3, 3] - truth[name][:3, 3]))
                                        for name, T in self.estimated.items() if name in truth}
        return meta

    def static_frames(self) -> list[tuple[str, str, np.ndarray]]:
        frames = [("world", "p_target", self.T_world_target), ("world", "p_target_perceived", self.target_perceived.T),
                  ("world", "p_bottom_table", self.T_world_mug)]
        frames += [("world", f"{name}_table_fitted" if name != "p_target" else "p_target_fitted", T)
                   for name, T in self.estimated.items()]
        if self.tool_perceived:
            frames += [("panda_hand", "p_bottom", self.T_hand_tool),
                       ("panda_hand", "p_bottom_perceived", self.tool_perceived["p_bottom"]),
                       ("panda_hand", "p_handle", self.T_hand_tool @ mug_keypoints(self.instance.geometry)["p_handle"]),
                       ("panda_hand", "p_handle_perceived", self.tool_perceived["p_handle"])]
        return frames


def make_mug_body(body: dart.dynamics.BodyNode, instance: Instance) -> None:
    """The mug's solids (``kpam2_data.mug``) on ``body``, whose frame is ``p_bottom``; the mass of each from the
    category's density (over the solid body: a hollow mug's mass), the inertia theirs about the common centre
    of mass (the handle's puts it 1.6-3 mm towards the handle in the built-in mugs, and rolls a lying mug
    onto its handle)."""
    g = instance.geometry
    parts = []
    for shape, T in [(dart.dynamics.CylinderShape(g["radius"], g["height"]), se3.make_T(None, [0.0, 0.0, g["height"] / 2]))] + \
            [(dart.dynamics.BoxShape(size), T) for size, T in handle_boxes(g)]:
        add_shape(body, shape, T, instance.friction, MUG_COLOR)
        m = instance.density * shape.getVolume()
        parts.append((m, T[:3, 3], shape.computeInertia(m)))
    mass = sum(m for m, _, _ in parts)
    com = sum(m * c for m, c, _ in parts) / mass
    moment = sum(I + m * (np.dot(c - com, c - com) * np.eye(3) - np.outer(c - com, c - com)) for m, c, I in parts)
    inertia = dart.dynamics.Inertia()
    inertia.setMass(mass)
    inertia.setLocalCOM(com)
    inertia.setMoment(moment)
    body.setInertia(inertia)


def mug_mass(instance: Instance) -> float:
    g = instance.geometry
    return float(instance.density * (np.pi * g["radius"] ** 2 * g["height"] + handle_volume(g)))


@register_category_parser("place")
def parse_mug_category(where: str, name: str, cat: dict) -> list[Instance]:
    """radius, height and a handle (reach, span, thickness, width) per instance; friction and density per
    category or instance."""
    instances = []
    for iwhere, entry, split in instance_entries(where, cat):
        handle = entry.get("handle")
        if not isinstance(handle, dict):
            raise ObjectsError(f"{iwhere}: 'handle' must be a mapping of reach, span, thickness, width")
        values = [positive(iwhere, k, entry.get(k)) for k in ("radius", "height")]
        values += [positive(iwhere, f"handle.{k}", handle.get(k)) for k in ("reach", "span", "thickness", "width")]
        try:
            geometry = mug_geometry(*values)
        except ValueError as err:
            raise ObjectsError(f"{iwhere}: {err}") from None
        friction = positive(iwhere, "friction", entry.get("friction", cat.get("friction", 0.5)))
        density = positive(iwhere, "density", entry.get("density", cat.get("density", 400.0)))
        instances.append(Instance(name, entry["id"], geometry, friction, density, True, split, dict(entry)))
    return instances


@register_sim_task("place")
class PlaceTask(SimTask):
    config_cls = PlaceConfig

    def sample(self, rng, instances, split, T_world_hand_home, category: str = "") -> PlaceSetup:
        c = self.config
        instance = pick(instances, split, rng, category)
        lying = c.lying_fraction == 1.0 or (0.0 < c.lying_fraction and rng.uniform() < c.lying_fraction)
        xy = (rng.uniform(*c.mug_x), rng.uniform(*c.mug_y))
        if lying:
            T_world_mug = lying_pose(instance.geometry, xy, rng.uniform(-np.pi, np.pi), 1.0 if rng.uniform() < 0.5 else -1.0)
        else:
            T_world_mug = se3.make_T(se3.rot_z(np.deg2rad(rng.uniform(*c.mug_yaw_deg))), [*xy, 0.0])
        T_world_target = se3.make_T(se3.rot_z(np.deg2rad(rng.uniform(*c.target_yaw_deg))),
                                    [rng.uniform(*c.target_x), rng.uniform(*c.target_y), c.coaster_size[2]])
        keypoints = mug_keypoints(instance.geometry)
        detected = {name: detect(OrientedKeypoint.from_T(name, T_world_mug @ keypoints[name]), self.perception, rng)
                    for name in ("p_bottom", "p_top", "p_handle")}
        target = detect(OrientedKeypoint.from_T("p_target", T_world_target), self.perception, rng)
        return PlaceSetup(instance, np.eye(4), {}, {"p_target": target}, mug_mass(instance), np.eye(4),
                          start_above(target.T, c.start_height),
                          T_world_mug=T_world_mug, lying=lying, T_world_target=T_world_target, detected=detected,
                          target_perceived=target, coaster_size=tuple(c.coaster_size), start_height=c.start_height)

    def build_pick(self, setup: PlaceSetup, q_arm: np.ndarray) -> Scene:
        self._speed = 0.0
        return build_free_object_scene(q_arm, "mug", lambda body: make_mug_body(body, setup.instance), setup.T_world_mug,
                                       {"coaster": lambda: self._coaster(setup)}, "kpam2_place", "ode",
                                       lambda robot: dress_hand(robot, GripperConfig()))

    def _coaster(self, setup: PlaceSetup):
        size = np.array(self.config.coaster_size)
        skel, body = static_skeleton("coaster", setup.T_world_target @ se3.make_T(None, [0.0, 0.0, -size[2]]))
        add_shape(body, dart.dynamics.BoxShape(size), se3.make_T(None, [0.0, 0.0, size[2] / 2]),
                  self.config.coaster_friction, COASTER_COLOR)
        return skel, body

    def capture_cloud(self, scene: Scene, setup: PlaceSetup, rng) -> np.ndarray:
        """Before the pick: the camera aimed at the perceived mug's middle, then at the perceived coaster."""
        c = self.config
        mug = (setup.detected["p_bottom"].position + setup.detected["p_top"].position) / 2
        return np.concatenate([capture_towards(scene.world, where, c.camera_offset, c.camera(), rng)
                               for where in (mug, setup.target_perceived.position)])

    def grasp_weld_force(self) -> float | None:
        return self.config.grasp_min_force if self.config.weld_grasp else None

    def held_scene(self, pick_scene: Scene, setup: PlaceSetup) -> Scene:
        return pick_scene  # the mug stays a free body in the fingers: it must be released

    def judge_grasp(self, scene: Scene, T_hand_object_closed: np.ndarray) -> tuple[str, str] | None:
        c = self.config
        return judge_held(scene, T_hand_object_closed, "mug", c.grasp_min_force, c.grasp_min_lift, c.grasp_max_slip)

    def release(self, scene: Scene, setup: PlaceSetup) -> None:
        """The runner opens the fingers (the agent is done)."""
        setup.released_at = scene.time
        scene.gripper.open()

    def evaluate(self, scene: Scene, setup: PlaceSetup) -> Evaluation:
        T = scene.tool_in_world()
        p, q = se3.T_to_pos_quat(T)
        forces = finger_forces(scene.world, scene.tool)
        held = bool(forces.min() >= self.config.held_force)
        self._speed = float(np.linalg.norm(scene.tool.getLinearVelocity()))
        truth = {"mug_x": p[0], "mug_y": p[1], "mug_z": p[2], "mug_qx": q[0], "mug_qy": q[1], "mug_qz": q[2],
                 "mug_qw": q[3], "held": float(held)}
        height = float(p[2] - setup.T_world_target[2, 3])
        moved = float(np.linalg.norm((se3.T_inv(scene.hand_in_world()) @ T)[:3, 3] - setup.T_hand_tool[:3, 3]))
        if setup.released_at is None and moved > self.config.drop_distance:
            return Evaluation(height, ("dropped", f"the mug moved {moved * 1000:.0f} mm in the fingers before the release, "
                                                  f"{height * 1000:.0f} mm above the coaster"), truth)
        return Evaluation(height, None, truth)

    def end(self, setup: PlaceSetup, last: Evaluation | None, agent_done: bool, time_limit: float) -> tuple[str, str]:
        if setup.released_at is None or last is None:
            return "timeout", f"{time_limit:.0f} s passed before the release"
        c, t = self.config, last.truth
        T = se3.T_from_pos_quat([t["mug_x"], t["mug_y"], t["mug_z"]], [t["mug_qx"], t["mug_qy"], t["mug_qz"], t["mug_qw"]])
        tilt = np.degrees(upright_angle(T))
        off = float(np.hypot(*(T[:2, 3] - setup.T_world_target[:2, 3])))
        if tilt > c.upright_deg:
            return "toppled", f"{tilt:.0f} degrees off upright after the release"
        if off > c.position_tolerance or last.progress > 0.005:
            return "misplaced", f"bottom {off * 1000:.1f} mm from the coaster's centre, {last.progress * 1000:.1f} mm above it"
        if self._speed > c.still_speed:
            return "misplaced", f"still moving at {self._speed * 1000:.0f} mm/s after the release"
        return "success", f"placed {off * 1000:.1f} mm from the coaster's centre, {tilt:.1f} degrees off upright"
