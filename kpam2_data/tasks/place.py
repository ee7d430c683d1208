"""Mug placing (kPAM's task, paper Sec. IV and Fig. 4): pick a mug standing on the table, place it upright on
a coaster with its handle at the coaster's heading, release it, retreat.

Keypoints (``kpam2_data.mug`` has the shapes): ``p_bottom`` at the centre of the mug's bottom, z up its
axis, x towards the handle (the agent's keypoint); ``p_handle`` on the handle. The coaster's ``p_target``
is at the centre of its top face, z up, x the heading the handle should take: the mug is placed when
``p_bottom`` reaches ``p_target``. Progress is the true bottom's height above the coaster's top.

Ground truth per tick (``/task/truth``): the mug's true pose (``mug_x``, ``mug_y``, ``mug_z`` in m and
``mug_qx`` .. ``mug_qw``, world frame), which a replay draws once the mug is released, and
``held`` (1 while both fingers press it).
"""

from kpam2_data.tasks import TaskSpec, register_task_spec

PLACE = register_task_spec(TaskSpec(
    name="place",
    tool_keypoints=("p_bottom", "p_handle"),
    target_keypoints=("p_target",),
    # grasp_failed: the pick missed or lost the mug (paper Fig. 5a); dropped: it left the fingers before
    # the release; toppled: more than 10 degrees off upright after the release; misplaced: upright but
    # its bottom more than 1 cm from the target, or still moving; kinematic_failure: a planned motion (the
    # pick's approach, the carry) was blocked, or the 6-DoF-pose baseline's fit failed.
    reasons=("grasp_failed", "dropped", "toppled", "misplaced", "kinematic_failure", "timeout", "safety_stop",
             "joint_limit", "sim_fault"),
    progress="bottom_height",
    progress_label="bottom above the coaster (mm)",
    progress_scale=1000.0,
    action="twist",
    instruction="place: put the {category} mug upright on the coaster, handle to its heading",
    truth_names=("mug_x", "mug_y", "mug_z", "mug_qx", "mug_qy", "mug_qz", "mug_qw", "held"),
    releases=True,
))
