"""The hand's collision where the fingers are servoed: boxes around the collision meshes that
example-robot-data ships beside the URDF, in place of the URDF's capsules, and the replay drawing them."""

from __future__ import annotations

import struct

import numpy as np
import pytest

from kpam2_data.robot import FINGER_BOXES, HAND_BOXES, example_robot_data_share


def _stl_vertices(name: str) -> np.ndarray:
    path = example_robot_data_share() / "example-robot-data/robots/panda_description/meshes/collision" / name
    data = path.read_bytes()
    n = struct.unpack("<I", data[80:84])[0]
    rows = np.frombuffer(data[84:84 + 50 * n], dtype=np.dtype([("n", "<3f4"), ("v", "<9f4"), ("a", "<u2")]))
    return rows["v"].reshape(-1, 3).astype(float)


@pytest.mark.parametrize("mesh, boxes", [("hand.stl", HAND_BOXES), ("finger.stl", FINGER_BOXES)])
def test_the_hand_collision_boxes_hold_the_shipped_collision_mesh(mesh, boxes):
    v = _stl_vertices(mesh)
    lo = np.array([[b[0] for b in box] for box in boxes]) - 0.0015
    hi = np.array([[b[1] for b in box] for box in boxes]) + 0.0015
    inside = ((v[:, None, :] >= lo) & (v[:, None, :] <= hi)).all(axis=2).any(axis=1)
    assert inside.all()
    # ...and the replay draws them for a trial that picked.
    from reports.robot_model import load_panda
    link = "panda_hand" if mesh == "hand.stl" else "panda_leftfinger"
    assert [p.kind for p in load_panda(dressed=True).primitives[link]] == ["box"] * len(boxes)
    # ...and they are the mesh's size, not the URDF's capsules (the fingertip 17.4 mm wide, the capsule 30).
    assert np.allclose(v.min(axis=0), lo.min(axis=0) + 0.0015, atol=0.004)
    assert np.allclose(v.max(axis=0), hi.max(axis=0) - 0.0015, atol=0.004)


def test_a_dressed_hand_collides_through_the_boxes_and_the_pads_alone():
    from sim_dart.gripper import FINGER_BODIES, GripperConfig, dress_hand
    from sim_dart.scene import load_panda as load_sim_panda
    robot = load_sim_panda()
    dress_hand(robot, GripperConfig())
    for name, boxes in (("panda_hand", HAND_BOXES), *((f, FINGER_BOXES) for f in FINGER_BODIES)):
        shapes = [node.getShape() for node in robot.getBodyNode(name).getShapeNodes() if node.hasCollisionAspect()]
        assert all(s.getType() == "BoxShape" for s in shapes)
        assert len(shapes) == len(boxes) + (name != "panda_hand")  # each finger: its boxes and its pad


def _links_on_table(q: np.ndarray) -> set[str]:
    """The arm links DART finds touching the table with the arm at ``q`` (one step of a pick world)."""
    from sim_dart.catalog import load_categories
    from sim_dart.tasks.place import PlaceConfig, PlaceTask
    from recorders.episode import hand_at_home

    task = PlaceTask(PlaceConfig(lying_fraction=0.0))
    setup = task.sample(np.random.default_rng(0), load_categories(None, "place")["mugs"], "train", hand_at_home(), "mugs")
    scene = task.build_pick(setup, q)
    scene.world.step()
    touching = set()
    for c in scene.world.getLastCollisionResult().getContacts():
        names = {c.collisionObject1.getShapeFrame().getBodyNodePtr().getName(),
                 c.collisionObject2.getShapeFrame().getBodyNodePtr().getName()}
        if "table" in names:
            touching |= {n for n in names if n.startswith("panda_link")}
    return touching


def test_the_planners_lowest_link_point_is_where_dart_finds_the_arm_on_the_table():
    """The configuration where a lying mug's place took the wrist (link 6) onto the table (an unseen mug,
    seed 1100), its shoulder a little back (clear) and a little on (through the table)."""
    from policies.controller import JointSpaceController

    controller = JointSpaceController(np.eye(4))
    q_wrist_down = np.array([1.996, 1.637, -1.046, -2.55, 0.615, 2.766, 2.323])
    heights = []
    for dq in (-0.1, -0.03, 0.02, 0.1):
        q = q_wrist_down + np.array([0.0, dq, 0.0, 0.0, 0.0, 0.0, 0.0])
        controller.update(q)
        heights.append(controller.lowest_link_point())
        assert _links_on_table(q) == ({"panda_link6"} if heights[-1] < 0.0 else set())
    assert heights[0] > 0.005 and heights[-1] < -0.003  # both sides of the table are tried
