"""Touch, simulated (a test fixture: ``tests/test_adding_a_task.py``).

**Task**: a box welded in the hand, its bottom face's centre ``p_tip`` started 5 cm above the perceived
``p_pad`` (the centre of a pad's top face on the table), is brought down until it touches the pad.

**Randomized**: the instance (the box's side), the pad's position on the table and its heading, the
grasp's stick-out; each keypoint detected once with the perception's error.

**Success**: the true tip within 1.5 mm above the pad's top and over it, when the agent says it is done.
**Failures**: ``missed_pad`` (done, but not on the pad), ``timeout``, and the generic guards.
"""

from __future__ import annotations

from dataclasses import dataclass

import dartpy as dart
import numpy as np

from kpam2_data import se3
from kpam2_data.keypoints import OrientedKeypoint
from kpam2_data.robot import FINGER_REACH, TCP_OFFSET
from sim_dart.objects import Instance, instance_entries, positive, register_category_parser
from sim_dart.perception import detect
from sim_dart.scene import add_shape, build_scene, static_skeleton
from sim_dart.tasks import Evaluation, Setup, SimTask, pick, register_sim_task, start_above

PAD_SIZE = (0.08, 0.08, 0.01)  # m


@dataclass(frozen=True)
class TouchConfig:
    pad_x: tuple = (0.45, 0.55)  # m, the pad's centre in the world
    pad_y: tuple = (-0.05, 0.05)
    pad_yaw_deg: tuple = (-30.0, 30.0)
    start_height: float = 0.05  # m above the perceived pad where the pick-and-place puts the tip
    touch_height: float = 0.0015  # m: the tip this close above the pad's top touches it


@dataclass
class TouchSetup(Setup):
    T_world_pad: np.ndarray = None  # true p_pad

    def metadata(self) -> dict:
        pose = se3.pose_to_dict
        return {"instance": self.instance.as_metadata(), "pad_pose": pose(self.T_world_pad),
                "pad_pose_perceived": pose(self.targets_perceived["p_pad"].T), "grasp_pose": pose(self.T_hand_tool)}

    def static_frames(self) -> list[tuple[str, str, np.ndarray]]:
        return [("world", "p_pad", self.T_world_pad), ("world", "p_pad_perceived", self.targets_perceived["p_pad"].T),
                ("panda_hand", "p_tip", self.T_hand_tool), ("panda_hand", "p_tip_perceived", self.tool_perceived["p_tip"])]


@register_category_parser("touch")
def parse_box_category(where: str, name: str, cat: dict) -> list[Instance]:
    """Each instance a cube of ``side`` m."""
    friction = positive(where, "friction", cat.get("friction", 0.5))
    density = positive(where, "density", cat.get("density", 700.0))
    return [Instance(name, e["id"], {"side": positive(iwhere, "side", e.get("side"))}, friction, density, True, split,
                     dict(e)) for iwhere, e, split in instance_entries(where, cat)]


def _box_height(side: float) -> float:
    return side + FINGER_REACH + 0.01  # from the tip up past the finger tips into the hand


@register_sim_task("touch")
class TouchTask(SimTask):
    config_cls = TouchConfig

    def sample(self, rng, instances, split, T_world_hand_home, category: str = "") -> TouchSetup:
        c = self.config
        instance = pick(instances, split, rng, category)
        side = instance.geometry["side"]
        T_world_pad = se3.make_T(se3.rot_z(np.deg2rad(rng.uniform(*c.pad_yaw_deg))),
                                 [rng.uniform(*c.pad_x), rng.uniform(*c.pad_y), PAD_SIZE[2]])
        stick_out = FINGER_REACH + rng.uniform(0.005, 0.015)
        T_hand_tip = se3.make_T(np.diag([1.0, -1.0, -1.0]), [0.0, 0.0, TCP_OFFSET + stick_out])  # z into the box
        pad = detect(OrientedKeypoint.from_T("p_pad", T_world_pad), self.perception, rng)
        tip = detect(OrientedKeypoint.from_T("p_tip", T_world_hand_home @ T_hand_tip), self.perception, rng)
        T_hand_tip_perceived = se3.T_inv(T_world_hand_home) @ tip.T
        mass = instance.density * side * side * _box_height(side)
        return TouchSetup(instance, T_hand_tip, {"p_tip": T_hand_tip_perceived}, {"p_pad": pad}, mass,
                          T_hand_tip_perceived @ se3.make_T(None, [0.0, 0.0, _box_height(side) / 2]),
                          start_above(pad.T, c.start_height), T_world_pad=T_world_pad)

    def build(self, setup: TouchSetup, q_arm: np.ndarray):
        side, friction = setup.instance.geometry["side"], setup.instance.friction
        height = _box_height(side)

        def make_box(body) -> None:
            add_shape(body, dart.dynamics.BoxShape([side, side, height]), se3.make_T(None, [0.0, 0.0, height / 2]),
                      friction, [0.8, 0.4, 0.2])
            inertia = dart.dynamics.Inertia()
            inertia.setMass(setup.payload_mass)
            inertia.setLocalCOM([0.0, 0.0, height / 2])
            inertia.setMoment(dart.dynamics.BoxShape([side, side, height]).computeInertia(setup.payload_mass))
            body.setInertia(inertia)

        def make_pad():
            skel, body = static_skeleton("pad", setup.T_world_pad)
            add_shape(body, dart.dynamics.BoxShape(list(PAD_SIZE)), se3.make_T(None, [0.0, 0.0, -PAD_SIZE[2] / 2]),
                      friction, [0.2, 0.7, 0.3])
            return skel, body

        return build_scene(q_arm, setup.T_hand_tool, "box", make_box, {"pad": make_pad}, world_name="kpam2_touch")

    def _where(self, scene, setup: TouchSetup) -> tuple[float, float]:
        """The true tip's height above the pad's top and its distance from the pad's centre, sideways."""
        p = (se3.T_inv(setup.T_world_pad) @ scene.tool_in_world())[:3, 3]
        return float(p[2]), float(np.hypot(p[0], p[1]))

    def evaluate(self, scene, setup: TouchSetup) -> Evaluation:
        height, off = self._where(scene, setup)
        return Evaluation(progress=float(np.clip(1.0 - height / self.config.start_height, 0.0, 1.0)),
                          truth={"height": height, "off": off})  # for ``end`` (no truth_names: not recorded)

    def end(self, setup: TouchSetup, last, agent_done: bool, time_limit: float) -> tuple[str, str]:
        if not agent_done or last is None:
            return "timeout", f"not touched within {time_limit:g} s"
        height, off = last.truth["height"], last.truth["off"]
        if height <= self.config.touch_height and off <= PAD_SIZE[0] / 2:
            return "success", f"touched {off * 1e3:.1f} mm from the pad's centre"
        return "missed_pad", f"done {height * 1e3:.1f} mm above the pad's top, {off * 1e3:.1f} mm from its centre"
