"""The two manipulation tasks as typed objects: what differs between Striking and Edge Pushing,
in one place (numpy/stdlib only, the base layer beside layout.py and properties.py).

Code that needs to know the task asks the Task object (`task.object.half_extent`,
`task.in_target(...)`, `task.object_can_fall`) instead of testing its name. Public interfaces
(CLI flags, ``EnvConfig.task``, bundle.json's "task") keep the name; `get_task` converts it.

CartPole (drake_pns.envs.cartpole) is a validation environment without table, object or pusher:
it has a property set but no Task; its name is CARTPOLE.
"""

import math
from dataclasses import dataclass

from drake_pns import layout, properties

CARTPOLE = "cartpole"
"""The name of the CartPole validation task (no Task object: drake_pns.envs.cartpole)."""

EXPLORATION_TIME_CAP_S = 2.5
"""Longest exploration before the switch to the task policy [s] (the bundle's default time cap)."""
EXPLORATION_STEPS = round(EXPLORATION_TIME_CAP_S * layout.CONTROL_HZ)
"""The exploration cap in control steps (60 at 24 Hz): the exploration stage's episode length."""


class UnknownTaskError(ValueError):
    """A task name that names no manipulation task."""


@dataclass(frozen=True)
class Task:
    """One manipulation task: its layout, property set, object and the rules that differ."""

    name: str
    layout: layout.TaskLayout
    property_set: properties.PropertySet
    object: layout.ObjectShape
    target_shape: str
    """"square": the object's centre within target_half_size of the target along x and y;
    "disc": within target_half_size of it (layout.TaskLayout.target_half_size)."""
    object_can_fall: bool
    """The object falls off the table (a failure) when its centre of mass leaves the table top."""
    ends_out_of_reach: bool
    """An episode ends (reward 0, no success) when the object rests beyond the pusher's reach
    in +x: past the workspace's x_max by the object's half extent and the pusher's radius."""
    iiwa_mounts: tuple
    """The iiwa base mounts of this task (drake_pns.scene.iiwa.iiwa_base_pose), default first."""
    arm_response_file: str = ""
    """The deployed arm's measured response for this task's arm setup, in models/calibration/
    (`pns calibrate arm --task NAME`; drake_pns.scene.arm_response)."""
    overhead_base_xy: tuple = ()
    """(x, y) [m] of the overhead mount's base (drake_pns.scene.iiwa.iiwa_base_pose); () = above
    the pusher workspace's centre."""

    @property
    def control_dt(self):
        """Control period [s]."""
        return 1.0 / self.layout.control_hz

    def control_steps(self, seconds):
        """The number of control steps closest to `seconds` [s]."""
        return int(round(seconds * self.layout.control_hz))

    @property
    def contact_reach(self):
        """Largest object-pusher centre distance at which the two can touch [m]."""
        return self.object.footprint_radius + layout.PUSHER_RADIUS

    def in_target(self, target, xy):
        """Whether the object's centre `xy` (x, y) [m] is in the target centred at `target`."""
        half = self.layout.target_half_size
        dx, dy = float(xy[0]) - float(target[0]), float(xy[1]) - float(target[1])
        if self.target_shape == "square":
            return abs(dx) <= half and abs(dy) <= half
        return math.hypot(dx, dy) <= half

    def object_fell(self, com_xy_world):
        """Whether the object has fallen: its CoM (x, y) [m] off the table top, for a task
        whose object can fall; always False otherwise."""
        if not self.object_can_fall:
            return False
        half_x, half_y = 0.5 * layout.TABLE_SIZE[0], 0.5 * layout.TABLE_SIZE[1]
        return abs(com_xy_world[0]) > half_x or abs(com_xy_world[1]) > half_y

    def out_of_reach(self, object_xy):
        """Whether the object at `object_xy` [m] lies beyond the pusher's reach in +x, for a
        task that ends there; always False otherwise."""
        reach_x = self.layout.pusher_workspace.x_max + self.object.half_extent + layout.PUSHER_RADIUS
        return self.ends_out_of_reach and object_xy[0] > reach_x


STRIKING = Task(
    name="striking",
    layout=layout.STRIKING,
    property_set=properties.STRIKING,
    object=layout.PUCK,
    target_shape="square",
    object_can_fall=False,
    ends_out_of_reach=True,
    iiwa_mounts=("side", "overhead", "table_end"),
    arm_response_file="arm_response.json",  # the first one measured
)

EDGE_PUSHING = Task(
    name="edge_pushing",
    layout=layout.EDGE_PUSHING,
    property_set=properties.EDGE_PUSHING,
    object=layout.BOX,
    target_shape="disc",
    object_can_fall=True,
    ends_out_of_reach=False,
    iiwa_mounts=("overhead",),
    arm_response_file="arm_response_edge_pushing.json",
    # the gantry stays above the workspace it was calibrated on (x 0.10-0.75 m until 2026-12-22),
    # 0.10 m ahead of today's workspace centre, so arm_response_edge_pushing.json still holds
    overhead_base_xy=(0.425, 0.0),
)

TASKS = {t.name: t for t in (STRIKING, EDGE_PUSHING)}
"""Every manipulation task by name."""


def get_task(task):
    """The Task named `task` (a Task is returned as it is); UnknownTaskError for any other name."""
    if isinstance(task, Task):
        return task
    try:
        return TASKS[task]
    except (KeyError, TypeError):
        hint = " (CartPole has no table, object or pusher)" if task == CARTPOLE else ""
        raise UnknownTaskError(
            f"unknown manipulation task {task!r}{hint}; known: {', '.join(TASKS)}"
        ) from None
