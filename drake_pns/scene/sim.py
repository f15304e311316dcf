"""A scene with its Simulator: reset to a property sample and poses, command the pusher,
advance, read the object and pusher state. Used by the environments, the restitution
calibration and the physics checks, for both the training and the high-fidelity scenes."""

import math

import numpy as np
from pydrake.math import RigidTransform, RotationMatrix
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource

from drake_pns.scene.apply import ApplyObjectProperties
from drake_pns.scene.hifi import AddHydroelasticScene
from drake_pns.scene.training import AddTrainingScene

SCENE_BUILDERS = {"training": AddTrainingScene, "hifi": AddHydroelasticScene}


class SimulationDiverged(RuntimeError):
    """Drake raised during a step, or the state became non-finite."""


class SceneSim:
    """One scene, one diagram, one reusable Simulator."""

    def __init__(self, task, fidelity="training", *, restitution_map=None, time_step=None, meshcat=None):
        if fidelity not in SCENE_BUILDERS:
            raise ValueError(f"unknown scene fidelity {fidelity!r}; known: {', '.join(SCENE_BUILDERS)}")
        builder = DiagramBuilder()
        kwargs = {} if time_step is None else {"time_step": time_step}
        self.scene, command = SCENE_BUILDERS[fidelity](builder, task, **kwargs)
        # The command comes from a ConstantVectorSource whose value is a Context parameter:
        # setting it costs ~3 us, a FixValue'd input port ~6-13 us (measured), once per step.
        source = builder.AddNamedSystem("pusher_velocity_command_source", ConstantVectorSource(np.zeros(2)))
        builder.Connect(source.get_output_port(), command)
        self.visualizer = None
        if meshcat is not None:
            from drake_pns.scene.visualization import AddMeshcatVisualization

            self.visualizer = AddMeshcatVisualization(builder, self.scene.scene_graph, meshcat, task)
        self.diagram = builder.Build()
        self.context = self.diagram.CreateDefaultContext()
        self.simulator = Simulator(self.diagram, self.context)
        self.plant = self.scene.plant
        self.plant_context = self.plant.GetMyMutableContextFromRoot(self.context)
        self._source = source
        self._source_context = source.GetMyMutableContextFromRoot(self.context)
        self.task, self.fidelity = task, fidelity
        obj, pusher = self.scene.object, self.scene.pusher
        self._planar = obj.planar_joint is not None
        if self._planar:
            q = obj.planar_joint.position_start()
            v = self.plant.num_positions() + obj.planar_joint.velocity_start()
            self._obj_q, self._obj_v = slice(q, q + 3), slice(v, v + 3)
        nq = self.plant.num_positions()
        self._pusher_q = [pusher.x_joint.position_start(), pusher.y_joint.position_start()]
        self._pusher_v = [nq + pusher.x_joint.velocity_start(), nq + pusher.y_joint.velocity_start()]
        self._x = None
        if restitution_map is None:
            from drake_pns.scene.restitution import load_restitution_map

            restitution_map = load_restitution_map(task, fidelity)
        self.restitution_map = restitution_map

    @property
    def time_step(self):
        return self.scene.time_step

    def reset(self, properties, object_xy_yaw, pusher_xy, object_velocity=(0.0, 0.0, 0.0)):
        """Default context, then properties, then poses; time 0."""
        self.diagram.SetDefaultContext(self.context)
        ApplyObjectProperties(self.scene, self.context, properties, self.restitution_map)
        self.set_object_state(object_xy_yaw, object_velocity)
        pusher = self.scene.pusher
        pusher.x_joint.set_translation(self.plant_context, pusher_xy[0])
        pusher.y_joint.set_translation(self.plant_context, pusher_xy[1])
        self._x = None
        self.context.SetTime(0.0)
        self.simulator.Initialize()
        self._x = None

    def set_object_state(self, xy_yaw, velocity=(0.0, 0.0, 0.0)):
        self._x = None
        obj, ctx = self.scene.object, self.plant_context
        x, y, yaw = xy_yaw
        if obj.planar_joint is not None:
            obj.z_joint.set_translation(ctx, obj.rest_height)
            obj.planar_joint.set_pose(ctx, [x, y], yaw)
            obj.planar_joint.set_translational_velocity(ctx, velocity[:2])
            obj.planar_joint.set_angular_velocity(ctx, velocity[2])
        else:
            X = RigidTransform(RotationMatrix.MakeZRotation(yaw), [x, y, obj.rest_height])
            self.plant.SetFreeBodyPose(ctx, obj.body, X)
            from pydrake.multibody.math import SpatialVelocity

            self.plant.SetFreeBodySpatialVelocity(
                ctx, obj.body, SpatialVelocity([0, 0, velocity[2]], [velocity[0], velocity[1], 0.0])
            )

    def set_object_velocity(self, velocity):
        """Set (vx, vy, wz) [m/s, m/s, rad/s] of the object, keeping its pose."""
        self._x = None
        obj, ctx = self.scene.object, self.plant_context
        if obj.planar_joint is not None:
            obj.planar_joint.set_translational_velocity(ctx, velocity[:2])
            obj.planar_joint.set_angular_velocity(ctx, velocity[2])
        else:
            from pydrake.multibody.math import SpatialVelocity

            self.plant.SetFreeBodySpatialVelocity(
                ctx, obj.body, SpatialVelocity([0, 0, velocity[2]], [velocity[0], velocity[1], 0.0])
            )

    def command(self, v_xy):
        """Hold the pusher velocity command (vx, vy) [m/s] from now on."""
        self._source.get_mutable_source_value(self._source_context).SetFromVector(np.asarray(v_xy, dtype=float))

    def advance(self, dt):
        """Advance by dt [s]; raises SimulationDiverged on a Drake error or a non-finite state."""
        try:
            self.simulator.AdvanceTo(self.context.get_time() + dt)
        except RuntimeError as err:
            raise SimulationDiverged(str(err)) from err
        self._x = state = self.plant.GetPositionsAndVelocities(self.plant_context)
        if not math.isfinite(state.sum()):
            raise SimulationDiverged(f"non-finite state at t = {self.context.get_time():.3f} s")

    # -- readings ----------------------------------------------------------------------------
    def _state(self):
        if self._x is None:
            self._x = self.plant.GetPositionsAndVelocities(self.plant_context)
        return self._x

    def object_pose(self):
        """(x, y, yaw) [m, m, rad] of the object body origin (the geometric centre)."""
        if self._planar:
            return self._state()[self._obj_q].copy()
        X = self.plant.EvalBodyPoseInWorld(self.plant_context, self.scene.object.body)
        R = X.rotation().matrix()
        return np.array([X.translation()[0], X.translation()[1], math.atan2(R[1, 0], R[0, 0])])

    def object_velocity(self):
        """(vx, vy, wz) [m/s, m/s, rad/s] of the body origin."""
        if self._planar:
            return self._state()[self._obj_v].copy()
        V = self.plant.EvalBodySpatialVelocityInWorld(self.plant_context, self.scene.object.body)
        return np.array([V.translational()[0], V.translational()[1], V.rotational()[2]])

    def object_tilt_deg(self):
        X = self.plant.EvalBodyPoseInWorld(self.plant_context, self.scene.object.body)
        return math.degrees(math.acos(min(1.0, max(-1.0, X.rotation().matrix()[2, 2]))))

    def object_height(self):
        return self.plant.EvalBodyPoseInWorld(self.plant_context, self.scene.object.body).translation()[2]

    def pusher_xy(self):
        return self._state()[self._pusher_q]

    def pusher_velocity(self):
        return self._state()[self._pusher_v]
