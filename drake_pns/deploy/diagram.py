"""The deployed closed loop as ONE Drake diagram, and a one-shot episode runner.

    plant --body_poses--> mocap --object_pose, pusher_xy--> observation --observation--+
      +--> estimator --estimate, uncertainty--> switcher --latched_estimate--> task_policy
      +--> exploration_policy --action--> switcher.exploration_action
      +--> task_policy --action--> switcher.task_action
    switcher --action--> action_to_velocity --v_WTip_xy [m/s]--> tip_pose -> diff_ik
      -> joint_command -> plant (iiwa PD actuators; inverse_dynamics feeds forward)
    plant --arm state, net actuation--> arm_monitor

The hydroelastic iiwa scene is ``drake_pns.scene.iiwa_scene.AddIiwaScene`` (its command path,
``AddPlanarDiffIK``, rate limits the tip command, brakes the desired tip to stop inside the
task's pusher workspace, and clamps the joint positions, speeds and accelerations; it counts
every clamp, and arm_monitor records the worst data-sheet ratios: ``run_episode``'s ``arm``).
Subsystem names: plant, scene_graph, mocap, observation, estimator, exploration_policy,
task_policy, switcher, action_to_velocity, tip_pose, diff_ik, joint_command, inverse_dynamics,
arm_monitor, and meshcat_visualizer when a Meshcat is given.

Reset (``DeployedDiagram.reset``): ``diagram.SetDefaultContext`` restores every state of the
LeafSystems (noise, estimator memories, LSTM hidden state, history, switcher mode, latch and
step) and the plant's parameters; then the object's properties and poses are applied, the arm
is put at its start pose, the observation noise re-seeded and the Simulator re-initialised.
"""

import math
import time
from dataclasses import dataclass, field

import numpy as np
from pydrake.math import RigidTransform
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder

from drake_pns import switching
from drake_pns.deploy.systems import (
    ActionToVelocity,
    EstimatorSystem,
    ExplorationPolicySystem,
    MocapSystem,
    ObservationSystem,
    SwitcherSystem,
    TaskPolicySystem,
)
from drake_pns.envs import task_rules
from drake_pns.scene.apply import ApplyObjectProperties
from drake_pns.scene.frames import yaw_of
from drake_pns.scene.hifi import HIFI_TIME_STEP
from drake_pns.scene.iiwa import iiwa_base_pose, start_joint_angles
from drake_pns.scene.iiwa_scene import AddIiwaScene
from drake_pns.tasks import get_task

_BEFORE_EVENT = 1e-9
"""[s] The runner stops this much before each control event: Drake's event times and k dt differ
in the last bits, and whether AdvanceTo(k dt) handles the event at k dt would be up to chance."""


@dataclass(frozen=True)
class DeploySceneConfig:
    """Scene options of the deployed diagram."""

    time_step: float = HIFI_TIME_STEP
    """Plant time step [s] (SAP lagged, hydroelastic)."""
    observation_noise: bool = True
    """Apply the training observation noise (step-wise + episodic)."""
    mount: str | None = None
    """iiwa base mount (drake_pns.scene.iiwa.iiwa_base_pose); None: the task's default."""


@dataclass
class DeployedDiagram:
    """The built diagram, its one Context and Simulator, and the handles a runner needs."""

    task: str
    bundle: object  # PolicyBundle
    diagram: object
    scene: object  # IiwaScene
    systems: dict  # name -> System, for every named subsystem above
    simulator: object
    context: object  # root context
    q_start: np.ndarray  # arm joint angles [rad] with the tip at the layout's pusher_start
    restitution_map: object
    config: DeploySceneConfig
    visualizer: object = None
    seed: int = 0
    goal: np.ndarray = field(default=None)

    @property
    def control_period(self):
        """Control period [s]."""
        return get_task(self.task).control_dt

    def subcontext(self, name):
        return self.systems[name].GetMyMutableContextFromRoot(self.context)

    def reset(self, properties, seed):
        """Start a new episode: every internal state back to its start (see the module doc),
        `properties` (physical values, checked) applied, the object at the layout's start
        (yaw 0, at rest), the arm at q_start, the noise stream seeded with `seed`; t = 0."""
        task = get_task(self.task)
        props = task.property_set.check(properties)
        L = task.layout
        ctx = self.context
        self.diagram.SetDefaultContext(ctx)
        ctx.SetTime(0.0)
        ApplyObjectProperties(self.scene, ctx, props, self.restitution_map)
        plant, obj = self.scene.plant, self.scene.object
        plant_ctx = plant.GetMyMutableContextFromRoot(ctx)
        plant.SetFreeBodyPose(plant_ctx, obj.body, RigidTransform([*L.object_start, obj.rest_height]))
        self.scene.diff_ik.reset(ctx, self.q_start)
        self.systems["task_policy"].set_goal(self.subcontext("task_policy"), self.goal)
        self.systems["observation"].set_seed(self.subcontext("observation"), seed)
        self.seed = seed
        self.simulator.Initialize()
        return props


def BuildDeployedDiagram(task, bundle, *, meshcat=None, scene_config=None, seed=0, restitution_map=None):
    """Builds the deployed diagram for `task` ("striking" or "edge_pushing") around `bundle`
    (drake_pns.bundle.PolicyBundle: task policy, exploration policy, estimator ensemble,
    uncertainty thresholds [normalised std], time cap [s]) and returns a DeployedDiagram reset to
    nominal properties with noise seed `seed`. `meshcat`: draw the scene there (optional);
    `scene_config`: DeploySceneConfig; `restitution_map`: default the hifi calibration."""
    if bundle.task != task:
        raise ValueError(f"bundle is for task {bundle.task!r}, not {task!r}")
    cfg = DeploySceneConfig() if scene_config is None else scene_config
    spec = get_task(task)
    L, dt = spec.layout, spec.control_dt
    builder = DiagramBuilder()
    scene, command = AddIiwaScene(
        builder, task, time_step=cfg.time_step, X_WBase=iiwa_base_pose(task, cfg.mount)
    )
    plant = scene.plant
    add = builder.AddNamedSystem
    mocap = add("mocap", MocapSystem(plant, scene.object.body, scene.iiwa.tip_frame))
    obs = add("observation", ObservationSystem(control_period=dt, seed=seed, noise=cfg.observation_noise))
    est = add("estimator", EstimatorSystem(bundle.estimator, control_period=dt))
    explore = add("exploration_policy", ExplorationPolicySystem(bundle.exploration_policy, control_period=dt))
    goal = np.array(L.target_center, dtype=float)
    task_policy = add("task_policy", TaskPolicySystem(bundle.task_policy, goal, control_period=dt))
    switcher = add(
        "switcher",
        SwitcherSystem(
            bundle.uncertainty_thresholds,
            bundle.time_cap_s,
            control_period=dt,
            min_time_s=bundle.min_exploration_time_s,
        ),
    )
    to_velocity = add("action_to_velocity", ActionToVelocity(L.max_pusher_speed))

    connect = builder.Connect
    connect(plant.get_body_poses_output_port(), mocap.get_input_port())
    connect(mocap.GetOutputPort("object_pose"), obs.GetInputPort("object_pose"))
    connect(mocap.GetOutputPort("pusher_xy"), obs.GetInputPort("pusher_xy"))
    for consumer in (est, explore, task_policy):
        connect(obs.GetOutputPort("observation"), consumer.GetInputPort("observation"))
    connect(est.GetOutputPort("estimate"), switcher.GetInputPort("estimate"))
    connect(est.GetOutputPort("uncertainty"), switcher.GetInputPort("uncertainty"))
    connect(switcher.GetOutputPort("latched_estimate"), task_policy.GetInputPort("estimate"))
    connect(explore.GetOutputPort("action"), switcher.GetInputPort("exploration_action"))
    connect(task_policy.GetOutputPort("action"), switcher.GetInputPort("task_action"))
    connect(switcher.GetOutputPort("action"), to_velocity.get_input_port())
    connect(to_velocity.get_output_port(), command)

    visualizer = None
    if meshcat is not None:
        from drake_pns.scene.visualization import AddMeshcatVisualization

        visualizer = AddMeshcatVisualization(builder, scene.scene_graph, meshcat, task)
        visualizer.set_name("meshcat_visualizer")
    diagram = builder.Build()
    diagram.set_name(f"deployed_{task}")
    systems = {s.get_name(): s for s in diagram.GetSystems()}
    context = diagram.CreateDefaultContext()
    simulator = Simulator(diagram, context)
    if restitution_map is None:
        from drake_pns.scene.restitution import load_restitution_map

        restitution_map = load_restitution_map(task, "hifi")
    deployed = DeployedDiagram(
        task,
        bundle,
        diagram,
        scene,
        systems,
        simulator,
        context,
        _start_joint_angles(scene, L),
        restitution_map,
        cfg,
        visualizer,
        seed,
        goal,
    )
    deployed.reset(spec.property_set.nominal(), seed)
    return deployed


def _start_joint_angles(scene, L):
    """The arm's start posture: the tip at the layout's pusher start (iiwa.start_joint_angles,
    the posture `pns calibrate arm` measures)."""
    return start_joint_angles(scene.diff_ik, L.pusher_start)


def _true_state(deployed):
    """((x, y, yaw) of the object, its speed [m/s], tip (x, y), CoM (x, y) in W) from the plant."""
    plant, obj = deployed.scene.plant, deployed.scene.object
    ctx = plant.GetMyContextFromRoot(deployed.context)
    X = plant.EvalBodyPoseInWorld(ctx, obj.body)
    v = plant.EvalBodySpatialVelocityInWorld(ctx, obj.body).translational()
    p_WCom = X @ obj.body.CalcCenterOfMassInBodyFrame(ctx)
    tip = deployed.scene.iiwa.tip_frame.CalcPoseInWorld(ctx).translation()
    pose = np.array([X.translation()[0], X.translation()[1], yaw_of(X)])
    return pose, math.hypot(v[0], v[1]), tip[:2].copy(), p_WCom[:2].copy()


LOG_KEYS = ("time_s", "mode", "observation", "estimate", "uncertainty", "action", "object_xy", "pusher_xy")
"""The per-step arrays of run_episode's ``log`` (see run_episode)."""


def run_episode(deployed, properties, seed, max_time_s=None, record=False):
    """One one-shot episode: explore until the switch (uncertainty or the bundle's time cap),
    then the task policy for the layout's horizon (300 steps) after it, ending early on the
    task's terminal outcome (task_rules.evaluate_step; a failure ends exploration too), or at
    `max_time_s` [s]. A RuntimeError from the simulator or a non-finite state ends the episode
    as a failure with ``diverged`` True.

    Returns a dict: success (paper criterion, task_rules.episode_success: at rest in the target,
    or in it at the horizon), failure, diverged, terminated_by ("outcome", "horizon",
    "max_time", "diverged"), switched (by uncertainty), switch_reason, switch_time_s (None if
    never), true_properties, estimated_properties (the latched estimate, physical units; the
    last estimate if no switch), uncertainties (physical std at that step: normalised std *
    half-range), final_object_xy, sim_time_s, wall_s, realtime_factor (sim time / wall time),
    steps, seed, ``arm`` (arm_record: the worst joint position, speed and effort ratios to the
    data sheet and the command path's clamp counts), and ``log``: per control step k arrays (LOG_KEYS) time_s (t_k), mode (0/1),
    observation (N, 5) (the noisy one the networks read), estimate and uncertainty (physical,
    (N, P)), action (normalised, the one held during [t_k, t_{k+1})), object_xy and pusher_xy
    [m] (true, at t_{k+1})."""
    props = deployed.reset(properties, seed)
    recording = record and deployed.visualizer is not None
    if recording:
        deployed.visualizer.StartRecording(False)
    readout = _Readout(deployed)
    start = time.perf_counter()
    episode = _run_control_steps(deployed, readout, max_time_s)
    wall = time.perf_counter() - start
    if recording:
        deployed.visualizer.StopRecording()
        deployed.visualizer.PublishRecording()
    if episode.status is None:  # diverged in the first step
        episode.status = readout.status()
        episode.estimate, episode.uncertainty = readout.estimate()
    return _episode_result(deployed, episode, props, seed, wall)


class _Readout:
    """The outputs run_episode reads just before each control event: the switcher's status and
    the estimator's, switcher's and observation system's output values (copies), in that order."""

    def __init__(self, deployed):
        ctx = deployed.context
        self.estimator, self.switcher = deployed.systems["estimator"], deployed.systems["switcher"]
        obs_sys = deployed.systems["observation"]
        self.est_ctx = self.estimator.GetMyContextFromRoot(ctx)
        self.sw_ctx = self.switcher.GetMyContextFromRoot(ctx)
        self.obs_port, self.obs_ctx = obs_sys.GetOutputPort("observation"), obs_sys.GetMyContextFromRoot(ctx)

    def status(self):
        return self.switcher.status(self.sw_ctx)

    def estimate(self):
        """(estimate, uncertainty), normalised."""
        est = self.estimator.GetOutputPort("estimate").Eval(self.est_ctx).copy()
        return est, self.estimator.GetOutputPort("uncertainty").Eval(self.est_ctx).copy()

    def read(self):
        """(status, estimate, uncertainty, action, observation) of the current step."""
        status = self.status()
        estimate, uncertainty = self.estimate()
        action = self.switcher.GetOutputPort("action").Eval(self.sw_ctx).copy()
        return status, estimate, uncertainty, action, self.obs_port.Eval(self.obs_ctx).copy()


@dataclass
class _Episode:
    """What the control-step loop leaves for the result: the last readings and how it ended."""

    log: dict
    steps: int = 0
    status: dict = None  # the switcher's status at the last step read
    estimate: np.ndarray = None  # normalised, at the last step read
    uncertainty: np.ndarray = None
    latched_uncertainty: np.ndarray = None  # at the first task-mode step; None if never
    pose: np.ndarray = None  # the object's last true (x, y, yaw)
    outcome: object = task_rules.CONTINUE
    terminated_by: str = "horizon"
    error: str = None  # the simulator's error when diverged

    @property
    def diverged(self):
        return self.terminated_by == "diverged"


def _run_control_steps(deployed, readout, max_time_s):
    """Advance the diagram control step by control step until the episode ends; returns an
    _Episode with its log."""
    task = get_task(deployed.task)
    pset, dt = task.property_set, deployed.control_period
    half_range = 0.5 * (pset.high - pset.low)
    episode = _Episode(log={key: [] for key in LOG_KEYS})
    task_steps, k = 0, 0
    while True:
        try:
            pose, speed, pusher, com = _advance_to_event(deployed, k)
        except RuntimeError as err:
            episode.terminated_by, episode.error = "diverged", str(err)
            break
        # Just before t_{k+1} the outputs hold step k's values (observation k, estimate k,
        # decision k, action k); the true state is the plant's at t_{k+1} (its 2 ms steps).
        status, episode.estimate, episode.uncertainty, action, observation = readout.read()
        episode.status = status
        if status["step"] != k:
            raise AssertionError(f"switcher at step {status['step']}, runner at {k}")  # timing contract
        in_task = status["mode"] == switching.TASK
        if in_task and episode.latched_uncertainty is None:
            episode.latched_uncertainty = episode.uncertainty
        for key, val in (
            ("time_s", k * dt),
            ("mode", float(in_task)),
            ("observation", observation),
            ("estimate", pset.denormalize(episode.estimate)),
            ("uncertainty", episode.uncertainty * half_range),
            ("action", action),
            ("object_xy", pose[:2]),
            ("pusher_xy", pusher),
        ):
            episode.log[key].append(val)
        k += 1
        episode.steps, episode.pose = k, pose
        episode.outcome = task_rules.evaluate_step(task, deployed.goal, pose[:2], speed, pusher, com)
        task_steps += in_task
        end = _end_of_episode(
            episode.outcome, in_task, task_steps, task.layout.horizon_steps, k * dt, max_time_s
        )
        if end is not None:
            episode.terminated_by = end
            break
    return episode


def _advance_to_event(deployed, k):
    """Advance to just before control event k + 1; returns _true_state there. RuntimeError
    (from the simulator, or for a non-finite state) when the simulation diverged."""
    deployed.simulator.AdvanceTo((k + 1) * deployed.control_period - _BEFORE_EVENT)
    pose, speed, pusher, com = _true_state(deployed)
    if not (np.all(np.isfinite(pose)) and np.all(np.isfinite(pusher))):
        raise RuntimeError(f"non-finite state at t = {deployed.context.get_time():.3f} s")
    return pose, speed, pusher, com


def _end_of_episode(outcome, in_task, task_steps, horizon_steps, t, max_time_s):
    """How the episode ends after a step at time `t` [s] ("outcome", "horizon", "max_time"), or
    None: a failure ends it in either mode, another terminal outcome only in task mode."""
    if outcome.failure or (in_task and outcome.terminated):
        return "outcome"
    if task_steps >= horizon_steps:
        return "horizon"
    if max_time_s is not None and t >= max_time_s - 1e-9:
        return "max_time"
    return None


def _episode_result(deployed, episode, props, seed, wall):
    """run_episode's dict (see there) from the finished _Episode (its status read)."""
    pset = get_task(deployed.task).property_set
    half_range = 0.5 * (pset.high - pset.low)
    status, diverged = episode.status, episode.diverged
    switched = status["mode"] == switching.TASK
    latched = status["latched_estimate"] if switched else episode.estimate
    uncertainty = episode.uncertainty if episode.latched_uncertainty is None else episode.latched_uncertainty
    success = not diverged and task_rules.episode_success(
        deployed.task,
        deployed.goal,
        episode.pose[:2],
        succeeded=episode.outcome.success,
        cut_off=episode.terminated_by == "horizon",
    )
    sim_time = episode.steps * deployed.control_period
    return {
        "task": deployed.task,
        "seed": seed,
        "success": bool(success),
        "failure": bool(diverged or episode.outcome.failure),
        "diverged": diverged,
        "error": episode.error,
        "terminated_by": episode.terminated_by,
        "switched": bool(switched and status["reason"] == switching.BY_UNCERTAINTY),
        "switch_reason": status["reason"],
        "switch_time_s": status["switch_time_s"],
        "true_properties": pset.to_mapping(props),
        "estimated_properties": pset.to_mapping(pset.denormalize(latched)),
        "uncertainties": pset.to_mapping(uncertainty * half_range),
        "final_object_xy": None if diverged else [float(v) for v in episode.pose[:2]],
        "steps": episode.steps,
        "sim_time_s": sim_time,
        "wall_s": wall,
        "realtime_factor": sim_time / wall if wall > 0 else math.inf,
        "arm": arm_record(deployed),
        "log": {key: np.array(v) for key, v in episode.log.items()},
    }


def arm_record(deployed):
    """The arm's episode record: the worst data-sheet ratios (iiwa_limits.MONITOR_KEYS) and the
    command path's clamp counters (``clamps``, control steps at which each clamp acted)."""
    ctx = deployed.context
    monitor = deployed.scene.monitor
    record = monitor.read(monitor.GetMyContextFromRoot(ctx))
    record["clamps"] = deployed.scene.diff_ik.clamp_counts(ctx)
    return record
