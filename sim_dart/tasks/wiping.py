"""Whiteboard wiping in DART (paper Sec. V-A).

**Task**: an eraser welded in the hand wipes along the edge of a whiteboard standing in front of the robot,
an ink grid on it. The pick-and-place puts the perceived ``p_center`` ``start_height`` above the perceived
board with ``p_front`` on its perceived edge, flat on it. With ``pick`` (the paper's "the robot must detect
the whiteboard eraser, pick it up and use it") the eraser lies felt down on the table beside the board and
the fingers pick it up by its handle or block (``recorders.pick``), then the arm carries it to that start.

**Randomized**, from the trial's generator in this order: the eraser instance; the board's edge position,
heading and tilt (about a random axis in its plane); the grasp (yaw, tilt and lateral offset of the eraser
in the hand); one noisy detection of ``p_board_edge`` and, with the arm at home, of ``p_center`` and
``p_front``. With ``pick``, after the board: the eraser's place and yaw on the table and one detection there of
``p_center``, ``p_front`` and ``p_grasp`` (the top of what the hand holds); the grasp is the pick's.

**Success**, judged every agent tick on the true geometry (the felt's normal force on the board from its
DART contacts, the true ``p_front``'s offset from the true edge, the ink erased under the felt where it
presses with at least ``erase_force``): the wiping phase, which starts ``wiping_delay`` after the first
contact of at least ``contact_force``, has run ``wipe_time`` without a failure, whatever the agent (a
learned one never says it is done).

**Failures**: a pick that did not hold (``grasp_failed``, judged after the lift: both fingers press the eraser
with ``grasp_min_force``, it is ``grasp_min_lift`` up and moved less than ``grasp_max_slip`` in the hand); in
the wiping phase ``off_edge`` (``p_front`` more than ``edge_tolerance`` from the edge) and
``lost_contact`` (the normal force, averaged over ``force_window``, below ``min_force``); ``lost_contact``
too if the felt never pressed; ``timeout`` if the trial ended (time limit, or the agent stopped) before;
and the generic guards.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import dartpy as dart
import numpy as np

from kpam2_data import se3
from kpam2_data.keypoints import OrientedKeypoint
from kpam2_data.robot import FINGER_REACH, TCP_OFFSET
from kpam2_data.wiping import T_center_front, board_box, eraser_boxes, eraser_volume, erase, ink_cells, grasp_point
from sim_dart.objects import Instance, ObjectsError, instance_entries, positive, register_category_parser
from sim_dart.gripper import GripperConfig, dress_hand, judge_held
from sim_dart.perception import detect
from sim_dart.scene import Scene, add_shape, build_free_object_scene, build_scene, static_skeleton
from sim_dart.tasks import Evaluation, Setup, SimTask, pick, register_sim_task

KINDS = ("block", "handled")
FELT_SHAPE = "felt"
BOARD_SHAPE = "whiteboard"
# The robot faces +x; the edge runs across it (its x along world -y) and the board lies beyond it (its y
# along world +x), before the random heading and tilt.
R_WORLD_EDGE_0 = np.array([[0.0, 1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])


@dataclass(frozen=True)
class WipingConfig:
    board_x: tuple = (0.45, 0.55)  # m, world x of p_board_edge
    board_y: tuple = (-0.08, 0.08)  # m
    board_z: tuple = (0.04, 0.10)  # m, height of the board surface at p_board_edge
    board_heading_deg: tuple = (-25.0, 25.0)  # yaw of the edge about world z
    board_tilt_deg: float = 10.0  # max tilt of the board plane, about a random axis in it
    board_size: tuple = (0.50, 0.35, 0.02)  # m: along the edge, into the board, thickness
    start_height: float = 0.025  # m, p_center above the perceived board after the pick-and-place
    grasp_yaw_deg: float = 10.0  # max yaw of the eraser about the felt normal in the hand
    grasp_tilt_deg: float = 2.0  # max tilt of the felt normal against the hand axis
    grasp_lateral: float = 0.003  # m, max offset of the grasp point from the hand axis
    # The felt face sits this far beyond the finger tips (FINGER_REACH past the TCP), so that a felt flat on
    # a board never lets the fingers touch it; the hand holds the top of the handle or block.
    felt_beyond_fingers: float = 0.02  # m
    ink_length: float = 0.20  # m along the edge, centred
    ink_width: float = 0.02  # m into the board
    ink_inset: float = 0.005  # m from the edge
    ink_cell: float = 0.005  # m
    erase_force: float = 2.0  # N: the felt erases where it presses with at least this
    contact_force: float = 2.0  # N: first contact, the start of the wiping phase's delay
    wiping_delay: float = 1.5  # s after first contact: a pressing controller settles its force (an open loop
    # descending at 9 mm/s reaches its press depth 1.3 s after touching)
    edge_tolerance: float = 0.02  # m: p_front further than this from the edge fails (paper)
    min_force: float = 5.0  # N: the normal force below this fails (paper)
    force_window: float = 0.05  # s: the normal force is judged averaged over this window
    wipe_time: float = 4.0  # s of wiping phase without a failure: success
    # The eraser pick: it lies felt down on the table on the robot's right of the board, its length across the
    # robot (yawed by up to pick_yaw_deg), so that the hand takes it from above turned as at home, the eraser's
    # x along the hand's -x as in the welded grasp (_grasp). The pads hold grasp_max_held of the handle or
    # block, or less, so that the TCP stays grasp_table_clearance above the table (the pads end 9 mm below it).
    pick: bool = False
    pick_x: tuple = (0.28, 0.36)  # m
    pick_y: tuple = (-0.52, -0.44)  # m
    pick_yaw_deg: tuple = (-30.0, 30.0)
    grasp_max_held: float = 0.014  # m below the top of the part held (the pads are 20 mm long)
    grasp_table_clearance: float = 0.017  # m, TCP above the table
    weld_grasp: bool = True
    grasp_min_force: float = 2.0  # N
    grasp_min_lift: float = 0.05  # m
    grasp_max_slip: float = 0.005  # m


@dataclass
class WipingSetup(Setup):
    T_world_edge: np.ndarray = None  # true p_board_edge
    edge_perceived: OrientedKeypoint = None
    tilt_deg: float = 0.0
    board: dict = field(default_factory=dict)  # sizes and ink grid (kpam2_data.wiping)
    # The pick only: where the eraser lies (true p_center), its detections there, how much of it the pads hold.
    T_world_eraser_table: np.ndarray | None = None
    table_perceived: dict | None = None  # p_center, p_front, p_grasp -> OrientedKeypoint (world)
    held: float = 0.0
    pick: dict | None = None

    @property
    def picks(self) -> bool:
        return self.T_world_eraser_table is not None

    @property
    def grasp_symmetry(self) -> int:
        return 1  # the hand's x along the eraser's -x, as the welded grasp: the wrist then stays mid-range

    @property
    def grasp_held(self) -> float | None:
        return self.held or None

    def grasp_keypoint(self) -> OrientedKeypoint:
        return self.table_perceived["p_grasp"]

    def grasped(self, T_hand_eraser: np.ndarray, T_world_hand_grasp: np.ndarray, finger_positions: np.ndarray) -> None:
        """The detections on the table carried into the hand by the kinematics when the fingers closed."""
        T_hand_world = se3.T_inv(T_world_hand_grasp)
        self.T_hand_tool = T_hand_eraser
        self.tool_perceived = {name: T_hand_world @ self.table_perceived[name].T for name in ("p_center", "p_front")}
        self.T_hand_payload_com = self.tool_perceived["p_center"] @ se3.make_T(None, eraser_mass_com(self.instance)[1])
        self.pick = {"finger_positions": [float(f) for f in finger_positions]}

    def metadata(self) -> dict:
        pose = se3.pose_to_dict
        meta = {"instance": self.instance.as_metadata(), "board": self.board, "board_tilt_deg": self.tilt_deg,
                "board_pose": pose(self.T_world_edge), "board_pose_perceived": pose(self.edge_perceived.T)}
        if self.tool_perceived:  # a failed pick holds nothing
            center_err = self.tool_perceived["p_center"][:3, 3] - self.T_hand_tool[:3, 3]
            meta.update(grasp_pose=pose(self.T_hand_tool), grasp_pose_perceived=pose(self.tool_perceived["p_center"]))
        meta["board_detection_error_m"] = float(np.linalg.norm(self.edge_perceived.position - self.T_world_edge[:3, 3]))
        if self.tool_perceived:
            meta["eraser_detection_error_m"] = float(np.linalg.norm(center_err))
        if self.picks:
            meta["pick"] = {**(self.pick or {}), "eraser_pose_table": pose(self.T_world_eraser_table), "held_m": self.held,
                            **{f"{name}_table_perceived": pose(kp.T) for name, kp in self.table_perceived.items()}}
        return meta

    def static_frames(self) -> list[tuple[str, str, np.ndarray]]:
        frames = [("world", "p_board_edge", self.T_world_edge),
                  ("world", "p_board_edge_perceived", self.edge_perceived.T)]
        if self.tool_perceived:
            frames += [("panda_hand", "p_center", self.T_hand_tool),
                       ("panda_hand", "p_center_perceived", self.tool_perceived["p_center"]),
                       ("panda_hand", "p_front", self.T_hand_tool @ T_center_front(self.instance.geometry)),
                       ("panda_hand", "p_front_perceived", self.tool_perceived["p_front"])]
        if self.picks:
            frames += [("world", "p_center_table", self.T_world_eraser_table),
                       ("world", "p_grasp_table_perceived", self.table_perceived["p_grasp"].T)]
        return frames


def _number(where: str, name: str, value, default: float | None = None) -> float:
    if value is None and default is not None:
        return default
    return positive(where, name, value)


@register_category_parser("wiping")
def parse_eraser_category(where: str, name: str, cat: dict) -> list[Instance]:
    """kind: block (length, width, height) or handled (a felt base of that size and a handle: length,
    width, height, optional dx, dy off the felt's centre); friction (felt on board) per category or instance."""
    friction = positive(where, "friction", cat.get("friction", 0.35))
    density = positive(where, "density", cat.get("density", 450.0))
    instances = []
    for iwhere, e, split in instance_entries(where, cat):
        kind = e.get("kind")
        if kind not in KINDS:
            raise ObjectsError(f"{iwhere}: 'kind' must be one of {', '.join(KINDS)}, got {kind!r}")
        g = {"kind": kind, "felt_x": positive(iwhere, "length", e.get("length")),
             "felt_y": positive(iwhere, "width", e.get("width")), "body_h": positive(iwhere, "height", e.get("height")),
             "handle_x": 0.0, "handle_y": 0.0, "handle_h": 0.0, "handle_dx": 0.0, "handle_dy": 0.0}
        if kind == "handled":
            h = e.get("handle")
            if not isinstance(h, dict):
                raise ObjectsError(f"{iwhere}: a handled eraser needs a 'handle' mapping (length, width, height)")
            g.update(handle_x=positive(iwhere, "handle.length", h.get("length")),
                     handle_y=positive(iwhere, "handle.width", h.get("width")),
                     handle_h=positive(iwhere, "handle.height", h.get("height")),
                     handle_dx=float(h.get("dx", 0.0)), handle_dy=float(h.get("dy", 0.0)))
            if abs(g["handle_dx"]) > g["felt_x"] / 2 or abs(g["handle_dy"]) > g["felt_y"] / 2:
                raise ObjectsError(f"{iwhere}: the handle's dx, dy must keep it over the felt")
        instances.append(Instance(name, e["id"], g, positive(iwhere, "friction", e.get("friction", friction)),
                                  density, bool(cat.get("perceive_peg", True)), split, dict(e)))
    return instances


def make_eraser_body(body: dart.dynamics.BodyNode, instance: Instance) -> None:
    """The eraser's boxes on ``body`` (its frame is ``p_center``); the first, the felt block, is named
    ``felt`` (the judge finds its contacts by that name)."""
    boxes = eraser_boxes(instance.geometry)
    for k, (size, T) in enumerate(boxes):
        node = add_shape(body, dart.dynamics.BoxShape(size), T, instance.friction, [0.2, 0.3, 0.8] if k == 0 else [0.3, 0.3, 0.3])
        if k == 0:
            node.setName(FELT_SHAPE)
    mass, com = eraser_mass_com(instance)
    inertia = dart.dynamics.Inertia()
    inertia.setMass(mass)
    inertia.setLocalCOM(com)
    inertia.setMoment(dart.dynamics.BoxShape(boxes[0][0]).computeInertia(mass))
    body.setInertia(inertia)


def eraser_mass_com(instance: Instance) -> tuple[float, np.ndarray]:
    """kg and the centre of mass in ``p_center`` (the simulator's and the payload's)."""
    g = instance.geometry
    boxes = eraser_boxes(g)
    volume = eraser_volume(g)
    return float(instance.density * volume), sum(np.prod(s) * T[:3, 3] for s, T in boxes) / volume


def build_board(T_world_edge: np.ndarray, board: dict, friction: float):
    skel, body = static_skeleton("whiteboard", T_world_edge)
    size, T = board_box(board)
    add_shape(body, dart.dynamics.BoxShape(size), T, friction, [0.95, 0.95, 0.95]).setName(BOARD_SHAPE)
    return skel, body


def _tilt(rng: np.random.Generator, max_deg: float) -> tuple[np.ndarray, float]:
    """A rotation by up to ``max_deg`` about a random axis in the x-y plane, and its angle (deg)."""
    angle = rng.uniform(0.0, max_deg)
    phi = rng.uniform(0.0, 2 * np.pi)
    return se3.so3_exp(np.deg2rad(angle) * np.array([np.cos(phi), np.sin(phi), 0.0])), float(angle)


def _grasp(c: WipingConfig, g: dict, rng: np.random.Generator) -> np.ndarray:
    """T_hand_center: the felt normal (p_center's z, into the eraser) against the hand's approach axis,
    the eraser's length along the hand's x (the fingers close across its width), yawed and tilted, the
    grasp point (top of the handle or block) near the hand axis, the felt face ``felt_beyond_fingers``
    past the finger tips. The eraser's x is the hand's -x: wiping along an edge across the robot's front
    then keeps the wrist (panda_joint7) mid-range, where the other way round puts it within 0.6 rad of
    its limit."""
    R = (np.diag([-1.0, 1.0, -1.0]) @ se3.rot_z(np.deg2rad(rng.uniform(-1, 1) * c.grasp_yaw_deg))
         @ se3.random_rotation_of_angle(rng, np.deg2rad(rng.uniform(0, c.grasp_tilt_deg))))
    lateral = np.append(rng.uniform(-1, 1, 2) * c.grasp_lateral, 0.0)
    top = grasp_point(g)
    # p_center sits felt_beyond_fingers past the finger tips along the hand axis; the grasp point's
    # lateral position in the hand is ``lateral``.
    p = np.array([0.0, 0.0, TCP_OFFSET + FINGER_REACH + c.felt_beyond_fingers]) + lateral - R @ np.array([top[0], top[1], 0.0])
    return se3.make_T(R, p)


@register_sim_task("wiping")
class WipingTask(SimTask):
    config_cls = WipingConfig

    def board(self) -> dict:
        c = self.config
        return {"size_x": c.board_size[0], "size_y": c.board_size[1], "thickness": c.board_size[2],
                "ink_length": c.ink_length, "ink_width": c.ink_width, "ink_inset": c.ink_inset,
                "ink_cell": c.ink_cell, "erase_force": c.erase_force}

    def sample(self, rng, instances, split, T_world_hand_home, category: str = "") -> WipingSetup:
        c = self.config
        instance = pick(instances, split, rng, category)
        g = instance.geometry
        p_edge = [rng.uniform(*c.board_x), rng.uniform(*c.board_y), rng.uniform(*c.board_z)]
        R_tilt, tilt = _tilt(rng, c.board_tilt_deg)
        R_edge = se3.rot_z(np.deg2rad(rng.uniform(*c.board_heading_deg))) @ R_WORLD_EDGE_0 @ R_tilt
        T_world_edge = se3.make_T(R_edge, p_edge)
        if c.pick:
            return self._sample_lying(rng, instance, T_world_edge, tilt)
        T_hand_center = _grasp(c, g, rng)
        T_hand_front = T_hand_center @ T_center_front(g)

        edge_perceived = detect(OrientedKeypoint.from_T("p_board_edge", T_world_edge), self.perception, rng)
        tools = {}
        for name, T_hand in (("p_center", T_hand_center), ("p_front", T_hand_front)):
            seen = detect(OrientedKeypoint.from_T(name, T_world_hand_home @ T_hand), self.perception, rng)
            tools[name] = se3.T_inv(T_world_hand_home) @ seen.T
        # Start: flat on the perceived board, p_front on its perceived edge, start_height above it.
        y_front = (se3.T_inv(tools["p_center"]) @ tools["p_front"])[1, 3]
        T_start = edge_perceived.T @ se3.make_T(None, [0.0, -y_front, c.start_height])
        mass, com = eraser_mass_com(instance)
        return WipingSetup(instance, T_hand_center, tools, {"p_board_edge": edge_perceived}, mass,
                           tools["p_center"] @ se3.make_T(None, com), T_start,
                           T_world_edge=T_world_edge, edge_perceived=edge_perceived, tilt_deg=tilt, board=self.board())

    def _sample_lying(self, rng, instance: Instance, T_world_edge: np.ndarray, tilt: float) -> WipingSetup:
        """The pick: the eraser felt down on the table, each of its keypoints detected once there; the start pose
        from those detections (the grasp is the pick's, ``WipingSetup.grasped``)."""
        c, g = self.config, instance.geometry
        yaw = np.pi + np.deg2rad(rng.uniform(*c.pick_yaw_deg))  # its x against the robot's: the hand as at home
        T_world_center = se3.make_T(se3.rot_z(yaw), [rng.uniform(*c.pick_x), rng.uniform(*c.pick_y), 0.0])
        # p_grasp: the top of the part held, turned so that a grasp from above (policies.planning.top_grasp)
        # puts the hand's x along the eraser's -x
        truth = {"p_center": T_world_center, "p_front": T_world_center @ T_center_front(g),
                 "p_grasp": T_world_center @ se3.make_T(se3.rot_z(np.pi), grasp_point(g))}
        edge_perceived = detect(OrientedKeypoint.from_T("p_board_edge", T_world_edge), self.perception, rng)
        seen = {name: detect(OrientedKeypoint.from_T(name, T), self.perception, rng) for name, T in truth.items()}
        y_front = (se3.T_inv(seen["p_center"].T) @ seen["p_front"].T)[1, 3]
        T_start = edge_perceived.T @ se3.make_T(None, [0.0, -y_front, c.start_height])
        held = min(c.grasp_max_held, grasp_point(g)[2] - c.grasp_table_clearance)
        return WipingSetup(instance, np.eye(4), {}, {"p_board_edge": edge_perceived}, eraser_mass_com(instance)[0],
                           np.eye(4), T_start, T_world_edge=T_world_edge, edge_perceived=edge_perceived, tilt_deg=tilt,
                           board=self.board(), T_world_eraser_table=T_world_center, table_perceived=seen, held=held)

    def build(self, setup: WipingSetup, q_arm: np.ndarray) -> Scene:
        instance = setup.instance
        picked = {} if not setup.picks else {  # after a pick the fingers stay where they closed, with their pads
            "finger_opening": setup.pick["finger_positions"], "dress_robot": lambda robot: dress_hand(robot, GripperConfig())}
        scene = build_scene(q_arm, setup.T_hand_tool, "eraser", lambda body: make_eraser_body(body, instance),
                            {"board": lambda: build_board(setup.T_world_edge, setup.board, instance.friction)},
                            world_name="kpam2_wiping", detector="dart", **picked)
        self._judge = _Judge(self.config, setup)
        return scene

    def build_pick(self, setup: WipingSetup, q_arm: np.ndarray) -> Scene:
        """The pick's world: the eraser a free body on the table, the board in its place, the fingers open."""
        instance = setup.instance
        return build_free_object_scene(q_arm, "eraser", lambda body: make_eraser_body(body, instance),
                                       setup.T_world_eraser_table,
                                       {"board": lambda: build_board(setup.T_world_edge, setup.board, instance.friction)},
                                       "kpam2_wiping_pick", "dart", lambda robot: dress_hand(robot, GripperConfig()))

    def grasp_weld_force(self) -> float | None:
        return self.config.grasp_min_force if self.config.weld_grasp else None

    def judge_grasp(self, scene: Scene, T_hand_object_closed: np.ndarray) -> tuple[str, str] | None:
        c = self.config
        return judge_held(scene, T_hand_object_closed, "eraser", c.grasp_min_force, c.grasp_min_lift, c.grasp_max_slip)

    def evaluate(self, scene: Scene, setup: WipingSetup) -> Evaluation:
        return self._judge.tick(scene)

    def end(self, setup, last, agent_done, time_limit) -> tuple[str, str]:
        judge = self._judge
        if judge.t_contact is None:
            return "lost_contact", "the felt never pressed the board"
        wiped = f"wiped {judge.wiped_time():.1f} s of {self.config.wipe_time:g}, erased {100 * judge.fraction():.0f}% of the ink"
        return "timeout", (f"the agent stopped: {wiped}" if agent_done else f"{time_limit:.0f} s passed: {wiped}")


def felt_normal_force(scene: Scene, n_world: np.ndarray) -> float:
    """N: the felt's contact force on the board along the board normal, from DART's last contacts."""
    total = np.zeros(3)
    for contact in scene.world.getLastCollisionResult().getContacts():
        names = (contact.collisionObject1.getShapeFrame().getName(), contact.collisionObject2.getShapeFrame().getName())
        if FELT_SHAPE in names and BOARD_SHAPE in names:
            # DART: contact.force acts on collisionObject1 (normal from object 2 to object 1).
            f = np.asarray(contact.force)
            total += f if names[0] == FELT_SHAPE else -f
    return float(total @ n_world)


class _Judge:
    """The wiping judge's state over one trial (first contact, the force window, the ink)."""

    def __init__(self, config: WipingConfig, setup: WipingSetup):
        self.c, self.setup = config, setup
        self.cells = ink_cells(setup.board)
        self.erased = np.zeros(len(self.cells), dtype=bool)
        self.T_edge_world = se3.T_inv(setup.T_world_edge)
        self.T_center_front = T_center_front(setup.instance.geometry)
        self.forces: list[tuple[float, float]] = []
        self.t_contact: float | None = None
        self.wiping = False
        self.t = 0.0

    def fraction(self) -> float:
        return float(self.erased.mean())

    def wiped_time(self) -> float:
        """s of the wiping phase so far."""
        return max(0.0, self.t - self.t_contact - self.c.wiping_delay) if self.t_contact is not None else 0.0

    def tick(self, scene: Scene) -> Evaluation:
        c = self.c
        self.t = t = scene.time
        force = felt_normal_force(scene, self.setup.T_world_edge[:3, 2])
        T_edge_center = self.T_edge_world @ scene.tool_in_world()
        offset = float((T_edge_center @ self.T_center_front)[1, 3])
        erase(self.erased, self.cells, T_edge_center, self.setup.instance.geometry, force, c.erase_force)
        if self.t_contact is None and force >= c.contact_force:
            self.t_contact = t
        self.wiping = self.t_contact is not None and t >= self.t_contact + c.wiping_delay - 1e-9
        self.forces = [(s, f) for s, f in self.forces if t - s < c.force_window - 1e-9] + [(t, force)]
        truth = {"normal_force": force, "front_edge_offset": offset, "wiping": float(self.wiping),
                 "erased_fraction": self.fraction()}
        outcome = None
        if self.wiping:
            mean_force = float(np.mean([f for _, f in self.forces]))
            if abs(offset) > c.edge_tolerance:
                outcome = ("off_edge", f"p_front {offset * 1000:.0f} mm from the board edge")
            elif mean_force < c.min_force:
                outcome = ("lost_contact", f"normal force {mean_force:.1f} N over {c.force_window * 1000:.0f} ms, "
                                           f"under {c.min_force:g} N")
            elif self.wiped_time() >= c.wipe_time - 1e-9:
                outcome = ("success", f"wiped {self.wiped_time():.1f} s, erased {100 * self.fraction():.0f}% of the ink")
        return Evaluation(self.fraction(), outcome, truth)
