"""Touch (a test fixture: ``tests/test_adding_a_task.py``): a box held in the hand is brought down onto a
pad on the table until it touches it.

Keypoints: the tool's ``p_tip`` at the centre of the box's bottom face, z up along the hand's approach
(as ``p_peg_end``); the pad's ``p_pad`` at the centre of its top face, z up. Progress is how far the tip has
come down towards the pad's top, as a fraction of its start height.
"""

from kpam2_data.tasks import TaskSpec, register_task_spec

TOUCH = register_task_spec(TaskSpec(
    name="touch",
    tool_keypoints=("p_tip",),
    target_keypoints=("p_pad",),
    reasons=("timeout", "missed_pad", "safety_stop", "joint_limit", "sim_fault"),
    progress="descended_fraction",
    progress_label="descended (%)",
    progress_scale=100.0,
    action="twist",
    instruction="touch: bring the held box down onto the pad ({category})",
))
