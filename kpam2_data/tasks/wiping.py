"""Whiteboard wiping (paper Sec. V-A): an eraser held in the hand wipes along the edge of a whiteboard.

Keypoints: ``p_center`` at the centre of the felt face, z along the felt normal out of the felt (so the
felt presses the board along -z of ``p_center``), x along the eraser's length; ``p_front`` at the middle
of the felt's front edge (+y of ``p_center``), same axes. The board's ``p_board_edge`` sits on the board
surface at the middle of its front edge, z along the board normal, x along the edge, y into the board.
The agent commands a wrench at ``p_center`` (the normal force) and a twist in the board plane
(``p_front`` tracking the edge). Progress is the erased fraction of the board's ink.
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
    instruction="wiping: wipe the whiteboard along its edge with the {category} eraser",
))
