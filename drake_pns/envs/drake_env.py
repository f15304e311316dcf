"""One Striking or Edge Pushing training environment: one small Drake diagram (scene/training.py),
one Simulator, numpy only. Stepped by the worker processes of vec_env.py.

Action: normalised pusher velocity in [-1, 1]^2, scaled by the task's max_pusher_speed [m/s] and
clipped to that norm, held for one control step (1/24 s).
"""

import logging
import math

import numpy as np

from drake_pns import layout
from drake_pns.config import EnvConfig
from drake_pns.envs import task_rules
from drake_pns.envs.base import Env, StepResult
from drake_pns.envs.observation import OBS_DIM, ObservationNoise, true_observation
from drake_pns.envs.scripted import ProbePolicy
from drake_pns.scene.arm_response import ArmResponse
from drake_pns.scene.arm_response import path_for as arm_response_path
from drake_pns.scene.sim import SceneSim, SimulationDiverged
from drake_pns.tasks import get_task

log = logging.getLogger(__name__)

TIPPED_TILT_DEG = 30.0  # a free object tilted further than this [deg] has tipped over (failure)


class ManipulationEnv(Env):
    action_dim = 2
    obs_dim = OBS_DIM

    def __init__(self, config: EnvConfig = EnvConfig(), *, fidelity="training", slot=None, meshcat=None):
        """`slot`: a copy in a shared SceneGroup (vec_env groups several environments per
        plant); None builds this environment's own one-scene SceneSim (visualised in `meshcat`
        if given)."""
        self.config = config
        self.task = config.task
        self._task = get_task(config.task)
        self.layout = self._task.layout
        self.property_set = self._task.property_set
        self.control_dt = self._task.control_dt
        self.horizon_steps = config.horizon_steps or self.layout.horizon_steps
        if slot is None:
            kwargs = {}
            if fidelity == "training":
                kwargs = dict(
                    object_joint=config.object_joint,
                    object_feet=config.object_feet,
                    time_step=config.time_step or None,
                )
            self.sim = SceneSim(self.task, fidelity, meshcat=meshcat, **kwargs)
        else:
            self.sim = slot
        self._owns_sim = slot is None
        # A free training object can tip over: that ends the episode as a failure (finish_step).
        self._check_tip = fidelity == "training" and self.sim.free
        self.noise = ObservationNoise(enabled=config.observation_noise)
        # The deployed arm's measured response between the policy's command and the pusher.
        self._arm = None
        if config.arm_response:
            response = ArmResponse.load(arm_response_path(self.task), task=self.task)
            self._arm = response.filter(1, control_dt=self.control_dt)
        self._rng = None
        self._properties = self.property_set.nominal()
        self._com = (0.0, 0.0)
        self.target = np.array(self.layout.target_center)
        self._start_xy = tuple(self.layout.object_start)
        self._previous_xy = self._start_xy
        self._moved, self._rest_steps = False, 0
        self.steps = 0

    @property
    def properties(self):
        return self._properties.copy()

    def reset(self, rng, properties=None, initial_state=None, target=None):
        """initial_state: optional ((x, y, yaw) of the object, (x, y) of the pusher)."""
        self._rng = rng
        L, cfg = self.layout, self.config
        props = self.property_set.sample(rng) if properties is None else self.property_set.check(properties)
        if target is not None:
            self.target = np.asarray(target, dtype=float)
        elif cfg.goal_conditioned:
            r = L.target_region
            self.target = rng.uniform([r.x_min, r.y_min], [r.x_max, r.y_max])
        else:
            self.target = np.array(L.target_center)
        if initial_state is not None:
            obj, pusher = initial_state
        else:
            obj = np.array([*L.object_start, 0.0])
            pusher = np.array(L.pusher_start)
            if cfg.randomize_initial_state:
                obj = obj + rng.uniform(
                    [-cfg.object_xy_noise, -cfg.object_xy_noise, -cfg.object_yaw_range],
                    [cfg.object_xy_noise + cfg.object_x_extra, cfg.object_xy_noise, cfg.object_yaw_range],
                )
                pusher = pusher + rng.uniform(-cfg.pusher_xy_noise, cfg.pusher_xy_noise, size=2)
                pusher = _keep_clear(obj, pusher, L)
        self._properties = props
        self._start_xy = (float(obj[0]), float(obj[1]))
        self._previous_xy = self._start_xy
        self._com = (props[self.property_set.index("com_x")], props[self.property_set.index("com_y")])
        if self._owns_sim:
            self.sim.reset(props, obj, pusher)
        else:
            self.sim.reset_state(props, obj, pusher)
        self.noise.reset(rng)
        if self._arm is not None:
            self._arm.reset()
        self.steps = 0
        self._moved, self._rest_steps = False, 0
        self.exploration_start_steps = 0
        p = cfg.exploration_start_probability
        if cfg.mode == "task" and p > 0 and rng.uniform() < p:
            self._exploration_start(rng, props, obj, pusher)
        return self.observe()

    def _exploration_start(self, rng, props, obj, pusher):
        """EnvConfig.exploration_start_probability: run the canonical probe for a uniformly drawn
        number of steps; the episode starts from where it leaves the scene (step 0, the start
        position for the progress terms there). A probe that diverges is dropped (plain start)."""
        if not self._owns_sim:
            raise RuntimeError("an exploration start needs the environment's own plant (envs_per_plant 1)")
        steps = int(rng.integers(0, self._task.control_steps(self.config.exploration_start_max_s) + 1))
        probe = ProbePolicy(self._task, 1, self.control_dt, kind=self.config.probe)
        first = true_observation(self.sim.object_pose(), self.sim.pusher_xy())
        probe.resample(rng, first[None], np.array([True]))
        try:
            for _ in range(steps):
                self.apply_action(probe()[0])
                self.sim.advance(self.control_dt)
        except SimulationDiverged as err:
            log.warning("%s exploration start diverged (%s); the episode starts at rest", self.task, err)
            self.sim.reset(props, obj, pusher)
            steps = 0
        if self._check_tip and self.sim.object_tilt_deg() > TIPPED_TILT_DEG:  # rare: start afresh
            self.sim.reset(props, obj, pusher)
            steps = 0
        pose = self.sim.object_pose()
        self._start_xy = self._previous_xy = (float(pose[0]), float(pose[1]))
        self.steps = 0
        self.exploration_start_steps = steps

    def observe(self):
        obs = true_observation(self.sim.object_pose(), self.sim.pusher_xy())
        return self.noise(self._rng, obs)

    def scale_action(self, action):
        return scale_action(action, self.layout.max_pusher_speed)

    def step(self, action):
        self.apply_action(action)
        try:
            self.sim.advance(self.control_dt)
        except SimulationDiverged as err:
            return self.diverged(err)
        return self.finish_step()

    # step() in two halves, for environments that share one Simulator (vec_env groups):
    def apply_action(self, action):
        v = self.scale_action(action)
        if self._arm is not None:  # the tip velocity the arm gives to this command [m/s]
            v = self._arm.step(v, self.sim.pusher_xy())[0]
        self.sim.command(v)
        self.steps += 1

    def diverged(self, err):
        log.warning("%s episode diverged at step %d (%s); counted as a failure", self.task, self.steps, err)
        return StepResult(self.observe_safe(), task_rules.FAILURE_REWARD, True, False, False, True, True)

    def finish_step(self):
        if self._check_tip and self.sim.object_tilt_deg() > TIPPED_TILT_DEG:
            return self.tipped()
        pose = self.sim.object_pose()
        vel = self.sim.object_velocity()
        speed = math.hypot(vel[0], vel[1])  # object speed in the plane [m/s]
        pusher = self.sim.pusher_xy()
        if self.config.mode == "exploration":
            outcome = task_rules.evaluate_exploration_step(
                self._task,
                self._start_xy,
                pose[:2],
                pusher,
                self.com_world(pose),
                self.config.exploration_max_displacement,
                self.config.exploration_max_forward,
            )
            truncated = not outcome.terminated and self.steps >= self.horizon_steps
            obs = self.noise(self._rng, true_observation(pose, pusher))
            # The reward of an exploration step is the free-slide signal (0 on a failure); the
            # learner adds the estimation and failure rewards (training/exploration_stage.py).
            slide = 0.0 if outcome.failure else task_rules.free_slide(self._task, pose[:2], speed, pusher)
            return StepResult(obs, slide, outcome.terminated, truncated, False, outcome.failure)
        outcome = task_rules.evaluate_step(
            self._task, self.target, pose[:2], speed, pusher, self.com_world(pose)
        )
        truncated = not outcome.terminated and (self.steps >= self.horizon_steps or self._stalled(speed))
        success = task_rules.episode_success(
            self._task, self.target, pose[:2], succeeded=outcome.success, cut_off=truncated
        )
        reward = outcome.reward
        if self.config.dense_progress:
            reward += task_rules.dense_progress(
                self.config.dense_progress, self.target, self._previous_xy, pose[:2]
            )
        self._previous_xy = (float(pose[0]), float(pose[1]))
        if (outcome.terminated or truncated) and not outcome.failure:
            if self.config.closeness_bonus:
                reward += task_rules.closeness_bonus(self.config.closeness_bonus, self.target, pose[:2])
            if self.config.progress_bonus:
                reward += task_rules.progress_bonus(
                    self.config.progress_bonus, self.target, self._start_xy, pose[:2]
                )
        obs = self.noise(self._rng, true_observation(pose, pusher))
        return StepResult(obs, reward, outcome.terminated, truncated, success, outcome.failure)

    def _stalled(self, speed):
        """EnvConfig.stall_truncate_steps: the object moved, then rested (speed [m/s] under
        REST_SPEED) that many steps."""
        if not self.config.stall_truncate_steps:
            return False
        resting = speed < task_rules.REST_SPEED
        self._moved = self._moved or not resting
        self._rest_steps = self._rest_steps + 1 if (self._moved and resting) else 0
        return self._rest_steps >= self.config.stall_truncate_steps

    def tipped(self):
        """The failure ending an episode whose free object tipped over; info gives its tilt
        [deg] and the height of its centre [m]."""
        tilt, height = self.sim.object_tilt_deg(), self.sim.object_height()
        log.warning(
            "%s episode: the object tipped over at step %d (tilt %.0f deg > %.0f); counted as a failure",
            self.task,
            self.steps,
            tilt,
            TIPPED_TILT_DEG,
        )
        info = {"failure_reason": "tipped", "tilt_deg": tilt, "height_m": height}
        return StepResult(self.observe_safe(), task_rules.FAILURE_REWARD, True, False, False, True, info=info)

    def observe_safe(self):
        try:
            return self.observe()
        except Exception:  # a diverged state may not even evaluate
            return np.zeros(self.obs_dim)

    def com_world(self, pose):
        """World (x, y) of the object's centre of mass [m]."""
        cx, cy = self._com
        c, s = math.cos(pose[2]), math.sin(pose[2])
        return (pose[0] + c * cx - s * cy, pose[1] + s * cx + c * cy)


def scale_action(action, max_speed):
    """Normalised action (2,) -> pusher velocity (vx, vy) [m/s]: each entry clipped to [-1, 1],
    scaled by `max_speed` [m/s], then the vector clipped to that norm. The one definition, used
    by the training environments and the deployed diagram (drake_pns.deploy)."""
    vx = min(1.0, max(-1.0, float(action[0]))) * max_speed
    vy = min(1.0, max(-1.0, float(action[1]))) * max_speed
    n = math.hypot(vx, vy)
    if n > max_speed:
        vx, vy = vx * max_speed / n, vy * max_speed / n
    return (vx, vy)


def _keep_clear(obj, pusher, L):
    """Move a perturbed pusher start back out of the object (along -x) and into the workspace."""
    clearance = layout.PUCK_RADIUS * 1.5 + layout.PUSHER_RADIUS + 0.01
    if math.hypot(pusher[0] - obj[0], pusher[1] - obj[1]) < clearance:
        pusher = np.array([obj[0] - clearance, pusher[1]])
    w = L.pusher_workspace
    return np.clip(pusher, [w.x_min + 0.01, w.y_min + 0.01], [w.x_max - 0.01, w.y_max - 0.01])
