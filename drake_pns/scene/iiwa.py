"""KUKA LBR iiwa 14 R820 with a cylindrical pusher, for the high-fidelity scene (Drake only).

Frames (monogram notation): W world (centre of the table top, z up, +x towards the target),
Base = ``iiwa_link_0``, Tip = ``pusher_tip`` (bottom centre of the pusher rod, z axis along the
rod away from the flange, i.e. pointing down in every pushing pose).

Command path built by :func:`AddPlanarDiffIK` (all at the period ``control_dt``)::

    pusher velocity v_WTip_xy [m/s] (2,)
      -> tip_pose (PlanarTipPoseIntegrator)  X_WTip_desired: fixed height, rod down; the command
         rate limited, braked to stop inside the workspace edges, held within a lead of diff IK
      -> diff_ik (DifferentialInverseKinematicsIntegrator: joint limits, tip yaw free)
      -> joint_command (iiwa_limits.JointCommandLimiter)  desired (q, v, a), clamped to the joint
         position, speed and acceleration limits
      -> plant.get_desired_state_input_port(iiwa)  (implicit PD actuators, effort-limited)
    joint_command (q, v, a) -> inverse_dynamics (feed-forward) -> plant.get_actuation_input_port(iiwa)

Every clamp is counted (PlanarDiffIKHandles.clamp_counts); docs/DESIGN.md "The iiwa" gives the
measurements behind the limits and gains.

Base pose (see :func:`iiwa_base_pose`): Striking uses a side mount (base upright on a pedestal
beside the table at (-0.075, -0.55, 0.20)), so a +x strike is mostly tangential about joint 1;
it reaches the whole Striking workspace; the tip's speed ceiling per lane and direction is
measured by ``pns calibrate arm`` (models/calibration/arm_response.json: about 1.0 m/s on the
centre lane, less towards the edges and the base). Edge Pushing hangs the arm from an overhead
mount above its workspace.
Standing behind the table's -x edge does not work with the rod pointing straight down (the far
edge x = 0.15 m is out of reach); an overhead mount above the Striking workspace reaches it but
strikes at only ~0.83 m/s on the centre lane (both kept as named mounts).
"""

from dataclasses import dataclass, field

import numpy as np
from pydrake.all import (
    AbstractValue,
    DifferentialInverseKinematicsIntegrator,
    DifferentialInverseKinematicsParameters,
    InverseDynamics,
    InverseKinematics,
    LeafSystem,
    MultibodyPlant,
    Parser,
    PdControllerGains,
    RigidTransform,
    RotationMatrix,
    Solve,
)

from drake_pns import layout
from drake_pns.scene.frames import yaw_of
from drake_pns.scene.iiwa_limits import (  # noqa: F401 (the data-sheet limits, re-exported)
    IIWA_EFFORT_MAX,
    IIWA_NUM_JOINTS,
    IIWA_Q_LOWER,
    IIWA_Q_UPPER,
    IIWA_V_MAX,
    JointCommandLimiter,
)
from drake_pns.tasks import get_task

IIWA_SDF = "package://drake_pns/iiwa14_pusher.sdf"
IIWA_JOINT_NAMES = tuple(f"iiwa_joint_{i}" for i in range(1, IIWA_NUM_JOINTS + 1))
IIWA_PUSHER_LENGTH = 0.20  # rod length, flange to tip [m]

# Implicit PD gains of the position-controlled joints (chosen, not published; docs/DESIGN.md
# "The iiwa"): the feed-forward is the inverse dynamics of the desired trajectory, so the PD
# only corrects errors; the actuator effort limits still bound the total torque.
# Kp [N m/rad], Kd [N m s/rad] (about critical damping for the link inertias seen by each joint).
IIWA_KP = 4.0 * np.array([6000.0, 6000.0, 3000.0, 3000.0, 1000.0, 500.0, 300.0])
IIWA_KD = 2.0 * np.array([300.0, 300.0, 120.0, 120.0, 30.0, 15.0, 6.0])

# Fraction of the data-sheet joint speed limits that diff IK may command.
IIWA_VELOCITY_LIMIT_FRACTION = 0.85
# Fraction of the data-sheet joint speed limits the joint command (JointCommandLimiter) is
# clamped to, per task: the hard stop behind diff IK, with headroom for the PD's tracking error.
# Edge Pushing's overhead arm, which a free-box policy drives at this clamp in 99 of 100
# episodes, overshot 0.90 to 1.011 of the data sheet; at 0.85 its worst was 0.93 with the same
# success (100 episodes, docs/RESULTS.md 2026-12-21).
IIWA_JOINT_COMMAND_SPEED_FRACTION = {"striking": 0.90, "edge_pushing": 0.85}
# Clamp on the desired joint accelerations [rad/s^2]: about half the effort left over gravity
# divided by the joint's own inertia (mass-matrix diagonal) at the Striking workspace centre,
# 60 for the light wrist. It cuts diff IK's jumps (when a joint reaches its speed limit the
# solution turns abruptly: up to 250 rad/s^2 seen) that kicked the efforts to their limits and
# the wrist past its speed limit.
IIWA_JOINT_ACCELERATION_MAX = np.array([50.0, 30.0, 80.0, 70.0, 60.0, 60.0, 60.0])

# Rate limit of the planar tip velocity command [m/s^2], also the deceleration with which the
# desired tip brakes to stop on a workspace edge (no published value; measured with 1.2 m/s
# strikes on four lanes, docs/DESIGN.md "The iiwa": 20 keeps every effort under 0.72 of its limit
# and joint speeds under 0.94; 30 stops 3.5 mm past the edge).
IIWA_MAX_TIP_ACCELERATION = 20.0
# The desired tip brakes to stop this far [m] inside a workspace edge: the arm runs up to 2 mm
# past the desired stop at 20 m/s^2.
IIWA_EDGE_MARGIN = 0.003
# Speed [m/s] at which the desired tip covers that margin onto the edge (the arm follows it
# without overshoot).
IIWA_EDGE_CREEP_SPEED = 0.05
# How far [m] the desired tip may run ahead of diff IK's tip (anti-windup, PlanarTipPoseIntegrator):
# diff IK reads the desired pose one diff-IK period late, so at 1.2 m/s it trails by about
# 1.2 m/s x 5 ms = 6 mm while tracking.
IIWA_MAX_TIP_LEAD = 0.010

# Elbow-up guess over the table in +x with the rod down (q2 - q4 + q6 = pi about y) [rad].
IIWA_Q_NOMINAL_GUESS = np.array([0.0, 0.5, 0.0, -1.6, 0.0, 1.04, 0.0])
# Hanging arm (base z down) with the tip about 0.6 m below the shoulder, rod down [rad].
IIWA_Q_NOMINAL_GUESS_OVERHEAD = np.array([0.0, 0.7, 0.0, 1.5, 0.0, 0.8, 0.0])

# Tip orientation in every pushing pose: rod pointing down (Tip z = -W z), Tip x = W x.
R_WTip_DOWN = RotationMatrix.MakeXRotation(np.pi)


# Base height of the overhead mount [m]: the shoulder hangs 0.64 m above the wrist, so every
# point of either workspace is reached with >= 26 deg from all joint limits (IK grid, 7 x 7).
IIWA_OVERHEAD_BASE_HEIGHT = 1.30

# Side mount for Striking [m]: base upright on a pedestal beside the table's -y edge, level with
# the workspace centre in x, 0.20 m above the table top. A +x strike is then mostly tangential
# about joint 1. 0.20 m is about the only height that reaches the whole workspace from y = -0.55:
# the near edge (0.35 m from the base axis) needs the shoulder >= ~0.2 m above the wrist (the
# elbow folds to at most 120 deg), the far corners (0.78 m) need it <= ~0.25 m (straight arm).
IIWA_SIDE_MOUNT_POSITION = (-0.075, -0.55, 0.20)


def iiwa_base_pose(task="striking", mount=None):
    """X_WBase [m] of the arm for `task` ("striking" or "edge_pushing", or a Task).

    mount=None: the task's default, the first of Task.iiwa_mounts ("side" for Striking,
    "overhead" for Edge Pushing); a mount not in Task.iiwa_mounts is a ValueError.
    mount="side" (Striking only): base upright (z up) at IIWA_SIDE_MOUNT_POSITION, beside the
    table; reaches the whole Striking workspace. The tip's speed ceiling of a +x strike
    (``pns calibrate arm``, models/calibration/arm_response.json) is 1.0-1.07 m/s on the centre
    lane (y = -0.05 ... 0.05), 0.97 at y = -0.1, 0.71 at y = -0.2 and 0.56 at y = 0.2; +y 0.5,
    -y (towards the base) 0.2 m/s. At base z = 0 the centre lane strikes at >= 0.99 (1.0 cmd)
    and 1.21 m/s (1.2 cmd), but the near edge y = -0.2 is then out of reach.
    mount="overhead": the arm hangs from a gantry, base z axis pointing down,
    IIWA_OVERHEAD_BASE_HEIGHT above the task's pusher-workspace centre or Task.overhead_base_xy:
    (-0.075, 0, 1.30) for Striking, (0.425, 0, 1.30) for Edge Pushing. Striking from here tops out at ~0.83 m/s on the
    centre lane. The arm links have no collision geometry, so the object passes beneath them.
    mount="table_end" (Striking only): base upright on a 0.30 m riser on the table's -x end at
    (-0.55, 0, 0.30): only 0.8 deg inside the joint limits and slow in +x (0.46 m/s at the puck).
    """
    task = get_task(task)
    mount = task.iiwa_mounts[0] if mount is None else mount
    if mount not in task.iiwa_mounts:
        raise ValueError(f"no {mount!r} base pose for task {task.name!r} (see the docstring)")
    if mount == "overhead":
        cx, cy = task.overhead_base_xy or task.layout.pusher_workspace.center
        return RigidTransform(RotationMatrix.MakeXRotation(np.pi), [cx, cy, IIWA_OVERHEAD_BASE_HEIGHT])
    if mount == "side":
        return RigidTransform(list(IIWA_SIDE_MOUNT_POSITION))
    return RigidTransform([-0.55, 0.0, 0.30])  # table_end


@dataclass
class IiwaHandles:
    """What the scene builders need to know about the arm in a plant."""

    model_instance: object  # ModelInstanceIndex
    base_frame: object  # Frame iiwa_link_0
    tip_frame: object  # Frame pusher_tip
    pusher_body: object  # Body pusher (the only body with collision geometry)
    X_WBase: RigidTransform
    joint_names: tuple = IIWA_JOINT_NAMES


def AddIiwaWithPusher(plant, parser, X_WBase=None):
    """Parses the iiwa + pusher, welds its base at `X_WBase` (default: iiwa_base_pose()) and
    gives every actuator the implicit PD gains IIWA_KP/IIWA_KD. Call before plant.Finalize().

    The caller registers models/package.xml in `parser.package_map()` first. After Finalize the
    arm is position controlled through plant.get_desired_state_input_port(model_instance)
    ([q; qdot], 14-vector).
    """
    X_WBase = iiwa_base_pose("striking") if X_WBase is None else X_WBase
    (model,) = parser.AddModels(url=IIWA_SDF)
    base = plant.GetFrameByName("iiwa_link_0", model)
    plant.WeldFrames(plant.world_frame(), base, X_WBase)
    for i, name in enumerate(IIWA_JOINT_NAMES):
        # GetJointActuatorIndices(model) is empty before Finalize: look actuators up by name.
        actuator = plant.GetJointActuatorByName(name, model)
        actuator.set_controller_gains(PdControllerGains(p=IIWA_KP[i], d=IIWA_KD[i]))
    return IiwaHandles(
        model_instance=model,
        base_frame=base,
        tip_frame=plant.GetFrameByName("pusher_tip", model),
        pusher_body=plant.GetBodyByName("pusher", model),
        X_WBase=X_WBase,
    )


def MakeIiwaControllerPlant(X_WBase, time_step=0.0):
    """A finalized plant holding only the arm (welded at X_WBase), for IK and diff IK."""
    plant = MultibodyPlant(time_step)
    parser = Parser(plant)
    parser.package_map().AddPackageXml(_package_xml())
    handles = AddIiwaWithPusher(plant, parser, X_WBase)
    plant.Finalize()
    return plant, handles


def _package_xml():
    from pathlib import Path

    return str(Path(__file__).resolve().parents[2] / "models" / "package.xml")


def CalcTipPose(plant, plant_context, handles):
    """X_WTip in the plant context."""
    return handles.tip_frame.CalcPoseInWorld(plant_context)


def tip_down_angle(X_WTip):
    """Angle [rad] between the tip's z axis and -W z (0 when the rod points straight down)."""
    z = X_WTip.rotation().matrix()[:, 2]
    return float(np.arccos(np.clip(-z[2], -1.0, 1.0)))


IK_ANGLE_TOL = np.deg2rad(0.1)  # allowed tilt of the rod from vertical in SolveTipIK [rad]
_IK_ANGLE_SLACK = np.deg2rad(0.05)  # solver tolerance on that bound [rad]


def SolveTipIK(plant, plant_context, handles, p_WTip, q_guess=None, *, angle_tol=IK_ANGLE_TOL):
    """Arm joint angles q (7,) [rad] putting the tip at p_WTip [m] with the rod pointing down
    (within `angle_tol` [rad]), inside the joint limits, near `q_guess`.

    Other positions of the plant (objects) are held at their values in `plant_context`, which is
    not modified. Raises RuntimeError if the solver fails or the result misses the target.
    """
    p_WTip = np.asarray(p_WTip, dtype=float).reshape(3)
    q_guess = IIWA_Q_NOMINAL_GUESS if q_guess is None else np.asarray(q_guess, dtype=float)
    ik = InverseKinematics(plant, plant_context.Clone())
    q = ik.q()
    prog = ik.get_mutable_prog()
    q_all = plant.GetPositions(plant_context).copy()
    if q_guess.shape != (IIWA_NUM_JOINTS,):
        raise ValueError(f"q_guess must have shape (7,), got {q_guess.shape}")
    idx = _arm_position_indices(plant, handles)
    q_all[idx] = q_guess
    others = np.setdiff1d(np.arange(plant.num_positions()), idx)
    if others.size:  # objects stay where they are
        prog.AddBoundingBoxConstraint(q_all[others], q_all[others], q[others])
    ik.AddPositionConstraint(handles.tip_frame, np.zeros(3), plant.world_frame(), p_WTip, p_WTip)
    ik.AddAngleBetweenVectorsConstraint(
        plant.world_frame(), [0.0, 0.0, -1.0], handles.tip_frame, [0.0, 0.0, 1.0], 0.0, angle_tol
    )
    prog.AddQuadraticErrorCost(np.eye(idx.size), q_guess, q[idx])
    result = Solve(prog, q_all)
    q_sol = result.GetSolution(q)
    ctx = plant_context.Clone()
    plant.SetPositions(ctx, q_sol)
    X_WTip = CalcTipPose(plant, ctx, handles)
    err = np.linalg.norm(X_WTip.translation() - p_WTip)
    # SNOPT meets the angle constraint (a bound on a cosine) only to its feasibility tolerance,
    # which near 0 deg is a few 0.01 deg of angle: accept that much beyond angle_tol.
    if not result.is_success() or err > 1e-4 or tip_down_angle(X_WTip) > angle_tol + _IK_ANGLE_SLACK:
        raise RuntimeError(
            f"SolveTipIK failed for p_WTip={p_WTip} (solver {result.get_solver_id().name()}, "
            f"success={result.is_success()}, position error {err:.2e} m, "
            f"tilt {np.rad2deg(tip_down_angle(X_WTip)):.2f} deg): the point is probably out of "
            f"reach from the base at {handles.X_WBase.translation()}"
        )
    return q_sol[idx]


def _arm_position_indices(plant, handles):
    """Indices of the arm's 7 joint angles in the plant's position vector."""
    return np.array(
        [plant.GetJointByName(n, handles.model_instance).position_start() for n in handles.joint_names]
    )


# --- command path: planar tip velocity -> diff IK -> PD actuators ------------------------------


TIP_CLAMP_KEYS = ("tip_acceleration", "tip_edge", "tip_speed_ceiling")
"""PlanarTipPoseIntegrator.read(): control-dt steps at which the command's change was rate
limited, at which a speed towards a workspace edge was capped to stop on it, and at which the
desired tip was held back to the arm (diff IK at its joint speed limits)."""


class PlanarTipPoseIntegrator(LeafSystem):
    """Integrates a planar tip velocity command into a desired tip pose X_WTip.

    Input ``v_WTip_xy`` (2,) [m/s]. Discrete state [p_xy (2,) m, v_xy (2,) m/s], updated every
    `dt` [s]: v moves towards the command by at most `max_acceleration` * dt (the arm's torque
    limits cannot follow a velocity step, and a lagging PD would overshoot the joint speed
    limits catching up); each axis's speed towards a workspace edge is then capped so that,
    decelerating at `edge_deceleration` [m/s^2], the desired tip stops on the edge (the arm
    follows a braking command; it overshoots a command that stops dead) `edge_margin` [m] inside
    it, and creeps the rest of the way; then p <- clamp(p + v dt, workspace), and a clamped axis has its velocity zeroed. With
    `tip_xy_of_q` (joint angles -> tip xy, input ``q_arm`` from diff IK) the desired tip is kept
    within `max_lead` [m] of diff IK's tip (anti-windup: at its joint speed limits diff IK falls
    behind, and a desired tip that runs ahead makes the arm catch up and stop dead), and its
    velocity becomes the speed diff IK achieved. Counts every limit (see :meth:`read`). Outputs ``X_WTip_desired`` (RigidTransform: height `tip_height` [m], rod pointing
    down, Tip x at angle `tip_yaw` [rad] from W x about W z) and ``p_WTip_desired`` (3,) [m].

    The yaw of a round pusher is free in diff IK, but it must be close to the arm's actual tip
    yaw: diff IK's rotation error is one angle-axis vector, and with a large yaw error its tilt
    components point the wrong way (rotated by about half the yaw error), so the tilt correction
    becomes a limit cycle at rest (seen with a side mount at ~2 rad yaw error: 0.4 deg of tilt
    and joints chattering at 1.4x their speed limits). AddPlanarDiffIK passes the yaw of q_nominal.
    """

    def __init__(
        self,
        dt,
        tip_height,
        workspace,
        max_acceleration=np.inf,
        tip_yaw=0.0,
        edge_deceleration=np.inf,
        tip_xy_of_q=None,
        max_lead=np.inf,
        edge_margin=0.0,
    ):
        super().__init__()
        self._R = RotationMatrix.MakeZRotation(float(tip_yaw)) @ R_WTip_DOWN
        self._dt = float(dt)
        self._z = float(tip_height)
        self._a_max = float(max_acceleration)
        self._a_edge = float(edge_deceleration)
        self._margin = float(edge_margin)
        self._lo = np.array([workspace.x_min, workspace.y_min])
        self._hi = np.array([workspace.x_max, workspace.y_max])
        self.DeclareVectorInputPort("v_WTip_xy", 2)
        self._tip_xy_of_q, self._max_lead = tip_xy_of_q, float(max_lead)
        if tip_xy_of_q is not None:
            self.DeclareVectorInputPort("q_arm", IIWA_NUM_JOINTS)
        x0 = np.r_[np.array(workspace.center, dtype=float), 0.0, 0.0]
        self._state = self.DeclareDiscreteState(x0)
        self._counts = self.DeclareDiscreteState(len(TIP_CLAMP_KEYS))
        self.DeclarePeriodicDiscreteUpdateEvent(self._dt, 0.0, self._update)
        self.DeclareAbstractOutputPort(
            "X_WTip_desired",
            lambda: AbstractValue.Make(RigidTransform()),
            self._calc_pose,
            prerequisites_of_calc={self.discrete_state_ticket(self._state)},
        )
        self.DeclareVectorOutputPort(
            "p_WTip_desired",
            3,
            self._calc_position,
            prerequisites_of_calc={self.discrete_state_ticket(self._state)},
        )

    def clamp(self, p_xy):
        return np.clip(np.asarray(p_xy, dtype=float), self._lo, self._hi)

    def set_tip_xy(self, context, p_xy):
        """Sets the desired tip position (clamped to the workspace) at rest in `context`."""
        context.SetDiscreteState(self._state, np.r_[self.clamp(p_xy), 0.0, 0.0])

    def _update(self, context, discrete_state):
        x = context.get_discrete_state(self._state).get_value()
        p, v = x[:2], x[2:]
        dv = self.get_input_port(0).Eval(context) - v
        dv_max = self._a_max * self._dt
        n = np.linalg.norm(dv)
        rate_limited = n > dv_max
        if rate_limited:
            dv *= dv_max / n
        v = v + dv
        v_edge = self._brake_at_edges(p, v)
        p_next = self.clamp(p + self._dt * v_edge)
        v_next = np.where(p_next != p + self._dt * v_edge, 0.0, v_edge)  # stopped by the workspace edge
        p_held = self._hold_to_arm(context, p_next)
        held = p_held is not p_next
        if held:  # the arm is at its speed ceiling: the command speed is what it did
            v_next, p_next = (p_held - p) / self._dt, p_held
        counts = context.get_discrete_state(self._counts).get_value() + [
            rate_limited,
            np.any(v_edge != v),
            held,
        ]
        discrete_state.set_value(self._state, np.r_[p_next, v_next])
        discrete_state.set_value(self._counts, counts)

    def _brake_at_edges(self, p, v):
        """v [m/s] with each axis's speed towards an edge capped so that decelerating at
        edge_deceleration a the desired tip stops `edge_margin` inside the edge: v_k <= a dt
        (sqrt(1/4 + 2 d / (a dt^2)) - 1/2) at distance d [m] from that stop, the speed from
        which steps of a dt end exactly there; it then creeps onto the edge at
        IIWA_EDGE_CREEP_SPEED."""
        if not np.isfinite(self._a_edge):
            return v
        d = np.where(v > 0.0, self._hi - p, p - self._lo).clip(min=0.0)
        d_stop = (d - self._margin).clip(min=0.0)
        step = self._a_edge * self._dt
        v_allowed = step * (np.sqrt(0.25 + 2.0 * d_stop / (step * self._dt)) - 0.5)
        v_allowed = np.maximum(v_allowed, np.minimum(IIWA_EDGE_CREEP_SPEED, d / self._dt))
        return np.sign(v) * np.minimum(np.abs(v), v_allowed)

    def _hold_to_arm(self, context, p_next):
        """p_next, or the point `max_lead` [m] from the diff-IK tip position towards it when it is
        further ahead (anti-windup: diff IK at its joint speed limits falls behind the desired tip,
        and a desired tip that runs ahead makes the arm catch up and stop dead)."""
        if self._tip_xy_of_q is None:
            return p_next
        p_arm = self._tip_xy_of_q(self.GetInputPort("q_arm").Eval(context))
        lead = p_next - p_arm
        n = np.linalg.norm(lead)
        if n <= self._max_lead:
            return p_next
        return p_arm + lead * (self._max_lead / n)

    def read(self, context):
        """Clamp counters (dict over TIP_CLAMP_KEYS) in this system's `context`."""
        counts = context.get_discrete_state(self._counts).get_value()
        return {k: int(c) for k, c in zip(TIP_CLAMP_KEYS, counts)}

    def _calc_pose(self, context, output):
        p = context.get_discrete_state(self._state).get_value()
        output.set_value(RigidTransform(self._R, [p[0], p[1], self._z]))

    def _calc_position(self, context, output):
        p = context.get_discrete_state(self._state).get_value()
        output.SetFromVector([p[0], p[1], self._z])


@dataclass
class PlanarDiffIKHandles:
    """The systems of the command path and the helper that resets them together."""

    plant: object  # the scene's MultibodyPlant
    iiwa: IiwaHandles
    controller_plant: object  # arm-only plant used by diff IK
    tip_pose: PlanarTipPoseIntegrator  # named "<prefix>tip_pose"
    diff_ik: object  # DifferentialInverseKinematicsIntegrator, "<prefix>diff_ik"
    joint_command: object  # iiwa_limits.JointCommandLimiter, "<prefix>joint_command"
    q_nominal: np.ndarray  # joint-centering target [rad]
    control_dt: float  # [s]
    tip_height: float  # [m]
    command_input: object = field(default=None)  # InputPort v_WTip_xy, for builder.ExportInput

    def reset(self, root_context, q0):
        """Puts the arm at q0 (at rest) and makes every command state agree with it: the diff-IK
        integrator's positions, the derivative's history, and the desired tip xy = FK(q0)."""
        q0 = np.asarray(q0, dtype=float)
        plant_ctx = self.plant.GetMyMutableContextFromRoot(root_context)
        self.plant.SetPositions(plant_ctx, self.iiwa.model_instance, q0)
        self.plant.SetVelocities(plant_ctx, self.iiwa.model_instance, np.zeros(IIWA_NUM_JOINTS))
        self.diff_ik.SetPositions(self.diff_ik.GetMyMutableContextFromRoot(root_context), q0)
        self.joint_command.set_initial_position(
            self.joint_command.GetMyMutableContextFromRoot(root_context), q0
        )
        p_WTip = CalcTipPose(self.plant, plant_ctx, self.iiwa).translation()
        self.tip_pose.set_tip_xy(self.tip_pose.GetMyMutableContextFromRoot(root_context), p_WTip[:2])

    def clamp_counts(self, root_context):
        """Control steps at which each clamp of the command path acted (dict name -> count)."""
        counts = {}
        for system in (self.tip_pose, self.joint_command):
            if hasattr(system, "read"):
                counts.update(system.read(system.GetMyContextFromRoot(root_context)))
        return counts


def MakeDiffIKParameters(
    controller_plant, control_dt, q_nominal, *, velocity_limit_fraction=None, centering_gain=1.0
):
    """Diff-IK parameters: model joint limits, `velocity_limit_fraction` of the data-sheet speed
    limits (default IIWA_VELOCITY_LIMIT_FRACTION: headroom for the PD's tracking overshoot), tip
    yaw free, joint centering [1/s]."""
    if velocity_limit_fraction is None:
        velocity_limit_fraction = IIWA_VELOCITY_LIMIT_FRACTION
    params = DifferentialInverseKinematicsParameters(
        controller_plant.num_positions(), controller_plant.num_velocities()
    )
    params.set_time_step(control_dt)
    params.set_joint_position_limits(
        (controller_plant.GetPositionLowerLimits(), controller_plant.GetPositionUpperLimits())
    )
    v_max = velocity_limit_fraction * controller_plant.GetVelocityUpperLimits()
    params.set_joint_velocity_limits((-v_max, v_max))
    # Flags are [wx wy wz vx vy vz] in the tip frame; Tip z is the rod axis, so wz is the yaw of
    # a round pusher and is left free.
    params.set_end_effector_velocity_flag([True, True, False, True, True, True])
    params.set_nominal_joint_position(q_nominal)
    params.set_joint_centering_gain(centering_gain * np.eye(controller_plant.num_positions()))
    return params


def AddPlanarDiffIK(
    builder,
    plant,
    handles,
    *,
    control_dt,
    tip_height=None,
    workspace=None,
    q_nominal=None,
    name_prefix="",
    velocity_limit_fraction=None,
    max_tip_acceleration=None,
    edge_deceleration=None,
    joint_command_speed_fraction=None,
):
    """Adds the planar-velocity command path for the arm in `plant` (already finalized and in
    `builder`) and returns PlanarDiffIKHandles. Export ``handles.command_input`` (v_WTip_xy,
    m/s) or connect it. `control_dt` [s] is the period of the tip-pose integrator, diff IK and the
    derivative; `tip_height` [m] defaults to layout.PUSHER_CLEARANCE; `workspace` (layout.Rect)
    defaults to the Striking pusher workspace; `q_nominal` defaults to IK at its centre (under
    the base for an overhead base);
    `max_tip_acceleration` [m/s^2] rate-limits the command (default IIWA_MAX_TIP_ACCELERATION).
    Connects the arm's desired-state AND actuation input ports (inverse-dynamics feed-forward
    of the desired trajectory). `edge_deceleration` [m/s^2] (default: the tip acceleration
    limit) is how hard the desired tip brakes for a workspace edge. `joint_command_speed_fraction`
    (default Striking's IIWA_JOINT_COMMAND_SPEED_FRACTION) of the data-sheet joint speeds clamps
    the joint command.
    """
    tip_height = layout.PUSHER_CLEARANCE if tip_height is None else tip_height
    if joint_command_speed_fraction is None:
        joint_command_speed_fraction = IIWA_JOINT_COMMAND_SPEED_FRACTION["striking"]
    if max_tip_acceleration is None:
        max_tip_acceleration = IIWA_MAX_TIP_ACCELERATION
    workspace = layout.STRIKING.pusher_workspace if workspace is None else workspace
    controller_plant, ctrl = MakeIiwaControllerPlant(handles.X_WBase)
    if q_nominal is None:
        # an overhead base (z axis down) hangs above where its IK is seeded: Edge Pushing's 0.10 m
        # ahead of its workspace centre, where a seed at the centre puts joint 1 at its limit
        overhead = handles.X_WBase.rotation().matrix()[2, 2] < 0.0
        cx, cy = handles.X_WBase.translation()[:2] if overhead else workspace.center
        q_nominal = SolveTipIK(
            controller_plant,
            controller_plant.CreateDefaultContext(),
            ctrl,
            [cx, cy, tip_height],
            nominal_guess(handles.X_WBase, (cx, cy)),
        )
    params = MakeDiffIKParameters(
        controller_plant, control_dt, q_nominal, velocity_limit_fraction=velocity_limit_fraction
    )
    tip_pose = builder.AddNamedSystem(
        name_prefix + "tip_pose",
        PlanarTipPoseIntegrator(
            control_dt,
            tip_height,
            workspace,
            max_tip_acceleration,
            tip_yaw=tip_yaw_at(controller_plant, ctrl, q_nominal),
            edge_deceleration=max_tip_acceleration if edge_deceleration is None else edge_deceleration,
            tip_xy_of_q=_TipXY(controller_plant, ctrl),
            max_lead=IIWA_MAX_TIP_LEAD,
            edge_margin=IIWA_EDGE_MARGIN,
        ),
    )
    diff_ik = builder.AddNamedSystem(
        name_prefix + "diff_ik",
        DifferentialInverseKinematicsIntegrator(
            controller_plant, ctrl.tip_frame, control_dt, params, None, True
        ),
    )
    joint_command = builder.AddNamedSystem(
        name_prefix + "joint_command",
        JointCommandLimiter(
            dt=control_dt,
            q_lower=controller_plant.GetPositionLowerLimits(),
            q_upper=controller_plant.GetPositionUpperLimits(),
            v_max=joint_command_speed_fraction * controller_plant.GetVelocityUpperLimits(),
            a_max=IIWA_JOINT_ACCELERATION_MAX,
        ),
    )
    builder.Connect(tip_pose.GetOutputPort("X_WTip_desired"), diff_ik.GetInputPort("X_AE_desired"))
    # robot_state makes Initialize() start the integrator at the arm's measured q.
    builder.Connect(plant.get_state_output_port(handles.model_instance), diff_ik.GetInputPort("robot_state"))
    builder.Connect(diff_ik.GetOutputPort("joint_positions"), joint_command.get_input_port())
    builder.Connect(diff_ik.GetOutputPort("joint_positions"), tip_pose.GetInputPort("q_arm"))
    desired_state = joint_command.GetOutputPort("desired_state")
    builder.Connect(desired_state, plant.get_desired_state_input_port(handles.model_instance))
    # Feed-forward: inverse dynamics of the desired trajectory (q, v, a), so that the PD only
    # corrects errors instead of carrying the arm's inertia (a lagging PD overshoots the joint
    # speed limits catching up).
    inverse_dynamics = builder.AddNamedSystem(
        name_prefix + "inverse_dynamics",
        InverseDynamics(controller_plant, InverseDynamics.InverseDynamicsMode.kInverseDynamics),
    )
    builder.Connect(desired_state, inverse_dynamics.get_input_port_estimated_state())
    builder.Connect(
        joint_command.GetOutputPort("desired_acceleration"),
        inverse_dynamics.get_input_port_desired_acceleration(),
    )
    builder.Connect(
        inverse_dynamics.get_output_port_generalized_force(),
        plant.get_actuation_input_port(handles.model_instance),
    )
    return PlanarDiffIKHandles(
        plant=plant,
        iiwa=handles,
        controller_plant=controller_plant,
        tip_pose=tip_pose,
        diff_ik=diff_ik,
        joint_command=joint_command,
        q_nominal=np.asarray(q_nominal),
        control_dt=control_dt,
        tip_height=tip_height,
        command_input=tip_pose.GetInputPort("v_WTip_xy"),
    )


class _TipXY:
    """Tip (x, y) [m] in W at arm joint angles q [rad], on an arm-only plant (its own context)."""

    def __init__(self, plant, handles):
        self._plant, self._frame = plant, handles.tip_frame
        self._ctx = plant.CreateDefaultContext()

    def __call__(self, q):
        self._plant.SetPositions(self._ctx, q)
        return self._frame.CalcPoseInWorld(self._ctx).translation()[:2].copy()


def tip_yaw_at(plant, handles, q):
    """Yaw [rad] of the tip's x axis about W z at arm joint angles q (plant holds only the arm)."""
    ctx = plant.CreateDefaultContext()
    plant.SetPositions(ctx, np.asarray(q, dtype=float))
    return yaw_of(CalcTipPose(plant, ctx, handles))


def nominal_guess(X_WBase, p_W_xy):
    """An IK seed [rad] for a tip at table point p_W_xy [m]: elbow up, rod down, joint 1 turned
    towards the point. Handles upright (base z up) and ceiling (base z down) mounts."""
    p_Base = X_WBase.inverse().multiply(np.array([p_W_xy[0], p_W_xy[1], 0.0]))
    q = IIWA_Q_NOMINAL_GUESS.copy()
    if X_WBase.rotation().matrix()[2, 2] < 0.0:  # hanging arm: elbow bent, rod down
        q = IIWA_Q_NOMINAL_GUESS_OVERHEAD.copy()
    q[0] = np.arctan2(p_Base[1], p_Base[0]) if np.hypot(p_Base[0], p_Base[1]) > 1e-3 else 0.0
    return q


def start_joint_angles(diffik, p_xy):
    """Arm joint angles [rad] with the tip at table point p_xy [m] (the command path's tip height,
    rod down), seeded by the diff IK's joint-centering target q_nominal: where the deployed
    diagram starts an episode and where `pns calibrate arm` starts its runs (one definition, so
    arm_response.json measures the posture the deployed arm is in). A seed from nominal_guess
    alone put the overhead Edge arm's joint 1 at its limit (-2.967 rad), which changed how it
    meets the box (docs/RESULTS.md, 2026-12-21 session 6)."""
    return SolveTipIK(
        diffik.controller_plant,
        diffik.controller_plant.CreateDefaultContext(),
        controller_handles(diffik),
        [p_xy[0], p_xy[1], diffik.tip_height],
        diffik.q_nominal,
    )


def BuildArmOnlyDiagram(
    X_WBase,
    *,
    time_step=0.001,
    control_dt=0.005,
    workspace=None,
    tip_height=None,
    max_tip_acceleration=None,
    velocity_limit_fraction=None,
    q_nominal=None,
    joint_command_speed_fraction=None,
):
    """A diagram with the arm alone (no table, no object) and the planar diff-IK command path
    (AddPlanarDiffIK's arguments), its velocity command exported as "v_WTip_xy". Returns
    (diagram, plant, iiwa, diffik)."""
    from pydrake.all import AddMultibodyPlant, DiagramBuilder, MultibodyPlantConfig

    builder = DiagramBuilder()
    plant, _ = AddMultibodyPlant(
        MultibodyPlantConfig(time_step=time_step, discrete_contact_approximation="lagged"), builder
    )
    parser = Parser(plant)
    parser.package_map().AddPackageXml(_package_xml())
    arm = AddIiwaWithPusher(plant, parser, X_WBase)
    plant.Finalize()
    diffik = AddPlanarDiffIK(
        builder,
        plant,
        arm,
        control_dt=control_dt,
        tip_height=tip_height,
        workspace=workspace,
        max_tip_acceleration=max_tip_acceleration,
        velocity_limit_fraction=velocity_limit_fraction,
        q_nominal=q_nominal,
        joint_command_speed_fraction=joint_command_speed_fraction,
    )
    builder.ExportInput(diffik.command_input, "v_WTip_xy")
    return builder.Build(), plant, arm, diffik


def check_strike_speed(
    task="striking",
    speeds=(0.5, 1.0, 1.5, 1.7, 2.0),
    lanes=None,
    *,
    time_step=0.001,
    control_dt=0.005,
    X_WBase=None,
    max_tip_acceleration=None,
    velocity_limit_fraction=None,
):
    """Measures how well the arm tracks straight +x strikes across the task's pusher workspace.

    For each lane y [m] (`lanes`: a sequence or a name, see _lane_set; default the workspace's
    y_min, centre, y_max) and speed v [m/s] the
    arm starts at rest at (x_min, y), then the command steps to v_WTip = (v, 0), as a policy's
    held action does, until the desired tip reaches x_max (where the workspace clamp stops it),
    then holds for 0.3 s. Simulated with the arm alone at `time_step` [s], diff IK at
    `control_dt` [s]. Returns a dict with per-(v, y) rows and the worst/best numbers:
    ``max_tracking_error`` [m] (|p_WTip - p_WTip_desired| over the run), ``max_cross_track_error``
    [m] (y, z only), ``max_qdot_ratio`` (max_i |qdot_i| / limit_i), ``achieved_tip_speed`` [m/s]
    (max tip vx), ``speed_at_contact`` [m/s] (tip vx when it passes the object-contact x,
    object_start x - the object's half extent - pusher radius; NaN if not reached).
    """
    from pydrake.all import Simulator

    spec = get_task(task)
    ws = spec.layout.pusher_workspace
    X_WBase = iiwa_base_pose(spec) if X_WBase is None else X_WBase
    lanes = _lane_set(ws, lanes)
    x_contact = spec.layout.object_start[0] - spec.object.half_extent - layout.PUSHER_RADIUS
    diagram, plant, arm, diffik = BuildArmOnlyDiagram(
        X_WBase,
        time_step=time_step,
        control_dt=control_dt,
        workspace=ws,
        max_tip_acceleration=max_tip_acceleration,
        velocity_limit_fraction=velocity_limit_fraction,
        joint_command_speed_fraction=IIWA_JOINT_COMMAND_SPEED_FRACTION[spec.name],
    )
    simulator = Simulator(diagram)
    root = simulator.get_mutable_context()
    plant_ctx = plant.GetMyMutableContextFromRoot(root)
    tip_ctx = diffik.tip_pose.GetMyContextFromRoot(root)
    v_lim = plant.GetVelocityUpperLimits()
    rows = []
    for y in lanes:
        q_start = SolveTipIK(
            diffik.controller_plant,
            diffik.controller_plant.CreateDefaultContext(),
            controller_handles(diffik),
            [ws.x_min, y, diffik.tip_height],
            diffik.q_nominal,
        )
        for v in speeds:
            diagram.SetDefaultContext(root)
            root.SetTime(0.0)
            diffik.reset(root, q_start)
            diagram.get_input_port(0).FixValue(root, [float(v), 0.0])
            simulator.Initialize()
            t_end = (ws.x_max - ws.x_min) / v + 0.3
            err = cross = qdot = vx_max = 0.0
            v_contact = np.nan
            x_prev = None
            t = 0.0
            while t < t_end - 1e-9:
                t = min(t + time_step, t_end)
                simulator.AdvanceTo(t)
                p = CalcTipPose(plant, plant_ctx, arm).translation()
                p_des = diffik.tip_pose.GetOutputPort("p_WTip_desired").Eval(tip_ctx)
                V = arm.tip_frame.CalcSpatialVelocityInWorld(plant_ctx).translational()
                err = max(err, np.linalg.norm(p - p_des))
                cross = max(cross, np.linalg.norm((p - p_des)[1:]))
                qdot = max(qdot, np.max(np.abs(plant.GetVelocities(plant_ctx)) / v_lim))
                vx_max = max(vx_max, V[0])
                if x_prev is not None and x_prev < x_contact <= p[0] and np.isnan(v_contact):
                    v_contact = V[0]
                x_prev = p[0]
            rows.append(
                dict(
                    speed=float(v),
                    y=float(y),
                    max_tracking_error=err,
                    max_cross_track_error=cross,
                    max_qdot_ratio=qdot,
                    achieved_tip_speed=vx_max,
                    speed_at_contact=float(v_contact),
                )
            )
    return _summarise_strikes(rows, task, X_WBase, time_step, control_dt)


def _lane_set(ws, lanes):
    """Lane y values [m]: a sequence, or "edges_and_centre" (None), "centre" (y = -0.05, 0, 0.05:
    the Striking centre lane), "edges" (y_min, y_max), "all" (all of these)."""
    cy = ws.center[1]
    sets = {
        "edges_and_centre": (ws.y_min, cy, ws.y_max),
        "centre": (cy - 0.05, cy, cy + 0.05),
        "edges": (ws.y_min, ws.y_max),
    }
    sets["all"] = (ws.y_min, *sets["centre"], ws.y_max)
    if lanes is None:
        lanes = "edges_and_centre"
    if isinstance(lanes, str):
        return sets[lanes]
    return tuple(float(y) for y in lanes)


def controller_handles(diffik):
    """IiwaHandles of the diff-IK controller plant (for IK on the arm-only plant)."""
    cp = diffik.controller_plant
    (model,) = [cp.GetModelInstanceByName("iiwa14")]
    return IiwaHandles(
        model,
        cp.GetFrameByName("iiwa_link_0", model),
        cp.GetFrameByName("pusher_tip", model),
        cp.GetBodyByName("pusher", model),
        diffik.iiwa.X_WBase,
    )


def _summarise_strikes(rows, task, X_WBase, time_step, control_dt):
    """Per-speed worst case over the lanes, plus the raw rows."""
    by_speed = {}
    for r in rows:
        s = by_speed.setdefault(
            r["speed"],
            dict(
                speed=r["speed"],
                max_tracking_error=0.0,
                max_cross_track_error=0.0,
                max_qdot_ratio=0.0,
                min_achieved_tip_speed=np.inf,
                min_speed_at_contact=np.inf,
            ),
        )
        for k in ("max_tracking_error", "max_cross_track_error", "max_qdot_ratio"):
            s[k] = max(s[k], r[k])
        s["min_achieved_tip_speed"] = min(s["min_achieved_tip_speed"], r["achieved_tip_speed"])
        s["min_speed_at_contact"] = min(s["min_speed_at_contact"], r["speed_at_contact"])
    return dict(
        task=task,
        p_WBase=X_WBase.translation().tolist(),
        time_step=time_step,
        control_dt=control_dt,
        per_speed=list(by_speed.values()),
        rows=rows,
        max_tip_speed_all_lanes=min(r["achieved_tip_speed"] for r in rows if r["speed"] == max(by_speed)),
    )
