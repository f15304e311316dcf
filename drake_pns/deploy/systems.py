"""The deployed system's LeafSystems: observation, estimator, the two policies, the switcher and
the action scaling. This module and ``diagram.py`` are where Drake and torch meet.

Timing (all systems run at the control period dt = 1/24 s). The ObservationSystem samples the
true state at Initialize() (t = 0) and at every t_k = k dt, and holds that sample: it is the one
zero-order hold of the loop. Every downstream system is a *Mealy* system: its output during
[t_k, t_{k+1}) is a function of its inputs (computed from observation k) and of its state, which
has consumed observations 0 .. k-1; its periodic update at t_{k+1} (offset dt, so none at t = 0)
consumes the inputs still held from step k. So observation k, estimate k, the switch decision k
and action k all belong to the same step, with no added latency, exactly as in training
(observe, estimate, act, hold the action for dt). Each Mealy step runs its torch module once,
in a cache entry that the output port and the update both read. Every update here is an
*unrestricted* update: Drake computes all unrestricted updates of one event time from the same
pre-event context and applies them together, before any discrete update (a discrete update
would already see observation k + 1). A consequence for callers: read step k's outputs just
before t_{k+1} (``diagram.run_episode`` does), or just after t_k's events.

All state lives in the Context: discrete state, or abstract state (the LSTM memories, the
history stack, the noise generator) whose values each update replaces, never changes in place.
The systems' Python objects and their torch modules hold no per-episode state. A cloned
Context shares the abstract values with its source instead of deep-copying them (``_Frozen``),
and since no code mutates them (the noise generator is copied before it draws) the two advance
independently (tests/test_deploy.py clones each system mid-episode).
``system.SetDefaultContext(context)`` (or the diagram's) restores the episode start; the
observation noise is then re-seeded with ``ObservationSystem.set_seed``. Torch modules are
injected (``drake_pns.bundle.load_bundle`` loads them), put in eval mode and run under
``torch.inference_mode()`` with batch size 1 and one torch thread.

Normalised quantities: estimates and uncertainties are in the [-1, 1] property units of
``PropertySet.normalize`` (uncertainty = std = sqrt of the ensemble's mixture variance);
actions are normalised pusher velocities in [-1, 1]^2 (``scale_action`` turns them into m/s).
"""

import copy

import numpy as np
import torch
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import BasicVector, LeafSystem, ValueProducer

from drake_pns import switching
from drake_pns.envs.drake_env import scale_action
from drake_pns.envs.observation import OBS_DIM, ObservationNoise, true_observation
from drake_pns.layout import CONTROL_HZ
from drake_pns.learning.networks import push_history
from drake_pns.scene.frames import yaw_of

MODE_EXPLORE = 0.0  # value of the switcher's `mode` output
MODE_TASK = 1.0
_REASON_CODE = {
    None: 0.0,
    switching.BY_UNCERTAINTY: 1.0,
    switching.BY_TIME_CAP: 2.0,
    switching.BY_MIN_TIME: 3.0,
}
_CODE_REASON = {v: k for k, v in _REASON_CODE.items()}


class _Frozen:
    """An abstract-state value that is replaced, never mutated: Drake copies abstract state for
    every unrestricted update and context clone, and a deep copy of the torch states cost ~10 %
    of an episode's wall time; sharing is safe because no code here mutates `value` in place."""

    __slots__ = ("value",)

    def __init__(self, value):
        self.value = value

    def __deepcopy__(self, memo):
        return self

    def __copy__(self):
        return self


def _get(context, index):
    return context.get_abstract_state(int(index)).get_value().value


def _set(state, index, value):
    state.get_mutable_abstract_state(int(index)).set_value(_Frozen(value))


def _tensor(x):
    """(D,) array -> (1, D) float32 tensor (batch of one)."""
    return torch.as_tensor(np.asarray(x, dtype=np.float32)).reshape(1, -1)


def _numpy(t):
    return t.reshape(-1).detach().numpy().astype(float)


class _TorchSystem(LeafSystem):
    """Common parts of the systems that wrap a torch module."""

    def __init__(self, module, control_period):
        super().__init__()
        torch.set_num_threads(1)  # a batch of one gains nothing from threads, and 2 cores are shared
        self.module = module.eval()
        self.control_period = float(control_period)

    def _declare_step(self, description, calc, prerequisites):
        """A cache entry holding the result of one torch step, read by outputs and the update."""
        return self.DeclareCacheEntry(
            description,
            ValueProducer(allocate=lambda: AbstractValue.Make(None), calc=calc),
            prerequisites,
        )

    def _declare_update(self, update):
        # Offset dt: the first update consumes step 0's inputs at t = dt (see the module doc).
        self.DeclarePeriodicUnrestrictedUpdateEvent(self.control_period, self.control_period, update)


class ObservationSystem(LeafSystem):
    """The noisy observation [object x, y, yaw, pusher x, y] (drake_pns.envs.observation),
    sampled at Initialize() and every control period, and held.

    .. pydrake_system::

        name: ObservationSystem
        input_ports:
        - object_pose
        - pusher_xy
        output_ports:
        - observation

    ``object_pose`` (3,) [m, m, rad]: x, y, yaw of the object; ``pusher_xy`` (2,) [m]: the pusher
    tip. ``observation`` (5,) = ``ObservationNoise`` applied to ``true_observation``, the training
    noise model (step-wise plus episodic), drawn from ``numpy.random.default_rng(seed)``:
    ``noise.reset(rng)`` at the seed, one ``noise(rng, obs)`` per sample. Discrete state: the
    held observation; abstract state: the generator and the noise (offset, drawn block).
    ``set_seed(context, seed)`` restarts the noise stream; ``noise=False`` gives true values.
    """

    def __init__(self, *, control_period=1.0 / CONTROL_HZ, seed=0, noise=True):
        super().__init__()
        self.control_period = float(control_period)
        self._noise_enabled = bool(noise)
        self.DeclareVectorInputPort("object_pose", 3)
        self.DeclareVectorInputPort("pusher_xy", 2)
        self._obs = self.DeclareDiscreteState(OBS_DIM)
        self._noise = self.DeclareAbstractState(AbstractValue.Make(_Frozen(self._fresh_noise(seed))))
        self.DeclareStateOutputPort("observation", self._obs)
        self.DeclareInitializationUnrestrictedUpdateEvent(self._sample)
        self.DeclarePeriodicUnrestrictedUpdateEvent(self.control_period, self.control_period, self._sample)

    def _fresh_noise(self, seed):
        rng = np.random.default_rng(seed)
        noise = ObservationNoise(enabled=self._noise_enabled)
        noise.reset(rng)
        return (rng, noise)

    def set_seed(self, context, seed):
        """Restart the noise stream of `context` (this system's) from `seed` (a new episode)."""
        _set(context, self._noise, self._fresh_noise(seed))

    def _sample(self, context, state):
        rng, noise = copy.deepcopy(_get(context, self._noise))  # copy on write
        pose = self.get_input_port(0).Eval(context)
        obs = noise(rng, true_observation(pose, self.get_input_port(1).Eval(context)))
        _set(state, self._noise, (rng, noise))
        state.get_mutable_discrete_state(self._obs).SetFromVector(obs)


class EstimatorSystem(_TorchSystem):
    """The property and uncertainty estimator (an EstimatorEnsemble), stepped once per period.

    .. pydrake_system::

        name: EstimatorSystem
        input_ports:
        - observation
        output_ports:
        - estimate
        - uncertainty
        - variance

    ``estimate`` (P,): the mixture mean [normalised]; ``uncertainty`` (P,): its std
    sqrt(var) [normalised], what the switch rule compares; ``variance`` (P,). Abstract state: the
    list of member states (``EstimatorEnsemble.initial_state(1)`` at reset). It keeps stepping
    after the switch (the estimate is then unused: the switcher latched it); this keeps the
    system independent of the mode and its outputs a plain function of the observations.
    """

    def __init__(self, estimator, *, control_period=1.0 / CONTROL_HZ):
        super().__init__(estimator, control_period)
        with torch.inference_mode():
            initial = estimator.initial_state(1)
        num_props = estimator.hparams["num_props"]
        self.DeclareVectorInputPort("observation", OBS_DIM)
        self._state = self.DeclareAbstractState(AbstractValue.Make(_Frozen(initial)))
        self._step = self._declare_step(
            "estimator step",
            self._calc_step,
            {self.input_port_ticket(self.get_input_port(0).get_index()), self.xa_ticket()},
        )
        prereq = {self._step.ticket()}
        for name, i in (("estimate", 0), ("uncertainty", 1), ("variance", 2)):
            self.DeclareVectorOutputPort(
                name, num_props, lambda ctx, out, i=i: out.SetFromVector(self._step.Eval(ctx)[i]), prereq
            )
        self._declare_update(self._update)

    def _calc_step(self, context, value):
        obs = _tensor(self.get_input_port(0).Eval(context))
        with torch.inference_mode():
            est, new_state = self.module.step(obs, _get(context, self._state))
        var = _numpy(est.var)
        value.set_value((_numpy(est.mean), np.sqrt(var), var, new_state))

    def _update(self, context, state):
        _set(state, self._state, self._step.Eval(context)[3])


class ExplorationPolicySystem(_TorchSystem):
    """The recurrent exploration policy (ExplorationPolicyNet), deterministic (the mean).

    .. pydrake_system::

        name: ExplorationPolicySystem
        input_ports:
        - observation
        output_ports:
        - action

    ``action`` (2,): the Gaussian mean clipped to [-1, 1]. Abstract state: the LSTM hidden state
    (``initial_hidden(1)`` at reset), advanced once per period.
    """

    def __init__(self, policy, *, control_period=1.0 / CONTROL_HZ):
        super().__init__(policy, control_period)
        with torch.inference_mode():
            initial = policy.initial_hidden(1)
        self.DeclareVectorInputPort("observation", OBS_DIM)
        self._hidden = self.DeclareAbstractState(AbstractValue.Make(_Frozen(initial)))
        self._step = self._declare_step(
            "exploration policy step",
            self._calc_step,
            {self.input_port_ticket(self.get_input_port(0).get_index()), self.xa_ticket()},
        )
        self.DeclareVectorOutputPort(
            "action",
            policy.hparams["action_dim"],
            lambda ctx, out: out.SetFromVector(self._step.Eval(ctx)[0]),
            {self._step.ticket()},
        )
        self._declare_update(self._update)

    def _calc_step(self, context, value):
        obs = _tensor(self.get_input_port(0).Eval(context))
        with torch.inference_mode():
            action, _, _, hidden = self.module.act(obs, _get(context, self._hidden), deterministic=True)
        value.set_value((np.clip(_numpy(action), -1.0, 1.0), hidden))

    def _update(self, context, state):
        _set(state, self._hidden, self._step.Eval(context)[1])


class TaskPolicySystem(_TorchSystem):
    """The task policy (TaskPolicyNet) on the last 5 observations, the estimate and the goal.

    .. pydrake_system::

        name: TaskPolicySystem
        input_ports:
        - observation
        - estimate
        output_ports:
        - action

    ``estimate`` (P,) [normalised]: connect the switcher's ``latched_estimate``. ``action`` (2,):
    the deterministic mean clipped to [-1, 1]. The goal (2,) [m] is a numeric parameter
    (``set_goal``). Abstract state: the history stack (1, 5, 5) newest first, None at reset; it
    is pushed every period, during exploration too, so that at the switch it holds the last five
    real observations; the first observation fills every slot (training's ObservationHistory).
    """

    def __init__(self, policy, goal, *, control_period=1.0 / CONTROL_HZ):
        if policy.recurrent:
            raise ValueError(
                "TaskPolicySystem runs a stacked-state TaskPolicyNet; a recurrent task policy (the dr_lstm "
                "baseline's) runs in the training simulator only (drake_pns.evaluation)"
            )
        super().__init__(policy, control_period)
        hp = policy.hparams
        self._history_shape = (1, hp["history"], hp["obs_dim"])
        self.DeclareVectorInputPort("observation", hp["obs_dim"])
        self.DeclareVectorInputPort("estimate", hp["num_props"])
        self._goal = self.DeclareNumericParameter(BasicVector(np.asarray(goal, dtype=float)))
        self._history = self.DeclareAbstractState(AbstractValue.Make(_Frozen(None)))
        self._action = self._declare_step(
            "task policy action",
            self._calc_action,
            {self.all_input_ports_ticket(), self.xa_ticket(), self.all_parameters_ticket()},
        )
        self.DeclareVectorOutputPort(
            "action",
            hp["action_dim"],
            lambda ctx, out: out.SetFromVector(self._action.Eval(ctx)),
            {self._action.ticket()},
        )
        self._declare_update(self._update)

    def set_goal(self, context, goal):
        context.get_mutable_numeric_parameter(self._goal).SetFromVector(np.asarray(goal, dtype=float))

    def history(self, context):
        """The stack (1, 5, 5) the action of the current period reads (newest first)."""
        history = _get(context, self._history)
        obs = _tensor(self.get_input_port(0).Eval(context))
        if history is None:
            return push_history(torch.zeros(self._history_shape), obs, torch.ones(1, dtype=torch.bool))
        return push_history(history, obs, torch.zeros(1, dtype=torch.bool))

    def _calc_action(self, context, value):
        props = _tensor(self.get_input_port(1).Eval(context))
        goal = _tensor(context.get_numeric_parameter(self._goal).get_value())
        with torch.inference_mode():
            action, _ = self.module.act(self.history(context), props, goal, deterministic=True)
        value.set_value(np.clip(_numpy(action), -1.0, 1.0))

    def _update(self, context, state):
        with torch.inference_mode():
            _set(state, self._history, self.history(context))


class SwitcherSystem(LeafSystem):
    """Explore until ``drake_pns.switching`` fires, then act with the task policy on the estimate
    latched at that step; never switch back.

    .. pydrake_system::

        name: SwitcherSystem
        input_ports:
        - estimate
        - uncertainty
        - exploration_action
        - task_action
        output_ports:
        - latched_estimate
        - action
        - mode
        - switch_time

    At step k (t_k = k dt since the episode began) in exploration mode, the rule
    ``switching.switch_reason(uncertainty_k, thresholds, t_k, time_cap, min_time, below_before_floor)``
    decides (below_before_floor: an earlier step was ``switching.held_back_by_floor``, kept in
    the state, as ``switching.Switcher`` does); the step at which it fires is already a task
    step. ``latched_estimate`` (P,): the current estimate before the switch, the one latched at
    the switch after it; ``action`` (2,): the selected input (only that one is evaluated);
    ``mode`` (1,): 0 explore, 1 task; ``switch_time`` (1,) [s], NaN before the switch. Discrete state [k, mode, switch_time, reason code,
    below_before_floor (0/1), latched (P)].
    """

    def __init__(self, thresholds, time_cap_s, *, control_period=1.0 / CONTROL_HZ, min_time_s=0.0):
        super().__init__()
        self.thresholds = np.asarray(thresholds, dtype=float).copy()
        self.time_cap_s = None if time_cap_s is None else float(time_cap_s)
        self.min_time_s = float(min_time_s)
        self.control_period = float(control_period)
        p = self.thresholds.size
        self._est = self.DeclareVectorInputPort("estimate", p)
        self._unc = self.DeclareVectorInputPort("uncertainty", p)
        self._explore = self.DeclareVectorInputPort("exploration_action", 2)
        self._task = self.DeclareVectorInputPort("task_action", 2)
        self._x = self.DeclareDiscreteState(np.r_[0.0, MODE_EXPLORE, np.nan, 0.0, 0.0, np.zeros(p)])
        decision_prereq = {
            self.input_port_ticket(self._est.get_index()),
            self.input_port_ticket(self._unc.get_index()),
            self.discrete_state_ticket(self._x),
        }
        self._decision = self.DeclareCacheEntry(
            "switch decision",
            ValueProducer(allocate=lambda: AbstractValue.Make(None), calc=self._calc_decision),
            decision_prereq,
        )
        dprereq = {self._decision.ticket()}
        self.DeclareVectorOutputPort(
            "latched_estimate", p, lambda c, o: o.SetFromVector(self._decision.Eval(c)[5:]), dprereq
        )
        self.DeclareVectorOutputPort(
            "action", 2, self._calc_action, {self._decision.ticket(), self.all_input_ports_ticket()}
        )
        self.DeclareVectorOutputPort(
            "mode", 1, lambda c, o: o.SetFromVector(self._decision.Eval(c)[1:2]), dprereq
        )
        self.DeclareVectorOutputPort(
            "switch_time", 1, lambda c, o: o.SetFromVector(self._decision.Eval(c)[2:3]), dprereq
        )
        # Unrestricted, like every update here: Drake applies all unrestricted updates of an event
        # time from the same pre-event context, and only then computes discrete updates, which
        # would see observation k + 1 already.
        self.DeclarePeriodicUnrestrictedUpdateEvent(self.control_period, self.control_period, self._update)

    def _calc_decision(self, context, value):
        """The state after step k's decision: [k + 1, mode, switch_time, reason, below_before_floor,
        latched]."""
        x = context.get_discrete_state(self._x).get_value().copy()
        k = int(round(x[0]))
        if x[1] != MODE_TASK:
            uncertainty, t = self._unc.Eval(context), k * self.control_period
            reason = switching.switch_reason(
                uncertainty, self.thresholds, t, self.time_cap_s, self.min_time_s, bool(x[4])
            )
            x[4] = float(
                x[4] or switching.held_back_by_floor(uncertainty, self.thresholds, t, self.min_time_s)
            )
            x[5:] = self._est.Eval(context)
            if reason is not None:
                x[1:4] = MODE_TASK, k * self.control_period, _REASON_CODE[reason]
        x[0] = k + 1
        value.set_value(x)

    def _calc_action(self, context, output):
        task = self._decision.Eval(context)[1] == MODE_TASK
        output.SetFromVector((self._task if task else self._explore).Eval(context))

    def _update(self, context, state):
        state.get_mutable_discrete_state(self._x).SetFromVector(self._decision.Eval(context))

    def status(self, context):
        """The current period's decision: dict(step, mode ("explore"/"task"), switch_time_s
        (None before), reason (one of switching.REASONS, None before), latched_estimate)."""
        x = self._decision.Eval(context)
        task = x[1] == MODE_TASK
        return dict(
            step=int(round(x[0])) - 1,
            mode=switching.TASK if task else switching.EXPLORE,
            switch_time_s=float(x[2]) if task else None,
            reason=_CODE_REASON[float(x[3])],
            latched_estimate=x[5:].copy(),
        )


class ActionToVelocity(LeafSystem):
    """Normalised action -> pusher tip velocity [m/s] with the training environments' scaling.

    .. pydrake_system::

        name: ActionToVelocity
        input_ports:
        - action
        output_ports:
        - v_WTip_xy

    ``v_WTip_xy`` = ``drake_pns.envs.drake_env.scale_action(action, max_speed)``: entries
    clipped to [-1, 1], scaled by `max_speed` [m/s], norm-clipped to it. Direct feedthrough.
    """

    def __init__(self, max_speed):
        super().__init__()
        self.max_speed = float(max_speed)
        self.DeclareVectorInputPort("action", 2)
        self.DeclareVectorOutputPort(
            "v_WTip_xy",
            2,
            lambda ctx, out: out.SetFromVector(
                scale_action(self.get_input_port(0).Eval(ctx), self.max_speed)
            ),
        )


class MocapSystem(LeafSystem):
    """The true object pose and pusher tip position from the plant, as motion capture sees them.

    .. pydrake_system::

        name: MocapSystem
        input_ports:
        - body_poses
        output_ports:
        - object_pose
        - pusher_xy

    ``body_poses``: `plant`'s body-poses output; ``object_pose`` (3,) [m, m, rad]: x, y and
    yaw of `object_body`; ``pusher_xy`` (2,) [m]: x, y of `tip_frame` (fixed in its body).
    """

    def __init__(self, plant, object_body, tip_frame):
        super().__init__()
        self._obj = int(object_body.index())
        self._tip_body = int(tip_frame.body().index())
        self._X_BTip = tip_frame.GetFixedPoseInBodyFrame()
        # The plant's port value type (a C++ vector of RigidTransform) has no Python spelling.
        self.DeclareAbstractInputPort("body_poses", plant.get_body_poses_output_port().Allocate())
        self.DeclareVectorOutputPort("object_pose", 3, self._calc_object)
        self.DeclareVectorOutputPort("pusher_xy", 2, self._calc_pusher)

    def _calc_object(self, context, output):
        X = self.get_input_port(0).Eval(context)[self._obj]
        p = X.translation()
        output.SetFromVector([p[0], p[1], yaw_of(X)])

    def _calc_pusher(self, context, output):
        p = (self.get_input_port(0).Eval(context)[self._tip_body] @ self._X_BTip).translation()
        output.SetFromVector(p[:2])
