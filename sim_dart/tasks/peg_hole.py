"""Peg-hole insertion in DART (paper Sec. V-C).

**Task**: a peg welded in the hand (or, with ``pick``, standing on the table and picked first) is inserted
into a hole fixture on the table.

**Randomized**, from the trial's generator in this order: the instance; the hole's position and yaw on the
table; the grasp (how far the peg sticks out, its yaw and tilt in the hand, its lateral offset); one noisy
detection of ``p_hole_top`` and, with the arm at home, of ``p_peg_end`` (a pre-fixed peg, USB, is not
perceived: its grasp is known).

**Success**, judged on the true geometry every agent tick: the true tip ``success_depth_fraction`` of the
hole depth inside the opening.

**Failures**: ``missed_hole`` when the tip is below the top surface (deeper than a chamfer) outside the
opening; at the end ``jammed`` (in, not deep enough, and no deeper for ``jammed_window``) or ``timeout``
(a peg still going in when the time ran out is no jam); with ``pick``, ``grasp_failed``; ``kinematic_failure``
(the start or a pose fit failed before t = 0); and the generic guards (``safety_stop``, ``joint_limit``, ``sim_fault``).
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass
from functools import cached_property

import dartpy as dart
import numpy as np

from kpam2_data import se3
from kpam2_data.fixture import hole_fixture_boxes, inside_opening, peg_hole_geometry, peg_solid
from kpam2_data.keypoints import OrientedKeypoint
from kpam2_data.robot import FINGER_REACH, FINGER_SPHERE_OFFSET, TCP_OFFSET
from sim_dart.camera import DepthCameraConfig, capture_towards
from sim_dart.objects import Instance, ObjectsError, instance_entries, positive, register_category_parser
from sim_dart.perception import detect
from sim_dart.gripper import GripperConfig, dress_hand, judge_held
from sim_dart.scene import DETECTORS, Scene, add_shape, build_free_object_scene, build_scene, static_skeleton
from sim_dart.tasks import Evaluation, Setup, SimTask, pick, register_sim_task, start_above

SHAPES = {"square": ("side",), "round": ("diameter",), "rect": ("x", "y")}


@dataclass(frozen=True)
class PegHoleConfig:
    success_depth_fraction: float = 0.8  # success: the peg tip this fraction of the hole depth inside
    # At the end, a peg in the hole that went less than jammed_progress deeper in the last jammed_window is jammed.
    jammed_window: float = 1.0  # s
    jammed_progress: float = 0.0005  # m
    start_height: float = 0.03  # m: pick-and-place target of the perceived peg above the perceived hole
    hole_x: tuple = (0.45, 0.60)
    hole_y: tuple = (-0.15, 0.15)
    hole_yaw_deg: tuple = (-45.0, 45.0)
    grasp_lateral: float = 0.002  # m, max offset of the peg axis from the hand axis
    grasp_yaw_deg: float = 60.0  # max rotation of the peg about its axis in the hand
    grasp_tilt_deg: float = 3.0  # max tilt of the peg axis against the hand axis
    # How far the peg sticks out of the fingers: enough that fully inserted the fingers stay
    # grasp_finger_clearance above the fixture, and tilted by grasp_tilt_room_deg about its tip they still
    # clear the surface the tip touches (the collision fingers reach FINGER_REACH past the TCP); the
    # rest, at least grasp_min_held, is in the hand.
    grasp_finger_clearance: float = 0.005  # m
    grasp_tilt_room_deg: float = 10.0
    grasp_min_held: float = 0.012  # m
    # Collision detector of the world (sim_dart.scene.DETECTORS) for box pegs and for round ones: ODE's
    # cylinder is the only one that finds a round peg's wall contacts; for boxes DART's passes the same
    # contact-fidelity tests.
    box_detector: str = "ode"
    round_detector: str = "ode"
    # The depth camera of the 6-DoF-pose baseline: one capture at t = 0 from this offset (world axes) to
    # the perceived hole, looking at it, as the paper's wrist camera looks from about 80 cm. 1.2 mm per
    # pixel there: a 12 mm peg is 10 pixels across.
    camera_offset: tuple = (0.55, 0.0, 0.50)  # m
    camera_width: int = 320
    camera_height: int = 240
    camera_fov_deg: float = 30.0
    camera_depth_std: float = 0.001  # m
    # Pick-then-insert: the peg stands tip down on the table, beside the fixture's reach, and the arm picks
    # it up (sim_dart.gripper) before the kinematic place. The judge of the grasp, after the lift: both
    # fingers press the peg with grasp_min_force, its tip is grasp_min_lift above the table, and it moved
    # less than grasp_max_slip in the hand since the fingers closed. weld_grasp: the peg is welded in the hand
    # once both fingers press it with grasp_min_force (sim_dart.gripper: a round peg otherwise swings between
    # the pads on the lift). The trial's sensor reads the weld either way: after the pick the world is built
    # anew with the peg welded where it is.
    pick: bool = False
    weld_grasp: bool = True
    pick_x: tuple = (0.35, 0.45)
    pick_y: tuple = (-0.42, -0.32)
    pick_yaw_deg: tuple = (-45.0, 45.0)
    grasp_min_force: float = 2.0  # N
    grasp_min_lift: float = 0.05  # m
    grasp_max_slip: float = 0.005  # m

    def __post_init__(self):
        for name in ("box_detector", "round_detector"):
            if getattr(self, name) not in DETECTORS:
                raise ValueError(f"{name} must be one of {', '.join(DETECTORS)}, got {getattr(self, name)!r}")
        self.camera()  # its own checks

    def camera(self) -> DepthCameraConfig:
        return DepthCameraConfig(self.camera_width, self.camera_height, self.camera_fov_deg, self.camera_depth_std)


JAMMED_DEPTH = 0.002  # m: a peg stopped deeper than this is jammed, not timed out


@dataclass
class PegHoleSetup(Setup):
    T_world_hole: np.ndarray = None  # true p_hole_top
    hole_perceived: OrientedKeypoint = None
    peg_detected: OrientedKeypoint | None = None
    success_depth: float = 0.0  # m
    # Pick-then-insert only: where the peg stands (true p_peg_end), its two detections there, and the pick.
    T_world_peg_table: np.ndarray | None = None
    peg_end_table_perceived: OrientedKeypoint | None = None
    peg_top_perceived: OrientedKeypoint | None = None
    pick: dict | None = None

    @property
    def picks(self) -> bool:
        return self.T_world_peg_table is not None

    @cached_property
    def T_hole_world(self) -> np.ndarray:
        """The true hole frame's inverse, for the judge's every tick."""
        return se3.T_inv(self.T_world_hole)

    def grasp_keypoint(self) -> OrientedKeypoint:
        return self.peg_top_perceived

    def grasped(self, T_hand_peg: np.ndarray, T_world_hand_grasp: np.ndarray, finger_positions: np.ndarray) -> None:
        """The pick's result: the true grasp, and the perceived one (the detection on the table carried into
        the hand by the kinematics at the moment the fingers closed), as the paper tracks it."""
        g = self.instance.geometry
        self.T_hand_tool = T_hand_peg
        T_hand_peg_perceived = se3.T_inv(T_world_hand_grasp) @ self.peg_end_table_perceived.T
        self.tool_perceived = {"p_peg_end": T_hand_peg_perceived}
        self.T_hand_payload_com = T_hand_peg_perceived @ se3.make_T(None, [0.0, 0.0, g["peg_length"] / 2])
        self.pick = {"finger_positions": [float(f) for f in finger_positions]}

    @property
    def T_hand_peg(self) -> np.ndarray:
        return self.T_hand_tool

    @property
    def T_hand_peg_perceived(self) -> np.ndarray:
        return self.tool_perceived["p_peg_end"]

    def metadata(self) -> dict:
        pose = se3.pose_to_dict
        held = bool(self.tool_perceived)  # a failed pick holds nothing
        meta = {"success_depth_m": self.success_depth, "instance": self.instance.as_metadata(),
                "hole_pose": pose(self.T_world_hole), "hole_pose_perceived": pose(self.hole_perceived.T)}
        if held:
            meta.update(grasp_pose=pose(self.T_hand_peg), grasp_pose_perceived=pose(self.T_hand_peg_perceived))
        meta["hole_detection_error_m"] = float(np.linalg.norm(self.hole_perceived.position - self.T_world_hole[:3, 3]))
        if held:
            meta["peg_detection_error_m"] = float(np.linalg.norm(self.T_hand_peg_perceived[:3, 3] - self.T_hand_peg[:3, 3]))
        if self.T_world_peg_table is not None:
            meta["pick"] = {**(self.pick or {}), "peg_pose_table": pose(self.T_world_peg_table),
                            "peg_end_table_perceived": pose(self.peg_end_table_perceived.T),
                            "peg_top_perceived": pose(self.peg_top_perceived.T)}
        return meta

    def static_frames(self) -> list[tuple[str, str, np.ndarray]]:
        frames = [("world", "p_hole_top", self.T_world_hole),
                  ("world", "p_hole_top_perceived", self.hole_perceived.T)]
        if self.tool_perceived:  # a failed pick holds nothing
            frames += [("panda_hand", "p_peg_end", self.T_hand_peg),
                       ("panda_hand", "p_peg_end_perceived", self.T_hand_peg_perceived)]
        if self.T_world_peg_table is not None:
            frames += [("world", "p_peg_end_table", self.T_world_peg_table),
                       ("world", "p_peg_top_table_perceived", self.peg_top_perceived.T)]
        return frames


def make_peg_body(peg: dart.dynamics.BodyNode, instance: Instance) -> dart.dynamics.ShapeNode:
    """Give ``peg`` (its frame is ``p_peg_end``) the instance's peg solid, friction and mass. Trials call
    it on the body welded in the hand; the contact tests call it on a peg of their own."""
    g = instance.geometry
    kind, size, T_peg_solid = peg_solid(g)
    if kind == "box":
        shape = dart.dynamics.BoxShape(size)
        volume = float(np.prod(size))
    else:
        shape = dart.dynamics.CylinderShape(size[0], size[1])
        volume = np.pi * size[0] ** 2 * size[1]
    node = add_shape(peg, shape, T_peg_solid, instance.friction, [0.2, 0.4, 0.9])
    mass = float(instance.density * volume)
    inertia = dart.dynamics.Inertia()
    inertia.setMass(mass)
    inertia.setLocalCOM(np.array([0.0, 0.0, g["peg_length"] / 2.0]))
    inertia.setMoment(shape.computeInertia(mass))
    peg.setInertia(inertia)
    return node


def peg_mass(instance: Instance) -> float:
    """kg: the peg solid's volume times the instance's density (the simulator's and the payload's)."""
    g = instance.geometry
    volume = (np.pi * (g["peg_d"] / 2) ** 2 if g["shape"] == "round" else g["peg_x"] * g["peg_y"]) * g["peg_length"]
    return instance.density * volume


def build_fixture(instance: Instance, T_world_hole: np.ndarray) -> tuple[dart.dynamics.Skeleton, dart.dynamics.BodyNode]:
    """The hole fixture of an instance as a static skeleton with its frame at ``T_world_hole``
    (``p_hole_top``): one body welded to the world, one box shape per box of ``hole_fixture_boxes``.
    Trials and the contact tests both build it here."""
    fixture, fixture_body = static_skeleton("hole_fixture", T_world_hole)
    for size, T_fixture_box in hole_fixture_boxes(instance.geometry):
        add_shape(fixture_body, dart.dynamics.BoxShape(size), T_fixture_box, instance.friction, [0.8, 0.3, 0.3])
    return fixture, fixture_body


def build_world(instance: Instance, T_world_hole: np.ndarray, T_hand_peg: np.ndarray, q_arm: np.ndarray,
                detector: str = "ode") -> Scene:
    """The peg-hole scene: the peg (body ``peg``, frame ``p_peg_end``) at ``T_hand_peg`` in the hand and
    the fixture (static body ``fixture``, frame ``p_hole_top``) at ``T_world_hole``."""
    return build_scene(q_arm, T_hand_peg, "peg", lambda body: make_peg_body(body, instance),
                       {"fixture": lambda: build_fixture(instance, T_world_hole)}, detector=detector)


def _derive(where: str, shape: str, entry: dict, clearance: float, chamfer: float) -> dict:
    length = positive(where, "length", entry.get("length"))
    depth = positive(where, "depth", entry.get("depth"))
    if depth >= length - 0.01:
        raise ObjectsError(f"{where}: the peg (length {length}) must stick out at least 10 mm beyond the hole depth {depth}")
    if shape == "round":
        x = y = positive(where, "diameter", entry.get("diameter"))
    elif shape == "square":
        x = y = positive(where, "side", entry.get("side"))
    else:
        x, y = positive(where, "x", entry.get("x")), positive(where, "y", entry.get("y"))
    return peg_hole_geometry(shape, x, y, length, depth, clearance, chamfer)


@register_category_parser("peg_hole")
def parse_peg_category(where: str, name: str, cat: dict) -> list[Instance]:
    """shape: square (side), round (diameter), rect (x, y); clearance (total play) and chamfer (45-degree
    lead-in) per category or instance; perceive_peg false for a peg pre-fixed in the hand (USB)."""
    friction = positive(where, "friction", cat.get("friction", 0.4))
    density = positive(where, "density", cat.get("density", 1200.0))
    clearance = float(cat.get("clearance", 0.0))
    if clearance < 0:
        raise ObjectsError(f"{where}: 'clearance' must not be negative")
    instances = []
    for iwhere, entry, split in instance_entries(where, cat):
        shape = entry.get("shape")
        if shape not in SHAPES:
            raise ObjectsError(f"{iwhere}: 'shape' must be one of {', '.join(SHAPES)}, got {shape!r}")
        chamfer = float(entry.get("chamfer", cat.get("chamfer", 0.0)))
        if chamfer < 0:
            raise ObjectsError(f"{iwhere}: 'chamfer' must not be negative")
        geometry = _derive(iwhere, shape, entry, float(entry.get("clearance", clearance)), chamfer)
        instances.append(Instance(name, entry["id"], geometry, friction, density,
                                  bool(cat.get("perceive_peg", True)), split, dict(entry)))
    return instances


@register_sim_task("peg_hole")
class PegHoleTask(SimTask):
    config_cls = PegHoleConfig

    def sample(self, rng, instances, split, T_world_hand_home, category: str = "") -> PegHoleSetup:
        c = self.config
        instance = pick(instances, split, rng, category)
        g = instance.geometry
        hole_xy = [rng.uniform(*c.hole_x), rng.uniform(*c.hole_y)]
        hole_yaw = np.deg2rad(rng.uniform(*c.hole_yaw_deg))
        T_world_hole = se3.make_T(se3.rot_z(hole_yaw), [hole_xy[0], hole_xy[1], g["depth"]])
        if c.pick:
            return self._sample_standing(rng, instance, T_world_hole)

        # Grasp: the peg axis (its z, pointing from the tip into the peg) against the hand's approach axis.
        room = np.deg2rad(c.grasp_tilt_room_deg)
        shortest = max(g["depth"] + FINGER_REACH + c.grasp_finger_clearance,
                       (FINGER_REACH + FINGER_SPHERE_OFFSET * np.sin(room) + c.grasp_finger_clearance) / np.cos(room))
        stick_out = rng.uniform(shortest, max(shortest + 0.001, g["peg_length"] - c.grasp_min_held))
        R_grasp = (np.diag([1.0, -1.0, -1.0]) @ se3.rot_z(np.deg2rad(rng.uniform(-1, 1) * c.grasp_yaw_deg))
                   @ se3.random_rotation_of_angle(rng, np.deg2rad(rng.uniform(0, c.grasp_tilt_deg))))
        lateral = np.append(rng.uniform(-1, 1, 2) * c.grasp_lateral, 0.0)
        T_hand_peg = se3.make_T(R_grasp, lateral + [0.0, 0.0, TCP_OFFSET + stick_out])

        # Perception: one detection of each keypoint (the peg with the arm at home).
        hole_perceived = detect(OrientedKeypoint.from_T("p_hole_top", T_world_hole), self.perception, rng)
        if instance.perceive_peg:
            peg_detected = detect(OrientedKeypoint.from_T("p_peg_end", T_world_hand_home @ T_hand_peg), self.perception, rng)
            T_hand_peg_perceived = se3.T_inv(T_world_hand_home) @ peg_detected.T
        else:  # pre-fixed in the hand with a known pose (USB)
            peg_detected = None
            T_hand_peg_perceived = T_hand_peg.copy()
        # The controller is told the peg's mass and centre (halfway up the perceived peg) as a payload.
        return PegHoleSetup(
            instance, T_hand_peg, {"p_peg_end": T_hand_peg_perceived}, {"p_hole_top": hole_perceived},
            peg_mass(instance), T_hand_peg_perceived @ se3.make_T(None, [0.0, 0.0, g["peg_length"] / 2]),
            start_above(hole_perceived.T, c.start_height),
            T_world_hole=T_world_hole, hole_perceived=hole_perceived, peg_detected=peg_detected,
            success_depth=c.success_depth_fraction * g["depth"])

    def _sample_standing(self, rng, instance: Instance, T_world_hole: np.ndarray) -> PegHoleSetup:
        """Pick-then-insert: the peg stands on the table; its tip and its top are each detected once there.
        The grasp is the pick's (``PegHoleSetup.grasped``); until then the hand holds nothing."""
        c, g = self.config, instance.geometry
        if not instance.perceive_peg:
            raise ValueError(f"category '{instance.category}' has its pegs pre-fixed in the hand ({instance.instance_id}): they cannot be picked")
        yaw = np.deg2rad(rng.uniform(*c.pick_yaw_deg))
        T_world_peg = se3.make_T(se3.rot_z(yaw), [rng.uniform(*c.pick_x), rng.uniform(*c.pick_y), 0.0])
        T_world_top = T_world_peg @ se3.make_T(None, [0.0, 0.0, g["peg_length"]])
        hole_perceived = detect(OrientedKeypoint.from_T("p_hole_top", T_world_hole), self.perception, rng)
        end_perceived = detect(OrientedKeypoint.from_T("p_peg_end", T_world_peg), self.perception, rng)
        top_perceived = detect(OrientedKeypoint.from_T("p_peg_top", T_world_top), self.perception, rng)
        return PegHoleSetup(
            instance, np.eye(4), {}, {"p_hole_top": hole_perceived}, peg_mass(instance), np.eye(4),
            start_above(hole_perceived.T, c.start_height),
            T_world_hole=T_world_hole, hole_perceived=hole_perceived, peg_detected=end_perceived,
            success_depth=c.success_depth_fraction * g["depth"], T_world_peg_table=T_world_peg,
            peg_end_table_perceived=end_perceived, peg_top_perceived=top_perceived)

    looks_at = "p_hole_top"

    def true_target(self, setup: PegHoleSetup, name: str) -> OrientedKeypoint:
        return OrientedKeypoint.from_T(name, setup.T_world_hole)

    def seen_again(self, setup: PegHoleSetup, detection: OrientedKeypoint) -> None:
        setup.hole_perceived = detection
        setup.targets_perceived = {"p_hole_top": detection}
        setup.T_world_start = start_above(detection.T, self.config.start_height)

    def _detector(self, setup: PegHoleSetup) -> str:
        c = self.config
        return c.round_detector if setup.instance.geometry["shape"] == "round" else c.box_detector

    def build(self, setup: PegHoleSetup, q_arm: np.ndarray) -> Scene:
        self._depths: deque[tuple[float, float]] = deque()  # (sim time, depth) over the last jammed_window
        if not setup.picks:
            return build_world(setup.instance, setup.T_world_hole, setup.T_hand_peg, q_arm, self._detector(setup))
        # After a pick the fingers stay where they closed, with their pads, and the peg is welded where it was.
        return build_scene(q_arm, setup.T_hand_peg, "peg", lambda body: make_peg_body(body, setup.instance),
                           {"fixture": lambda: build_fixture(setup.instance, setup.T_world_hole)},
                           detector=self._detector(setup), finger_opening=setup.pick["finger_positions"],
                           dress_robot=lambda robot: dress_hand(robot, GripperConfig()))

    def build_pick(self, setup: PegHoleSetup, q_arm: np.ndarray) -> Scene:
        """The pick's world: the peg a free body standing on the table, the fixture in its place, the
        fingers open with their pads (``sim_dart.gripper``)."""
        return build_free_object_scene(q_arm, "peg", lambda body: make_peg_body(body, setup.instance),
                                       setup.T_world_peg_table, {"fixture": lambda: build_fixture(setup.instance, setup.T_world_hole)},
                                       "kpam2_pick", self._detector(setup), lambda robot: dress_hand(robot, GripperConfig()))

    def grasp_weld_force(self) -> float | None:
        return self.config.grasp_min_force if self.config.weld_grasp else None

    def judge_grasp(self, scene: Scene, T_hand_peg_closed: np.ndarray) -> tuple[str, str] | None:
        c = self.config
        return judge_held(scene, T_hand_peg_closed, "peg", c.grasp_min_force, c.grasp_min_lift, c.grasp_max_slip)

    def evaluate(self, scene, setup: PegHoleSetup) -> Evaluation:
        g = setup.instance.geometry
        tip_in_hole = setup.T_hole_world @ scene.tool_in_world()[:, 3]
        depth = float(-tip_in_hole[2])
        self._note_depth(scene.time, depth)
        in_opening = inside_opening(g, tip_in_hole)
        # Below the top surface and outside the opening (deeper than a chamfer) means beside the fixture.
        below_top_limit = g.get("chamfer", 0.0) + 0.001
        if depth >= setup.success_depth and in_opening:
            return Evaluation(depth, ("success", f"inserted {depth * 1000:.1f} mm"))
        if depth > below_top_limit and not in_opening:
            off = np.hypot(tip_in_hole[0], tip_in_hole[1])
            return Evaluation(depth, ("missed_hole", f"peg tip {depth * 1000:.1f} mm below the fixture top, {off * 1000:.0f} mm off the hole axis"))
        return Evaluation(depth)

    def end(self, setup, last, agent_done, time_limit) -> tuple[str, str]:
        depth = last.progress if last is not None else 0.0
        if agent_done:  # an agent that plans its motion ends it; not inserted there, its plan was wrong
            where = (f"{depth * 1000:.1f} mm deep, short of {setup.success_depth * 1000:.1f} mm" if depth >= 0
                     else f"{-depth * 1000:.1f} mm above the hole top")
            return "kinematic_failure", f"the agent ended its planned motion with the peg tip {where}"
        if depth <= JAMMED_DEPTH:
            return "timeout", f"{time_limit:.0f} s passed"
        gained = self._depths[-1][1] - self._depths[0][1] if self._depths else 0.0
        if gained < self.config.jammed_progress:
            return "jammed", f"stuck {depth * 1000:.1f} mm deep"
        return "timeout", f"{time_limit:.0f} s passed {depth * 1000:.1f} mm deep, {gained * 1000:.1f} mm deeper in its last {self.config.jammed_window:g} s"

    def capture_cloud(self, scene, setup: PegHoleSetup, rng) -> np.ndarray:
        """Every surface the camera sees (arm, peg, fixture, table), the camera aimed at the perceived hole."""
        return capture_towards(scene.world, setup.hole_perceived.position, self.config.camera_offset,
                               self.config.camera(), rng)

    def _note_depth(self, t: float, depth: float) -> None:
        """Keep the depths of the last ``jammed_window`` (a shorter trial: all of them)."""
        self._depths.append((t, depth))
        while t - self._depths[0][0] > self.config.jammed_window:
            self._depths.popleft()
