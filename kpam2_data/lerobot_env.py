"""Run LeRobot offline and quietly: set before the first ``import lerobot``.

Datasets are opened from a local ``root`` and checkpoints from local folders, so nothing needs a
hub; the offline switches make any accidental hub call fail at once instead of trying the network.
torchcodec's ~60-line warning about a missing system FFmpeg (it falls back to pyav, and kpam2
datasets hold no video) and the datasets library's per-episode "Map" bars are silenced.
"""

from __future__ import annotations

import logging
import os
import warnings


def offline_quiet_lerobot() -> None:
    for key in ("HF_HUB_OFFLINE", "HF_DATASETS_OFFLINE", "HF_DATASETS_DISABLE_PROGRESS_BARS"):
        os.environ.setdefault(key, "1")
    logging.getLogger("lerobot.utils.import_utils").setLevel(logging.ERROR)
    warnings.filterwarnings("ignore", message="Cannot enable progress bars")
