"""Record loop vs bare DART stepping of the same world, in one process.

    .venv/bin/python bench/record_loop.py [--category printed] [--trials 3] [--seconds 40]

1. the full record loop (kpam2 agent at 100 Hz, sensors, tracking, virtual sensor, Pinocchio
   controller, joint servo at 1 kHz, guards, MCAP recording) for each trial;
2. bare DART stepping of the same world: the same trial replayed by setting, every step, the joint
   servo's references and forces that the record loop produced, then ``world.step()``: the same
   arm motion and contacts, with nothing but the physics and the minimal per-step interface.
Both rates count physics steps of the closed-loop phase (world building and the pick-and-place are
timed apart, as set-up per trial). Prints both step rates and their ratio (record / bare).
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
    ap.add_argument("--trials", type=int, default=3)
    ap.add_argument("--seconds", type=float, default=40.0, help="time limit per trial (sim s)")
    args = ap.parse_args()

    import sim_dart.driver as driver_module
    from kpam2_data import se3
    from recorders.mcap_recorder import McapRecorder
    from recorders.episode import TrialConfig, run_trial
    from sim_dart.catalog import load_categories
    from sim_dart.tasks.peg_hole import build_world

    instances = load_categories()[args.category]
    config = TrialConfig(category=args.category, time_limit=args.seconds)

    # Capture what the servo applies each step, to replay it bare.
    log: dict = {}
    original_apply = driver_module.JointVelocityDriver.apply

    def logging_apply(self):
        original_apply(self)
        if log.get("on"):
            log["q_ref"].append(self.q_ref.copy())
            log["forces"].append(self.forces.copy())

    record_steps = record_wall = bare_steps = bare_wall = setup_wall = 0.0
    with tempfile.TemporaryDirectory() as tmp:
        for index in range(args.trials):
            log.update(q_ref=[], forces=[], on=False)
            recorder = McapRecorder(Path(tmp) / f"bench_{index}.mcap")
            start = {}
            original_start = recorder.start

            def start_hook(meta, static_frames, pick=None, original_start=original_start):
                original_start(meta, static_frames, pick)
                start["t"] = time.perf_counter()

            recorder.start = start_hook
            driver_module.JointVelocityDriver.apply = logging_apply
            t0 = time.perf_counter()
            log["on"] = True
            result = run_trial(config, instances, 0, index, recorder)
            t1 = time.perf_counter()
            driver_module.JointVelocityDriver.apply = original_apply
            settle = config.settle_steps
            steps = len(log["q_ref"]) - settle
            record_steps += steps
            record_wall += t1 - start["t"]
            setup_wall += start["t"] - t0

            meta = recorder.meta

            T = se3.pose_from_dict
            instance = next(i for i in instances if i.instance_id == meta["instance"]["instance_id"])
            sim = build_world(instance, T(meta["hole_pose"]), T(meta["grasp_pose"]), np.array(meta["q_start"]))
            replay = driver_module.JointVelocityDriver(sim)
            joints, robot, world = replay.joints, sim.robot, sim.world
            q_refs = [q.tolist() for q in log["q_ref"]]
            forces = log["forces"]
            tb = time.perf_counter()
            for k in range(len(q_refs)):
                for joint, q in zip(joints, q_refs[k]):
                    joint.setRestPosition(0, q)
                robot.setForces(forces[k])
                world.step()
                if k == settle - 1:
                    tb = time.perf_counter()
            bare_wall += time.perf_counter() - tb
            bare_steps += len(q_refs) - settle
            print(f"trial {index}: {meta['instance']['instance_id']}, {result['duration']:.1f} s sim, "
                  f"{result['reason'] or 'success'}")
    record_rate = record_steps / record_wall
    bare_rate = bare_steps / bare_wall
    print(f"record loop : {record_rate:8.0f} steps/s  ({record_wall / args.trials:.2f} s wall per trial"
          f" + {setup_wall / args.trials:.2f} s set-up)")
    print(f"bare DART   : {bare_rate:8.0f} steps/s")
    print(f"ratio record/bare: {record_rate / bare_rate:.2f}")


if __name__ == "__main__":
    main()
