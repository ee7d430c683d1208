"""Peg-hole insertion (paper Sec. V-C): ``p_peg_end`` at the peg tip, ``p_hole_top`` at the centre of
the hole's opening; progress is how deep the true tip is below the true ``p_hole_top``."""

from kpam2_data.tasks import GENERIC_REASONS, TaskSpec, register_task_spec

PEG_HOLE = register_task_spec(TaskSpec(
    name="peg_hole",
    tool_keypoints=("p_peg_end",),
    target_keypoints=("p_hole_top",),
    # jammed: inside the hole, stuck short of the success depth (no deeper over its last second);
    # missed_hole: below the fixture's top surface outside the opening (beside the fixture);
    # kinematic_failure: an agent that plans its motion (the 6-DoF-pose baseline) ended it, not inserted;
    # grasp_failed: pick-then-insert only, the pick missed or lost the peg (paper Fig. 5a): no agent ran.
    reasons=("timeout", "jammed", "missed_hole", "kinematic_failure", "grasp_failed", "safety_stop", "joint_limit",
             "sim_fault"),
    progress="insertion_depth",
    progress_label="insertion depth (mm)",
    progress_scale=1000.0,
    action="twist",
    instruction="peg_hole: insert the {category} peg into its hole",
))
assert set(GENERIC_REASONS) <= set(PEG_HOLE.reasons)
