"""The on-disk format of one kpam2 trial: a ROS 2 MCAP file.

Encoding
--------
- Container: MCAP, profile ``ros2``, zstd-compressed chunks of 256 KiB (uncompressed size), message,
  chunk, metadata and attachment indexes, summary with statistics. Written with the plain ``mcap``
  Writer; readable by ``rosbags.highlevel.AnyReader`` (a bare ``.mcap``, no ``metadata.yaml``),
  ``mcap.reader.make_reader``, Foxglove and ``rerun mcap convert``.
- Messages: ROS 2 CDR (little endian), message encoding ``cdr``. Schemas: encoding ``ros2msg``, the
  text is the full .msg definition with its dependencies (``====`` / ``MSG: pkg/Type`` sections),
  generated from the rosbags ROS 2 Humble typestore (``typestore()`` here, which also holds the custom
  ``kpam2_msgs`` types below).
- Time: every time is simulation time in seconds from the start of the trial's closed loop (t = 0). A
  message at time ``t`` has ``header.stamp = t`` and MCAP ``log_time = publish_time = round(t * 1e9) +
  origin`` ns. ``origin`` is 0, except in a file that records what came before t = 0 (a pick trial's pick
  and carry, at negative ``t``): there it is ``-round(t_start * 1e9)`` for the earliest time ``t_start``, so
  that log times start at 0, and the trial metadata holds it as ``log_time_origin_ns``. Readers here give
  ``t`` back. The MCAP ``sequence`` is a per-topic counter from 0.
- Determinism: no wall-clock time is written anywhere (the header's ``library`` field is the fixed
  string ``LIBRARY``), so the same calls give a byte-identical file.
- Conventions (see ``kpam2_data.se3``): quaternions ``[x, y, z, w]``, poses ``T_a_b`` (frame b in a),
  twists ``[vx, vy, vz, wx, wy, wz]`` and wrenches ``[fx, fy, fz, tx, ty, tz]``, SI units (m, rad, s,
  N, N m).

Topics (``TOPICS``: topic -> (msgtype, default header frame_id, description))
---------------------------------------------------------------------------------
{topics}

Frames: ``world`` (simulation world), ``panda_hand`` (Franka hand), ``ft_sensor`` (wrist
force/torque sensor), ``nominal`` (the nominal frame of ``kpam2_data.nominal``: aligned with the
initial perceived ``p_hole_top``; agents see inputs and give outputs in it), and one frame
per oriented keypoint, true (``p_peg_end``, ``p_hole_top``, ...) and as perceived by the agent
(``..._perceived``). On ``/tf`` each transform's ``header.frame_id`` is the parent and
``child_frame_id`` the child; the transform is ``T_parent_child``.

Custom message types (package ``kpam2_msgs``)
---------------------------------------------
{msgdefs}

Metadata records (MCAP Metadata, every value a string)
------------------------------------------------------
- ``kpam2.trial``, written first thing (so it survives a killed writer): one key per top-level key of
  the caller's ``trial_metadata`` dict, value ``json.dumps(value, sort_keys=True)``; plus
  ``schema_version`` = ``"2"`` (``SCHEMA_VERSION``). Keys are written sorted.
- ``kpam2.outcome``, written by ``TrialWriter.finish`` at the end: the outcome dict, same encoding:
  ``success`` (bool), ``reason`` (str), the task's progress metric under its own key
  (``kpam2_data.tasks``: ``insertion_depth`` (m) for peg_hole, ``erased_fraction`` for wiping), ``duration``
  (float, s of sim time), ``detail`` (str), plus any extra keys the caller passed.

Schema versions: ``"2"`` gives ``/trial/outcome`` a ``progress_name`` and ``progress`` (the task's
metric) where ``"1"`` had ``insertion_depth``; readers take both (``KNOWN_SCHEMA_VERSIONS``).
Task topics (``TASK_TOPICS``) exist only in the files of the tasks that write them (the writer's
``extra_topics``).

File life cycle
---------------
``TrialWriter`` writes ``<path>.part``; only ``finish()`` renames it to ``<path>`` (``os.replace``).
``close()`` without ``finish()`` writes a valid MCAP footer but leaves ``<path>.part`` with no
outcome; a killed writer leaves a ``.part`` without footer, whose closed chunks are still readable
(only the open chunk is lost). ``read_trial_info`` reports status ``"success"`` / ``"failed"`` from
the ``kpam2.outcome`` record and ``"incomplete"`` when there is none (a missing outcome never means
"failed"). An imported trial nobody labelled is whole but has ``success`` null and reason ``"unlabeled"``
in its record (no ``/trial/outcome`` message): status ``"unlabeled"``, never counted as a success or failure.

Code
----
The schema (versions, message types, topics, the typestore, the metadata encoding) is
``kpam2_data.mcap_schema``, the writer ``kpam2_data.mcap_writer``, the readers ``kpam2_data.mcap_reader``;
this module is the format's one name to import them by.
"""

from __future__ import annotations

from kpam2_data.mcap_reader import (CORRUPT_DATA_ERRORS, TRIAL_SUFFIXES, TrialInfo, find_trial_files, progress_key,
                                    read_messages, read_raw_messages, read_trial_info, trial_stem)
from kpam2_data.mcap_schema import (CHUNK_SIZE, CUSTOM_MSGDEFS, JOINT_STATE, KEYPOINT_STATE, KNOWN_SCHEMA_VERSIONS, LIBRARY,
                                    OUTCOME_METADATA, PHASE, POINT_CLOUD, PROFILE, SCHEMA_VERSION, TASK_TOPICS, TF_MESSAGE,
                                    TOPICS, TRIAL_METADATA, TRIAL_OUTCOME, TWIST_STAMPED, UNLABELED, WRENCH_STAMPED, TrialFileError,
                                    part_path, typestore)
from kpam2_data.mcap_writer import TrialWriter

__all__ = [
    "TOPICS", "SCHEMA_VERSION", "TASK_TOPICS", "KNOWN_SCHEMA_VERSIONS", "progress_key", "TrialWriter", "TrialFileError",
    "TrialInfo", "TRIAL_SUFFIXES", "trial_stem", "find_trial_files", "read_trial_info", "read_messages", "typestore",
    "read_raw_messages", "part_path", "CORRUPT_DATA_ERRORS", "CHUNK_SIZE", "CUSTOM_MSGDEFS", "LIBRARY", "PROFILE",
    "TRIAL_METADATA", "OUTCOME_METADATA", "JOINT_STATE", "WRENCH_STAMPED", "TWIST_STAMPED", "TF_MESSAGE", "POINT_CLOUD",
    "KEYPOINT_STATE", "PHASE", "TRIAL_OUTCOME", "UNLABELED",
]
