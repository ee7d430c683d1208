"""The touch fixture task's report parts (``tests/test_adding_a_task.py``): the pad and the held box for
the replay, and the tip's height above the pad when each failure ended."""

from __future__ import annotations

import numpy as np

from kpam2_data import se3
from reports.tasks import ReportTask, Solids, register_report_task

PAD = (0.08, 0.08, 0.01)  # m, as sim_dart's touch task builds it


@register_report_task("touch")
class TouchReport(ReportTask):
    name = "touch"
    scene_paths = ("world/p_pad/pad", "world/robot/panda_hand/p_tip/box")

    def scene(self, trial) -> dict[str, Solids]:
        side = float(trial.info.trial["instance"]["side"])
        pad = Solids("box", np.array([PAD]), se3.make_T(None, [0.0, 0.0, -PAD[2] / 2])[None], np.array([[50, 180, 80]]))
        box = Solids("box", np.array([[side, side, side]]), se3.make_T(None, [0.0, 0.0, side / 2])[None],
                     np.array([[200, 100, 50]]))
        return {"world/p_pad/pad": pad, "world/robot/panda_hand/p_tip/box": box}
