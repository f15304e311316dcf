"""Task geometry shared by the model files, the scene builders and the environments.

All lengths in metres, in the world frame W whose origin is the centre of the table top
(z = 0 is the table surface, +x points away from the robot towards the target).
The numbers here must agree with the SDF files in ``models/``; ``tests/test_models.py`` checks it.
The tasks that use these numbers are in ``drake_pns.tasks``.
"""

import math
from dataclasses import dataclass

# --- models ----------------------------------------------------------------------------------
TABLE_SIZE = (1.6, 1.0, 0.05)  # x, y, z of the table slab [m]
PUCK_RADIUS = 0.04  # [m]
PUCK_HEIGHT = 0.025  # [m]
BOX_SIZE = (0.10, 0.10, 0.06)  # x, y, z [m]
PUSHER_RADIUS = 0.015  # [m]
PUSHER_LENGTH = 0.10  # [m]
PUSHER_CLEARANCE = 0.003  # gap between the pusher's bottom and the table top [m]
GRAVITY = 9.81  # [m/s^2]
CONTROL_HZ = 24.0  # the policies' control rate, both tasks [Hz]


@dataclass(frozen=True)
class ObjectShape:
    """The manipulated object's solid, centred on its body frame (models/<body>.sdf)."""

    body: str  # name of the model, its one body and its file stem in models/
    kind: str  # "cylinder" (size = (radius, height)) or "box" (size = (x, y, z))
    size: tuple  # [m]

    @property
    def half_extent(self):
        """Half size along a central push in x [m]: the cylinder's radius, the box's half x side."""
        return self.size[0] if self.kind == "cylinder" else 0.5 * self.size[0]

    @property
    def height(self):
        """Height [m]."""
        return self.size[-1]

    @property
    def footprint_radius(self):
        """Largest distance from the centre to the footprint's rim [m]: the cylinder's radius,
        the box's half diagonal."""
        if self.kind == "cylinder":
            return self.size[0]
        return math.hypot(0.5 * self.size[0], 0.5 * self.size[1])

    @property
    def model_file(self):
        return f"{self.body}.sdf"


PUCK = ObjectShape("puck", "cylinder", (PUCK_RADIUS, PUCK_HEIGHT))
BOX = ObjectShape("box", "box", BOX_SIZE)


@dataclass(frozen=True)
class Rect:
    """An axis-aligned rectangle on the table, [x_min, x_max] x [y_min, y_max] in metres."""

    x_min: float
    x_max: float
    y_min: float
    y_max: float

    def contains(self, x, y):
        return self.x_min <= x <= self.x_max and self.y_min <= y <= self.y_max

    @property
    def center(self):
        return (0.5 * (self.x_min + self.x_max), 0.5 * (self.y_min + self.y_max))


@dataclass(frozen=True)
class TaskLayout:
    """Where things are for one task. Positions in metres in W."""

    object_start: tuple  # (x, y) of the object's centre at reset
    pusher_start: tuple  # (x, y) of the pusher axis at reset
    pusher_workspace: Rect  # the pusher axis must stay inside (the "yellow" area of the paper)
    object_region: Rect  # the object must stay inside, else failure (table or workspace limits)
    target_center: tuple  # nominal target (x, y)
    target_half_size: float  # Striking: half side of the target square; Edge: success radius
    target_region: Rect  # goal-conditioned targets are sampled from here
    max_pusher_speed: float  # actions are clipped to this norm [m/s]
    horizon_steps: int  # episode length in control steps
    control_hz: float


# Striking: the puck starts at the origin, the pusher 0.12 m behind it. The pusher axis may not
# pass x = 0.15 m, so the puck leaves the pusher at x <= 0.15 + r_puck + r_pusher = 0.205 m; the
# 20 cm target square is centred at x = 0.35 m (its near edge 0.1 m beyond the workspace edge,
# 0.045 m beyond the furthest point the pusher can carry the puck to).
# Reachability: a puck released at x = 0.205 m must slide 0.045-0.245 m to stop in the square;
# the hardest puck (mu_d = 0.3, e = 0) needs sqrt(2 mu g d) = 0.51-1.20 m/s (0.94 m/s for the
# centre), the easiest (mu_d = 0.05) 0.21-0.49 m/s. max_pusher_speed = 1.2 m/s covers all of
# them; the iiwa's joint velocity limits set that ceiling (drake_pns/scene/iiwa.py,
# check_strike_speed).
STRIKING = TaskLayout(
    object_start=(0.0, 0.0),
    pusher_start=(-0.12, 0.0),
    pusher_workspace=Rect(-0.30, 0.15, -0.20, 0.20),
    object_region=Rect(-0.75, 0.75, -0.45, 0.45),
    target_center=(0.35, 0.0),
    target_half_size=0.10,
    target_region=Rect(0.33, 0.40, -0.08, 0.08),
    max_pusher_speed=1.2,
    horizon_steps=300,
    control_hz=CONTROL_HZ,
)

# Edge pushing: the box is pushed to a target 0.08 m before the far table edge at x = 0.8 m
# (its leading face, half a box ahead, then 0.03 m from the edge); success within 0.10 m of the
# target without the box falling. The box falls when its centre of mass leaves the table top (x > 0.8 m or
# |y| > 0.5 m).
# The paper's Edge Pushing "uses the same setup as Striking", whose workspace ends short of the
# target: the pusher axis may not pass x = 0.55 m, so the box leaves the pusher with its centre at
# x <= 0.615 m, short of the success disc (0.62-0.82 m), and must slide the rest. Measured
# (analysis/edge_slide_feasibility.py, docs/EXPERIMENTS.md session 17): from 0.55 m a pusher
# that knows the properties lands 0.97 of the boxes at the best of 9 speeds and one speed for all
# lands 0.81; from 0.50 m the sticky half cannot slide far enough at the arm's 0.6 m/s; until
# 2026-12-22 the workspace reached 0.75 m and a careful push needed no property (0.973).
EDGE_PUSHING = TaskLayout(
    object_start=(0.35, 0.0),
    pusher_start=(0.23, 0.0),
    pusher_workspace=Rect(0.10, 0.55, -0.25, 0.25),
    object_region=Rect(-0.8, 0.8, -0.5, 0.5),
    target_center=(0.72, 0.0),
    target_half_size=0.10,
    target_region=Rect(0.70, 0.74, -0.15, 0.15),
    max_pusher_speed=0.6,
    horizon_steps=300,
    control_hz=CONTROL_HZ,
)

LAYOUTS = {"striking": STRIKING, "edge_pushing": EDGE_PUSHING}
"""The layout of each task by name; ``drake_pns.tasks.get_task(name).layout`` is the same object."""


def min_strike_speed(mu_d, distance, restitution=0.0):
    """Pusher speed [m/s] that launches a puck to slide `distance` [m] with friction `mu_d`,
    for a velocity-controlled pusher (v_puck = (1 + e) v_pusher)."""
    return math.sqrt(2.0 * mu_d * GRAVITY * distance) / (1.0 + restitution)
