"""Whiteboard wiping (paper Sec. V-A): an eraser held in the hand wipes along the edge of a whiteboard.

Keypoints (``kpam2_data.wiping`` has the shapes): ``p_center`` at the centre of the felt face, z along
the felt normal into the eraser, x along the eraser's length: the felt lies flat on the board when
``p_center`` has the board's rotation, and pressing gives fz > 0 on the virtual sensor, as for a peg;
``p_front`` at the middle of the felt's front edge (-y of ``p_center``), same axes. The board's
``p_board_edge`` sits on its surface at the middle of the wiped edge, x along the edge, y into the board,
z out of the surface. The agent commands a wrench at ``p_center`` (the normal force, along its z) and a
twist (``p_front`` tracking the edge, the strokes). The nominal frame is upright: at the perceived edge,
x along its heading, z against gravity (the board may be tilted). Progress is the erased fraction of
the board's ink.

Ground truth per tick (``/task/truth``): ``normal_force`` (N, the felt's contact force on the board
along the true board normal), ``front_edge_offset`` (m, the true ``p_front``'s y in the true
``p_board_edge``: positive inside the board), ``wiping`` (1 while the judged wiping phase runs),
``erased_fraction``.
"""

from kpam2_data.tasks import TaskSpec, register_task_spec

WIPING = register_task_spec(TaskSpec(
    name="wiping",
    tool_keypoints=("p_center", "p_front"),
    target_keypoints=("p_board_edge",),
    # off_edge: p_front more than the task's edge tolerance (2 cm) from the board edge while wiping;
    # lost_contact: the felt's normal force below the task's minimum (5 N) while wiping.
    reasons=("timeout", "off_edge", "lost_contact", "safety_stop", "joint_limit", "sim_fault"),
    progress="erased_fraction",
    progress_label="erased ink (%)",
    progress_scale=100.0,
    action="wrench_twist",
    instruction="wiping: wipe the whiteboard along its edge with an eraser ({category})",
    truth_names=("normal_force", "front_edge_offset", "wiping", "erased_fraction"),
    wrench_axes=(2,),
    nominal="upright",
))
