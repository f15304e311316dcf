"""CartPole (the paper's Isaac Lab CartPole) as one Drake environment. Drake + numpy only.

Task (paper): the pole starts at an angle from U[-0.25, 0.25] rad from upright (Isaac Lab draws
U[-0.25, 0.25] * pi; we follow the paper), cart at rest at x = 0. Success: the pole stays within
pi/2 rad of upright (and the cart on the track) for 5 s = 300 steps at 60 Hz. Reward +1 per step
while alive, -2 and immediate termination when |pole angle| > pi/2 rad or |x| > 3.0 m (Isaac
Lab's ``max_cart_pos``).

Observation (obs_dim 4): [cart x [m], cart xdot [m/s], pole angle from upright phi [rad], phidot
[rad/s]] (angle convention: `drake_pns.scene.cartpole`) plus noise: an episodic offset drawn at
reset plus fresh step-wise noise on every observation, both zero-mean Gaussian with sigmas
(0.05 m, 0.05 m/s, 0.15 rad, 0.15 rad/s).

Action (action_dim 1): normalised force in [-1, 1] (clipped), times ``max_force`` = 100 N (Isaac
Lab's CartPole ``action_scale``), held for the whole 1/60 s control step.

Physics: discrete plant with time step `drake_pns.scene.cartpole.CARTPOLE_TIME_STEP` = 1/240 s,
so one control step is exactly 4 plant steps. The simulator is advanced to the middle of a plant
step (k * 1/60 - h/2): with a target exactly on a plant-step boundary, floating-point round-off
made some control steps take the new force one plant step early (measured at h = 1/6000 s).
"""

import logging
import math

import numpy as np
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder

from drake_pns.envs.base import Env, StepResult, gaussian_noise
from drake_pns.properties import CARTPOLE, PropertyError
from drake_pns.scene.cartpole import (
    CARTPOLE_TIME_STEP,
    AddCartPole,
    ApplyCartPoleProperties,
    GetCartPoleState,
    SetCartPoleState,
)

_log = logging.getLogger(__name__)

CONTROL_DT = 1.0 / 60.0  # [s]
HORIZON_STEPS = 300  # 5 s
MAX_FORCE = 100.0  # [N] at action 1 (Isaac Lab action_scale)
TRACK_LIMIT = 3.0  # [m] |x| beyond this fails
POLE_LIMIT = 0.5 * math.pi  # [rad] |phi| beyond this fails
INITIAL_ANGLE = 0.25  # [rad] phi0 ~ U[-INITIAL_ANGLE, INITIAL_ANGLE]
# Noise sigmas in observation order (x [m], xdot [m/s], phi [rad], phidot [rad/s]).
OBS_STEP_SIGMA = np.array([0.05, 0.05, 0.15, 0.15])
OBS_EPISODE_SIGMA = np.array([0.05, 0.05, 0.15, 0.15])
REWARD_ALIVE = 1.0
REWARD_FAIL = -2.0


class CartPoleEnv(Env):
    """One cart-pole: one diagram, one Simulator, reused across episodes.

    `time_step` [s] must divide 1/60 s. `observation_noise=False` gives exact observations (for
    tests and controllers). `env.state` is the true state, `env.observe()` a fresh noisy look.
    """

    task = "cartpole"
    obs_dim = 4
    action_dim = 1
    control_dt = CONTROL_DT
    horizon_steps = HORIZON_STEPS

    def __init__(self, time_step=CARTPOLE_TIME_STEP, max_force=MAX_FORCE, observation_noise=True):
        self._args = (time_step, max_force, observation_noise)
        self.substeps = round(CONTROL_DT / time_step)
        if self.substeps < 1 or abs(self.substeps * time_step - CONTROL_DT) > 1e-9:
            raise ValueError(f"time_step={time_step} s must be 1/(60 k) s")
        self.time_step = float(time_step)
        self.max_force = float(max_force)
        self.observation_noise = bool(observation_noise)
        builder = DiagramBuilder()
        self.handles = AddCartPole(builder, time_step=self.time_step)
        self.diagram = builder.Build()
        self.simulator = Simulator(self.diagram)
        self.context = self.simulator.get_mutable_context()
        self.plant_context = self.handles.plant.GetMyMutableContextFromRoot(self.context)
        self._force_port = self.handles.plant.get_actuation_input_port()
        self._fix_force(0.0)
        self._properties = CARTPOLE.nominal()  # until the first reset (as ManipulationEnv)
        self._rng = None
        self._episode_noise = np.zeros(self.obs_dim)
        self._active = False  # an episode is running (reset done, not yet ended)

    def __reduce__(self):
        """Pickles as its construction arguments: the copy is a fresh env (reset it)."""
        return (CartPoleEnv, self._args)

    # -- properties and state ----------------------------------------------------------------
    @property
    def properties(self):
        """The episode's CARTPOLE vector (cart_friction, pole_friction, cart_mass, pole_mass)."""
        return self._properties.copy()

    @property
    def state(self):
        """True state [x [m], xdot [m/s], phi from upright [rad], phidot [rad/s]]."""
        return GetCartPoleState(self.handles.plant, self.plant_context, self.handles)

    @property
    def episode_noise(self):
        """The episodic observation offset drawn at reset (zeros without noise)."""
        return self._episode_noise.copy()

    def observe(self):
        """A noisy observation of the current state (draws fresh step noise; no time passes)."""
        obs = self.state
        if self.observation_noise:
            obs = obs + self._episode_noise + gaussian_noise(self._rng, OBS_STEP_SIGMA)
        return obs

    # -- episode -----------------------------------------------------------------------------
    def reset(self, rng, properties=None, initial_state=None):
        """Start an episode; returns the first noisy observation (obs_dim,).

        Draw order from `rng` (fixed, for reproducibility): properties (if None), initial angle
        (if `initial_state` is None), episodic noise, then step noise. `initial_state` is a
        (4,) true state in observation order. A bad property raises PropertyError.
        """
        values = self._check_properties(rng, properties)
        state = self._initial_state(rng, initial_state)
        self._properties = values  # only once both are valid
        self.diagram.SetDefaultContext(self.context)  # restores SDF masses and zero damping
        ApplyCartPoleProperties(self.handles.plant, self.plant_context, self.handles, self._properties)
        SetCartPoleState(self.handles.plant, self.plant_context, self.handles, *state)
        self._fix_force(0.0)
        self.context.SetTime(0.0)
        self.simulator.Initialize()
        self._rng = rng
        self._episode_noise = np.zeros(self.obs_dim)
        if self.observation_noise:
            self._episode_noise = gaussian_noise(rng, OBS_EPISODE_SIGMA)
        self._steps = 0
        self._active = True
        self._last_obs = self.observe()
        return self._last_obs.copy()

    @staticmethod
    def _check_properties(rng, properties):
        if properties is None:
            return CARTPOLE.sample(rng)
        values = np.array(properties, dtype=float)
        if values.ndim != 1:
            raise PropertyError(f"cartpole: expected one property vector, got shape {values.shape}")
        return CARTPOLE.check(values)

    def _initial_state(self, rng, initial_state):
        if initial_state is None:
            return np.array([0.0, 0.0, rng.uniform(-INITIAL_ANGLE, INITIAL_ANGLE), 0.0])
        state = np.array(initial_state, dtype=float).reshape(-1)
        if state.shape != (4,) or not np.all(np.isfinite(state)):
            raise ValueError(
                f"initial_state must be 4 finite numbers (x, xdot, phi, phidot), got {initial_state}"
            )
        return state

    def step(self, action):
        """Hold force = clip(action, -1, 1) * max_force [N] for 1/60 s; see module docstring."""
        if not self._active:
            raise RuntimeError("CartPoleEnv.step() called before reset() or after the episode ended")
        a = np.ravel(action)
        if a.shape != (1,) or not math.isfinite(a[0]):
            raise ValueError(f"action must be one finite number, got {action!r}")
        force = min(max(float(a[0]), -1.0), 1.0) * self.max_force  # [N]
        # Writing into the fixed value (~3 us) instead of FixValue (~15 us); Drake invalidates.
        self._force_value.GetMutableData().get_mutable_value().SetAtIndex(0, force)
        self._steps += 1
        # Middle of the last plant step of this control step (see module docstring).
        t_target = (self._steps * self.substeps - 0.5) * self.time_step
        try:
            self.simulator.AdvanceTo(t_target)
            state = self.state
        except Exception as err:  # Drake raises RuntimeError on non-finite values and the like
            return self._diverged(f"Drake raised {type(err).__name__}: {err}")
        if not np.all(np.isfinite(state)):
            return self._diverged(f"non-finite state {state}")
        return self._result(state, force)

    def _fix_force(self, force):
        """(Re)connect the actuation input to a fixed value holding `force` [N]."""
        self._force_value = self._force_port.FixValue(self.plant_context, [force])

    def _result(self, state, force):
        failure = abs(state[2]) > POLE_LIMIT or abs(state[0]) > TRACK_LIMIT
        truncated = not failure and self._steps >= self.horizon_steps
        self._active = not (failure or truncated)
        self._last_obs = self.observe()
        return StepResult(
            obs=self._last_obs.copy(),
            reward=REWARD_FAIL if failure else REWARD_ALIVE,
            terminated=failure,
            truncated=truncated,
            success=truncated,  # survived the whole horizon
            failure=failure,
            info={"state": state, "force": force, "step": self._steps},
        )

    def _diverged(self, why):
        """End the episode as a failure; the observation repeats the last finite one."""
        _log.warning("cartpole diverged at step %d (properties %s): %s", self._steps, self._properties, why)
        self._active = False
        return StepResult(
            obs=self._last_obs.copy(),
            reward=REWARD_FAIL,
            terminated=True,
            truncated=False,
            success=False,
            failure=True,
            diverged=True,
            info={"step": self._steps, "why": why},
        )
