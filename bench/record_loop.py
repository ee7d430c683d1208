"""Record loop vs bare DART stepping of the same world, in one process.

    .venv/bin/python bench/record_loop.py [--category printed] [--seconds 10]

1. the full record loop (perception, kpam2 agent at 100 Hz, Pinocchio controller and servo at 1 kHz,
   sensors, MCAP recording) for one trial of ``--seconds`` sim time;
2. bare ``world.step()`` of the same world (same seed, so same instance, grasp and hole), the arm
   held by constant gravity-compensating torques, for as many steps.
Prints both step rates and their ratio (record / bare).
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--category", default="printed")
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--index", type=int, default=0)
    args = ap.parse_args()

    from recorders.mcap_recorder import McapRecorder
    from recorders.trial import TrialConfig, run_trial
    from sim_dart.objects import load_categories
    from sim_dart.world import build_world

    instances = load_categories()[args.category]
    config = TrialConfig(category=args.category, time_limit=args.seconds)
    with tempfile.TemporaryDirectory() as tmp:
        recorder = McapRecorder(Path(tmp) / "bench.mcap")
        t0 = time.perf_counter()
        result = run_trial(config, instances, 0, args.index, recorder)
        wall = time.perf_counter() - t0
    steps = int(round(result["duration"] / 1e-3))
    meta = recorder.meta
    record_rate = steps / wall

    from kpam2_data import se3

    def T(pose):
        return se3.T_from_pos_quat(np.array(pose["position"]), np.array(pose["quaternion_xyzw"]))

    instance = next(i for i in instances if i.instance_id == meta["instance"]["instance_id"])
    sim = build_world(instance, T(meta["hole_pose"]), T(meta["grasp_pose"]), np.array(meta["q_start"]))
    sim.robot.setForces(sim.robot.getGravityForces())
    t0 = time.perf_counter()
    for _ in range(steps):
        sim.world.step()
    bare_rate = steps / (time.perf_counter() - t0)
    print(f"trial: {meta['instance']['instance_id']}, {result['duration']:.1f} s sim, outcome {result['reason'] or 'success'}")
    print(f"record loop : {record_rate:8.0f} steps/s  ({wall:.2f} s wall for the trial)")
    print(f"bare DART   : {bare_rate:8.0f} steps/s")
    print(f"ratio record/bare: {record_rate / bare_rate:.2f}")


if __name__ == "__main__":
    main()
