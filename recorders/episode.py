"""One trial of any task: simulator, perception, agent and joint-space controller wired together.

Timeline of a trial (sim clock, seconds):
- setup: the simulated task (``sim_dart.tasks``) draws instance, grasp, target pose, detection errors
  from the trial's one generator and perceives its keypoints once; then the sensors draw their biases.
  The kinematic pick-and-place (``T_action``) puts the perceived agent keypoint where the task says.
- settle: the arm holds still in its servo; the wrist F/T is tared over the second half (bias and
  tool weight), as a real runner does before contact.
- t = 0: the closed-loop policy starts. Every physics step (1 kHz) the joint-space controller maps
  the current keypoint action to the arm (eq. 2); every ``1/agent.rate_hz`` the sensors are read, the
  tracked keypoints and the virtual-sensor wrench go to the agent in the nominal frame, its action
  comes back, the task judges the true geometry, the generic guards are checked and everything is
  recorded. An agent that fits templates to a point cloud (``needs_cloud``) gets the task's depth-camera
  capture of t = 0 with its first observation; the capture draws its noise from the trial's generator.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field, replace
from functools import cached_property

import numpy as np

from kpam2_data import se3
from kpam2_data.keypoints import OrientedKeypoint
from kpam2_data.nominal import NOMINAL_FRAME, NominalFrame
from kpam2_data.robot import ARM_JOINTS, Q_HOME
from kpam2_data.small_linalg import norm
from kpam2_data.state import KeypointObservation
from kpam2_data.tasks import task_names
from kpam2_data.wrench import estimate_wrench_from_joint_torques
from policies.agents import make_agent
from policies.controller import JointSpaceController
from recorders.actuation import make_actuation
from recorders.corrective import PerturbConfig, TwistPerturbation
from recorders.pick import PickLog, ReleaseAndRetreat
from recorders.recorder import Recorder
from recorders.starts import StartFailure, start_for
from sim_dart.objects import Instance
from sim_dart.perception import PerceptionConfig
from sim_dart.sensors import SensorNoise, Sensors
from sim_dart.tasks import Setup, SimTask, make_sim_task, sim_task_names


def runnable_tasks() -> tuple[str, ...]:
    """The tasks with a spec and a simulation, as registered now (a task module imported later counts)."""
    return tuple(t for t in task_names() if t in sim_task_names())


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
    # The joint servo runs every physics step; eq. (2) is re-solved with a fresh Jacobian every
    # ``relinearize_every`` steps (the Jacobian moves by < 1e-3 in 10 ms): Python per step is the cost.
    relinearize_every: int = 10
    settle_steps: int = 300  # physics steps holding still before t = 0; the F/T is tared over the second half
    # The agents' virtual sensor (and the force guard's): the wrist F/T moved to the keypoint, or eq. (1) on
    # the external joint torques (paper Sec. III-C, for arms with joint torque sensors), each tared.
    sensor: str = "wrist_ft"
    task_config: object = None  # the simulated task's config dataclass (None: its defaults)
    # Corrective data (``recorders.corrective``): the executed twist perturbed, the logged one clean; and an
    # agent run in shadow of the driver, its command logged as the label of what the driver saw.
    perturb: PerturbConfig | None = None
    shadow: str | None = None
    shadow_options: dict = field(default_factory=dict)

    def as_metadata(self) -> dict:
        """Flat: the generic fields and the task config's side by side (the corrective ones only where set)."""
        d = asdict(self)
        d.pop("task_config")
        for key in ("perturb", "shadow", "shadow_options"):
            if not d[key]:
                d.pop(key)
        if d["sensor"] == "wrist_ft":  # the default, as in every file before the option: not written
            d.pop("sensor")
        if self.perturb is not None:
            d["perturb"] = self.perturb.as_metadata()
        d["perception"] = self.perception.as_metadata()
        task_config = self.task_config if self.task_config is not None else make_sim_task(self.task).config
        d.update(asdict(task_config))
        return d


def hand_at_home() -> np.ndarray:
    """T_world_hand with the arm at ``Q_HOME``, from Pinocchio (where the camera sees the grasped tool)."""
    probe = JointSpaceController(np.eye(4), payload_mass=0.0, T_hand_payload_com=np.eye(4))
    probe.update(np.array(Q_HOME))
    return probe.hand_in_world()


def check_reachable(config: TrialConfig, instances: list[Instance], draws: int = 8, seed: int = 0) -> None:
    """Refuse a task config whose start poses (and grasps, for a pick) the arm cannot reach: ``draws`` setups
    from the task's own sampler (a generator of their own, not a trial's), each solved by the pick-and-place's
    IK. Raises ``ValueError`` with one line naming the first unreachable pose."""
    task = make_sim_task(config.task, config.task_config, config.perception)
    rng = np.random.default_rng(seed)
    home = hand_at_home()
    for _ in range(draws):
        setup = task.sample(rng, instances, config.split, home, config.category)
        start_for(setup).check_reachable(task, setup, config.task, home)


@dataclass
class Episode:
    """A trial after its start: everything the loop works with, the arm at the start pose."""

    task: SimTask
    setup: Setup
    agent: object
    controller: JointSpaceController
    scene: object
    actuation: object  # recorders.actuation: VelocityActuation or TorqueActuation
    sensors: Sensors
    nominal: NominalFrame
    targets_nominal: dict[str, OrientedKeypoint]
    table_cloud: np.ndarray | None = None  # world: the camera's capture before the pick, for agents that fit poses
    pick_log: PickLog | None = None  # the pick and the carry, sampled (tasks that pick their object up)
    shadow: object = None  # an agent given every observation, its command logged, never executed
    perturbation: TwistPerturbation | None = None  # the executed twist's perturbation
    sensor: str = "wrist_ft"  # TrialConfig.sensor: what the virtual sensor is computed from

    def observe(self, t: float, reading, tare: Tare) -> KeypointObservation:
        """Tool keypoints tracked through the kinematics, targets as perceived, and the virtual sensor
        at the agent keypoint, all in the nominal frame."""
        spec, nominal = self.task.spec, self.nominal
        T_world_kp = self.controller.keypoint_in_world()
        T_world_hand = self.controller.hand_in_world()
        tools, T_nominal_world = {}, nominal.T_nominal_world
        for name in spec.tool_keypoints:  # nominal.keypoint_to_nominal of each, without a keypoint in between
            T = T_world_kp if name == spec.agent_keypoint else T_world_hand @ self.setup.tool_perceived[name]
            tools[name] = OrientedKeypoint.from_T(name, T_nominal_world @ T, NOMINAL_FRAME)
        return KeypointObservation(t, {**tools, **self.targets_nominal}, self.virtual_sensor(reading, tare, T_world_kp))

    def virtual_sensor(self, reading, tare: Tare, T_world_kp: np.ndarray) -> np.ndarray:
        """The wrench at the agent keypoint, nominal axes: the tared wrist F/T moved there (its frame is the
        hand's), or eq. (1) on the tared external joint torques."""
        if self.sensor == "joint_torque":
            w_world = estimate_wrench_from_joint_torques(self.controller.keypoint_jacobian(), reading.tau_ext - tare.tau_ext)
            return self.nominal.vector6_to_nominal(w_world)
        # wrench_at_keypoint, its fixed transform taken once (T_keypoint_sensor)
        w_kp = se3.transform_wrench(self.T_keypoint_sensor, reading.wrench_wrist - tare.wrist)
        return self.nominal.vector6_to_nominal(se3.rotate_6(T_world_kp[:3, :3], w_kp))

    @cached_property
    def T_keypoint_sensor(self) -> np.ndarray:
        """The wrist F/T (hand) frame in the agent keypoint's, as perceived: what moves the wrench there."""
        return se3.T_inv(self.setup.tool_perceived[self.task.spec.agent_keypoint])

    def fitted_in_world(self, fitted: dict[str, np.ndarray]) -> list[tuple[str, str, np.ndarray]]:
        """An agent's own estimates of the keypoints (nominal frame) as ``<keypoint>_fitted`` static frames:
        a tool keypoint in the hand (where the hand is now), a target in the world."""
        T_world_hand = self.controller.hand_in_world()
        frames = []
        for name, T in fitted.items():
            T_world = self.nominal.T_world_nominal @ T
            if name in self.task.spec.tool_keypoints:
                frames.append(("panda_hand", f"{name}_fitted", se3.T_inv(T_world_hand) @ T_world))
            else:
                frames.append(("world", f"{name}_fitted", T_world))
        return frames


@dataclass
class NotStarted:
    """A trial whose start failed (``recorders.starts.StartFailure``): no closed loop runs."""

    task: SimTask
    setup: Setup
    agent: object
    failure: StartFailure
    shadow: object = None

    @property
    def scene(self):
        return self.failure.scene

    @property
    def table_cloud(self):
        return self.failure.table_cloud

    @property
    def pick_log(self):
        return self.failure.pick_log


def set_up(config: TrialConfig, instances: list[Instance], rng: np.random.Generator) -> Episode | NotStarted:
    """Everything before t = 0, from the trial's generator: the task's draws, the start its setup asks for
    (``recorders.starts``: in the hand, or picked from the table), then the sensors' biases."""
    task = make_sim_task(config.task, config.task_config, config.perception)
    setup = task.sample(rng, instances, config.split, hand_at_home(), config.category)
    agent = make_agent(config.agent, config.agent_options, config.task, config.category)
    started = start_for(setup).run(task, setup, agent, config, rng)
    if isinstance(started, StartFailure):
        return NotStarted(task, setup, agent, started)
    sensors = Sensors(started.scene, config.sensor_noise, rng)
    actuation = make_actuation(agent.actuation or task.spec.action, started.scene, started.controller, sensors,
                               config.relinearize_every, setup.q_start)
    nominal = NominalFrame.for_task(setup.targets_perceived[task.spec.target_keypoints[0]], task.spec.nominal)
    targets = {n: nominal.keypoint_to_nominal(kp) for n, kp in setup.targets_perceived.items()}
    return Episode(task, setup, agent, started.controller, started.scene, actuation, sensors, nominal, targets,
                   table_cloud=started.table_cloud, pick_log=started.pick_log, sensor=config.sensor)


@dataclass(frozen=True)
class Tare:
    """The force readings averaged while the arm holds still before contact, subtracted from every reading
    after: the sensors' biases and the tool's weight."""

    wrist: np.ndarray  # the wrist F/T's wrench (sensor frame)
    tau_ext: np.ndarray  # the external joint torques


def settle_and_tare(ep: Episode, steps: int) -> Tare:
    """Let the arm settle in its servo after the pick-and-place, then tare the force sensors before
    contact, as a real runner does: removes their bias and the tool weight."""
    readings = []
    for step in range(steps):
        ep.actuation.hold()
        ep.scene.step()
        if step >= steps // 2:
            readings.append(ep.sensors.read(ep.actuation.tau_cmd))
    return Tare(np.mean([r.wrench_wrist for r in readings], axis=0), np.mean([r.tau_ext for r in readings], axis=0))


def guard(config: TrialConfig, reading, force: float, q_lo: np.ndarray, q_hi: np.ndarray) -> tuple[str, str] | None:
    """The runner's guards on one reading, whatever the task: ``force`` (N) is the reading's contact force
    as the trial's sensor gives it (``contact_force``)."""
    # The guard acts on each reading, as a real runner's does: a low-pass of 35 ms let one-tick contact
    # peaks of 100-170 N through.
    if force > config.force_limit:
        return "safety_stop", f"contact force {force:.0f} N over the {config.force_limit:.0f} N guard"
    if (reading.q < q_lo).any() or (reading.q > q_hi).any():
        j = int(np.argmax(np.maximum(q_lo - reading.q, reading.q - q_hi)))
        return "joint_limit", f"{ARM_JOINTS[j]} at its limit"
    return None


def start_agent(ep: Episode, obs: KeypointObservation, recorder: Recorder, rng: np.random.Generator) -> KeypointObservation:
    """Reset the agent with its first observation and return that observation. An agent that fits templates
    gets the depth camera's capture with it (recorded), and the keypoints it fitted are recorded."""
    if ep.agent.needs_cloud:
        cloud = ep.task.capture_cloud(ep.scene, ep.setup, rng)
        recorder.point_cloud(obs.t, cloud)
        obs = replace(obs, cloud=se3.transform_points(ep.nominal.T_nominal_world, cloud))
    ep.agent.reset(obs)
    if ep.shadow is not None:
        ep.shadow.reset(obs)
    fitted = ep.agent.fitted_frames()
    if fitted is not None:
        recorder.static_frames(obs.t, ep.fitted_in_world(fitted))
    return obs


def run_trial(config: TrialConfig, instances: list[Instance], seed: int, index: int,
              recorder: Recorder | None = None) -> dict:
    recorder = recorder or Recorder()
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), int(index)]))
    ep = set_up(config, instances, rng)
    ep.shadow = make_shadow(config, ep.agent)
    trial_meta = _trial_metadata(config, ep, seed, index)
    if isinstance(ep, NotStarted):
        return _end_before_start(ep, trial_meta, recorder)
    if config.perturb is not None:
        ep.perturbation = TwistPerturbation(config.perturb, rng)
    scene = ep.scene
    # The pick's samples end where the carry did: settle_steps before t = 0.
    pick = _pick_samples(ep, config.settle_steps * scene.world.getTimeStep())
    recorder.start(trial_meta, [("world", "nominal", ep.nominal.T_world_nominal), *ep.setup.static_frames()], pick)
    if ep.table_cloud is not None:
        recorder.point_cloud(0.0, ep.table_cloud)

    tare = settle_and_tare(ep, config.settle_steps)
    t0 = scene.time
    every = max(1, int(round(1.0 / (ep.agent.rate_hz * scene.world.getTimeStep()))))
    n_steps = int(round(config.time_limit / scene.world.getTimeStep()))
    outcome, last, phase, done = None, None, "", False
    q_limits = (ep.controller.q_lower + config.joint_limit_margin, ep.controller.q_upper - config.joint_limit_margin)
    actor = ep.agent
    for step in range(n_steps + 1):
        if step % every == 0:
            obs, out, evaluation, outcome = _agent_tick(ep, actor, config, scene.time - t0, tare, q_limits,
                                                        step == 0, recorder, rng)
            if out is None:  # a fault before the agent's output counted
                break
            last, phase = evaluation, out.phase
            if outcome is not None:
                break
            if out.done:
                if ep.task.releases and actor is ep.agent:  # the runner lets go, retreats and waits
                    ep.task.release(scene, ep.setup)
                    actor = ReleaseAndRetreat(obs.t)
                else:
                    done = True
                    break
        ep.actuation.step(step)
        try:
            scene.step()
        except Exception as err:  # DART raises on a broken state; the batch goes on
            outcome = ("sim_fault", f"DART step failed: {err}")
            break
    reason, detail = outcome or ep.task.end(ep.setup, last, done, config.time_limit)
    result = _result(ep, reason, detail, last.progress if last is not None else 0.0, scene.time - t0, phase)
    recorder.finish(result)
    return result


def _trial_metadata(config: TrialConfig, ep: Episode, seed: int, index: int) -> dict:
    meta = {"task": config.task, "category": config.category, "seed": int(seed), "index": int(index),
            "agent": config.agent, "agent_config": ep.agent.config_dict(), "config": config.as_metadata(),
            **ep.setup.metadata(), "q_start": None if ep.setup.q_start is None else ep.setup.q_start.tolist()}
    if ep.setup.look is not None:
        meta["look"] = ep.setup.look
    if ep.shadow is not None:
        meta["shadow"] = {"agent": config.shadow, "config": ep.shadow.config_dict()}
    if config.perturb is not None:
        meta["perturbed"] = True
    if ep.agent.needs_cloud or ep.table_cloud is not None:
        meta["point_cloud"] = True
    if ep.scene is not None and ep.scene.gripper is not None:  # the fingers are servoed all trial: recorded
        meta["gripper"] = True
    return meta


def _agent_tick(ep: Episode, actor, config: TrialConfig, t: float, tare, q_limits, first: bool, recorder: Recorder,
                rng: np.random.Generator):
    """One agent tick at trial time ``t``: read the sensors, observe, act, command, judge, record, guard.
    Returns ``(obs, out, evaluation, outcome)``; ``out`` is None when the state or the action was not finite
    (``outcome`` then says which), ``outcome`` is None while the trial goes on."""
    scene, controller = ep.scene, ep.controller
    reading = ep.sensors.read(ep.actuation.tau_cmd)
    if not (np.isfinite(reading.q).all() and np.isfinite(reading.wrench_wrist).all()):
        return None, None, None, ("sim_fault", "NaN in the simulated state")
    controller.update(reading.q)
    obs = ep.observe(t, reading, tare)
    if first:
        obs = start_agent(ep, obs, recorder, rng)
    out = actor.act(obs)
    if not np.isfinite(out.action_vector()).all():
        return obs, None, None, ("sim_fault", "agent returned a non-finite action")
    driving = actor is ep.agent  # not the runner's own release and retreat
    shadow = ep.shadow.act(obs) if ep.shadow is not None and driving else None
    executed = ep.perturbation(obs.t, out, shadow) if ep.perturbation is not None and driving else out
    ep.actuation.command(executed, ep.nominal, ep.task.spec)
    evaluation = ep.task.evaluate(scene, ep.setup)
    recorder.agent_tick({
        "t": obs.t, "reading": reading, "obs": obs, "action": out, "wrench_keypoint": obs.wrench,
        "executed": executed if ep.perturbation is not None else None, "shadow": shadow,
        "wrench_estimate": estimate_wrench_from_joint_torques(controller.keypoint_jacobian(), reading.tau_ext),
        "T_world_hand": scene.hand_in_world(), "truth": evaluation.truth,
        "fingers": scene.gripper.positions() if scene.gripper is not None else None,
    })
    force = (float(norm(obs.wrench[:3])) if ep.sensor == "joint_torque"
             else float(norm(reading.wrench_wrist[:3] - tare.wrist[:3])))
    return obs, out, evaluation, evaluation.outcome or guard(config, reading, force, *q_limits)


def make_shadow(config: TrialConfig, driver):
    """The shadow agent (``config.shadow``), ticking at the driver's rate: it sees the observations the
    driver sees, when the driver sees them. A shadow whose rate is its own (a learned agent's, its dataset's
    fps) must tick at the driver's: ``shadow_rate_error`` says so before a trial runs. A shadow that can follow
    what the robot does instead of what it commanded (kpam2 peg-hole's ``follow``) does, unless told not to."""
    if not config.shadow:
        return None
    options = dict(config.shadow_options)
    probe = make_agent(config.shadow, options, config.task, config.category)
    defaults = {"rate_hz": float(driver.rate_hz), "follow": True}
    missing = {k: v for k, v in defaults.items() if hasattr(probe.config, k) and k not in options}
    return make_agent(config.shadow, {**options, **missing}, config.task, config.category) if missing else probe


def shadow_rate_error(driver, shadow) -> str | None:
    """Why ``shadow`` cannot run in shadow of ``driver`` (None: it can): it ticks at a rate of its own."""
    if hasattr(shadow.config, "rate_hz") or abs(float(shadow.rate_hz) - float(driver.rate_hz)) < 1e-9:
        return None
    return (f"--shadow ticks at {shadow.rate_hz:g} Hz (its own rate), the driving agent at {driver.rate_hz:g} Hz: "
            f"set --agent-option rate_hz={shadow.rate_hz:g}")


def _pick_samples(ep: Episode, t_end: float) -> tuple[np.ndarray, list] | None:
    """What the pick log holds, on the trial clock: its last step ``t_end`` before t = 0."""
    if ep.pick_log is None or not ep.pick_log.samples:
        return None
    return ep.pick_log.times(t_end), ep.pick_log.samples


def _result(ep: Episode, reason: str, detail: str, progress: float, duration: float, phase: str) -> dict:
    return {"success": reason == "success", "reason": "" if reason == "success" else reason,
            ep.task.spec.progress: progress, "duration": duration, "detail": detail, "phase": phase,
            "instance_id": ep.setup.instance.instance_id}


def _end_before_start(ep: NotStarted, trial_meta: dict, recorder: Recorder) -> dict:
    """A trial whose start failed: its file holds the setup and the outcome, and no tick."""
    failure = ep.failure
    nominal = NominalFrame.for_task(ep.setup.targets_perceived[ep.task.spec.target_keypoints[0]], ep.task.spec.nominal)
    recorder.start(trial_meta, [("world", "nominal", nominal.T_world_nominal), *ep.setup.static_frames()],
                   _pick_samples(ep, 0.0))
    if ep.table_cloud is not None:
        recorder.point_cloud(0.0, ep.table_cloud)
    result = _result(ep, failure.reason, failure.detail, 0.0, 0.0, failure.phase)
    recorder.finish(result)
    return result
