"""Scenes with their Simulator: reset to a property sample and poses, command the pusher,
advance, read the object and pusher state. Used by the environments, the restitution
calibration and the physics checks, for both the training and the high-fidelity scenes.

`SceneGroup` holds `copies` training scenes in one plant (one Simulator steps them all; each
copy is a `Slot` with its own properties, poses and command, in its own table's coordinates).
`SceneSim` is the one-scene case with the Slot's methods on the object itself.
"""

import math

import numpy as np
from pydrake.math import RigidTransform, RotationMatrix
from pydrake.multibody.math import SpatialVelocity
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource

from drake_pns.scene.apply import ApplyObjectProperties
from drake_pns.scene.hifi import AddHydroelasticScene
from drake_pns.scene.restitution import load_restitution_map
from drake_pns.scene.training import AddTrainingScenes

FIDELITIES = ("training", "hifi")


class SimulationDiverged(RuntimeError):
    """Drake raised during a step, or the state became non-finite."""


def _build_scenes(builder, task, fidelity, copies, time_step, object_joint, object_feet):
    kwargs = {} if time_step is None else {"time_step": time_step}
    if fidelity == "training":
        return AddTrainingScenes(
            builder, task, copies=copies, object_joint=object_joint, object_feet=object_feet, **kwargs
        )
    if copies != 1:
        raise ValueError("only the training scene can hold several copies in one plant")
    return [AddHydroelasticScene(builder, task, **kwargs)]


class SceneGroup:
    """`copies` scenes in one diagram and one reusable Simulator. `time_step` [s]: None for the
    scene's default; `object_joint`: the training object's joints, "planar" or "free", and
    `object_feet` its contact spheres, "rings" or "area" (scene/training.py; the hifi object is
    always free)."""

    def __init__(
        self,
        task,
        fidelity="training",
        *,
        copies=1,
        restitution_map=None,
        time_step=None,
        object_joint="planar",
        object_feet="rings",
        meshcat=None,
    ):
        if fidelity not in FIDELITIES:
            raise ValueError(f"unknown scene fidelity {fidelity!r}; known: {', '.join(FIDELITIES)}")
        builder = DiagramBuilder()
        scenes = _build_scenes(builder, task, fidelity, copies, time_step, object_joint, object_feet)
        sources = []
        for i, (_, command) in enumerate(scenes):
            # The command comes from a ConstantVectorSource whose value is a Context parameter:
            # setting it costs ~3 us, a FixValue'd input port ~6-13 us (measured), once per step.
            name = "pusher_velocity_command_source" + ("" if i == 0 else f"_{i}")
            sources.append(builder.AddNamedSystem(name, ConstantVectorSource(np.zeros(2))))
            builder.Connect(sources[-1].get_output_port(), command)
        self.visualizer = None
        if meshcat is not None:
            from drake_pns.scene.visualization import AddMeshcatVisualization

            self.visualizer = AddMeshcatVisualization(builder, scenes[0][0].scene_graph, meshcat, task)
        self.diagram = builder.Build()
        self.context = self.diagram.CreateDefaultContext()
        self.simulator = Simulator(self.diagram, self.context)
        self.plant = scenes[0][0].plant
        self.plant_context = self.plant.GetMyMutableContextFromRoot(self.context)
        self.task, self.fidelity = task, fidelity
        if restitution_map is None:
            restitution_map = load_restitution_map(
                task,
                fidelity,
                object_joint=object_joint,
                time_step=scenes[0][0].time_step,
                object_feet=object_feet,
            )
        self.restitution_map = restitution_map
        self._x = None
        self.slots = [Slot(self, scene, source) for (scene, _), source in zip(scenes, sources)]

    @property
    def time_step(self):
        return self.slots[0].scene.time_step

    def full_reset(self, initialize=True):
        """Every parameter and state back to the model defaults (all copies); time 0."""
        self.diagram.SetDefaultContext(self.context)
        self.context.SetTime(0.0)
        if initialize:
            self.simulator.Initialize()
        self._x = None

    def advance(self, dt):
        """Advance every copy by dt [s]; raises SimulationDiverged on a Drake error or a
        non-finite state."""
        try:
            self.simulator.AdvanceTo(self.context.get_time() + dt)
        except RuntimeError as err:
            raise SimulationDiverged(str(err)) from err
        self._x = state = self.plant.GetPositionsAndVelocities(self.plant_context)
        if not math.isfinite(state.sum()):
            raise SimulationDiverged(f"non-finite state at t = {self.context.get_time():.3f} s")

    def state(self):
        if self._x is None:
            self._x = self.plant.GetPositionsAndVelocities(self.plant_context)
        return self._x

    def invalidate(self):
        self._x = None


class Slot:
    """One copy of the scene, in its own table's coordinates (origin at its table centre)."""

    def __init__(self, group, scene, source):
        self.group, self.scene, self._source = group, scene, source
        self._source_context = source.GetMyMutableContextFromRoot(group.context)
        self.task = group.task
        self.ox, self.oy = scene.origin
        plant = group.plant
        obj, pusher = scene.object, scene.pusher
        nq = plant.num_positions()
        self._planar = obj.planar_joint is not None
        self.free = not self._planar  # a 6-DoF object: it can tilt, tip and lift
        if self._planar:
            q, v = obj.planar_joint.position_start(), nq + obj.planar_joint.velocity_start()
            self._obj_q, self._obj_v = slice(q, q + 3), slice(v, v + 3)
        else:  # the free body's state: q = (qw, qx, qy, qz, x, y, z), v = (w_WB, v_WB) in W
            q, v = obj.body.floating_positions_start(), nq + obj.body.floating_velocities_start_in_v()
            self._obj_q, self._obj_v = slice(q, q + 7), slice(v, v + 6)
        self._pusher_q = [pusher.x_joint.position_start(), pusher.y_joint.position_start()]
        self._pusher_v = [nq + pusher.x_joint.velocity_start(), nq + pusher.y_joint.velocity_start()]

    def reset_state(self, properties, object_xy_yaw, pusher_xy, object_velocity=(0.0, 0.0, 0.0)):
        """This copy's properties, poses and command, without touching the other copies."""
        g = self.group
        ApplyObjectProperties(self.scene, g.context, properties, g.restitution_map)
        self.set_object_state(object_xy_yaw, object_velocity)
        pusher, ctx = self.scene.pusher, g.plant_context
        pusher.x_joint.set_translation(ctx, pusher_xy[0] + self.ox)
        pusher.y_joint.set_translation(ctx, pusher_xy[1] + self.oy)
        pusher.x_joint.set_translation_rate(ctx, 0.0)
        pusher.y_joint.set_translation_rate(ctx, 0.0)
        self.command((0.0, 0.0))
        g.invalidate()

    def set_object_state(self, xy_yaw, velocity=(0.0, 0.0, 0.0)):
        obj, ctx, g = self.scene.object, self.group.plant_context, self.group
        x, y, yaw = xy_yaw[0] + self.ox, xy_yaw[1] + self.oy, xy_yaw[2]
        if obj.planar_joint is not None:
            obj.z_joint.set_translation(ctx, obj.rest_height)
            obj.z_joint.set_translation_rate(ctx, 0.0)
            obj.planar_joint.set_pose(ctx, [x, y], yaw)
        else:
            g.plant.SetFreeBodyPose(
                ctx, obj.body, RigidTransform(RotationMatrix.MakeZRotation(yaw), [x, y, obj.rest_height])
            )
        self.set_object_velocity(velocity)

    def set_object_velocity(self, velocity):
        """Set (vx, vy, wz) [m/s, m/s, rad/s] of the object, keeping its pose."""
        obj, ctx, g = self.scene.object, self.group.plant_context, self.group
        if obj.planar_joint is not None:
            obj.planar_joint.set_translational_velocity(ctx, velocity[:2])
            obj.planar_joint.set_angular_velocity(ctx, velocity[2])
        else:
            g.plant.SetFreeBodySpatialVelocity(
                ctx, obj.body, SpatialVelocity([0, 0, velocity[2]], [velocity[0], velocity[1], 0.0])
            )
        g.invalidate()

    def command(self, v_xy):
        """Hold the pusher velocity command (vx, vy) [m/s] from now on."""
        self._source.get_mutable_source_value(self._source_context).SetFromVector(
            np.asarray(v_xy, dtype=float)
        )

    # -- readings (this copy's table coordinates) ---------------------------------------------
    # A free body's readings come from the state vector, not from EvalBodyPoseInWorld and
    # friends: the same numbers (tests/test_free_object.py) at a fraction of the pybind calls'
    # cost, which was a tenth of a training step (docs/EXPERIMENTS.md, session 9).
    def object_pose(self):
        """(x, y, yaw) [m, m, rad] of the object body origin (the geometric centre)."""
        x = self.group.state()
        if self._planar:
            p = x[self._obj_q].copy()
        else:
            q = x[self._obj_q]
            p = np.array([q[4], q[5], _quaternion_yaw(q)])
        p[0] -= self.ox
        p[1] -= self.oy
        return p

    def object_velocity(self):
        """(vx, vy, wz) [m/s, m/s, rad/s] of the body origin."""
        v = self.group.state()[self._obj_v]
        if self._planar:
            return v.copy()
        return np.array([v[3], v[4], v[2]])

    def object_tilt_deg(self):
        """Angle [deg] between the object's z axis and the world's (0 for a planar object)."""
        if self._planar:
            return 0.0
        w, x, y, z = self.group.state()[self._obj_q][:4]
        r22 = 1.0 - 2.0 * (x * x + y * y) / (w * w + x * x + y * y + z * z)
        return math.degrees(math.acos(min(1.0, max(-1.0, r22))))

    def object_height(self):
        """World z [m] of the object body origin (its geometric centre)."""
        if self._planar:
            return self.group.plant.EvalBodyPoseInWorld(
                self.group.plant_context, self.scene.object.body
            ).translation()[2]
        return float(self.group.state()[self._obj_q][6])

    def pusher_xy(self):
        q = self.group.state()
        return np.array([q[self._pusher_q[0]] - self.ox, q[self._pusher_q[1]] - self.oy])

    def pusher_velocity(self):
        return self.group.state()[self._pusher_v]


def _quaternion_yaw(q):
    """frames.yaw_of for a free body's positions q = (qw, qx, qy, qz, ...): atan2 of the rotation
    matrix's entries (1, 0) and (0, 0), the quaternion not assumed unit (as Drake's
    RotationMatrix(Quaternion) does)."""
    w, x, y, z = q[0], q[1], q[2], q[3]
    s = 2.0 / (w * w + x * x + y * y + z * z)
    return math.atan2(s * (x * y + w * z), 1.0 - s * (y * y + z * z))


class SceneSim(SceneGroup):
    """One scene: a SceneGroup of one copy whose Slot methods are available directly."""

    def __init__(self, task, fidelity="training", **kwargs):
        super().__init__(task, fidelity, copies=1, **kwargs)
        self.slot = self.slots[0]
        self.scene = self.slot.scene

    def reset(self, properties, object_xy_yaw, pusher_xy, object_velocity=(0.0, 0.0, 0.0)):
        """Default context, then properties, then poses; time 0."""
        self.full_reset(initialize=False)
        self.slot.reset_state(properties, object_xy_yaw, pusher_xy, object_velocity)
        self.simulator.Initialize()

    def __getattr__(self, name):
        # command, object_pose, pusher_xy, ... of the single slot
        if name in ("slot", "slots"):
            raise AttributeError(name)
        return getattr(self.slot, name)
