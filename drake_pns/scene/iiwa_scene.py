"""The high-fidelity scene with the arm: table, free object, the iiwa with its pusher,
hydroelastic contact (compliant object, rigid table and pusher), SAP (lagged) at 2 ms, and the
planar-velocity command path through differential IK (iiwa.py)."""

from dataclasses import dataclass

from drake_pns.scene.hifi import HIFI_TIME_STEP, AddHifiPlant
from drake_pns.scene.iiwa import (
    IIWA_JOINT_COMMAND_SPEED_FRACTION,
    AddIiwaWithPusher,
    AddPlanarDiffIK,
    iiwa_base_pose,
)
from drake_pns.scene.iiwa_limits import AddArmLimitMonitor
from drake_pns.tasks import get_task

DIFF_IK_PERIOD = 0.005  # [s]; the 24 Hz pusher command is held across 8-9 diff-IK steps


@dataclass
class ArmPusherHandles:
    """The arm seen as 'the pusher' by property application (apply.py) and the checks."""

    model_instance: object
    body: object
    geometries: tuple


@dataclass
class IiwaScene:
    task: str
    plant: object
    scene_graph: object
    object: object  # ObjectHandles
    pusher: ArmPusherHandles
    iiwa: object  # IiwaHandles
    diff_ik: object  # PlanarDiffIKHandles (reset(root_context, q0) puts the arm at q0)
    time_step: float
    monitor: object = None  # ArmLimitMonitor "arm_monitor": worst data-sheet ratios of the episode


def AddIiwaScene(builder, task, *, time_step=HIFI_TIME_STEP, X_WBase=None):
    """Returns (scene, the pusher-velocity command input port (vx, vy) [m/s])."""
    plant, scene_graph, parser, obj = AddHifiPlant(builder, task, time_step)
    arm = AddIiwaWithPusher(plant, parser, iiwa_base_pose(task) if X_WBase is None else X_WBase)
    plant.Finalize()
    obj.contact_geometries = obj.support_geometries = tuple(plant.GetCollisionGeometriesForBody(obj.body))
    obj.table_geometries = tuple(plant.GetCollisionGeometriesForBody(plant.GetBodyByName("table_top")))
    pusher = ArmPusherHandles(
        arm.model_instance, arm.pusher_body, tuple(plant.GetCollisionGeometriesForBody(arm.pusher_body))
    )
    spec = get_task(task)
    diff_ik = AddPlanarDiffIK(
        builder,
        plant,
        arm,
        control_dt=DIFF_IK_PERIOD,
        workspace=spec.layout.pusher_workspace,
        joint_command_speed_fraction=IIWA_JOINT_COMMAND_SPEED_FRACTION[spec.name],
    )
    monitor = AddArmLimitMonitor(builder, plant, arm.model_instance, period=time_step)
    scene = IiwaScene(task, plant, scene_graph, obj, pusher, arm, diff_ik, time_step, monitor)
    return scene, diff_ik.command_input
