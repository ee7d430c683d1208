"""One peg-hole trial: simulator, perception, agent and joint-space controller wired together.

Timeline of a trial (sim clock, seconds):
- setup: draw instance, grasp pose, hole pose, detection errors and sensor biases from the trial's one
  generator; one noisy detection of ``p_peg_end`` (arm at home) and ``p_hole_top``; the peg keypoint
  is expressed in the hand frame; the kinematic pick-and-place (``T_action``) puts the perceived peg
  ``start_height`` above the perceived hole, aligned with it.
- t = 0: the closed-loop policy starts. Every physics step (1 kHz) the joint-space controller maps
  the current keypoint twist to joint velocities (eq. 2); every ``1/agent.rate_hz`` the sensors are
  read, the tracked keypoints and the virtual-sensor wrench go to the agent in the nominal frame, its
  twist comes back, the guards are checked and everything is recorded.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import Callable

import numpy as np

from kpam2_data import se3
from kpam2_data.fixture import inside_opening
from kpam2_data.keypoints import OrientedKeypoint
from kpam2_data.nominal import NominalFrame
from kpam2_data.robot import ARM_JOINTS, FINGER_REACH, FINGER_SPHERE_OFFSET, Q_HOME, TCP_OFFSET
from kpam2_data.wrench import estimate_wrench_from_joint_torques, wrench_at_keypoint
from kpam2_data.state import KeypointObservation
from policies.agents import make_agent
from policies.controller import JointSpaceController
from sim_dart.driver import JointVelocityDriver
from sim_dart.objects import Instance
from sim_dart.perception import PerceptionConfig, detect
from sim_dart.sensors import SensorNoise, Sensors
from sim_dart.world import build_world

TASKS = ("peg_hole",)


@dataclass(frozen=True)
class TrialConfig:
    task: str = "peg_hole"
    category: str = "printed"
    agent: str = "kpam2"
    agent_options: dict = field(default_factory=dict)
    perception: PerceptionConfig = PerceptionConfig()
    sensor_noise: SensorNoise = SensorNoise()
    split: str | None = None  # draw only instances of this split ("train" / "heldout"), or any
    time_limit: float = 40.0  # s of sim time
    force_limit: float = 60.0  # N on the tared wrist force, every reading (no filter), as a runner's guard sees it
    joint_limit_margin: float = 0.01  # rad
    success_depth_fraction: float = 0.8  # success: the peg tip this fraction of the hole depth inside
    start_height: float = 0.03  # m: pick-and-place target of the perceived peg above the perceived hole
    # The joint servo runs every physics step; eq. (2) is re-solved with a fresh Jacobian every
    # ``relinearize_every`` steps (the Jacobian moves by < 1e-3 in 10 ms): Python per step is the cost.
    relinearize_every: int = 10
    settle_steps: int = 300  # physics steps holding still before t = 0; the F/T is tared over the second half
    hole_x: tuple = (0.45, 0.60)
    hole_y: tuple = (-0.15, 0.15)
    hole_yaw_deg: tuple = (-45.0, 45.0)
    grasp_lateral: float = 0.002  # m, max offset of the peg axis from the hand axis
    grasp_yaw_deg: float = 60.0  # max rotation of the peg about its axis in the hand
    grasp_tilt_deg: float = 3.0  # max tilt of the peg axis against the hand axis
    # How far the peg sticks out of the fingers: enough that fully inserted the fingers stay
    # grasp_finger_clearance above the fixture, and tilted by grasp_tilt_room_deg about its tip they still
    # clear the surface the tip touches (the collision fingers reach FINGER_REACH past the TCP); the
    # rest, at least grasp_min_held, is in the hand.
    grasp_finger_clearance: float = 0.005  # m
    grasp_tilt_room_deg: float = 10.0
    grasp_min_held: float = 0.012  # m

    def as_metadata(self) -> dict:
        d = asdict(self)
        d["perception"] = self.perception.as_metadata()
        return d


@dataclass
class TrialSetup:
    """Everything a trial draws before t = 0 (all of it goes into the file's metadata)."""

    instance: Instance
    T_world_hole: np.ndarray
    T_hand_peg: np.ndarray
    T_hand_peg_perceived: np.ndarray
    hole_perceived: OrientedKeypoint
    peg_detected: OrientedKeypoint | None
    q_start: np.ndarray

    def as_metadata(self) -> dict:
        def pose(T):
            p, q = se3.T_to_pos_quat(T)
            return {"position": p.tolist(), "quaternion_xyzw": q.tolist()}

        hole_err = self.hole_perceived.position - self.T_world_hole[:3, 3]
        meta = {
            "instance": self.instance.as_metadata(),
            "hole_pose": pose(self.T_world_hole),
            "hole_pose_perceived": pose(self.hole_perceived.T),
            "grasp_pose": pose(self.T_hand_peg),
            "grasp_pose_perceived": pose(self.T_hand_peg_perceived),
            "hole_detection_error_m": float(np.linalg.norm(hole_err)),
            "q_start": self.q_start.tolist(),
        }
        grasp_err = self.T_hand_peg_perceived[:3, 3] - self.T_hand_peg[:3, 3]
        meta["peg_detection_error_m"] = float(np.linalg.norm(grasp_err))
        return meta


class Recorder:
    """What the trial loop tells whoever records it. The base class records nothing."""

    def start(self, trial_meta: dict, static_frames: list[tuple[str, str, np.ndarray]]) -> None:
        """Called once before t = 0 with the metadata and the frames that never move
        (parent, child, T_parent_child)."""

    def agent_tick(self, tick: dict) -> None: ...

    def finish(self, outcome: dict) -> None: ...


def draw_setup(config: TrialConfig, instances: list[Instance], rng: np.random.Generator,
               controller_for: Callable[[np.ndarray, float, np.ndarray], JointSpaceController]):
    pool = [i for i in instances if config.split is None or i.split == config.split]
    if not pool:
        raise ValueError(f"category '{config.category}' has no '{config.split}' instances")
    instance = pool[int(rng.integers(len(pool)))]
    g = instance.geometry
    hole_xy = [rng.uniform(*config.hole_x), rng.uniform(*config.hole_y)]
    hole_yaw = np.deg2rad(rng.uniform(*config.hole_yaw_deg))
    T_world_hole = se3.make_T(se3.rot_z(hole_yaw), [hole_xy[0], hole_xy[1], g["depth"]])

    # Grasp: the peg axis (its z, pointing from the tip into the peg) against the hand's approach axis.
    room = np.deg2rad(config.grasp_tilt_room_deg)
    shortest = max(g["depth"] + FINGER_REACH + config.grasp_finger_clearance,
                   (FINGER_REACH + FINGER_SPHERE_OFFSET * np.sin(room) + config.grasp_finger_clearance) / np.cos(room))
    stick_out = rng.uniform(shortest, max(shortest + 0.001, g["peg_length"] - config.grasp_min_held))
    R_grasp = (np.diag([1.0, -1.0, -1.0]) @ se3.rot_z(np.deg2rad(rng.uniform(-1, 1) * config.grasp_yaw_deg))
               @ se3.random_rotation_of_angle(rng, np.deg2rad(rng.uniform(0, config.grasp_tilt_deg))))
    lateral = np.append(rng.uniform(-1, 1, 2) * config.grasp_lateral, 0.0)
    T_hand_peg = se3.make_T(R_grasp, lateral + [0.0, 0.0, TCP_OFFSET + stick_out])

    # Perception: one detection of each keypoint (the peg with the arm at home).
    q_home = np.array(Q_HOME)
    probe = controller_for(np.eye(4), 0.0, np.eye(4))
    probe.update(q_home)
    T_world_hand_home = probe.hand_in_world()
    hole_true = OrientedKeypoint.from_T("p_hole_top", T_world_hole)
    hole_perceived = detect(hole_true, config.perception, rng)
    if instance.perceive_peg:
        peg_true = OrientedKeypoint.from_T("p_peg_end", T_world_hand_home @ T_hand_peg)
        peg_detected = detect(peg_true, config.perception, rng)
        T_hand_peg_perceived = se3.T_inv(T_world_hand_home) @ peg_detected.T
    else:  # pre-fixed in the hand with a known pose (USB)
        peg_detected = None
        T_hand_peg_perceived = T_hand_peg.copy()
    return instance, T_world_hole, T_hand_peg, T_hand_peg_perceived, hole_perceived, peg_detected


def pick_and_place(controller: JointSpaceController, hole_perceived: OrientedKeypoint, start_height: float):
    """kPAM pick-and-place (paper Sec. IV): T_action brings the perceived peg keypoint to its target,
    here ``start_height`` above the perceived hole, axes aligned. Returns the arm configuration."""
    T_target = hole_perceived.T @ se3.make_T(None, [0.0, 0.0, start_height])
    q, ok = controller.ik(np.array(Q_HOME), T_target)
    if not ok:
        raise ValueError("pick-and-place: no IK solution for the start pose")
    return q


def run_trial(config: TrialConfig, instances: list[Instance], seed: int, index: int,
              recorder: Recorder | None = None) -> dict:
    recorder = recorder or Recorder()
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), int(index)]))

    def controller_for(T_hand_kp, mass, T_hand_com):
        return JointSpaceController(T_hand_kp, payload_mass=mass, T_hand_payload_com=T_hand_com)

    instance, T_world_hole, T_hand_peg, T_hand_peg_perceived, hole_perceived, peg_detected = draw_setup(
        config, instances, rng, controller_for)
    g = instance.geometry
    agent = make_agent(config.agent, config.agent_options)

    # The controller knows the perceived keypoint in the hand and the tool's mass (a configured payload).
    volume = (np.pi * (g["peg_d"] / 2) ** 2 if g["shape"] == "round" else g["peg_x"] * g["peg_y"]) * g["peg_length"]
    peg_mass = instance.density * volume
    controller = controller_for(T_hand_peg_perceived, peg_mass,
                                T_hand_peg_perceived @ se3.make_T(None, [0.0, 0.0, g["peg_length"] / 2]))
    q_start = pick_and_place(controller, hole_perceived, config.start_height)
    setup = TrialSetup(instance, T_world_hole, T_hand_peg, T_hand_peg_perceived, hole_perceived, peg_detected, q_start)

    sim = build_world(instance, T_world_hole, T_hand_peg, q_start)
    driver = JointVelocityDriver(sim)
    sensors = Sensors(sim, config.sensor_noise, rng)
    nominal = NominalFrame.aligned_with(hole_perceived)
    hole_nominal = nominal.keypoint_to_nominal(hole_perceived)
    T_sensor_kp = T_hand_peg_perceived  # the F/T sensor frame is the hand frame

    trial_meta = {
        "task": config.task, "category": config.category, "seed": int(seed), "index": int(index),
        "agent": config.agent, "agent_config": agent.config_dict(), "config": config.as_metadata(),
        "success_depth_m": config.success_depth_fraction * g["depth"], **setup.as_metadata(),
    }
    recorder.start(trial_meta, [
        ("world", "nominal", nominal.T_world_nominal),
        ("world", "p_hole_top", T_world_hole),
        ("world", "p_hole_top_perceived", hole_perceived.T),
        ("panda_hand", "p_peg_end", T_hand_peg),
        ("panda_hand", "p_peg_end_perceived", T_hand_peg_perceived),
    ])

    # Let the arm settle in its servo after the pick-and-place, then tare the wrist sensor before
    # contact, as a real runner does: removes its bias and the tool weight.
    readings = []
    for step in range(config.settle_steps):
        driver.apply()
        sim.step()
        if step >= config.settle_steps // 2:
            readings.append(sensors.read(driver.tau_cmd).wrench_wrist)
    tare = np.mean(readings, axis=0)
    t0 = sim.time

    every = max(1, int(round(1.0 / (agent.rate_hz * sim.world.getTimeStep()))))
    n_steps = int(round(config.time_limit / sim.world.getTimeStep()))
    twist_world = np.zeros(6)
    outcome = None
    depth_needed = config.success_depth_fraction * g["depth"]
    # Below the top surface and outside the opening (deeper than a chamfer) means beside the fixture.
    below_top_limit = g.get("chamfer", 0.0) + 0.001
    q_lo, q_hi = controller.q_lower + config.joint_limit_margin, controller.q_upper - config.joint_limit_margin
    T_hole_world = se3.T_inv(T_world_hole)
    depth = 0.0
    phase = ""
    for step in range(n_steps + 1):
        t = sim.time - t0
        if step % every == 0:
            reading = sensors.read(driver.tau_cmd)
            if not (np.all(np.isfinite(reading.q)) and np.all(np.isfinite(reading.wrench_wrist))):
                outcome = ("sim_fault", "NaN in the simulated state")
                break
            controller.update(reading.q)
            T_world_kp = controller.keypoint_in_world()
            peg_tracked = OrientedKeypoint.from_T("p_peg_end", T_world_kp)
            w_kp = wrench_at_keypoint(T_sensor_kp, reading.wrench_wrist - tare)
            w_nominal = nominal.vector6_to_nominal(se3.rotate_6(T_world_kp[:3, :3], w_kp))
            obs = KeypointObservation(t, nominal.keypoint_to_nominal(peg_tracked), hole_nominal, w_nominal)
            if step == 0:
                agent.reset(obs)
            out = agent.act(obs)
            if not np.all(np.isfinite(out.twist)):
                outcome = ("sim_fault", "agent returned a non-finite twist")
                break
            twist_world = nominal.vector6_to_world(out.twist)

            T_world_peg_true = sim.peg_end_in_world()
            tip_in_hole = T_hole_world @ T_world_peg_true[:, 3]
            depth = float(-tip_in_hole[2])
            in_opening = inside_opening(g, tip_in_hole)
            J = controller.keypoint_jacobian()
            recorder.agent_tick({
                "t": t, "reading": reading, "obs": obs, "action": out, "wrench_keypoint": w_nominal,
                "wrench_estimate": estimate_wrench_from_joint_torques(J, reading.tau_ext),
                "T_world_hand": sim.hand_in_world(), "T_world_peg_true": T_world_peg_true, "insertion_depth": depth,
            })
            phase = out.phase
            # The guard acts on each F/T reading, as a real runner's does: a low-pass of 35 ms let
            # one-tick contact peaks of 100-170 N through.
            force = float(np.linalg.norm(reading.wrench_wrist[:3] - tare[:3]))
            if depth >= depth_needed and in_opening:
                outcome = ("success", f"inserted {depth * 1000:.1f} mm")
                break
            if depth > below_top_limit and not in_opening:
                off = np.hypot(tip_in_hole[0], tip_in_hole[1])
                outcome = ("missed_hole", f"peg tip {depth * 1000:.1f} mm below the fixture top, {off * 1000:.0f} mm off the hole axis")
                break
            if force > config.force_limit:
                outcome = ("safety_stop", f"contact force {force:.0f} N over the {config.force_limit:.0f} N guard")
                break
            if np.any(reading.q < q_lo) or np.any(reading.q > q_hi):
                j = int(np.argmax(np.maximum(q_lo - reading.q, reading.q - q_hi)))
                outcome = ("joint_limit", f"{ARM_JOINTS[j]} at its limit")
                break
            if out.done:
                break
        if step % config.relinearize_every == 0:
            controller.update(sensors.joint_positions())
            driver.command(controller.twist_to_joint_velocity(controller.keypoint_jacobian(), twist_world))
        driver.apply()
        try:
            sim.step()
        except Exception as err:  # DART raises on a broken state; the batch goes on
            outcome = ("sim_fault", f"DART step failed: {err}")
            break
    duration = sim.time - t0
    if outcome is None:
        outcome = ("jammed", f"stuck {depth * 1000:.1f} mm deep") if depth > 0.002 else ("timeout", f"{config.time_limit:.0f} s passed")
    reason, detail = outcome
    result = {"success": reason == "success", "reason": "" if reason == "success" else reason,
              "insertion_depth": depth, "duration": duration, "detail": detail, "phase": phase,
              "instance_id": instance.instance_id}
    recorder.finish(result)
    return result
